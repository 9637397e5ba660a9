"""A planner as the logging policy of data collection (``logging=despot_gamma``), replayable exactly.

Data collection normally drives the ego as one more GAMMA agent; with a driver, a planner (the
release's data-collection planner: DESPOT whose transition model is GAMMA itself) commands the
ego's speed every frame instead. For the closed loop's ``planner=logging`` to replay such data
exactly, every input of the planner must be reproducible from what a scenario stores:

* its history and observed set: the dataset's observation model (the collection's `observe_radius`
  / `observe_max`, forced onto the planner), whose frames the scenario keeps;
* its randomness: a generator seeded by (episode seed, frame index), not a running stream;
* its budget: the virtual clock (a wall clock would make the data depend on the machine).

The driver's config (`CollectConfig.ego_planner`) is ``{planner: {...planner config...}, model:
{...predictor config (analytic)...}, budget: {...}, profile: paper}``; the seed and the frame index
of a window's state travel in its `SimState` (``driver_seed``, ``episode_frame``).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Mapping

import numpy as np

from wm_bench.closedloop.planning.budget import BudgetConfig, StepBudget, load_profile
from wm_bench.closedloop.planning.history import History
from wm_bench.closedloop.planning.base import PlanContext, PlanOutput
from wm_bench.data.maps.lane_graph import LaneGraph


class PlannerDriver:
    """The planner of a driver config, with its reproducible randomness and budget."""

    def __init__(self, cfg: Mapping[str, Any], graph: LaneGraph, frame_dt: float, obs_len: int, fut_len: int,
                 seed: int, observe_radius: float, observe_max: int,
                 build_planner: Callable[[dict[str, Any], Any], Any]) -> None:
        """`build_planner(planner_cfg, predictor)`: the planner registry's builder, passed in because
        the registry builds the logging planner, which holds a driver (importing it would be a cycle)."""
        from wm_bench.models.registry import build_predictor, model_name

        cfg = dict(cfg)
        model = dict(cfg["model"])
        predictor = build_predictor(model, frame_dt=frame_dt, obs_len=obs_len, fut_len=fut_len)
        pcfg = {**dict(cfg["planner"]), "observe_radius": float(observe_radius), "observe_max": int(observe_max)}
        self.planner = build_planner(pcfg, predictor)
        if self.planner.ego_policy != "external":
            raise ValueError(f"driver planner {pcfg['name']!r} does not command the ego (ego_policy "
                             f"{self.planner.ego_policy!r})")
        bcfg = BudgetConfig.from_dict({**dict(cfg.get("budget") or {"kind": "time"}), "clock": "virtual"})
        self.budget = StepBudget(bcfg, load_profile(str(cfg.get("profile", "paper")), model_name(model)))
        self.graph, self.frame_dt, self.fut_len, self.seed = graph, float(frame_dt), int(fut_len), int(seed)
        self.history = History(obs_len)
        self.observe_radius, self.observe_max = float(observe_radius), int(observe_max)

    def plan(self, ctx: PlanContext, frame_index: int) -> PlanOutput:
        """The planner's command for `ctx` at episode frame `frame_index` (its own rng and budget; only
        `cmd_speed` is used, so the planner is told it need not log a prediction)."""
        ctx = dataclasses.replace(ctx, rng=np.random.default_rng([self.seed, int(frame_index)]), budget=self.budget,
                                  want_prediction=False)
        self.budget.start()
        return self.planner.plan(ctx)

    def drive(self, sim: Any, frame_index: int) -> float:
        """Collection: observe the current frame, plan, set the ego's command; returns it."""
        from wm_bench.sim.observe import observed_ranked

        wf = sim.frame()
        seen, rank = observed_ranked(wf.x, wf.y, wf.ego_row, self.observe_radius, self.observe_max)
        self.history.push_frame(wf, seen)
        ctx = PlanContext(sim=sim, frame=wf, step=int(frame_index), observed=seen, rank=rank, history=self.history,
                          graph=self.graph, frame_dt=self.frame_dt, fut_len=self.fut_len,
                          rng=np.random.default_rng(0), obs_len=self.history.length)
        out = self.plan(ctx, frame_index)
        sim.set_ego_command(out.cmd_speed)
        return out.cmd_speed
