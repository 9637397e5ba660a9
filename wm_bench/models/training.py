"""What ``python train.py`` does, as a function: `train(cfg, run_dir)` (cfg = conf/train.yaml composed).

One path for every model kind. The time base (frame_dt, obs_len, fut_len) comes from the training
split (or the config); the model says what its batches hold (`sample_config`: a `SampleConfig`
for agent-centric batches, a `SceneGraphConfig` for scene-graph batches, `batch_centric`); the
DataModule builds exactly those batches. Learned models run `Trainer.fit` with checkpointing
(last + best by the validation metric), early stopping, CSV and TensorBoard logs; fitted models one
epoch of ``fit_batch`` then ``fit_end``; analytic models a validation pass. Every kind ends with
``<run_dir>/checkpoints/best.ckpt`` and ``last.ckpt`` and a ``train_summary.json``.
"""

from __future__ import annotations

import json
import shutil
import time
import warnings
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytorch_lightning as pl
import torch
from pytorch_lightning.callbacks import EarlyStopping, ModelCheckpoint, RichProgressBar, TQDMProgressBar
from pytorch_lightning.loggers import CSVLogger, TensorBoardLogger

from wm_bench.data.datamodule import ScenarioDataModule
from wm_bench.data.scene_batch import SceneGraphConfig
from wm_bench.data.store import ScenarioStore
from wm_bench.errors import DataError, ValidationError
from wm_bench.models.checkpoint import BEST, CHECKPOINT_DIR, LAST, load_checkpoint, run_checkpoints
from wm_bench.models.module import PredictorModule
from wm_bench.models.registry import META_KEYS


@dataclass(frozen=True)
class TrainResult:
    run_dir: Path
    model_name: str
    kind: str
    best: Path
    last: Path
    metrics: dict[str, float]
    epochs: int
    seconds: float
    module: PredictorModule  # the trained module, in memory
    global_zero: bool = True  # False in the other processes of a DDP run (they write and print nothing)


def _plain(cfg: Any) -> Any:
    try:
        from omegaconf import DictConfig, ListConfig, OmegaConf

        if isinstance(cfg, (DictConfig, ListConfig)):
            return OmegaConf.to_container(cfg, resolve=True)
    except ImportError:  # pragma: no cover
        pass
    return cfg


class EpochClock(pl.Callback):
    """Wall seconds of each training epoch (validation excluded) and of each validation pass."""

    def __init__(self) -> None:
        self.train_s: list[float] = []
        self.val_s: list[float] = []
        self._t = self._v = self._val_in_epoch = 0.0

    def on_train_epoch_start(self, trainer: pl.Trainer, module: pl.LightningModule) -> None:
        self._t, self._val_in_epoch = time.perf_counter(), 0.0

    def on_validation_start(self, trainer: pl.Trainer, module: pl.LightningModule) -> None:
        self._v = time.perf_counter()

    def on_validation_end(self, trainer: pl.Trainer, module: pl.LightningModule) -> None:
        if not trainer.sanity_checking:
            self.val_s.append(time.perf_counter() - self._v)
            self._val_in_epoch += self.val_s[-1]

    def on_train_epoch_end(self, trainer: pl.Trainer, module: pl.LightningModule) -> None:
        # Lightning runs the epoch's validation before this hook: take it out of the epoch's time.
        self.train_s.append(time.perf_counter() - self._t - self._val_in_epoch)

    def summary(self, train_samples: int | None) -> dict[str, Any]:
        """The times, and the train split's samples over the fastest epoch (None: epochs were cut short)."""
        if not self.train_s:
            return {}
        out: dict[str, Any] = {"train_epoch_s": [round(t, 2) for t in self.train_s],
                               "val_s": [round(t, 2) for t in self.val_s]}
        if train_samples is not None:
            out["train_samples_per_s"] = round(train_samples / max(min(self.train_s), 1e-9), 1)
        return out


def time_base(store: ScenarioStore, split: str, obs_len: int | None, fut_len: int | None) -> tuple[float, int, int]:
    """(frame_dt, obs_len, fut_len) of a split's first scenario, cropped to the configured lengths."""
    ids = store.scenario_ids(split)
    if not ids:
        raise DataError(f"split {split!r} is empty (splits: {store.splits()})", file=str(store.root), field="split",
                        expected="a split with training scenarios")
    s = store.load(ids[0])
    return float(s.frame_dt), int(obs_len or s.obs_len), int(fut_len or s.fut_len)


