"""One closed-loop episode: resume a scenario's world, let a planner drive the ego, log everything.

The world resumes from the scenario's stored simulator state at its last observed frame (step 0
of the episode is that frame; step k is k planner periods later). Every step, in this order:
record the frame (every live agent, the ego's observed set and its distance ranks); end the
episode on a collision (the ego's box shrunk by `collision_grow` overlaps an exo box: the
release's test), when the ego's route cannot be extended or it left the map or the road
(``route_end``) or at the time limit; otherwise ask the planner (the world waits for it), log its
predictions and statistics, hand its speed command to the simulator and advance one planner
period. A predictor failure ends the episode with its reason (`PredictorFailure`); the log keeps
everything up to it.

Randomness: the world's comes from the stored generator state; the predictor's from a generator
seeded by (run seed, scenario id), so the same seed gives the same episode log.
"""

from __future__ import annotations

import hashlib
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from wm_bench.sim.observe import observed_ranked
from wm_bench.sim.params import steps_per_frame
from wm_bench.sim.scene import ego_overlaps
from wm_bench.data.episode_log import EpisodeLog, empty_table, typed
from wm_bench.closedloop.planning.history import History
from wm_bench.closedloop.planning.base import PlanContext, PredictorFailure
from wm_bench.sim.world import EGO, I_PATH_LEN
from wm_bench.data.maps.lane_graph import LaneGraph
from wm_bench.data.scenario import Scenario, SimState


@dataclass(frozen=True)
class EpisodeConfig:
    """How an episode runs (conf/closedloop.yaml)."""

    time_limit: float = 60.0               # simulated seconds
    planner_period: float | None = None    # s; None: the scenario's frame_dt (the prediction's step)
    end_on_collision: bool = True
    collision_grow: float = -0.5           # m added to the ego box for the collision test (release: -0.5)
    predictor_timeout_s: float | None = None  # a predict call longer than this fails the episode
    # wall: the call's measured seconds (depends on the machine); virtual: its charged cost from the
    # run's latency profile (`run_world`'s timeout_cost), so the same episodes fail on any machine.
    predictor_timeout_clock: str = "wall"

    def __post_init__(self) -> None:
        if self.predictor_timeout_clock not in ("wall", "virtual"):
            raise ValueError(f"episode.predictor_timeout_clock={self.predictor_timeout_clock!r}: expected wall | virtual")
    fut_len: int | None = None             # prediction horizon asked (None: the scenario's)


def episode_seed(seed: int, scenario_id: str) -> np.random.SeedSequence:
    digest = hashlib.blake2b(f"wm_bench.closedloop/{scenario_id}".encode(), digest_size=8).digest()
    return np.random.SeedSequence([int(seed), int.from_bytes(digest, "little")])


def _frame_rows(step: int, wf: Any, seen: np.ndarray, rank: np.ndarray) -> dict[str, np.ndarray]:
    M = wf.agent_id.size
    is_ego = np.zeros(M, bool)
    is_ego[wf.ego_row] = True
    return {"step": np.full(M, step), "time": np.full(M, wf.time), "agent_id": wf.agent_id,
            "object_type": wf.object_type, "x": wf.x, "y": wf.y, "heading": wf.heading, "vx": wf.vx, "vy": wf.vy,
            "length": wf.length, "width": wf.width, "is_ego": is_ego, "observed": seen, "obs_rank": rank}


def _prediction_rows(step: int, ids: np.ndarray, xy: np.ndarray, prob: np.ndarray) -> dict[str, np.ndarray]:
    P, K, T = xy.shape[:3]
    return {"step": np.full(P * K * T, step), "agent_id": np.repeat(ids, K * T),
            "mode": np.tile(np.repeat(np.arange(K), T), P), "prob": np.repeat(prob.reshape(-1), T),
            "t": np.tile(np.arange(T), P * K), "x": xy[..., 0].reshape(-1), "y": xy[..., 1].reshape(-1)}


def _concat(parts: list[dict[str, np.ndarray]], name: str) -> Any:
    if not parts:
        return empty_table(name)
    return typed(name, {k: np.concatenate([p[k] for p in parts]) for k in parts[0]})


def run_episode(scenario: Scenario, state: SimState, graph: LaneGraph, params: Any, planner: Any,
                cfg: EpisodeConfig, *, seed: int = 0, episode_id: str | None = None,
                simulator: Any = None, budget: Any = None, timeout_cost: Any = None) -> EpisodeLog:
    """Run one episode from a scenario and its stored simulator state (see the module docstring)."""
    if simulator is None:
        from wm_bench.sim.simulator import Simulator as simulator
    if hasattr(planner, "reset"):
        planner.reset(scenario, state)
    sim = simulator.from_state(graph, params, state, ego_policy=planner.ego_policy)
    history = History.from_scenario(scenario, scenario.obs_len, scenario.obs_len - 1)
    rng = np.random.default_rng(episode_seed(seed, scenario.scenario_id))
    meta = {"episode_id": episode_id or scenario.scenario_id, "scenario_id": scenario.scenario_id,
            "map_id": scenario.map_id, "split": scenario.split, "seed": int(seed), "init": "sim_state"}
    return run_world(sim, history, graph, planner, cfg, float(scenario.frame_dt), int(cfg.fut_len or scenario.fut_len),
                     rng, meta, budget=budget, timeout_cost=timeout_cost)


