"""Constant acceleration (CA), spec predictors.md 3.2: the windows of CV, plus an acceleration.

Per window, the mean velocity v (m/frame) and acceleration a (m/frame^2) come from
`cv.window_stats`. v is the velocity at the middle of the window, so it is first carried to the
last observed point (v += a * (t_last - t_mid)); then each frame integrates
``x += v + a / 2; v += a`` (i.e. x += v dt + a dt^2 / 2, v += a dt in seconds), which reproduces a
constant-acceleration track exactly.

`ca_release_quirk=True` reproduces the release instead: the acceleration has the wrong sign (each
term is older minus newer velocity) and the velocity is never updated, so every frame adds the same
``v - a / 2``: CV with a constant drift. docs/fidelity.md compares the two.
"""

from __future__ import annotations

import numpy as np
import wm_bench.jitcache  # noqa: F401  (before any @njit: caches keyed on all numba sources)
from numba import njit

from wm_bench.models.cv import WINDOWS, AnalyticPredictor, window_stats


@njit(cache=True)
def ca_rollout(xy_hist: np.ndarray, valid: np.ndarray, window: int, fut_len: int, out: np.ndarray) -> None:
    """Constant-acceleration futures of every row into out [N, fut_len, 2] (see the module doc)."""
    N, T = valid.shape
    for i in range(N):
        n, t0, t1, x, y, vx, vy, ax, ay = window_stats(xy_hist, valid, i, window)
        if n == 0:
            out[i] = 0.0
            continue
        half = 0.5 * (t1 - t0)  # from the window's middle to its last point
        vx += ax * half
        vy += ay * half
        lag = T - 1 - t1
        for s in range(lag + fut_len):
            x += vx + 0.5 * ax
            y += vy + 0.5 * ay
            vx += ax
            vy += ay
            if s >= lag:
                out[i, s - lag, 0] = x
                out[i, s - lag, 1] = y


@njit(cache=True)
def ca_rollout_release(xy_hist: np.ndarray, valid: np.ndarray, window: int, fut_len: int, out: np.ndarray) -> None:
    """The release's CA: per frame x += v - a / 2 with v, a the window means (see the module doc)."""
    N, T = valid.shape
    for i in range(N):
        n, _, t1, x, y, vx, vy, ax, ay = window_stats(xy_hist, valid, i, window)
        if n == 0:
            out[i] = 0.0
            continue
        lag = T - 1 - t1
        for s in range(lag + fut_len):
            x += vx - 0.5 * ax
            y += vy - 0.5 * ay
            if s >= lag:
                out[i, s - lag, 0] = x
                out[i, s - lag, 1] = y


class ConstantAcceleration(AnalyticPredictor):
    """CA with the release's six windows (registry name "ca").

    Args:
        ca_release_quirk: reproduce the release's flipped, never-integrated acceleration.
    """

    name = "ca"

    def __init__(self, frame_dt: float, obs_len: int = 20, fut_len: int = 30, num_modes: int = 6,
                 windows: tuple[int, ...] | list[int] = WINDOWS, ca_release_quirk: bool = False) -> None:
        super().__init__(frame_dt, obs_len, fut_len, num_modes, windows)
        self.ca_release_quirk = bool(ca_release_quirk)
        self.rollout_kernel = ca_rollout_release if self.ca_release_quirk else ca_rollout
