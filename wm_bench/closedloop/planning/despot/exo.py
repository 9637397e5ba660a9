"""The exo agents' transition in the search: one predictor call for a batch of scenario histories.

A call gets B histories [B, N + 1, T] (the exo rows, then the ego: the release's request order) and
returns the chosen mode's first F future points [B, N + 1, F, 2] (F = 1 when only the first point is
wanted, the release's autoregressive use). Through the protocol it is one `predict` on an S = B `Observation`
(or ``predict_steps(obs, F)`` when the model has it: only the F points wanted).

Rollout kernels (optional, numba): a predictor with ``rollout_kernel(xy [R, T, 2] float64,
valid [R, T] bool, window, fut_len, out [R, fut_len, 2] float64)`` and an int ``rollout_window``
(CV and CA in `wm_bench.models.cv` / `ca`) whose futures are its mode 0 can be run on the gathered
rows directly: no `Observation`, no mode sort, only the F points wanted. It is used with
``exo_mode=top`` only (sampling a mode needs the probabilities).

Top-mode rows (optional, part of the kernel switch): a predictor with ``predict_top_rows(xy, valid,
heading, steps, rng, frame_dt) -> [B, R, steps, 2]`` (the LSTMs, `wm_bench.models.lstm`, and S-KNN,
`wm_bench.models.knn`) returns the top mode of its `predict_steps` (or `predict`) on the gathered
histories, bit for bit, without the `Observation`, the batch features it does not read or the modes
the search does not use.

Distinct rows (optional, part of the kernel switch): a predictor whose ``rows_independent`` is
true (KNN: a row's prediction depends on its own history alone, bit for bit) is asked once per
planning step for each distinct row history, through the protocol. A non-interactive predictor
moves every exo agent the same way in every node and scenario at one depth, so after the first
calls at a depth only the ego's rows are new, and the search does not read the ego's row at all
(``need_ego=False``: its points are left at zero).

Row batches (optional): a single-mode predictor with ``predict_rows(xy, valid, heading, velocity,
object_type [R], length [R], width [R], steps) -> [B, R, steps, 2]`` (GAMMA, `model=gamma`, the
release's data-collection model) is given the gathered histories directly, since every history of
one search has the same R agents: no `Observation`, no `Prediction`, one numba call.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from wm_bench.closedloop.planning.base import PredictorFailure, check_timeout
from wm_bench.distinct import distinct_rows
from wm_bench.models.protocol import Observation


def has_rollout_kernel(predictor: Any) -> bool:
    kernel, window = getattr(predictor, "rollout_kernel", None), getattr(predictor, "rollout_window", None)
    return callable(kernel) and isinstance(window, int)


def has_kernel(predictor: Any) -> bool:
    """Whether the planner's ``kernel`` switch applies: a rollout kernel, top-mode rows or distinct rows."""
    return (has_rollout_kernel(predictor) or callable(getattr(predictor, "predict_top_rows", None))
            or bool(getattr(predictor, "rows_independent", False)))


