"""Constant velocity (CV), the release's first baseline (spec predictors.md 3.1), and the base class
of the analytic models (CV, CA).

One mode per averaging window w in (20, 15, 10, 8, 6, 3): the velocity is the mean of the last
w - 1 finite differences, rolled forward from the last observed point; probabilities are uniform,
so the stable sort keeps the window order and mode 0 is the 20-frame window the release used in
the closed loop (`rollout_window`).

Partially observed histories: the window is the last w *valid* points (all of them when fewer);
the mean difference over a gap is the displacement divided by the frames spanned, and a track
whose last valid point is older than the last history frame is extrapolated from that point over
the missing frames too. A single valid point stands still; a row with none predicts zeros.

Planners may inline the numba kernels: `model.rollout_kernel(xy_hist [N, T, 2] float64,
valid [N, T] bool, window, fut_len, out [N, T_fut, 2] float64)`, the same signature for CV and CA.
Positions are in any metric frame; the kernels work in frames, so frame_dt cancels.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
import wm_bench.jitcache  # noqa: F401  (before any @njit: caches keyed on all numba sources)
from numba import njit

from wm_bench.models.protocol import Observation, Prediction, check_compatible, sort_modes

WINDOWS = (20, 15, 10, 8, 6, 3)


@njit(cache=True)
def window_stats(xy: np.ndarray, valid: np.ndarray, i: int, window: int) -> tuple:
    """Row i's last `window` valid frames: (n, t0, t1, x1, y1, vx, vy, ax, ay).

    n valid points used, t0 / t1 the first / last of them, (x1, y1) its position, (vx, vy) the mean velocity
    over the window in m/frame (the velocity at the window's middle for a constant acceleration),
    (ax, ay) in m/frame^2: the change between the first and the last consecutive-point velocities
    divided by the time between their midpoints (the mean of the second differences when no frame
    is missing; 0 with fewer than 3 points).
    """
    T = valid.shape[1]
    n, t1, tc, t0, tb = 0, -1, -1, -1, -1
    for t in range(T - 1, -1, -1):
        if valid[i, t]:
            if n == 0:
                t1 = t
            elif n == 1:
                tc = t
            tb = t0
            t0 = t
            n += 1
            if n == window:
                break
    if n == 0:
        return 0, -1, -1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    x1, y1 = xy[i, t1, 0], xy[i, t1, 1]
    if n == 1:
        return 1, t0, t1, x1, y1, 0.0, 0.0, 0.0, 0.0
    span = t1 - t0
    vx = (x1 - xy[i, t0, 0]) / span
    vy = (y1 - xy[i, t0, 1]) / span
    if n == 2:
        return 2, t0, t1, x1, y1, vx, vy, 0.0, 0.0
    ufx = (xy[i, tb, 0] - xy[i, t0, 0]) / (tb - t0)
    ufy = (xy[i, tb, 1] - xy[i, t0, 1]) / (tb - t0)
    ulx = (x1 - xy[i, tc, 0]) / (t1 - tc)
    uly = (y1 - xy[i, tc, 1]) / (t1 - tc)
    dtau = 0.5 * ((tc + t1) - (t0 + tb))
    return n, t0, t1, x1, y1, vx, vy, (ulx - ufx) / dtau, (uly - ufy) / dtau


@njit(cache=True)
def cv_rollout(xy_hist: np.ndarray, valid: np.ndarray, window: int, fut_len: int, out: np.ndarray) -> None:
    """Constant-velocity futures of every row into out [N, fut_len, 2] (see the module doc)."""
    N, T = valid.shape
    for i in range(N):
        n, _, t1, x1, y1, vx, vy, _, _ = window_stats(xy_hist, valid, i, window)
        lag = T - 1 - t1
        for k in range(fut_len):
            s = lag + k + 1
            out[i, k, 0] = x1 + vx * s
            out[i, k, 1] = y1 + vy * s
        if n == 0:
            out[i] = 0.0


class AnalyticPredictor(torch.nn.Module):
    """A model without parameters: one mode per window through `rollout_kernel`, uniform probabilities.

    Implements the Predictor protocol (`predict`) and the trainable-model interface
    (`forward_batch`; kind "analytic": nothing to fit).
    """

    name = "analytic"
    kind = "analytic"

    def __init__(self, frame_dt: float, obs_len: int = 20, fut_len: int = 30, num_modes: int = 6,
                 windows: tuple[int, ...] | list[int] = WINDOWS) -> None:
        super().__init__()
        self.windows = tuple(int(w) for w in windows)
        if len(self.windows) != num_modes or min(self.windows, default=0) < 1:
            raise ValueError(f"{self.name}: windows {self.windows} must be {num_modes} positive lengths (one per mode)")
        self.frame_dt, self.obs_len, self.fut_len, self.num_modes = float(frame_dt), int(obs_len), int(fut_len), num_modes
        self.rollout_window = self.windows[0]  # what the release ran in the closed loop

    @staticmethod
    def rollout_kernel(xy_hist: np.ndarray, valid: np.ndarray, window: int, fut_len: int, out: np.ndarray) -> None:
        raise NotImplementedError

    def rollout(self, xy: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """[R, K, T_fut, 2] one future per window for histories xy [R, T, 2], valid [R, T]."""
        xy = np.ascontiguousarray(xy, dtype=np.float64)
        valid = np.ascontiguousarray(valid, dtype=np.bool_)
        out = np.empty((self.num_modes, xy.shape[0], self.fut_len, 2))
        for k, w in enumerate(self.windows):
            self.rollout_kernel(xy, valid, w, self.fut_len, out[k])
        return out.transpose(1, 0, 2, 3)

    def predict(self, obs: Observation) -> Prediction:
        check_compatible(self, obs)
        S, N, T = obs.shape
        valid = obs.valid & obs.agent_mask[..., None]
        traj = self.rollout(obs.xy.reshape(S * N, T, 2), valid.reshape(S * N, T))
        traj = traj.reshape(S, N, self.num_modes, self.fut_len, 2)
        return sort_modes(traj, np.full((S, N, self.num_modes), 1.0 / self.num_modes))

    def forward_batch(self, batch: Any, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """[B, K, T_fut, 2] agent-frame futures and [B, K] probabilities for an `AgentBatch`."""
        f = batch.HISTORY_FEATURES
        h = batch.history.detach().cpu()
        xy = h[..., [f.index("x"), f.index("y")]].double().numpy()
        traj = self.rollout(xy, batch.history_mask.cpu().numpy())
        pred = sort_modes(traj[None], np.full((1, traj.shape[0], self.num_modes), 1.0 / self.num_modes))
        return (torch.from_numpy(pred.trajectories[0]).to(h.dtype),
                torch.from_numpy(pred.probabilities[0]).to(h.dtype))

    def forward(self, batch: Any, generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        return self.forward_batch(batch, generator)


class ConstantVelocity(AnalyticPredictor):
    """CV with the release's six windows (registry name "cv")."""

    name = "cv"
    rollout_kernel = staticmethod(cv_rollout)
