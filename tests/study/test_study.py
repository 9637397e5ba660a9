"""The study in one command at a tiny size: the dry run lists the cells and projects from measured
costs, and a study killed mid-cell and started again redoes no finished episode and ends with its report."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def _cmd(store, split: str, out: Path, *extra: str) -> list[str]:
    return [sys.executable, str(REPO / "study.py"), "study=demo", f"study.store={store.root}", f"study.split={split}",
            f"study.out={out}", "study.episodes=2", "study.models=[cv]",
            "study.regimes=[{experiment:fixed_planning,tick_rate:30}]",
            "study.closedloop=['rerun.enabled=false','episode.time_limit=6.0']", "exec.workers=0",
            f"costs={out / 'costs.json'}", *extra]


def _metas(out: Path) -> dict[str, float]:
    return {str(p.relative_to(out)): p.stat().st_mtime for p in out.glob("runs/*/episodes/*/meta.json")}


@pytest.fixture(scope="module")
def split(cl_store) -> str:
    return max(cl_store.splits(), key=lambda s: len(cl_store.scenario_ids(s)))


def test_a_killed_study_resumes_and_ends_with_its_report(cl_store, split, tmp_path) -> None:
    out = tmp_path / "study"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(_cmd(cl_store, split, out), cwd=REPO, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    deadline = time.time() + 300
    while time.time() < deadline and not _metas(out):  # kill it once the first episode is written
        if proc.poll() is not None:
            pytest.fail(f"the study ended before it was killed: {proc.stderr.read()[-3000:]}")
        time.sleep(0.2)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    first = _metas(out)
    assert first, "the study wrote no episode before it was killed"
    res = subprocess.run(_cmd(cl_store, split, out), cwd=REPO, env=env, capture_output=True, text=True)
    assert res.returncode == 0, res.stderr[-3000:]
    after = _metas(out)
    assert {k: after[k] for k in first} == first  # nothing finished was redone
    assert len(after) == 2 * 2  # rvo-cv and despot-cv-30hz-paper, two scenarios each
    assert (out / "report" / "report.html").is_file() and "report" in res.stdout
    # A cell's cost is measured by the episodes it ran in one go: the one the kill cut short has one
    # where the restart still had episodes of it to run (the kill may land after its last one).
    recorded = json.loads((out / "costs.json").read_text())
    costs = {k.split("/")[-1] for k in recorded}
    assert all(c["source"] == "task_s" and 0 < c["s_per_episode"] for c in recorded.values())
    assert "despot-cv-30hz-paper" in costs and costs <= {"rvo-cv", "despot-cv-30hz-paper"}
    dry = subprocess.run(_cmd(cl_store, split, out, "dry_run=true", "study.episodes=4"), cwd=REPO, env=env,
                         capture_output=True, text=True)
    assert dry.returncode == 0, dry.stderr[-2000:]
    assert "2 cells x 4 scenarios = 8 episodes" in dry.stdout and "2 of 4" in dry.stdout
    projected = dry.stdout.split("projected")[1]
    assert "CPU-hours" in projected
    assert ("no measured cost" in projected) == ("rvo-cv" not in costs)  # an unmeasured cell is named, not guessed
