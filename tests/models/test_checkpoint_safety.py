"""Checkpoints are read by torch's weights-only unpickler: a file whose pickle would run code is
refused (naming the file) before anything of it runs; train.py's own checkpoints hold only tensors
and plain values, so they load, by path, by ckpt=auto and on resume."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import pytorch_lightning as pl
import torch
from omegaconf import OmegaConf

from wm_bench.data.samples import SampleConfig
from wm_bench.data.store import ScenarioStore
from wm_bench.errors import DataError
from wm_bench.evaluation import predictor_for
from wm_bench.models.checkpoint import CheckpointRefused, load_checkpoint, load_predictor
from wm_bench.models.module import PredictorModule, plain_values
from wm_bench.models.training import train

from tests.models.test_train_evaluate import compose_train, one_thread, store  # noqa: F401  (fixtures)


class RunsCode:
    """Unpickling this runs ``touch <marker>`` (what a hostile checkpoint would do, harmlessly)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return os.system, (f"touch {self.marker}",)


def toy(name: str) -> list[str]:
    return ["model=custom", f"model._target_=tests.models.toy_models.{name}", f"model.name={name.lower()}"]


def hostile_copy(ckpt: Path, dest: Path, marker: Path) -> Path:
    """`ckpt`'s content plus an object whose unpickling runs a command."""
    content = torch.load(ckpt, weights_only=True)
    content["callbacks"] = {"Innocent": RunsCode(marker)}
    dest.parent.mkdir(parents=True, exist_ok=True)
    torch.save(content, dest)
    return dest


def test_a_checkpoint_that_would_run_code_is_refused_and_runs_nothing(store, tmp_path):
    runs = tmp_path / "runs"
    res = train(compose_train(store, runs, *toy("ToyNearest")), runs / "toynearest" / "2026-01-01_00-00-00")
    assert type(load_predictor(res.best)).__name__ == "ToyNearest"  # a trained checkpoint loads
    marker = tmp_path / "pwned"
    evil = hostile_copy(res.best, tmp_path / "evil.ckpt", marker)
    for load in (load_predictor, load_checkpoint):
        with pytest.raises(CheckpointRefused) as err:
            load(evil)
        msg = str(err.value)
        assert msg.startswith(f"{evil}: ") and "refused to load the checkpoint" in msg
        assert "system" in msg and "nothing of this file was executed" in msg  # names the object it refused
        assert isinstance(err.value, DataError) and err.value.file == str(evil)
    # ckpt=auto finds the newest run of the model: a planted hostile best.ckpt is refused too
    planted = hostile_copy(res.best, runs / "toynearest" / "2026-02-01_00-00-00" / "checkpoints" / "best.ckpt", marker)
    with pytest.raises(CheckpointRefused, match=str(planted)):
        predictor_for({"name": "toynearest", "_target_": "tests.models.toy_models.ToyNearest"}, "auto",
                      ScenarioStore(store), "test", str(runs))
    assert not marker.exists()


def test_resuming_from_a_hostile_checkpoint_is_refused(store, tmp_path):
    runs = tmp_path / "runs"
    first = train(compose_train(store, runs, *toy("ToyLinear")), runs / "toylinear" / "a")
    marker = tmp_path / "pwned"
    hostile_copy(first.last, first.last, marker)
    with pytest.raises(CheckpointRefused, match=str(first.last)):
        train(compose_train(store, runs, *toy("ToyLinear"), "trainer.max_epochs=2", "resume=true"),
              runs / "toylinear" / "b")
    assert not marker.exists()


def test_hyper_parameters_are_saved_as_plain_values(tmp_path):
    assert plain_values({"a": np.float64(0.5), "b": (np.int64(2), Path("x/y")), "c": OmegaConf.create({"d": [1]}),
                         "e": SampleConfig(max_lanes=0), "f": np.arange(2)}) == {
        "a": 0.5, "b": (2, "x/y"), "c": {"d": [1]}, "e": {**vars(SampleConfig(max_lanes=0))}, "f": [0, 1]}
    # numpy numbers and an OmegaConf config, as a caller of the Python API may pass them
    cfg = OmegaConf.create({"name": "toystill", "_target_": "tests.models.toy_models.ToyStill"})
    module = PredictorModule(cfg, np.float64(0.3), np.int64(20), np.int64(30),
                             sample_overrides={"max_neighbors": np.int64(0)})
    trainer = pl.Trainer(logger=False, enable_checkpointing=False, enable_progress_bar=False,
                         default_root_dir=tmp_path)
    trainer.strategy.connect(module)
    trainer.save_checkpoint(tmp_path / "plain.ckpt")
    ckpt = torch.load(tmp_path / "plain.ckpt", weights_only=True)
    assert ckpt["hyper_parameters"]["model"] == {"name": "toystill", "_target_": "tests.models.toy_models.ToyStill"}
    assert type(ckpt["hyper_parameters"]["frame_dt"]) is float and ckpt["wm_bench"]["fut_len"] == 30
    model = load_predictor(tmp_path / "plain.ckpt")
    assert type(model).__name__ == "ToyStill" and model.frame_dt == 0.3