def check_uniform_dt(datamodule: ScenarioDataModule, stage: str, frame_dt: float) -> None:
    """A model is trained at one frame rate: every scenario of the split must have it."""
    ds = datamodule.datasets.get(stage)
    if ds is None:
        return
    dts = np.asarray(ds.frame_dt)
    bad = np.flatnonzero(~np.isclose(dts, frame_dt, rtol=0, atol=1e-9))
    if bad.size:
        raise ValidationError(f"frame_dt {dts[bad[0]]} s, the split's first scenario has {frame_dt} s",
                              file=f"scenario {ds.scenario_ids[bad[0]]!r}", field="frame_dt",
                              expected=f"one frame rate per {stage} split")


def resume_checkpoint(resume: Any, run_dir: Path, runs_root: Path, model_name: str) -> Path | None:
    """``resume``: false -> None; true -> this run folder's last.ckpt, else the newest run's of the
    model; a path -> that file."""
    if resume in (None, False, "false", "False", ""):
        return None
    if resume in (True, "true", "True", "auto"):
        own = run_dir / CHECKPOINT_DIR / LAST
        if own.is_file():
            return own
        found = [p for p in run_checkpoints(runs_root, model_name, "last") if run_dir.resolve() not in p.parents]
        if not found:
            raise DataError(f"nothing to resume: no last.ckpt of {model_name!r} under {runs_root}",
                            file=str(runs_root / model_name), field="resume",
                            expected=f"an earlier run of python train.py model={model_name}")
        return found[0]
    path = Path(resume)
    if not path.is_file():
        raise DataError("checkpoint to resume from does not exist", file=str(path), field="resume",
                        expected="a .ckpt path, true or false")
    return path


def batch_centric(sample_config: Any) -> str:
    """The batches a model's `sample_config` asks for: a `SceneGraphConfig` -> "scene_graph" (every
    agent of a scene in one sample, `wm_bench.data.scene_batch`), else agent-centric samples."""
    return "scene_graph" if isinstance(sample_config, SceneGraphConfig) else "agent"


def _progress(kind: str) -> list[pl.Callback]:
    if kind == "rich":
        return [RichProgressBar()]
    return [TQDMProgressBar()] if kind == "tqdm" else []


