"""`PredictorModule`: the one LightningModule that trains, validates and checkpoints every model.

It wraps a model object built from its config (`wm_bench.models.registry.build_predictor`) and
drives the *trainable model* interface by the model's ``kind``:

- "learned": ``loss(batch, generator)`` per training batch, Adam (or the model's own
  ``configure_optimizers(optim)``), gradient descent;
- "fitted": one epoch over the training split calling ``fit_batch(batch)``, then ``fit_end()``
  (KNN builds its index into buffers); no optimiser;
- "analytic": nothing to train (CV, CA, and any bare `Predictor` without the interface).

Validation (every kind with ``forward_batch``) logs ``val/ADE@1``, ``val/FDE@1``, ``val/minADE@K``,
``val/minADE_fde_selected@K`` (Argoverse 1's minADE), ``val/minFDE@K`` and ``val/MR@K`` (names
and definitions of `wm_bench.metrics.prediction`), plus ``val/loss`` for learned models.

The checkpoint's hyper_parameters carry the model config and frame_dt / obs_len / fut_len /
sample overrides, so `load_from_checkpoint` rebuilds the same model; buffers whose size is known
only after fitting are resized to the checkpoint's before loading. They are saved as plain values
(`plain_values`: dicts, lists, tuples, numbers, strings), which torch's weights-only unpickler
reads, so checkpoints load with ``weights_only=True`` (`wm_bench.models.checkpoint`).
"""

from __future__ import annotations

import dataclasses
import enum
import os
from collections.abc import Mapping
from typing import Any

import numpy as np
import pytorch_lightning as pl
import torch

from wm_bench.data.batch import AgentBatch
from wm_bench.data.samples import SampleConfig
from wm_bench.errors import ValidationError
from wm_bench.models.registry import build_predictor, model_kind, model_name

MISS_THRESHOLD_M = 2.0  # the Argoverse miss threshold (wm_bench.metrics.prediction uses the same)


def sample_config_of(model: Any, overrides: Mapping[str, Any] | None = None) -> SampleConfig:
    """The model's `sample_config` (what its batches hold) with config overrides applied."""
    base = getattr(model, "sample_config", None) or SampleConfig()
    return dataclasses.replace(base, **dict(overrides or {}))


def plain_values(value: Any) -> Any:
    """`value` with every mapping a dict, sequence a list or tuple, path a str, numpy value a number
    or list, dataclass a dict and enum its value: what torch's weights-only unpickler rebuilds.
    Tensors stay; any other object is left as it is (and a weights-only load will refuse it)."""
    if value is None or isinstance(value, torch.Tensor):
        return value
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, enum.Enum):
        return plain_values(value.value)
    for base in (bool, int, float, str, bytes):
        if isinstance(value, base):
            return base(value)
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: plain_values(getattr(value, f.name)) for f in dataclasses.fields(value)}
    try:
        from omegaconf import Container, OmegaConf

        if isinstance(value, Container):
            return plain_values(OmegaConf.to_container(value, resolve=True))
    except ImportError:  # pragma: no cover - omegaconf comes with hydra
        pass
    if isinstance(value, Mapping):
        return {plain_values(k): plain_values(v) for k, v in value.items()}
    if isinstance(value, tuple):
        return tuple(plain_values(v) for v in value)
    if isinstance(value, (list, set, frozenset)):
        return [plain_values(v) for v in value]
    return value


def step_generator(seed: int, step: int, rank: int, device: torch.device) -> torch.Generator:
    """A torch generator for one training / validation step: a pure function of (seed, step, rank),
    so that a resumed run draws what the uninterrupted one drew."""
    state = np.random.SeedSequence([int(seed), int(step), int(rank)]).generate_state(2, np.uint64)
    return torch.Generator(device=device).manual_seed(int(state[0] >> np.uint64(1)))


def resize_buffers(module: torch.nn.Module, state_dict: Mapping[str, torch.Tensor]) -> None:
    """Give every buffer of `module` the shape and dtype of its entry in `state_dict`, so that
    buffers sized at fit time (a KNN index) load into a freshly built model."""
    for name, buf in list(module.named_buffers()):
        new = state_dict.get(name)
        if buf is None or new is None or (new.shape == buf.shape and new.dtype == buf.dtype):
            continue
        owner_name, _, attr = name.rpartition(".")
        owner = module.get_submodule(owner_name) if owner_name else module
        owner._buffers[attr] = torch.empty(new.shape, dtype=new.dtype, device=buf.device)


