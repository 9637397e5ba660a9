"""The Predictor protocol: what the closed loop, the evaluator and planners know about a model.

S = scenes (batched; planners query many sampled scenarios at once, S = 1 in the usual call),
N = agent rows per scene, T_obs = history frames, K = modes, T_fut = future frames. All positions
are in the map's world frame; a model moves to its own frames internally.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from wm_bench.data.maps.lane_graph import LaneGraph
from wm_bench.errors import ValidationError


@dataclass(frozen=True, eq=False)
class Observation:
    """What a predictor sees.

    Attributes:
        xy: [S, N, T_obs, 2] float64 world-frame positions (anything where not `valid`).
        valid: [S, N, T_obs] bool, the agent was observed at that frame.
        heading: [S, N, T_obs] float64 rad (NaN where unknown).
        velocity: [S, N, T_obs, 2] float64 m/s (NaN where unknown).
        object_type: [S, N] int8 `ObjectType`.
        agent_mask: [S, N] bool, the row holds an agent (False rows are padding: predict anything).
        ego_row: [S] int64, row of the ego in each scene (-1 when there is none).
        frame_dt: seconds between frames; must equal the model's.
        fut_len: number of future frames wanted; must equal the model's horizon.
        graph: the map of all S scenes (None when the caller has none).
        rng: the generator stochastic models draw from (same generator state -> same prediction).
        length, width: [S, N] float64 extents (NaN when unknown).
    """

    xy: np.ndarray
    valid: np.ndarray
    heading: np.ndarray
    velocity: np.ndarray
    object_type: np.ndarray
    agent_mask: np.ndarray
    ego_row: np.ndarray
    frame_dt: float
    fut_len: int
    graph: LaneGraph | None
    rng: np.random.Generator
    length: np.ndarray | None = None
    width: np.ndarray | None = None

    @property
    def shape(self) -> tuple[int, int, int]:
        """(S, N, T_obs)."""
        return self.xy.shape[:3]

    def validate(self) -> None:
        S, N, T = self.xy.shape[:3] if self.xy.ndim == 4 else (-1, -1, -1)
        if S < 0 or self.xy.shape[3] != 2 or self.xy.dtype != np.float64:
            raise ValidationError(f"shape {self.xy.shape} dtype {self.xy.dtype}", file="Observation", field="xy",
                                  expected="[S, N, T_obs, 2] float64")
        for name, shape, kind in (("valid", (S, N, T), "b"), ("heading", (S, N, T), "f"),
                                  ("velocity", (S, N, T, 2), "f"), ("object_type", (S, N), "i"),
                                  ("agent_mask", (S, N), "b"), ("ego_row", (S,), "i")):
            arr = getattr(self, name)
            if arr.shape != shape or arr.dtype.kind != kind:
                raise ValidationError(f"shape {arr.shape} dtype {arr.dtype}", file="Observation", field=name,
                                      expected=f"{list(shape)} of kind {kind!r}")
        bad = self.valid & ~np.isfinite(self.xy).all(-1)
        if bad.any():
            s, n, t = np.argwhere(bad)[0]
            raise ValidationError(f"non-finite position at scene {s}, row {n}, frame {t}", file="Observation",
                                  field="xy", expected="finite where valid")


@dataclass(frozen=True, eq=False)
class Prediction:
    """What a predictor returns.

    Attributes:
        trajectories: [S, N, K, T_fut, 2] float64 world-frame future positions.
        probabilities: [S, N, K] float64, summing to 1 over K, modes sorted by probability
            (descending, stable: ties keep the model's own order).
    """

    trajectories: np.ndarray
    probabilities: np.ndarray

    @property
    def num_modes(self) -> int:
        return int(self.trajectories.shape[2])

    def top(self) -> np.ndarray:
        """[S, N, T_fut, 2] the most likely mode."""
        return self.trajectories[:, :, 0]


@runtime_checkable
class Predictor(Protocol):
    """A trajectory predictor.

    Attributes (read by callers to check compatibility before the first call):
        name: registry name ("cv", "lstm", ...).
        frame_dt: the frame spacing the model was built / trained for.
        obs_len: history frames it consumes (it may accept shorter histories via `valid`).
        fut_len: future frames it predicts.
        num_modes: K.

    Optional, for a planner that uses only the first points of each prediction (DESPOT's
    search): ``predict_steps(obs, steps) -> Prediction`` with `steps` <= fut_len frames, which must
    equal ``predict(obs)``'s first `steps` frames (GAMMA, LSTM and S-LSTM have it;
    closedloop/planning/despot/exo.py asks for it when present).
    """

    name: str
    frame_dt: float
    obs_len: int
    fut_len: int
    num_modes: int

    def predict(self, obs: Observation) -> Prediction: ...


def sort_modes(trajectories: np.ndarray, probabilities: np.ndarray) -> Prediction:
    """Renormalise probabilities over K and sort modes by them, stably (ties keep model order).

    Args:
        trajectories: [S, N, K, T_fut, 2]; probabilities: [S, N, K] non-negative scores.
    """
    p = np.asarray(probabilities, np.float64)
    total = p.sum(-1, keepdims=True)
    if (total > 0).all():
        p = p / total
    else:
        p = np.where(total > 0, p / np.where(total > 0, total, 1.0), 1.0 / p.shape[-1])
    if (p[..., :-1] >= p[..., 1:]).all():
        # Already non-increasing (uniform modes, or a model that sorts): a stable sort is the
        # identity, and skipping the gathers keeps CV-class predictors well under 0.1 ms.
        return Prediction(np.ascontiguousarray(trajectories, dtype=np.float64), p)
    order = np.argsort(-p, axis=-1, kind="stable")
    traj = np.take_along_axis(trajectories, order[..., None, None], axis=2)
    return Prediction(np.ascontiguousarray(traj, dtype=np.float64), np.take_along_axis(p, order, axis=-1))


def check_compatible(predictor: Any, obs: Observation) -> None:
    """Refuse to run a model on another frame rate or horizon than it was built for."""
    if abs(predictor.frame_dt - obs.frame_dt) > 1e-9:
        raise ValidationError(f"model {predictor.name!r} was trained at frame_dt {predictor.frame_dt} s, "
                              f"the observation has {obs.frame_dt} s", file="Observation", field="frame_dt",
                              expected=f"{predictor.frame_dt}")
    if predictor.fut_len != obs.fut_len:
        raise ValidationError(f"model {predictor.name!r} predicts {predictor.fut_len} frames, "
                              f"{obs.fut_len} were asked", file="Observation", field="fut_len",
                              expected=f"{predictor.fut_len}")


def observation_from_scenarios(scenarios: list, graph: LaneGraph | None, rng: np.random.Generator,
                               obs_len: int | None = None, fut_len: int | None = None,
                               observed_only: bool = False) -> Observation:
    """Stack the histories of scenarios (same map, frame_dt and history length) into one Observation.

    Rows are the scenarios' tracks in order, padded to the largest track count. The history is the
    `obs_len` frames ending at each scenario's last observed frame. `observed_only` masks frames where
    the ego did not observe the track (what a closed-loop predictor sees).
    """
    if not scenarios:
        raise ValidationError("no scenarios", field="scenarios", expected="at least one")
    s0 = scenarios[0]
    T = s0.obs_len if obs_len is None else obs_len
    F = s0.fut_len if fut_len is None else fut_len
    S, N = len(scenarios), max(s.num_tracks for s in scenarios)
    xy = np.zeros((S, N, T, 2))
    valid = np.zeros((S, N, T), bool)
    heading = np.full((S, N, T), np.nan)
    vel = np.full((S, N, T, 2), np.nan)
    otype = np.zeros((S, N), np.int8)
    mask = np.zeros((S, N), bool)
    ego = np.full(S, -1, np.int64)
    length = np.full((S, N), np.nan)
    width = np.full((S, N), np.nan)
    for i, s in enumerate(scenarios):
        if not np.isclose(s.frame_dt, s0.frame_dt) or s.obs_len < T:
            raise ValidationError(f"scenario {s.scenario_id!r} has frame_dt {s.frame_dt}, obs_len {s.obs_len}",
                                  field="scenarios", expected=f"frame_dt {s0.frame_dt} and obs_len >= {T}")
        A, h = s.num_tracks, slice(s.obs_len - T, s.obs_len)
        v = s.valid[:, h] & (s.observed[:, h] if observed_only else True)
        xy[i, :A] = np.where(v[..., None], np.stack([s.x[:, h], s.y[:, h]], -1), 0.0)
        valid[i, :A] = v
        heading[i, :A] = s.heading[:, h]
        vel[i, :A] = np.stack([s.vx[:, h], s.vy[:, h]], -1)
        otype[i, :A] = s.object_type
        mask[i, :A] = v.any(-1)
        ego[i] = -1 if s.ego_index is None else s.ego_index
        last = s.obs_len - 1
        length[i, :A], width[i, :A] = s.length[:, last], s.width[:, last]
    return Observation(xy, valid, heading, vel, otype, mask, ego, float(s0.frame_dt), F, graph, rng, length, width)
