"""The entry points run from any directory, and their relative paths resolve against it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from wm_bench.closedloop.collection.generate import CHECKOUT_ROOT


def _run(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    out = subprocess.run([sys.executable, *args], cwd=cwd, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return out


def test_generate_and_closedloop_from_another_directory(tmp_path: Path) -> None:
    assert not (tmp_path / "pyproject.toml").exists() and CHECKOUT_ROOT != tmp_path
    out = _run(tmp_path, "-m", "wm_bench.cli.generate", "data=tiny", "data.num_episodes=2", "exec.workers=0",
               "progress=false")
    # data_root=data and Hydra's outputs/: under the directory the command ran in, not the source tree
    assert f"store: {tmp_path / 'data' / 'tiny'}" in out.stdout
    assert (tmp_path / "outputs").is_dir()
    out = _run(tmp_path, "-m", "wm_bench.cli.closedloop", "store=data/tiny", "planner=rvo", "model=cv", "split=train",
               "max_episodes=1", "ckpt=null", "rerun.enabled=false", "exec.workers=0", "progress=false")
    assert "1 of 1 episodes" in out.stdout
    runs = list((tmp_path / "outputs").rglob("summary.json"))
    assert runs and all(tmp_path in p.parents for p in runs)


def test_report_entry_point_explains_itself(tmp_path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "wm_bench.cli.report"], cwd=tmp_path, capture_output=True, text=True)
    assert out.returncode == 2 and "closedloop|stats" in out.stderr
