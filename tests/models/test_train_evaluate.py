"""train.py / evaluate.py end to end: every kind of model, checkpoints, resume, ckpt=auto, plug-ins,
time-base refusal, metric values, and a fresh working directory building the demo store."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

from wm_bench.data.store import ScenarioStore
from wm_bench.errors import ValidationError
from wm_bench.evaluation import evaluate_predictor, json_safe, markdown_table, predictor_for
from wm_bench.models.checkpoint import CheckpointNotFound, find_checkpoint, load_predictor
from wm_bench.models.protocol import observation_from_scenarios
from wm_bench.models.registry import register_resolvers
from wm_bench.models.training import train
from wm_bench.conf import CONF_DIR

from tests.models._store import write_store

REPO = Path(__file__).resolve().parents[2]
SEVEN = ("cv", "ca", "knn", "sknn", "lstm", "slstm", "slstm_features")


@pytest.fixture(autouse=True)
def one_thread():
    """One torch thread, as a closed-loop worker (the test machine's cores are shared)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    return write_store(tmp_path_factory.mktemp("store"))


def compose_train(store: Path, runs: Path, *overrides: str):
    register_resolvers()
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        return compose("train", overrides=[f"store={store}", f"runs_root={runs}", "progress=none",
                                           "trainer.enable_model_summary=false", "trainer.max_epochs=1",
                                           "trainer.limit_train_batches=2", "trainer.log_every_n_steps=1",
                                           "loader.batch_size=16", *overrides])


def toy(name: str) -> list[str]:
    return ["model=custom", f"model._target_=tests.models.toy_models.{name}", f"model.name={name.lower()}"]


def predict_bytes(model, scenarios, graph, seed: int) -> bytes:
    pred = model.predict(observation_from_scenarios(scenarios, graph, np.random.default_rng(seed)))
    return pred.trajectories.tobytes() + pred.probabilities.tobytes()


def test_learned_model_logs_checkpoints_and_resumes(store, tmp_path):
    runs = tmp_path / "runs"
    first = train(compose_train(store, runs, *toy("ToyLinear"), "trainer.max_epochs=2"), runs / "toylinear" / "a")
    ck = first.run_dir / "checkpoints"
    assert first.kind == "learned" and first.best == ck / "best.ckpt" and (ck / "last.ckpt").is_file()
    assert first.epochs == 2 and first.module.global_step == 4
    rows = list(csv.DictReader(open(first.run_dir / "csv" / "metrics.csv")))
    assert {"val/minFDE@6", "val/loss", "train/loss_step"} <= set(rows[0])
    assert sum(1 for r in rows if r["val/minFDE@6"]) == 2  # one validation per epoch
    assert list((first.run_dir / "tensorboard").glob("events.out.tfevents.*"))
    summary = json.loads((first.run_dir / "train_summary.json").read_text())
    assert summary["frame_dt"] == 0.3 and summary["fut_len"] == 30 and summary["best"] == str(first.best)
    assert len(summary["train_epoch_s"]) == 2 and len(summary["val_s"]) == 2  # the sanity check is not a pass
    assert "train_samples_per_s" not in summary  # limit_train_batches cut the epochs short
    assert first.module.model.val_losses and len(first.module.model.val_losses) == 2  # the schedule hook
    ckpt = torch.load(first.best, weights_only=True)  # tensors and plain values only
    assert ckpt["hyper_parameters"]["model"]["_target_"].endswith("ToyLinear")
    assert ckpt["wm_bench"]["frame_dt"] == 0.3 and ckpt["wm_bench"]["kind"] == "learned"
    # resume=true in a new run folder continues the newest run of the model
    again = train(compose_train(store, runs, *toy("ToyLinear"), "trainer.max_epochs=3", "resume=true"),
                  runs / "toylinear" / "b")
    assert again.epochs == 3 and again.module.global_step == 6
    w = dict(again.module.model.named_parameters())
    assert not torch.equal(w["head.weight"], first.module.model.head.weight)  # it kept training


def test_two_level_loader_position_is_in_mid_epoch_checkpoints(store, tmp_path):
    runs = tmp_path / "runs"
    out = train(compose_train(store, runs, *toy("ToyLinear"), "trainer.max_epochs=1", "loader.sampler=two_level",
                              "loader.group_shards=1", "checkpoint_every_steps=1", "trainer.limit_train_batches=1"),
                runs / "toylinear" / "a")
    ckpt = torch.load(out.last, weights_only=True)
    (state,) = ckpt["loops"]["fit_loop"]["state_dict"]["combined_loader"]
    assert state["batches"] == 1 and state["epoch"] == 0 and state["group_shards"] == 1 and state["streams"] == 1


def test_workers_survive_loops_stopped_early(tmp_path):
    """Two persistent workers, and every epoch's training loop cut short (limit_train_batches): torch
    drops the batches still in flight, some bringing a ring buffer (a KeyError in the next epoch
    before `BatchLoader` kept buffers on arrival)."""
    runs = tmp_path / "runs"
    many = write_store(tmp_path / "store", n_train=12, n_val=6)
    out = train(compose_train(many, runs, *toy("ToyLinear"), "trainer.max_epochs=3", "loader.num_workers=2",
                              "loader.sampler=two_level", "loader.batch_size=1", "trainer.limit_train_batches=3"),
                runs / "toylinear" / "a")
    assert out.epochs == 3 and out.module.global_step == 9


def test_a_store_without_a_val_split_trains_without_validating(tmp_path):
    runs = tmp_path / "runs"
    bare = write_store(tmp_path / "store", n_val=0)
    out = train(compose_train(bare, runs, *toy("ToyLinear"), "trainer.max_epochs=2"), runs / "toylinear" / "a")
    assert out.epochs == 2 and out.module.global_step == 4 and out.last.is_file()
    assert not out.module.model.val_losses


def test_checkpoint_reloads_to_the_same_bytes_for_every_kind(store, tmp_path):
    runs = tmp_path / "runs"
    st = ScenarioStore(store)
    scen = st.load_many(st.scenario_ids("test")[:2])
    graph = st.map(scen[0].map_id)
    for name in ("ToyLinear", "ToyNearest", "ToyStill"):
        res = train(compose_train(store, runs, *toy(name)), runs / name.lower() / "r")
        assert all((res.run_dir / "checkpoints" / f).is_file() for f in ("best.ckpt", "last.ckpt"))
        loaded = load_predictor(find_checkpoint(name.lower(), runs))
        assert type(loaded).__name__ == name
        assert predict_bytes(loaded, scen, graph, 3) == predict_bytes(res.module.model, scen, graph, 3), name
        if name == "ToyLinear":  # stochastic: another generator state gives other bytes
            assert predict_bytes(loaded, scen, graph, 4) != predict_bytes(loaded, scen, graph, 3)


def test_find_checkpoint_takes_the_newest_and_names_the_command_when_missing(tmp_path):
    for run, t in (("2026-01-01_00-00-00", 100), ("2026-01-02_00-00-00", 200)):
        folder = tmp_path / "lstm" / run / "checkpoints"
        folder.mkdir(parents=True)
        for name in ("best.ckpt", "last.ckpt"):
            (folder / name).write_bytes(b"x")
            os.utime(folder / name, (t, t))
    assert find_checkpoint("lstm", tmp_path).parts[-3] == "2026-01-02_00-00-00"
    with pytest.raises(CheckpointNotFound, match=r"python train\.py model=knn"):
        find_checkpoint("knn", tmp_path)


def test_trained_time_base_is_enforced(store, tmp_path):
    runs = tmp_path / "runs"
    res = train(compose_train(store, runs, *toy("ToyNearest")), runs / "toynearest" / "r")
    model = load_predictor(res.best)
    other = write_store(tmp_path / "fast", n_train=0, n_val=0, n_test=1, frame_dt=0.1)
    with pytest.raises(ValidationError, match="trained at frame_dt 0.3 s, the observation has 0.1 s"):
        evaluate_predictor(model, ScenarioStore(other), "test", progress=False)
    with pytest.raises(ValidationError, match="predicts 30 frames, 12 were asked"):
        evaluate_predictor(model, ScenarioStore(store), "test", fut_len=12, progress=False)
    learned = train(compose_train(store, runs, *toy("ToyLinear")), runs / "toylinear" / "r")
    other = write_store(tmp_path / "fast_train", n_test=0, frame_dt=0.1)
    with pytest.raises(ValidationError, match="trained with frame_dt 0.3, this run has 0.1"):
        train(compose_train(other, runs, *toy("ToyLinear"), f"resume={learned.last}"), runs / "toylinear" / "s")


def test_static_metrics_of_a_stationary_predictor_by_hand(store):
    from tests.models.toy_models import ToyStill

    st = ScenarioStore(store)
    res = evaluate_predictor(ToyStill(0.3), st, "test", progress=False, warmup=0)
    errs = {"focal": [], "all": []}
    for sid in st.scenario_ids("test"):
        s = st.load(sid)
        for r in range(s.num_tracks):
            if not s.valid[r, 19]:
                continue
            d = np.hypot(s.x[r, 20:] - s.x[r, 19], s.y[r, 20:] - s.y[r, 19])  # it stays at its last position
            if r == s.focal_index:
                errs["focal"].append((d.mean(), d[-1]))
            if r != s.ego_index and s.valid[r, 20:].all():
                errs["all"].append((d.mean(), d[-1]))
    for group, e in errs.items():
        m = res["metrics"][group]
        e = np.asarray(e)
        assert m["count"] == len(e) > 0
        np.testing.assert_allclose([m["ADE@1"], m["FDE@1"], m["minFDE@6"]], [e[:, 0].mean(), e[:, 1].mean(),
                                                                             e[:, 1].mean()], rtol=1e-12)
        np.testing.assert_allclose(m["MR@6"], (e[:, 1] > 2.0).mean())
        assert m["brier-minFDE@6"] == pytest.approx(m["minFDE@6"])  # one mode of probability 1
    lat = res["latency_ms"]
    assert lat["calls"] == 3 and 0 < lat["p50"] <= lat["p95"] and lat["rows_mean"] == 20
    table = markdown_table(res, "toy_still")
    assert table.count("\n| toy_still |") == 2 and "| focal | 3 |" in table
    assert json_safe({"a": [float("nan")]}) == {"a": [None]}


def test_a_users_own_predictor_plugs_in(store, tmp_path, monkeypatch):
    pkg = tmp_path / "my_pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text(
        "from tests.models.toy_models import ToyNearest\n\n"
        "class MyPredictor(ToyNearest):\n    name = 'mine'\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    runs = tmp_path / "runs"
    # _target_ over the default model (cv): its keys are dropped, its runs are filed under the class
    cfg = compose_train(store, runs, "model._target_=my_pkg.MyPredictor", "~model.sample")
    with pytest.warns(UserWarning, match="ignoring config keys"):
        res = train(cfg, runs / "mypredictor" / "r")
    assert res.model_name == "mypredictor" and res.kind == "fitted"
    model_cfg = {"name": "cv", "_target_": "my_pkg.MyPredictor"}
    st = ScenarioStore(store)
    with pytest.warns(UserWarning):
        pred, source = predictor_for(model_cfg, "auto", st, "test", str(runs))
    assert type(pred).__name__ == "MyPredictor" and source == str(res.best)
    out = evaluate_predictor(pred, st, "test", progress=False)
    assert out["metrics"]["focal"]["count"] == 3 and np.isfinite(out["metrics"]["all"]["minFDE@6"])


def test_evaluate_builds_analytic_models_from_config_and_asks_for_training_otherwise(store, tmp_path):
    st = ScenarioStore(store)
    pred, source = predictor_for({"name": "cv", "_target_": "wm_bench.models.cv.ConstantVelocity"}, "auto", st,
                                 "test", str(tmp_path))
    assert source.startswith("config") and pred.frame_dt == 0.3 and pred.fut_len == 30
    with pytest.raises(CheckpointNotFound, match=r"python train\.py model=knn"):
        predictor_for({"name": "knn"}, "auto", st, "test", str(tmp_path))


@pytest.mark.parametrize("name", SEVEN)
def test_registry_model_trains_reloads_and_evaluates(store, tmp_path, name):
    runs = tmp_path / "runs"
    res = train(compose_train(store, runs, f"model={name}"), runs / name / "r")
    assert res.model_name == name and res.best.is_file() and res.last.is_file()
    loaded = load_predictor(find_checkpoint(name, runs))
    st = ScenarioStore(store)
    scen = st.load_many(st.scenario_ids("test")[:2])
    graph = st.map(scen[0].map_id)
    assert predict_bytes(loaded, scen, graph, 1) == predict_bytes(res.module.model.eval(), scen, graph, 1)
    out = evaluate_predictor(loaded, st, "test", max_scenarios=2, warmup=1, progress=False)
    assert out["metrics"]["focal"]["count"] == 2 and np.isfinite(out["metrics"]["all"]["minFDE@6"])


def test_fresh_directory_builds_the_demo_store_trains_and_evaluates(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    run = lambda script, *args: subprocess.run(  # noqa: E731
        [sys.executable, str(REPO / script), *args], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    t = run("train.py", "model=cv", "progress=none")
    assert t.returncode == 0, t.stderr[-3000:]
    assert "built " in t.stdout and "checkpoint:" in t.stdout
    assert ScenarioStore(tmp_path / "data" / "demo").scenario_ids("train")
    e = run("evaluate.py", "model=cv", "max_scenarios=3", "progress=false")
    assert e.returncode == 0, e.stderr[-3000:]
    assert "outputs/train/cv/" in e.stdout and "| cv | focal | 3 |" in e.stdout
    (out,) = (tmp_path / "outputs" / "evaluate" / "cv").glob("*/metrics.json")
    res = json.loads(out.read_text())
    assert res["source"].endswith("best.ckpt") and res["metrics"]["all"]["count"] > 0
    assert (out.parent / "metrics.md").read_text().startswith("| model |")


def test_a_missing_store_other_than_the_demo_is_an_error(tmp_path):
    from wm_bench.cli.entry import ensure_store
    from wm_bench.errors import DataError

    with pytest.raises(DataError, match="no scenario store.*generate.py data="):
        ensure_store(tmp_path / "elsewhere", data_root=tmp_path / "data")
    root = write_store(tmp_path / "data" / "demo", n_val=0, n_test=0)
    assert ensure_store(root, data_root=tmp_path / "data") == (root, [])  # an existing demo store is reused


def test_trainer_gpu_is_ddp_with_bf16_over_the_cpu_defaults(tmp_path):
    cfg = compose_train(tmp_path, tmp_path / "runs", "model=hivt_tiny", "trainer=gpu")
    t = cfg.trainer
    assert (t.accelerator, t.devices, t.strategy, t.precision) == ("gpu", -1, "ddp", "bf16-mixed")
    assert t.max_epochs == 1 and t.limit_train_batches == 2  # the overrides still apply over the group
