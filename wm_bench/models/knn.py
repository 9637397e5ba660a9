"""KNN and S-KNN, the Argoverse "NN" baselines as the release used them (spec predictors.md 3.3-3.4).

Inputs: the Argoverse normalisation + delta features of the 20-frame history (40-d; S-KNN adds the
three social features per step, 100-d), flattened column-major (`wm_bench.models.features`),
optionally standardised (`standardize`, one of the release's grid-search choices). The modes are
the futures of the K nearest stored training samples, nearest first, mapped back through the
query's own normalisation; probabilities are uniform (the release) or proportional to 1 / distance
(`probabilities="distance"`); either way the stable sort keeps nearest-first on ties.

Fitting (kind "fitted") stores every training sample: `fit_batch` per batch, then `fit_end` builds
the index. Stored as torch buffers, so the checkpoint holds the fitted model: `train_inputs`
[M, D] float32 (search-space features), `train_futures` [M, T_fut, 2] float64 (normalised
displacements from the last history point, i.e. the cumulative sums of the release's 60-d
delta outputs), the standardisation, the principal axes, the index cells (`ivf_centroids`,
`train_cells`) and the chosen number of probed cells (`ivf_nprobe`, with its held-out recall
`index_recall`). The search structure is rebuilt from them on first use after loading (a
rotation and a sort: ~0.2 s for 200k samples).

Search: `knn_exact=True` is brute force over every stored sample (as the release); the default is
`knn_index.IVFIndex` (see there: exact search in the k-means cells nearest the query, the number
of cells chosen on held-out stored samples for `target_recall`, then an exact re-rank).
`index_backend` picks that index's scan ("auto": faiss when importable, else the numba kernel;
"faiss" / "numba" to force one): the same cells, nprobe and neighbours either way, so it is not
part of the checkpoint.

S-KNN neighbours: for training, the sample's neighbours in the `AgentBatch` (tracks present at the
last history frame within 50 m, at most 32 - the data module's selection); in `predict`, the same
selection among the observation's rows of the same scene, so training and inference agree.
"""

from __future__ import annotations

import inspect
from typing import Any

import numpy as np
import torch

from wm_bench.data.samples import SampleConfig
from wm_bench.distinct import distinct_rows
from wm_bench.errors import ValidationError
from wm_bench.models.adapt import scene_neighbors
from wm_bench.models.features import (ArgoInputs, SocialParams, argoverse_inputs, flatten_column_major,
                                      future_offsets, offsets_to_positions)
from wm_bench.models.knn_index import BACKENDS, IVFIndex, choose_nprobe, exact_knn, principal_axes
from wm_bench.models.protocol import Observation, Prediction, check_compatible, sort_modes

_FITTED = ("train_inputs", "train_futures", "input_mean", "input_scale", "pca_mean", "pca_axes", "ivf_centroids",
           "train_cells")
_CHUNK = 4096


def crop_history(xy: np.ndarray, valid: np.ndarray, length: int) -> tuple[np.ndarray, np.ndarray]:
    """The last `length` frames of xy [..., T, 2], valid [..., T]; shorter histories are padded in
    front with invalid frames."""
    T = valid.shape[-1]
    if T >= length:
        return xy[..., T - length :, :], valid[..., T - length :]
    pad = length - T
    xy = np.concatenate([np.zeros(xy.shape[:-2] + (pad, 2)), xy], axis=-2)
    return xy, np.concatenate([np.zeros(valid.shape[:-1] + (pad,), bool), valid], axis=-1)


