"""Runs that can be compared: one folder per setting, one checkpoint per run, failures counted."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from wm_bench.closedloop import runner
from wm_bench.closedloop.runner import register_resolvers, run_closed_loop, run_config
from wm_bench.conf import CONF_DIR
from wm_bench.data.parquet_io import sha256_file
from wm_bench.data.store import ScenarioStore
from wm_bench.models.training import train
from wm_bench.report.closedloop import compare

REPO = Path(__file__).resolve().parents[2]
register_resolvers()
TOY = "tests.closedloop._toy_predictors"


def _compose(*overrides: str):
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        return compose("closedloop", overrides=list(overrides))


def _run_cfg(split: str, *overrides: str) -> dict:
    cfg = _compose(f"split={split}", "rerun.enabled=false", "episode.time_limit=4.5", *overrides)
    return run_config(OmegaConf.to_container(cfg, resolve=True))


def _split(store) -> str:
    return max(store.splits(), key=lambda s: len(store.scenario_ids(s)))


def test_every_setting_that_changes_results_has_its_folder() -> None:
    outs = {o: _compose("planner=despot", "model=lstm", "experiment=fixed_planning", "store=data/demo", o).out
            for o in ("tick_rate=30", "tick_rate=3", "profile=measured", "clock=wall")}
    assert outs["tick_rate=30"] == "outputs/closedloop/despot/lstm/fixed_planning-30hz-virtual-paper/demo/val"
    assert len(set(outs.values())) == 4
    assert _compose("planner=rvo", "model=cv").out == "outputs/closedloop/rvo/cv/nobudget/demo/val"
    # DESPOT without an experiment: its default budget (the release's time per move) names the folder
    assert "fixed_planning-3hz-virtual-paper" in _compose("planner=despot", "tick_rate=3").out
    assert _compose("experiment=fixed_prediction", "clock=wall").out.endswith("/fixed_prediction-1000calls-wall/demo/val")


def test_a_tick_rate_sweep_writes_one_folder_per_rate(cl_store, tmp_path: Path) -> None:
    split = _split(cl_store)
    out = subprocess.run(
        [sys.executable, str(REPO / "closedloop.py"), "-m", "tick_rate=30,3,1", "experiment=fixed_planning",
         f"store={cl_store.root}", f"split={split}", "max_episodes=1", "ckpt=null", "rerun.enabled=false",
         "episode.time_limit=1.5", "exec.workers=0", "progress=false", f"hydra.sweep.dir={tmp_path / 'sweep'}"],
        cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    runs = sorted((tmp_path / "outputs" / "closedloop" / "rvo" / "cv").glob("*/*/*/run.json"))
    assert [p.parents[2].name for p in runs] == [f"fixed_planning-{t}hz-virtual-paper" for t in (1, 30, 3)]
    assert sorted(json.loads(p.read_text())["tick_rate"] for p in runs) == [1, 3, 30]
    assert all(len(list((p.parent / "episodes").iterdir())) == 1 for p in runs)


def test_resume_refuses_another_store(cl_store, tmp_path: Path) -> None:
    split = _split(cl_store)
    cfg = _run_cfg(split, "model=cv", "ckpt=null", "max_episodes=1")
    out = tmp_path / "run"
    run_closed_loop(cfg, cl_store.root, out, progress=False)
    other = tmp_path / "other_store"
    shutil.copytree(cl_store.root, other)
    with pytest.raises(ValueError, match="another store"):
        run_closed_loop({**cfg, "resume": True}, other, out, progress=False)
    assert run_closed_loop({**cfg, "resume": True}, cl_store.root, out, progress=False)["ran_now"] == 0


def _train_cv(store: ScenarioStore, runs: Path, stamp: str, *overrides: str) -> Path:
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        cfg = compose("train", overrides=["model=cv", f"store={store.root}", f"runs_root={runs}", "progress=none",
                                          *overrides])
    return Path(train(cfg, runs / "cv" / stamp).best)


def test_one_checkpoint_per_run_even_when_a_newer_one_appears(cl_store, tmp_path: Path) -> None:
    split = _split(cl_store)
    runs = tmp_path / "runs"
    first = _train_cv(cl_store, runs, "a")
    cfg = _run_cfg(split, "model=cv", "ckpt=auto", f"runs_root={runs}", "max_episodes=3")
    newer: list[Path] = []

    def training_finishes(_row: dict) -> None:
        if not newer:
            newer.append(_train_cv(cl_store, runs, "b", "model.num_modes=1", "model.windows=[20]"))  # now the newest best.ckpt of cv
            runner._worker.cache_clear()  # the next episode's worker starts afresh, as a new process would

    out = tmp_path / "run"
    run_closed_loop(cfg, cl_store.root, out, progress=False, on_episode=training_finishes)
    assert newer and sha256_file(newer[0]) != sha256_file(first)
    record = json.loads((out / "run.json").read_text())
    assert record["checkpoint"] == {"path": str(first.resolve()), "sha256": sha256_file(first)}
    metas = [json.loads(p.read_text()) for p in sorted((out / "episodes").glob("*/meta.json"))]
    assert len(metas) == 3 and all(m["checkpoint"] == record["checkpoint"] for m in metas)
    with pytest.raises(ValueError, match="another checkpoint"):  # resume=true with ckpt=auto now finds the newer
        run_closed_loop({**cfg, "resume": True}, cl_store.root, out, progress=False)


def test_failures_are_counted_and_keep_their_scenarios_in_the_comparison(cl_store, tmp_path: Path) -> None:
    split = _split(cl_store)
    n = 6
    cv = run_closed_loop(_run_cfg(split, "model=cv", "ckpt=null", f"max_episodes={n}"), cl_store.root,
                         tmp_path / "cv", progress=False)
    crowd_cfg = _run_cfg(split, "model=custom", f"model._target_={TOY}.FailsOnMap", "+model.fail_map=builtin_straight",
                         "ckpt=null", f"max_episodes={n}", "episode.predictor_timeout_clock=wall")
    crowd = run_closed_loop(crowd_cfg, cl_store.root, tmp_path / "crowd", progress=False)
    k = len(crowd["failed"])
    assert 0 < k < n and cv["failed"] == []
    assert crowd["failure_rate"] == pytest.approx(k / n) and crowd["failures"] == {"predictor_error": k}
    assert crowd["with_failures"]["p_drive_fixed"]["n"] == n
    assert f"Failed: {k} of {n} episodes" in (tmp_path / "crowd" / "summary.md").read_text()
    result = compare([tmp_path / "cv", tmp_path / "crowd"])
    assert result["episodes"] == n  # the failed (crowded) scenarios stay in, for both methods
    assert result["failures"]["rvo/custom"]["failed"] == k and result["failures"]["rvo/cv"]["failed"] == 0
    m = result["metrics"]["rvo/custom"]
    assert m["collision_rate"]["n"] == n and m["ade"]["n"] == n - k and m["p_drive"]["n"] == n


def _profile(tmp: Path, b_ms_per_row: float) -> None:
    d = tmp / "outputs" / "profile"
    d.mkdir(parents=True, exist_ok=True)
    (d / "closedloop.json").write_text(json.dumps({"sim_step_s": 1e-5}))
    (d / "sleepy.json").write_text(json.dumps({"fit": {"a_ms": 0.0, "b_ms_per_row": b_ms_per_row}}))


def test_the_virtual_timeout_fails_the_same_episodes_on_a_slow_machine(cl_store, tmp_path: Path,
                                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)
    _profile(tmp_path, 2.0)  # 2 ms per agent row: a call on more than 10 rows is charged over 20 ms
    split = _split(cl_store)
    failed = {}
    for clock in ("virtual", "wall"):
        for machine, delay in (("fast", 0.0), ("slow", 0.03)):
            cfg = _run_cfg(split, "model=custom", f"model._target_={TOY}.Sleepy", "model.name=sleepy",
                           f"+model.delay={delay}", "ckpt=null", "max_episodes=4", "profile=measured",
                           "episode.predictor_timeout_s=0.02", f"episode.predictor_timeout_clock={clock}")
            s = run_closed_loop(cfg, cl_store.root, tmp_path / clock / machine, progress=False)
            failed[clock, machine] = sorted(f["episode_id"] for f in s["failed"])
    assert failed["virtual", "fast"] == failed["virtual", "slow"]
    assert failed["wall", "fast"] != failed["wall", "slow"]  # measured seconds: the slow machine fails more
    assert len(failed["wall", "slow"]) == 4