def agent_frame_metrics(traj: torch.Tensor, prob: torch.Tensor, future: torch.Tensor, mask: torch.Tensor,
                        k: int = 6) -> dict[str, torch.Tensor]:
    """Per-sample metrics of traj [B, K, T, 2] / prob [B, K] against future [B, T, 2] / mask [B, T].

    Same definitions as `wm_bench.metrics.prediction` (top k by probability, stable; best mode =
    min FDE at the last valid step); rows without a valid step are dropped. Values are [B'] tensors.
    """
    traj, prob = traj.to(future.device), prob.to(future.device)  # numpy-backed models answer on the CPU
    keep = mask.any(dim=1)
    traj, prob, future, mask = traj[keep], prob[keep], future[keep], mask[keep]
    order = torch.sort(-prob, dim=1, stable=True).indices
    traj = torch.take_along_dim(traj, order[:, :, None, None], dim=1)[:, :k]
    err = torch.linalg.vector_norm(traj - future[:, None].to(traj.dtype), dim=-1)  # [B, K, T]
    m = mask[:, None].to(err.dtype)
    ade = (err * m).sum(-1) / m.sum(-1)
    T = mask.shape[1]
    last = torch.where(mask, torch.arange(T, device=mask.device), -1).max(dim=1).values
    fde = err.gather(2, last[:, None, None].expand(-1, err.shape[1], 1)).squeeze(-1)
    best = fde.argmin(dim=1, keepdim=True)  # first minimum: on equal FDE the higher ranked mode
    min_fde = fde.gather(1, best).squeeze(1)
    return {"ADE@1": ade[:, 0], "FDE@1": fde[:, 0], f"minADE@{k}": ade.min(dim=1).values,
            f"minADE_fde_selected@{k}": ade.gather(1, best).squeeze(1), f"minFDE@{k}": min_fde,
            f"MR@{k}": (min_fde > MISS_THRESHOLD_M).to(err.dtype)}