class KNearestNeighbors(torch.nn.Module):
    """KNN (registry name "knn"); `social=True` is S-KNN (see `SocialKNN`)."""

    name = "knn"
    kind = "fitted"

    def __init__(self, frame_dt: float, obs_len: int = 20, fut_len: int = 30, num_modes: int = 6,
                 social: bool = False, knn_exact: bool = False, standardize: bool = False,
                 probabilities: str = "uniform", index_cells: int = 0, index_probes: int = 0,
                 coarse_dims: int = 24, shortlist: int = 8, target_recall: float = 0.9, neighbor_radius: float = 50.0, max_neighbors: int = 32,
                 social_params: dict | None = None, seed: int = 0, index_backend: str = "auto") -> None:
        super().__init__()
        if probabilities not in ("uniform", "distance"):
            raise ValueError(f"probabilities {probabilities!r} is not 'uniform' or 'distance'")
        if index_backend not in BACKENDS:
            raise ValueError(f"index_backend {index_backend!r} is not one of {', '.join(BACKENDS)}")
        self.index_backend = index_backend
        self.frame_dt, self.obs_len, self.fut_len, self.num_modes = float(frame_dt), int(obs_len), int(fut_len), int(num_modes)
        self.social, self.knn_exact, self.standardize = bool(social), bool(knn_exact), bool(standardize)
        self.probabilities, self.seed = probabilities, int(seed)
        self.index_cells, self.index_probes, self.coarse_dims = int(index_cells), int(index_probes), int(coarse_dims)
        self.shortlist, self.target_recall = int(shortlist), float(target_recall)
        # what the batches must hold (lanes are never read); `predict` selects neighbours by it too
        self.sample_config = SampleConfig(neighbor_radius=float(neighbor_radius), max_lanes=0,
                                          max_neighbors=int(max_neighbors) if self.social else 0)
        self.social_params = SocialParams(**(social_params or {}))
        D, F = self.input_dim, self.fut_len
        self.register_buffer("train_inputs", torch.zeros(0, D, dtype=torch.float32))
        self.register_buffer("train_futures", torch.zeros(0, F, 2, dtype=torch.float64))
        self.register_buffer("input_mean", torch.zeros(D, dtype=torch.float64))
        self.register_buffer("input_scale", torch.ones(D, dtype=torch.float64))
        self.register_buffer("pca_mean", torch.zeros(D, dtype=torch.float64))
        self.register_buffer("pca_axes", torch.eye(D, dtype=torch.float64))
        self.register_buffer("ivf_centroids", torch.zeros(1, min(self.coarse_dims, D), dtype=torch.float64))
        self.register_buffer("train_cells", torch.zeros(0, dtype=torch.int64))
        self.register_buffer("ivf_nprobe", torch.tensor(1, dtype=torch.int64))
        self.register_buffer("index_recall", torch.tensor(float("nan"), dtype=torch.float64))
        self._pending: list[tuple[np.ndarray, np.ndarray]] = []
        self._cache: tuple | None = None

    @property
    def input_dim(self) -> int:
        return self.obs_len * (5 if self.social else 2)

    @property
    def rows_independent(self) -> bool:
        """Whether a row's prediction is its own history's alone, bit for bit whatever else the call
        holds (no neighbours, nothing drawn; the scan and the re-rank are per query, tested): a
        caller may predict a repeated history once (DESPOT's search, `despot/exo.py`)."""
        return not self.social

    @property
    def num_stored(self) -> int:
        return int(self.train_inputs.shape[0])

    # ---- features -------------------------------------------------------------------------------
    def inputs(self, xy: np.ndarray, valid: np.ndarray, nb_xy: np.ndarray | None = None,
               nb_valid: np.ndarray | None = None, standardized: bool = True) -> tuple[np.ndarray, ArgoInputs]:
        """Search-space features [R, D] float32 (raw features with standardized=False) and the
        normalisation of histories xy [R, T, 2] / valid [R, T] (neighbours for S-KNN)."""
        xy, valid = crop_history(xy, valid, self.obs_len)
        if self.social:
            if nb_xy is None or nb_valid is None:
                raise ValueError("S-KNN needs the neighbours' histories")
            nb_xy, nb_valid = crop_history(nb_xy, nb_valid, self.obs_len)
            a = argoverse_inputs(xy, valid, nb_xy, nb_valid, self.frame_dt, self.social_params)
        else:
            a = argoverse_inputs(xy, valid)
        x = flatten_column_major(a.features).astype(np.float32)
        if self.standardize and standardized:  # from the float32 features, exactly as fit_end does
            x = ((x.astype(np.float64) - self.input_mean.numpy()) / self.input_scale.numpy()).astype(np.float32)
        return x, a

    # ---- fitting --------------------------------------------------------------------------------
    def fit_arrays(self, xy: np.ndarray, valid: np.ndarray, fut_xy: np.ndarray, nb_xy: np.ndarray | None = None,
                   nb_valid: np.ndarray | None = None) -> None:
        """Queue training samples: histories xy [R, T, 2] / valid [R, T], futures fut_xy [R, T_fut, 2]
        in the same frame (complete), neighbours nb_xy [R, M, T, 2] / nb_valid [R, M, T] for S-KNN."""
        if fut_xy.shape[1] != self.fut_len:
            raise ValidationError(f"futures of {fut_xy.shape[1]} frames", field="future", expected=f"{self.fut_len}")
        for a in range(0, xy.shape[0], _CHUNK):
            s = slice(a, a + _CHUNK)
            x, ai = self.inputs(xy[s], valid[s], None if nb_xy is None else nb_xy[s],
                                None if nb_valid is None else nb_valid[s], standardized=False)
            self._pending.append((x, future_offsets(fut_xy[s], ai)))

    def fit_batch(self, batch: Any) -> None:
        """Queue the samples of an `AgentBatch` whose future is complete."""
        self._check_dt(batch)
        keep = batch.future_mask.all(-1).cpu().numpy()
        xy, valid, nb_xy, nb_valid = self._batch_arrays(batch)
        fut = batch.future.detach().cpu().double().numpy()
        self.fit_arrays(xy[keep], valid[keep], fut[keep], None if nb_xy is None else nb_xy[keep],
                        None if nb_valid is None else nb_valid[keep])

    def fit_end(self) -> None:
        """Build the index from the queued samples (replacing any previous fit)."""
        if not self._pending:
            raise ValidationError("no training samples were given", field="train", expected="fit_batch calls first")
        x = np.concatenate([p[0] for p in self._pending]).astype(np.float64)
        fut = np.concatenate([p[1] for p in self._pending])
        self._pending = []
        if x.shape[0] < self.num_modes:
            raise ValidationError(f"{x.shape[0]} training samples", field="train", expected=f">= {self.num_modes}")
        mean, scale = np.zeros(x.shape[1]), np.ones(x.shape[1])
        if self.standardize:
            mean, scale = x.mean(0), x.std(0)
            scale = np.where(scale > 0, scale, 1.0)
            x = (x - mean) / scale
        base = np.ascontiguousarray(x, dtype=np.float32)
        pmean, axes = principal_axes(base, seed=self.seed)
        cells = self.index_cells if self.index_cells > 0 else int(np.clip(base.shape[0] // 100, 1, 2048))
        centroids, assigned = IVFIndex.coarse(base, pmean, axes, cells, self.coarse_dims, self.seed)
        index = IVFIndex(base, pmean, axes, centroids, assigned, 1, self.shortlist, self.index_backend)
        if self.index_probes > 0:
            nprobe, rec = self.index_probes, float("nan")
        else:
            nprobe, recalls = choose_nprobe(index, self.num_modes, self.target_recall, seed=self.seed)
            rec = recalls[nprobe]
        index.nprobe = min(nprobe, centroids.shape[0])
        for name, value in (("train_inputs", base), ("train_futures", fut), ("input_mean", mean),
                            ("input_scale", scale), ("pca_mean", pmean), ("pca_axes", axes),
                            ("ivf_centroids", centroids), ("train_cells", assigned)):
            setattr(self, name, torch.from_numpy(np.ascontiguousarray(value)))
        self.ivf_nprobe = torch.tensor(int(index.nprobe), dtype=torch.int64)
        self.index_recall = torch.tensor(rec, dtype=torch.float64)
        base_sq = np.einsum("md,md->m", base, base)
        self._cache = ((self.train_inputs.data_ptr(), self.num_stored, self.index_backend), base, base_sq, fut, index)

    def fit(self, *arrays: Any, **kw: Any) -> "KNearestNeighbors":
        """`fit_arrays(...)` then `fit_end()`."""
        self.fit_arrays(*arrays, **kw)
        self.fit_end()
        return self

    # ---- search ---------------------------------------------------------------------------------
    def _state(self) -> tuple:
        """(key, stored features, their squared norms, futures, IVFIndex), rebuilt after a load or a
        change of `index_backend`."""
        key = (self.train_inputs.data_ptr(), self.num_stored, self.index_backend)
        if self._cache is None or self._cache[0] != key:
            if self.num_stored == 0:
                raise ValidationError(f"model {self.name!r} holds no training samples", field="train_inputs",
                                      expected=f"a fitted model: python train.py model={self.name}")
            base = self.train_inputs.detach().cpu().numpy()
            index = IVFIndex(base, self.pca_mean.cpu().numpy(), self.pca_axes.cpu().numpy(),
                             self.ivf_centroids.cpu().numpy(), self.train_cells.cpu().numpy(),
                             int(self.ivf_nprobe), self.shortlist, self.index_backend)
            self._cache = (key, base, np.einsum("md,md->m", base, base), self.train_futures.cpu().numpy(), index)
        return self._cache

    def search(self, queries: np.ndarray, k: int | None = None, exact: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
        """The k (default K) nearest stored samples of search-space queries [Q, D]: idx, distances [Q, k]."""
        _, base, base_sq, _, index = self._state()
        k = self.num_modes if k is None else k
        if self.knn_exact if exact is None else exact:
            return exact_knn(base, queries, k, base_sq)
        return index.query(queries, k)

    def neighbours(self, xy: np.ndarray, valid: np.ndarray, nb_xy: np.ndarray | None = None,
                   nb_valid: np.ndarray | None = None, exact: bool | None = None) -> tuple[np.ndarray, np.ndarray, ArgoInputs]:
        """The stored samples nearest each history: idx, distances [R, K] (nearest first) and the
        histories' normalisation."""
        x, a = self.inputs(xy, valid, nb_xy, nb_valid)
        # Each distinct query searched once: a query's neighbours are its own (batch-invariant, tested),
        # and a planner's batch repeats them (DESPOT: the agents the ego does not touch, in every scenario).
        first, inverse = distinct_rows(np.ascontiguousarray(x, dtype=np.float32).view(np.uint32))
        if first.shape[0] < x.shape[0]:
            idx, dist = self.search(x[first], exact=exact)
            return idx[inverse], dist[inverse], a
        idx, dist = self.search(x, exact=exact)
        return idx, dist, a

    def probabilities_of(self, dist: np.ndarray) -> np.ndarray:
        """[R, K] mode probabilities of the neighbours' distances [R, K]."""
        if self.probabilities == "uniform":
            return np.full(dist.shape, 1.0 / dist.shape[1])
        zero = dist <= 0
        w = np.where(zero.any(1, keepdims=True), zero.astype(np.float64), 1.0 / np.where(zero, 1.0, dist))
        return w / w.sum(1, keepdims=True)

    def modes(self, xy: np.ndarray, valid: np.ndarray, nb_xy: np.ndarray | None = None,
              nb_valid: np.ndarray | None = None, exact: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
        """[R, K, T_fut, 2] futures (in the histories' frame), nearest first, and [R, K] probabilities."""
        idx, dist, a = self.neighbours(xy, valid, nb_xy, nb_valid, exact)
        return offsets_to_positions(self._state()[3][idx], a), self.probabilities_of(dist)

    # ---- the two entry points -------------------------------------------------------------------
    def _rows(self, xy: np.ndarray, valid: np.ndarray) -> tuple:
        """`predict`'s rows of scenes xy [S, N, T, 2], valid [S, N, T] (agent rows only): g [B] flat row
        indices of the rows with a valid frame, and `modes`' arguments for them."""
        S, N = valid.shape[:2]
        T = self.obs_len
        xy, valid = crop_history(xy, valid, T)
        index = np.argwhere(valid.any(-1))
        g = index[:, 0] * N + index[:, 1]
        flat_xy, flat_valid = xy.reshape(S * N, T, 2), valid.reshape(S * N, T)
        nb_xy = nb_valid = None
        if self.social:
            # the data module's neighbours (present at the last frame, nearest first), measured from
            # each row's last valid position
            last = np.where(valid, np.arange(T), -1).max(-1)
            ref = np.take_along_axis(xy, np.maximum(last, 0)[..., None, None], axis=2)[:, :, 0]
            cfg = self.sample_config
            nb, _ = scene_neighbors(np.where((last >= 0)[..., None], ref, 0.0), valid[..., -1], index[:, 0],
                                    index[:, 1], cfg.neighbor_radius, cfg.max_neighbors)
            gn = index[:, :1] * N + np.maximum(nb, 0)
            nb_xy, nb_valid = flat_xy[gn], flat_valid[gn] & (nb >= 0)[..., None]
        return g, flat_xy[g], flat_valid[g], nb_xy, nb_valid

    def predict(self, obs: Observation) -> Prediction:
        check_compatible(self, obs)
        S, N, _ = obs.shape
        K, F = self.num_modes, self.fut_len
        g, *rows = self._rows(obs.xy, obs.valid & obs.agent_mask[..., None])
        traj = np.zeros((S * N, K, F, 2))
        prob = np.full((S * N, K), 1.0 / K)
        if g.size:
            traj[g], prob[g] = self.modes(*rows)
        return sort_modes(traj.reshape(S, N, K, F, 2), prob.reshape(S, N, K))

    def forward_batch(self, batch: Any, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """[B, K, T_fut, 2] agent-frame futures and [B, K] probabilities for an `AgentBatch`."""
        self._check_dt(batch)
        traj, prob = self.modes(*self._batch_arrays(batch))
        pred = sort_modes(traj[None], prob[None])
        dtype = batch.history.dtype
        return torch.from_numpy(pred.trajectories[0]).to(dtype), torch.from_numpy(pred.probabilities[0]).to(dtype)

    def forward(self, batch: Any, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        return self.forward_batch(batch, generator)

    # ---- plumbing -------------------------------------------------------------------------------
    def _batch_arrays(self, batch: Any) -> tuple:
        f = batch.HISTORY_FEATURES
        xy_cols = [f.index("x"), f.index("y")]
        xy = batch.history.detach().cpu()[..., xy_cols].double().numpy()
        valid = batch.history_mask.cpu().numpy()
        if not self.social:
            return xy, valid, None, None
        nb_xy = batch.neighbors.detach().cpu()[..., xy_cols].double().numpy()
        return xy, valid, nb_xy, batch.neighbors_mask.cpu().numpy()

    def _check_dt(self, batch: Any) -> None:
        dt = batch.dt.cpu().numpy()
        if dt.size and not np.allclose(dt, self.frame_dt, rtol=0, atol=1e-9):
            raise ValidationError(f"batch frame_dt {sorted(set(dt.tolist()))}", field="dt",
                                  expected=f"{self.frame_dt} (the model's)")

    def _load_from_state_dict(self, state_dict: dict, prefix: str, local_metadata: dict, strict: bool,
                              missing_keys: list, unexpected_keys: list, error_msgs: list) -> None:
        # the fitted buffers' sizes are only known from the checkpoint: take them from there
        key = prefix + "train_inputs"
        if key in state_dict and state_dict[key].shape[1:] != (self.input_dim,):
            error_msgs.append(f"{key}: stored features have {tuple(state_dict[key].shape[1:])} dims, this "
                              f"{self.name} (obs_len {self.obs_len}, social {self.social}) uses {self.input_dim}")
        for name in _FITTED:
            if prefix + name in state_dict:
                self._buffers[name] = torch.empty_like(state_dict[prefix + name], device=self._buffers[name].device)
        super()._load_from_state_dict(state_dict, prefix, local_metadata, strict, missing_keys, unexpected_keys,
                                      error_msgs)
        self._cache = None


class SocialKNN(KNearestNeighbors):
    """S-KNN (registry name "sknn"): KNN with the three Argoverse social features per step."""

    name = "sknn"

    def __init__(self, frame_dt: float, obs_len: int = 20, fut_len: int = 30, num_modes: int = 6,
                 social: bool = True, **hparams: Any) -> None:
        super().__init__(frame_dt, obs_len, fut_len, num_modes, social=social, **hparams)

    def predict_top_rows(self, xy: np.ndarray, valid: np.ndarray, heading: np.ndarray, steps: int,
                         rng: np.random.Generator, frame_dt: float) -> np.ndarray:
        """[S, N, steps, 2] float64: the top mode of `predict`'s first `steps` points on scenes whose
        every row is an agent (xy [S, N, T, 2], valid [S, N, T]), bit for bit, as DESPOT's search asks
        for it (``exo_mode=top``, `despot/exo.py`): the same neighbours, only the mode `sort_modes`
        puts first is mapped back, no `Observation`, no sort. Nothing is drawn from `rng`; heading is
        not read. (KNN has none: its distinct rows, `rows_independent`, are cheaper still.)"""
        if abs(float(frame_dt) - self.frame_dt) > 1e-9:
            raise ValueError(f"model {self.name!r} was fitted at frame_dt {self.frame_dt} s, the search runs at "
                             f"{frame_dt} s")
        S, N = valid.shape[:2]
        steps = min(max(int(steps), 1), self.fut_len)
        g, *rows = self._rows(xy, valid)
        out = np.zeros((S * N, steps, 2))
        if g.size:
            idx, dist, a = self.neighbours(*rows)
            p = self.probabilities_of(dist)
            # sort_modes' first mode: its stable sort of the renormalised probabilities puts the first
            # largest one first
            top = np.argmax(p / p.sum(-1, keepdims=True), axis=-1)
            chosen = self._state()[3][idx[np.arange(idx.shape[0]), top], :steps]
            out[g] = offsets_to_positions(chosen[:, None], a)[:, 0]
        return out.reshape(S, N, steps, 2)


# S-KNN takes KNN's keywords (social defaulting to True): say so in its signature, so that the
# registry checks an sknn config's keys against them instead of passing anything to **hparams.
_knn_signature = inspect.signature(KNearestNeighbors.__init__)
SocialKNN.__init__.__signature__ = _knn_signature.replace(  # type: ignore[attr-defined]
    parameters=[p.replace(default=True) if p.name == "social" else p for p in _knn_signature.parameters.values()])
