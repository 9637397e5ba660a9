"""What a planner is given each planning step, what it returns, and the predictor call they share.

A planner sees the world through `PlanContext` (the simulator, the current frame, the ego's
observed set and its history) and returns a `PlanOutput`: a speed command (or NaN when the ego
drives itself, as the logging policy does), the predictions it made (logged for the dynamic
metrics) and its statistics. A predictor that raises, returns non-finite values or takes longer
than the step's time limit raises `PredictorFailure`, which ends the episode with that reason.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from wm_bench.closedloop.planning.history import History
from wm_bench.data.maps.lane_graph import LaneGraph
from wm_bench.models.protocol import Prediction


class PredictorFailure(RuntimeError):
    """The predictor failed; `reason` is the episode's end reason (`episode_log.END_REASONS`)."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


@dataclass(frozen=True, eq=False)
class PlanContext:
    """One planning step. M = agents alive (rows of `frame`, the ego at `frame.ego_row`).

    Attributes:
        observed: [M] bool, the ego's observed set; rank: [M] int16 distance rank in it (-1 outside).
        history: the ego's memory, the current frame already pushed.
    """

    sim: Any
    frame: Any
    step: int
    observed: np.ndarray
    rank: np.ndarray
    history: History
    graph: LaneGraph
    frame_dt: float
    fut_len: int
    rng: np.random.Generator
    timeout_s: float | None = None
    timeout_cost: Any = None  # rows -> charged seconds of a call (the virtual timeout); None: wall seconds
    budget: Any = None       # a started `budget.StepBudget` for this step (None: no budget)
    obs_len: int = 20        # history frames a predictor is given
    want_prediction: bool = True  # False: only the command is used (a driver), a planner may skip its logged prediction


@dataclass(frozen=True, eq=False)
class PlanOutput:
    """A planner's answer. P = predicted agents, K modes, T future steps.

    Attributes:
        cmd_speed: m/s, NaN when the planner does not command the ego.
        pred_ids: [P] int64 agent ids; pred_xy: [P, K, T, 2]; pred_prob: [P, K] (modes sorted).
        stats: planner-specific numbers, logged as ``plan_<name>`` columns of the steps table.
    """

    cmd_speed: float
    pred_ids: np.ndarray
    pred_xy: np.ndarray
    pred_prob: np.ndarray
    predictor_calls: int = 0
    predictor_s: float = 0.0
    stats: dict[str, float] = field(default_factory=dict)
    delay_s: float = 0.0     # the command takes effect this long into the period (0: at once, synchronous)


class Planner(Protocol):
    name: str
    ego_policy: str          # the simulator's ego policy it needs ("external" or "gamma")
    observe_radius: float    # the ego's observed set: the observe_max nearest within observe_radius m
    observe_max: int

    def plan(self, ctx: PlanContext) -> PlanOutput: ...


def observed_rows(ctx: PlanContext) -> np.ndarray:
    """[P] rows of `ctx.frame` the predictor is asked about: the observed set by distance, then the ego."""
    obs = np.flatnonzero(ctx.observed)
    return np.concatenate([obs[np.argsort(ctx.rank[obs], kind="stable")], [ctx.frame.ego_row]]).astype(np.int64)


def predict_rows(predictor: Any, ctx: PlanContext, rows: np.ndarray) -> tuple[Prediction, float]:
    """One predictor call (S = 1) for the given frame rows; returns the prediction and its wall seconds."""
    wf = ctx.frame
    at = np.flatnonzero(rows == wf.ego_row)
    ego = int(at[0]) if at.size else -1
    obs = ctx.history.observation(wf.agent_id[rows], wf.object_type[rows], wf.length[rows], wf.width[rows], ego,
                                  ctx.graph, ctx.frame_dt, ctx.fut_len, ctx.rng)
    t0 = time.perf_counter()
    if ctx.budget is not None:
        ctx.budget.charge_predictor(int(rows.size))
    try:
        pred = predictor.predict(obs)
    except Exception as exc:  # a broken model fails its episode, not the run
        raise PredictorFailure("predictor_error", f"{type(exc).__name__}: {exc}") from exc
    seconds = time.perf_counter() - t0
    want = (1, rows.size)
    if pred.trajectories.shape[:2] != want or pred.trajectories.shape[3:] != (ctx.fut_len, 2):
        raise PredictorFailure("predictor_error", f"prediction of shape {pred.trajectories.shape}, expected "
                               f"[1, {rows.size}, K, {ctx.fut_len}, 2]")
    if not (np.isfinite(pred.trajectories).all() and np.isfinite(pred.probabilities).all()):
        raise PredictorFailure("predictor_nan", f"non-finite prediction at step {ctx.step}")
    check_timeout(ctx.timeout_s, ctx.timeout_cost, int(rows.size), seconds, ctx.step)
    return pred, seconds


def check_timeout(timeout_s: float | None, timeout_cost: Any, rows: int, seconds: float, step: int) -> None:
    """Fail a predictor call over the step's time limit: its wall `seconds`, or with `timeout_cost`
    (the virtual clock) what the latency profile charges a call on `rows` agent rows, so that the
    same calls fail on any machine. Every planner's predictor calls go through here."""
    if timeout_s is None:
        return
    charged = seconds if timeout_cost is None else float(timeout_cost(rows))
    if charged > timeout_s:
        how = "took" if timeout_cost is None else f"was charged (virtual clock, {rows} rows)"
        raise PredictorFailure("predictor_timeout", f"predict {how} {charged:.3f} s > {timeout_s} s at step {step}")


def output_of(rows: np.ndarray, ctx: PlanContext, pred: Prediction, seconds: float, cmd_speed: float = math.nan,
              stats: dict[str, float] | None = None) -> PlanOutput:
    return PlanOutput(cmd_speed=float(cmd_speed), pred_ids=ctx.frame.agent_id[rows].astype(np.int64),
                      pred_xy=pred.trajectories[0], pred_prob=pred.probabilities[0], predictor_calls=1,
                      predictor_s=seconds, stats=stats or {})