def run_world(sim: Any, history: History, graph: LaneGraph, planner: Any, cfg: EpisodeConfig, frame_dt: float,
              fut_len: int, rng: np.random.Generator, meta: dict[str, Any], budget: Any = None,
              timeout_cost: Any = None) -> EpisodeLog:
    """The episode loop on a ready simulator (a resumed scenario, or a scripted scene); `meta` is
    completed and stored in the log. `budget`: a `budget.StepBudget`, restarted before every plan
    (its statistics are logged as ``plan_budget_*`` / ``plan_time_charged``). `timeout_cost(rows)`:
    the charged seconds of a predictor call on that many rows, required when
    ``cfg.predictor_timeout_clock`` is virtual and a timeout is set."""
    virtual_timeout = cfg.predictor_timeout_s is not None and cfg.predictor_timeout_clock == "virtual"
    if virtual_timeout and timeout_cost is None and getattr(planner, "predictor", None) is not None:
        raise ValueError("episode.predictor_timeout_clock=virtual needs the latency profile's cost (timeout_cost)")
    t_start = time.perf_counter()
    t0_sim = sim.time
    period = float(cfg.planner_period or frame_dt)
    if abs(period - frame_dt) > 1e-9:
        # The history and the dynamic metrics' pairing both assume one planner step per frame.
        raise ValueError(f"planner_period {period} s must equal the data's frame_dt {frame_dt} s")
    k_sim = steps_per_frame(period, sim.params.dt)
    n_max = int(round(cfg.time_limit / period))
    frames, preds, steps = [], [], []
    end, error = "time_limit", None
    ego_id = int(sim.frame().agent_id[0])
    for step in range(n_max + 1):
        wf = sim.frame()
        seen, rank = observed_ranked(wf.x, wf.y, wf.ego_row, planner.observe_radius, planner.observe_max)
        history.push_frame(wf, seen)
        frames.append(_frame_rows(step, wf, seen, rank))
        e = wf.ego_row
        n_path = int(sim.world.ii[I_PATH_LEN, EGO])
        row = {"step": step, "time": wf.time, "ego_x": wf.x[e], "ego_y": wf.y[e], "ego_heading": wf.heading[e],
               "ego_speed": float(np.hypot(wf.vx[e], wf.vy[e])), "cmd_speed": math.nan,
               "n_observed": int(seen.sum()), "n_predicted": 0, "predictor_calls": 0, "predictor_s": 0.0,
               "planner_s": 0.0, "ref_x": sim.world.path_xy[EGO, :n_path, 0].copy(),
               "ref_y": sim.world.path_xy[EGO, :n_path, 1].copy()}
        stop = None
        if cfg.end_on_collision and ego_overlaps(wf, cfg.collision_grow).any():
            stop = "collision"
        elif sim.ego_done:
            stop = "route_end"
        elif step == n_max:
            stop = "time_limit"
        if stop is None:
            ctx = PlanContext(sim=sim, frame=wf, step=step, observed=seen, rank=rank, history=history, graph=graph,
                              frame_dt=frame_dt, fut_len=fut_len, rng=rng, timeout_s=cfg.predictor_timeout_s,
                              budget=budget, obs_len=history.length,
                              timeout_cost=timeout_cost if virtual_timeout else None)
            if budget is not None:
                budget.start()
            t0 = time.perf_counter()
            try:
                out = planner.plan(ctx)
            except PredictorFailure as exc:
                stop, error = exc.reason, str(exc)
            else:
                row.update(cmd_speed=out.cmd_speed, n_predicted=int(out.pred_ids.size),
                           predictor_calls=out.predictor_calls, predictor_s=out.predictor_s,
                           planner_s=time.perf_counter() - t0, **{f"plan_{k}": float(v) for k, v in out.stats.items()})
                if budget is not None:
                    row.update({f"plan_{k}": v for k, v in budget.stats().items()})
                if out.pred_ids.size:
                    preds.append(_prediction_rows(step, out.pred_ids, out.pred_xy, out.pred_prob))
        steps.append(row)
        if stop is not None:
            end = stop
            break
        if planner.ego_policy == "external":
            # A command applied only after the planning latency (`PlanOutput.delay_s`): the old one
            # holds for that long (at most one period) in the world, which did not wait.
            late = min(k_sim, int(math.ceil(out.delay_s / sim.params.dt - 1e-9))) if out.delay_s > 0 else 0
            sim.step(late)
            sim.set_ego_command(out.cmd_speed)
            sim.step(k_sim - late)
        else:
            sim.step(k_sim)
    meta = {**meta, "planner": planner.name, "frame_dt": period, "sim_dt": float(sim.params.dt), "t0": float(t0_sim),
            "n_steps": len(steps), "end_reason": end, "failed": end.startswith("predictor_"), "error": error,
            "ego_id": ego_id, "sim_time_s": float(sim.time - t0_sim), "wall_s": time.perf_counter() - t_start}
    return EpisodeLog(meta=meta, frames=_concat(frames, "frames"), predictions=_concat(preds, "predictions"),
                      steps=_steps_table(steps))


def _steps_table(steps: list[dict[str, Any]]) -> Any:
    import pandas as pd

    keys = list(dict.fromkeys(k for s in steps for k in s))
    cols = {k: [s.get(k, math.nan) for s in steps] for k in keys if k not in ("ref_x", "ref_y")}
    df = typed("steps", cols)
    df["ref_x"] = pd.Series([s["ref_x"] for s in steps], dtype=object)
    df["ref_y"] = pd.Series([s["ref_y"] for s in steps], dtype=object)
    return df