def train(cfg: Mapping[str, Any], run_dir: str | Path) -> TrainResult:
    """Train (fit, or just checkpoint) the model of `cfg` into `run_dir` (see conf/train.yaml)."""
    t0 = time.perf_counter()
    cfg = _plain(cfg)
    run_dir = Path(run_dir)
    ckpt_dir = run_dir / CHECKPOINT_DIR
    pl.seed_everything(int(cfg["seed"]), workers=True)
    if cfg.get("torch_threads"):
        # One thread per process (DESIGN.md): the release-sized models are too small to gain from
        # intra-op threads, and on a busy 2-core machine 2 threads made an LSTM step 16x slower.
        torch.set_num_threads(int(cfg["torch_threads"]))
    store = ScenarioStore(cfg["store"])
    splits = dict(cfg["splits"])
    val_split = splits.get("val") if splits.get("val") in store.splits() else None
    frame_dt, obs_len, fut_len = time_base(store, splits["train"], cfg.get("obs_len"), cfg.get("fut_len"))
    mcfg = dict(cfg["model"])
    module = PredictorModule(mcfg, frame_dt, obs_len, fut_len, sample_overrides=mcfg.get("sample"),
                             optim=mcfg.get("optim"), seed=int(cfg["seed"]),
                             num_modes_eval=int(cfg.get("num_modes_eval", 6)))
    kind, name = module.kind, module.model_name
    loader = dict(cfg["loader"])
    dm = ScenarioDataModule(str(store.root), centric=batch_centric(module.sample_config),
                            train_split=splits["train"], val_split=val_split, test_split=None,
                            val_mode=cfg.get("val_mode", "eval_focal"), seed=int(cfg["seed"]),
                            sample={**asdict(module.sample_config), "obs_len": obs_len, "fut_len": fut_len},
                            **loader)
    dm.setup("fit")
    check_uniform_dt(dm, "train", frame_dt)
    check_uniform_dt(dm, "val", frame_dt)

    trainer_cfg = dict(cfg["trainer"])
    monitor = cfg.get("monitor") if val_split is not None and module.trainable else None
    checkpoint = ModelCheckpoint(dirpath=ckpt_dir, filename="best", monitor=monitor, mode="min", save_last=True,
                                 save_top_k=1, enable_version_counter=False)
    clock = EpochClock()
    callbacks: list[pl.Callback] = [*([checkpoint] if kind == "learned" else []), clock,
                                    *_progress(str(cfg.get("progress", "tqdm")))]
    every = cfg.get("checkpoint_every_steps")
    if kind == "learned" and every:  # last.ckpt mid-epoch too: a killed epoch resumes where it stopped
        callbacks.append(ModelCheckpoint(dirpath=ckpt_dir, save_last=True, save_top_k=0, monitor=None,
                                         every_n_train_steps=int(every), enable_version_counter=False))
    if kind == "learned" and monitor and cfg.get("early_stopping"):
        es = dict(cfg["early_stopping"])
        callbacks.append(EarlyStopping(monitor=monitor, mode="min", patience=int(es.get("patience", 10)),
                                       min_delta=float(es.get("min_delta", 0.0))))
    if kind != "learned":  # one pass at most, on one device: a fitted index is not sharded
        trainer_cfg.update(max_epochs=1, devices=1, strategy="auto", num_sanity_val_steps=0)
    if val_split is None:  # the store has no validation split: train without validating
        trainer_cfg.update(limit_val_batches=0, num_sanity_val_steps=0)
    loggers = [CSVLogger(run_dir, name="csv", version=""), TensorBoardLogger(run_dir, name="tensorboard", version="")]
    trainer = pl.Trainer(default_root_dir=run_dir, logger=loggers, callbacks=callbacks,
                         enable_progress_bar=bool(_progress(str(cfg.get("progress", "tqdm")))), **trainer_cfg)

    if kind == "learned":
        resume = resume_checkpoint(cfg.get("resume"), run_dir, Path(cfg["runs_root"]), name)
        if resume is not None:
            load_checkpoint(resume)  # CheckpointRefused, naming the file, for one the weights-only unpickler refuses
        trainer.fit(module, datamodule=dm, ckpt_path=None if resume is None else str(resume),
                    weights_only=True)  # tensors and plain values only: a checkpoint file cannot run code
    else:
        if cfg.get("resume") not in (None, False, "false", "False", ""):
            raise DataError(f"a {kind} model has nothing to resume: run it again", field="resume", expected="false")
        if kind == "fitted":
            with warnings.catch_warnings():  # no optimiser is the point of a fitted model
                warnings.filterwarnings("ignore", message=".*configure_optimizers.*returned `None`")
                trainer.fit(module, datamodule=dm)  # one epoch of fit_batch, fit_end, then validation
        elif val_split is not None and module.trainable:
            trainer.validate(module, datamodule=dm, verbose=False)
        else:
            trainer.strategy.connect(module)  # save_checkpoint needs the module attached
        # No optimiser step ever happens, so ModelCheckpoint would not save: write both names here.
        ckpt_dir.mkdir(parents=True, exist_ok=True)
        trainer.save_checkpoint(ckpt_dir / BEST)
        shutil.copyfile(ckpt_dir / BEST, ckpt_dir / LAST)
    best = Path(checkpoint.best_model_path) if checkpoint.best_model_path else ckpt_dir / BEST
    if not best.is_file():
        best = ckpt_dir / LAST
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if getattr(v, "numel", lambda: 0)() == 1}
    result = TrainResult(run_dir=run_dir, model_name=name, kind=kind, best=best, last=ckpt_dir / LAST,
                         metrics=metrics, epochs=int(trainer.current_epoch), seconds=time.perf_counter() - t0,
                         module=module, global_zero=bool(trainer.is_global_zero))
    summary = {"model": name, "kind": kind, "store": str(Path(cfg["store"]).resolve()), "splits": splits,
               "frame_dt": frame_dt, "obs_len": obs_len, "fut_len": fut_len,
               "train_samples": len(dm.datasets["train"]), "best": str(best), "last": str(result.last),
               "epochs": result.epochs, "metrics": metrics, "seconds": round(result.seconds, 3),
               **clock.summary(len(dm.datasets["train"]) if trainer_cfg.get("limit_train_batches") in (None, 1.0)
                               else None),
               "model_config": {k: v for k, v in mcfg.items() if k not in META_KEYS or k in ("name", "_target_")}}
    if trainer.is_global_zero:
        (run_dir / "train_summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return result