class PredictorModule(pl.LightningModule):
    """Train / validate / checkpoint any model of the registry (or a `_target_` of your own).

    Args:
        model: the model config (name, optional _target_, hyper-parameters, meta keys).
        frame_dt, obs_len, fut_len: the time base of the training data; the model is built for it
            and refuses other data at prediction time.
        sample_overrides: changes to the model's `sample_config` (radius, max_neighbors, ...).
        optim: optimiser settings for learned models: lr, weight_decay, and optionally
            ``scheduler: {step_size, gamma}`` (StepLR per epoch).
        seed: seeds the per-step torch generators of stochastic models.
        num_modes_eval: K of the logged min-metrics.
    """

    def __init__(self, model: Mapping[str, Any], frame_dt: float, obs_len: int, fut_len: int,
                 sample_overrides: Mapping[str, Any] | None = None, optim: Mapping[str, Any] | None = None,
                 seed: int = 0, num_modes_eval: int = 6) -> None:
        super().__init__()
        self.save_hyperparameters()
        net = build_predictor(model, frame_dt=frame_dt, obs_len=obs_len, fut_len=fut_len)
        self.kind = model_kind(net)
        self.trainable = hasattr(net, "forward_batch")
        self.model = net  # a bare Predictor (not a Module) stays out of the state dict: rebuilt from the config
        self.model_name = model_name(dict(model))
        self.sample_config = sample_config_of(net, sample_overrides)
        try:
            net.sample_config = self.sample_config
        except AttributeError:  # a read-only property: the model's own config is the one used
            self.sample_config = sample_config_of(net)
        self.optim = dict(optim or {})
        self.seed, self.k_eval = int(seed), int(num_modes_eval)
        self._fit_done = self.kind != "fitted"
        self.automatic_optimization = self.kind == "learned"

    # -- training ---------------------------------------------------------------------------------
    def training_step(self, batch: AgentBatch, batch_idx: int) -> torch.Tensor | None:
        if self.kind == "fitted":
            with torch.no_grad():
                self.model.fit_batch(batch)
            return None
        if self.kind != "learned":
            return None
        gen = step_generator(self.seed, self.global_step, self.global_rank, self.device)
        loss = self.model.loss(batch, gen)
        self.log("train/loss", loss, batch_size=batch.batch_size, prog_bar=True, on_step=True, on_epoch=True)
        return loss

    def finish_fit(self) -> None:
        """Build a fitted model's index (once), after the pass over the training split."""
        if not self._fit_done:
            self.model.fit_end()
            self._fit_done = True

    def on_train_batch_end(self, outputs: Any, batch: Any, batch_idx: int) -> None:
        # Validation runs before on_train_epoch_end: the index must exist by then.
        if self.kind == "fitted" and self.trainer.is_last_batch:
            self.finish_fit()

    def on_train_epoch_end(self) -> None:
        if self.kind == "fitted":
            self.finish_fit()
            self.trainer.should_stop = True  # one pass is the whole fit

    def configure_optimizers(self) -> Any:
        if self.kind != "learned":
            return None
        own = getattr(self.model, "configure_optimizers", None)
        if callable(own):
            return own(self.optim)
        opt = torch.optim.Adam(self.model.parameters(), lr=float(self.optim.get("lr", 1e-3)),
                               weight_decay=float(self.optim.get("weight_decay", 0.0)))
        sched = self.optim.get("scheduler")
        if not sched:
            return opt
        return {"optimizer": opt, "lr_scheduler": torch.optim.lr_scheduler.StepLR(
            opt, step_size=int(sched["step_size"]), gamma=float(sched.get("gamma", 0.5)))}

    # -- validation -------------------------------------------------------------------------------
    def on_validation_epoch_start(self) -> None:
        self._val_loss = torch.zeros(2, dtype=torch.float64, device=self.device)  # sum, count

    def validation_step(self, batch: AgentBatch, batch_idx: int) -> None:
        if not self.trainable or not self._fit_done:
            return
        gen = step_generator(self.seed, batch_idx, self.global_rank, self.device)
        with torch.no_grad():
            traj, prob = self.model.forward_batch(batch, gen)
            future, mask = batch.future, batch.future_mask
            scored = getattr(batch, "scored", None)  # scene-level batches: the rows the val mode scores
            if scored is not None:
                traj, prob, future, mask = traj[scored], prob[scored], future[scored], mask[scored]
            per = agent_frame_metrics(traj, prob, future, mask, self.k_eval)
            n = int(next(iter(per.values())).shape[0])
            if n:
                for name, v in per.items():
                    self.log(f"val/{name}", v.mean(), batch_size=n, sync_dist=True, prog_bar=name.startswith("minFDE"))
            if self.kind == "learned":
                loss = self.model.loss(batch, gen)
                self.log("val/loss", loss, batch_size=batch.batch_size, sync_dist=True)
                self._val_loss += torch.stack([loss.detach().double() * batch.batch_size,
                                               torch.tensor(float(batch.batch_size), dtype=torch.float64,
                                                            device=self._val_loss.device)])

    def on_validation_epoch_end(self) -> None:
        # The model's schedule hook (the LSTM curriculum) sees the epoch's validation loss.
        hook = getattr(self.model, "on_validation_loss", None)
        if self.kind != "learned" or not callable(hook) or self.trainer.sanity_checking:
            return
        total = self.trainer.strategy.reduce(self._val_loss, reduce_op="sum")
        if float(total[1]) > 0:
            hook(float(total[0] / total[1]))

    # -- checkpoints ------------------------------------------------------------------------------
    def load_state_dict(self, state_dict: Mapping[str, Any], strict: bool = True, assign: bool = False) -> Any:
        resize_buffers(self, state_dict)
        out = super().load_state_dict(state_dict, strict=strict, assign=assign)
        if self.kind == "fitted":
            self._fit_done = True  # a fitted checkpoint holds the index
        return out

    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        # Plain values only, so that the checkpoint loads with weights_only=True (the module doc).
        for key, type_key in ((self.CHECKPOINT_HYPER_PARAMS_KEY, self.CHECKPOINT_HYPER_PARAMS_TYPE),
                              (pl.LightningDataModule.CHECKPOINT_HYPER_PARAMS_KEY,
                               pl.LightningDataModule.CHECKPOINT_HYPER_PARAMS_TYPE)):
            if key in checkpoint:
                checkpoint[key] = plain_values(checkpoint[key])
                checkpoint.pop(type_key, None)  # an OmegaConf class: the values are a dict now
        checkpoint["wm_bench"] = plain_values({"model_name": self.model_name, "kind": self.kind,
                                               "frame_dt": self.hparams.frame_dt, "obs_len": self.hparams.obs_len,
                                               "fut_len": self.hparams.fut_len, "fit_done": self._fit_done})

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        info = checkpoint.get("wm_bench", {})
        # Resuming on other data: weights of one time base must not continue on another.
        for key in ("frame_dt", "obs_len", "fut_len"):
            mine, theirs = self.hparams[key], info.get(key, self.hparams[key])
            if not np.isclose(float(mine), float(theirs), rtol=0, atol=1e-9):
                raise ValidationError(f"the checkpoint was trained with {key} {theirs}, this run has {mine}",
                                      file="checkpoint", field=key, expected=f"{theirs} (data of the same time base)")
        self._fit_done = bool(info.get("fit_done", self._fit_done))

    @property
    def predictor(self) -> Any:
        """The wrapped model (a `Predictor`)."""
        return self.model