class ExoPredictor:
    """The predictor as the search calls it (counts its wall seconds; charging is the caller's)."""

    def __init__(self, predictor: Any, *, use_kernel: bool, sample: bool, object_type: np.ndarray,
                 length: np.ndarray, width: np.ndarray, graph: Any, frame_dt: float, fut_len: int,
                 rng: np.random.Generator, timeout_s: float | None, step: int, timeout_cost: Any = None) -> None:
        self.predictor, self.use_kernel, self.sample = predictor, use_kernel, sample
        self.object_type, self.length, self.width = object_type, length, width  # [N + 1]
        self.graph, self.frame_dt, self.fut_len, self.rng = graph, float(frame_dt), int(fut_len), rng
        self.timeout_s, self.step, self.timeout_cost = timeout_s, step, timeout_cost
        self.seconds = 0.0
        self.top_rows = getattr(predictor, "predict_top_rows", None) if use_kernel and not sample else None
        distinct = use_kernel and not sample and self.top_rows is None and not has_rollout_kernel(predictor) and \
            bool(getattr(predictor, "rows_independent", False))
        self.memo: dict[bytes, np.ndarray] | None = {} if distinct else None  # row history -> [fut_len, 2]
        if use_kernel and self.top_rows is None and self.memo is None and not has_rollout_kernel(predictor):
            raise ValueError(f"predictor {getattr(predictor, 'name', predictor)!r} has no kernel")
        rows = getattr(predictor, "predict_rows", None)
        self.rows = rows if callable(rows) and getattr(predictor, "num_modes", None) == 1 else None
        self.row_info = (np.ascontiguousarray(object_type, dtype=np.int64), np.ascontiguousarray(length, dtype=float),
                          np.ascontiguousarray(width, dtype=float))

    def __call__(self, xy: np.ndarray, valid: np.ndarray, heading: np.ndarray, vel: np.ndarray, steps: int,
                 u_mode: np.ndarray | None, need_ego: bool = True) -> np.ndarray:
        """[B, N + 1, F, 2] futures (their first F = min(steps, fut_len) points) of histories
        xy [B, N + 1, T, 2] etc.; u_mode [B, N + 1] uniforms pick each row's mode when sampling (None:
        the most likely mode). need_ego=False: the caller does not read the ego's row (last), which
        may then be left at zero."""
        B, R = xy.shape[:2]
        F = max(1, min(int(steps), self.fut_len))
        t0 = time.perf_counter()
        if self.top_rows is not None:
            try:
                fut = self.top_rows(xy, valid, heading, F, self.rng, self.frame_dt)
            except Exception as exc:  # a broken model fails its episode, not the run
                raise PredictorFailure("predictor_error", f"{type(exc).__name__}: {exc}") from exc
        elif self.memo is not None:
            fut = self._distinct(xy, valid, heading, vel, F, need_ego)
        elif self.use_kernel:
            out = np.empty((B * R, F, 2))
            self.predictor.rollout_kernel(xy.reshape(B * R, -1, 2), valid.reshape(B * R, -1),
                                          self.predictor.rollout_window, F, out)
            fut = out.reshape(B, R, F, 2)
        elif self.rows is not None:
            try:
                fut = self.rows(xy, valid, heading, vel, *self.row_info, F)
            except Exception as exc:  # a broken model fails its episode, not the run
                raise PredictorFailure("predictor_error", f"{type(exc).__name__}: {exc}") from exc
        else:
            fut = self._protocol(xy, valid, heading, vel, u_mode, F)[:, :, :F]
        seconds = time.perf_counter() - t0
        self.seconds += seconds
        if not np.isfinite(fut).all():
            raise PredictorFailure("predictor_nan", f"non-finite prediction in the search at step {self.step}")
        check_timeout(self.timeout_s, self.timeout_cost, B * R, seconds, self.step)  # B x R rows, as charged
        return fut

    def _distinct(self, xy: np.ndarray, valid: np.ndarray, heading: np.ndarray, vel: np.ndarray, steps: int,
                  need_ego: bool) -> np.ndarray:
        """The top mode's first `steps` points of each row, each distinct row history (its bits)
        predicted once per planning step: the new ones in one protocol call of one scene."""
        B, R, T = valid.shape
        rows = R if need_ego else R - 1
        out = np.zeros((B, R, steps, 2))
        if B * rows == 0:  # nobody observed: only the ego's row, which the search does not read
            return out
        bits = np.concatenate([np.ascontiguousarray(xy[:, :rows]).view(np.uint64).reshape(B * rows, 2 * T),
                               valid[:, :rows].reshape(B * rows, T).astype(np.uint64)], axis=1)
        first, inverse = distinct_rows(bits)
        keys = [u.tobytes() for u in bits[first]]
        new = [i for i, k in enumerate(keys) if k not in self.memo]
        if new:
            src = first[new]
            b, r = src // rows, src % rows
            pick = lambda a: np.ascontiguousarray(a[b, r][None])  # noqa: E731  (one scene of the new rows)
            traj = self._predict_scenes(pick(xy), pick(valid), pick(heading), pick(vel), self.fut_len, r).trajectories
            if traj.shape[3] != self.fut_len:  # kept for later calls, which may want any of the points
                raise PredictorFailure("predictor_error", f"prediction of shape {traj.shape}, expected "
                                       f"[1, {len(new)}, K, {self.fut_len}, 2]")
            for j, i in enumerate(new):
                self.memo[keys[i]] = traj[0, j, 0]
        table = np.stack([self.memo[k][:steps] for k in keys])
        out[:, :rows] = table[inverse].reshape(B, rows, steps, 2)
        return out

    def _predict_scenes(self, xy: np.ndarray, valid: np.ndarray, heading: np.ndarray, vel: np.ndarray, steps: int,
                        rows: np.ndarray | slice = slice(None)) -> Any:
        """The predictor's `Prediction` for scenes [B, M, T] whose rows are the search's `rows` (their
        types and sizes; all R rows by default, the ego last), at least `steps` points per mode."""
        B, M = xy.shape[:2]
        obs = Observation(xy=xy, valid=valid, heading=heading, velocity=vel,
                          object_type=np.broadcast_to(self.object_type[rows], (B, M)).copy(),
                          agent_mask=np.ones((B, M), bool), ego_row=np.full(B, M - 1, np.int64),
                          frame_dt=self.frame_dt, fut_len=self.fut_len, graph=self.graph, rng=self.rng,
                          length=np.broadcast_to(self.length[rows], (B, M)).copy(),
                          width=np.broadcast_to(self.width[rows], (B, M)).copy())
        # A model that can stop early (`predict_steps`, e.g. GAMMA, which simulates every step) is
        # asked only for the points the search uses.
        short = getattr(self.predictor, "predict_steps", None)
        try:
            pred = short(obs, steps) if short is not None and steps < self.fut_len else self.predictor.predict(obs)
        except Exception as exc:  # a broken model fails its episode, not the run
            raise PredictorFailure("predictor_error", f"{type(exc).__name__}: {exc}") from exc
        traj = pred.trajectories
        if traj.shape[:2] != (B, M) or traj.shape[3] < steps or traj.shape[4:] != (2,):
            raise PredictorFailure("predictor_error", f"prediction of shape {traj.shape}, expected "
                                   f"[{B}, {M}, K, {self.fut_len}, 2]")
        return pred

    def _protocol(self, xy: np.ndarray, valid: np.ndarray, heading: np.ndarray, vel: np.ndarray,
                  u_mode: np.ndarray | None, steps: int) -> np.ndarray:
        pred = self._predict_scenes(xy, valid, heading, vel, steps)
        traj = pred.trajectories
        if not self.sample or u_mode is None or traj.shape[2] == 1:
            return traj[:, :, 0]
        cum = np.cumsum(pred.probabilities, axis=-1)  # [B, R, K]
        k = np.minimum((cum < u_mode[..., None] * cum[..., -1:]).sum(-1), traj.shape[2] - 1)
        return np.take_along_axis(traj, k[:, :, None, None, None], axis=2)[:, :, 0]
