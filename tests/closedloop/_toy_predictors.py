"""Predictors that misbehave on purpose, importable as ``tests.closedloop._toy_predictors.<Class>``."""

from __future__ import annotations

import numpy as np

from wm_bench.models.cv import ConstantVelocity
from wm_bench.models.protocol import Observation, Prediction

CALLS = {"n": 0}


class Raising(ConstantVelocity):
    """Raises on its `fail_at`-th call in this process (1-based), CV otherwise."""

    name = "raising"

    def __init__(self, frame_dt: float, obs_len: int = 20, fut_len: int = 30, fail_at: int = 3) -> None:
        super().__init__(frame_dt=frame_dt, obs_len=obs_len, fut_len=fut_len, num_modes=1, windows=[20])
        self.fail_at = fail_at

    def predict(self, obs: Observation) -> Prediction:
        CALLS["n"] += 1
        if CALLS["n"] == self.fail_at:
            raise RuntimeError("deliberate failure")
        return super().predict(obs)


class NaNs(ConstantVelocity):
    """NaN trajectories from its second call on."""

    name = "nans"

    def __init__(self, frame_dt: float, obs_len: int = 20, fut_len: int = 30) -> None:
        super().__init__(frame_dt=frame_dt, obs_len=obs_len, fut_len=fut_len, num_modes=1, windows=[20])
        self.calls = 0

    def predict(self, obs: Observation) -> Prediction:
        self.calls += 1
        pred = super().predict(obs)
        if self.calls >= 2:
            return Prediction(np.full_like(pred.trajectories, np.nan), pred.probabilities)
        return pred


class FailsOnMap(ConstantVelocity):
    """CV that raises on every call on the map `fail_map`: it fails the same scenarios (those of that
    map, e.g. the tight roundabout) on every run and machine."""

    name = "fails_on_map"

    def __init__(self, frame_dt: float, obs_len: int = 20, fut_len: int = 30,
                 fail_map: str = "builtin_roundabout") -> None:
        super().__init__(frame_dt=frame_dt, obs_len=obs_len, fut_len=fut_len, num_modes=1, windows=[20])
        self.fail_map = str(fail_map)

    def predict(self, obs: Observation) -> Prediction:
        if obs.graph is not None and obs.graph.map_id == self.fail_map:
            raise RuntimeError(f"no predictions on {self.fail_map}")
        return super().predict(obs)


class Sleepy(ConstantVelocity):
    """CV that sleeps `delay` seconds per call: the same predictor on a slower machine."""

    name = "sleepy"

    def __init__(self, frame_dt: float, obs_len: int = 20, fut_len: int = 30, delay: float = 0.0) -> None:
        super().__init__(frame_dt=frame_dt, obs_len=obs_len, fut_len=fut_len, num_modes=1, windows=[20])
        self.delay = float(delay)

    def predict(self, obs: Observation) -> Prediction:
        if self.delay:
            import time

            time.sleep(self.delay)
        return super().predict(obs)
