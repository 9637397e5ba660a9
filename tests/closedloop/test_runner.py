"""closedloop.py's runner: config, summary, resume, failures that stay in their episode, recordings."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from tests._ray import ray_cluster  # noqa: F401 - session fixture
from tests.closedloop import _toy_predictors
from wm_bench.data.episode_log import EpisodeLog, list_episodes
from wm_bench.closedloop.runner import run_closed_loop, run_config
from wm_bench.closedloop.runner import register_resolvers
from wm_bench.conf import CONF_DIR

register_resolvers()
CONF = CONF_DIR


def _cfg(*overrides: str) -> dict:
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF)):
        cfg = compose("closedloop", overrides=list(overrides))
    return run_config(OmegaConf.to_container(cfg, resolve=True))


def _split(store) -> str:
    return max(store.splits(), key=lambda s: len(store.scenario_ids(s)))


def test_run_writes_logs_recordings_and_summary_and_resumes(cl_store, tmp_path: Path) -> None:
    split = _split(cl_store)
    cfg = _cfg("planner=rvo", "model=cv", f"split={split}", "max_episodes=2", "episode.time_limit=6.0", "ckpt=null")
    out = tmp_path / "run"
    summary = run_closed_loop(cfg, cl_store.root, out, progress=False)
    assert summary["finished"] == 2 and summary["failed"] == [] and summary["ran_now"] == 2
    assert summary["sim_params_match_store"] and summary["init"] == {"sim_state": 2}
    for key in ("near_miss_rate", "avg_speed", "ade", "p_drive_fixed"):
        m = summary["metrics"][key]
        assert m["n"] == 2 and m["ci_lo"] <= m["mean"] <= m["ci_hi"]
    folders = list_episodes(out / "episodes")
    assert [p.name for p in folders] == cl_store.scenario_ids(split)[:2]
    log = EpisodeLog.read(folders[0])
    assert log.meta["planner"] == "rvo" and log.meta["model"] == "cv" and "metrics" in log.meta
    assert (out / log.meta["recording"]).is_file()
    assert "rvo / cv" in (out / "summary.md").read_text()
    again = run_closed_loop({**cfg, "resume": True, "max_episodes": 3}, cl_store.root, out, progress=False)
    assert again["ran_now"] == 1 and again["finished"] == 3
    assert json.loads((folders[0] / "meta.json").read_text()) == log.meta  # untouched by the resume
    with pytest.raises(ValueError, match="another config"):
        run_closed_loop({**cfg, "resume": True, "seed": 1}, cl_store.root, out, progress=False)


def test_a_raising_predictor_fails_one_episode_not_the_run(cl_store, tmp_path: Path) -> None:
    split = _split(cl_store)
    cfg = _cfg("planner=rvo", "model=cv", f"split={split}", "max_episodes=3", "episode.time_limit=3.0",
               "ckpt=null", "rerun.enabled=false")
    cfg["model"] = {"name": "raising", "_target_": "tests.closedloop._toy_predictors.Raising", "fail_at": 3}
    _toy_predictors.CALLS["n"] = 0
    summary = run_closed_loop(cfg, cl_store.root, tmp_path / "run", progress=False)
    assert summary["finished"] == 3
    assert summary["failed"] == [{"episode_id": cl_store.scenario_ids(split)[0], "end_reason": "predictor_error"}]
    assert summary["metrics"]["avg_speed"]["n"] == 2
    failed = EpisodeLog.read(tmp_path / "run" / "episodes" / cl_store.scenario_ids(split)[0])
    assert "deliberate failure" in failed.meta["error"] and failed.meta["n_steps"] == 3


def test_logging_planner_without_predictor(cl_store, tmp_path: Path) -> None:
    cfg = _cfg("planner=logging", "model=none", f"split={_split(cl_store)}", "max_episodes=1",
               "episode.time_limit=3.0", "rerun.enabled=false")
    assert cfg["model"] is None
    summary = run_closed_loop(cfg, cl_store.root, tmp_path / "run", progress=False)
    assert summary["finished"] == 1 and summary["model"] is None
    assert "ade" not in summary["metrics"] or summary["metrics"]["ade"]["n"] == 0


def test_local_and_ray_executors_write_the_same_episodes(cl_store, tmp_path: Path, ray_cluster) -> None:  # noqa: F811
    import pandas as pd

    from wm_bench.exec import make_executor

    cfg = _cfg("planner=rvo", "model=cv", f"split={_split(cl_store)}", "max_episodes=3", "episode.time_limit=4.5",
               "ckpt=null", "rerun.enabled=false")
    outs = {}
    for kind in ("local", "ray"):
        with make_executor(kind, 2) as ex:
            run_closed_loop(cfg, cl_store.root, tmp_path / kind, ex, progress=False)
        outs[kind] = {p.name: EpisodeLog.read(p) for p in list_episodes(tmp_path / kind / "episodes")}
    assert sorted(outs["local"]) == sorted(outs["ray"]) and len(outs["local"]) == 3
    for name, a in outs["local"].items():
        b = outs["ray"][name]
        pd.testing.assert_frame_equal(a.frames, b.frames)
        pd.testing.assert_frame_equal(a.predictions, b.predictions)


def test_despot_runs_with_its_default_budget(cl_store, tmp_path: Path) -> None:
    cfg = _cfg("planner=despot", "model=cv", f"split={_split(cl_store)}", "max_episodes=1", "episode.time_limit=1.5",
               "ckpt=null", "rerun.enabled=false", "planner.node_cap=200")
    summary = run_closed_loop(cfg, cl_store.root, tmp_path / "run", progress=False)
    assert summary["finished"] == 1 and summary["failed"] == []
    assert summary["budget"].startswith("fixed planning: 0.3 s")
    log = EpisodeLog.read(list_episodes(tmp_path / "run" / "episodes")[0])
    planned = log.steps[log.steps["predictor_calls"] > 0]
    assert len(planned) >= 1 and (planned["plan_nodes"] <= 200).all() and (planned["plan_trials"] >= 1).all()
