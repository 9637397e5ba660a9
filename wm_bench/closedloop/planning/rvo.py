"""``planner=rvo``: the release's GAMMA/RVO ego planner (protocol 3).

Each planning step: one predictor call for the observed set (the `observe_max` agents nearest the
ego within `observe_radius` m) and the ego; then one GAMMA solve among the ego and every agent
within `solve_radius` m of it, where

* a predicted agent moves, in the solve, with the mean velocity to its `vel_index`-th predicted
  point, ``(pred[vel_index] - position) / ((vel_index + 1) * frame_dt)`` (0.9 s ahead by default),
  as its velocity and its preferred velocity, and its path direction is the unit vector to
  ``pred[path_index]`` (the release's ``path1_vel3``). The release set the preferred velocity
  only; but an ORCA step builds the ego's constraints from the others' *velocities*, so that way
  the prediction never reaches the ego (wm_bench measured bit-identical ego trajectories for CV, GAMMA
  and a stand-still predictor): `docs/fidelity.md`;
* an agent within the radius but not predicted prefers its current velocity;
* the ego prefers `max_speed` toward its reference-path point 5, with the crowd's car parameters
  and lane-edge constraints (what `Simulator.gamma_inputs` gives it).

The command is the ego's GAMMA speed capped at `max_speed`; steering is pure pursuit along the
reference path (the simulator's `external` ego policy), so the GAMMA heading is unused, as in the
release. Predictions use the most likely mode (modes are sorted by the protocol; the release took
HiVT's unsorted mode 0). The world waits for the plan (synchronous, as in the paper), so a fixed-
prediction and a fixed-planning run give the same result for it; with ``apply_after_latency`` the
old command holds for the planning time charged by the budget's clock (at most one period).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from wm_bench.closedloop.planning.base import PlanContext, PlanOutput, observed_rows, output_of, predict_rows

# Positions of `Simulator.gamma_inputs`' tuple that the planner edits.
_POS, _VEL, _PREF, _FWD = 0, 1, 2, 9


class RVOPlanner:
    """GAMMA/ORCA for the ego, with the exo agents' intentions from a predictor."""

    name = "rvo"
    ego_policy = "external"

    def __init__(self, predictor: Any, *, solve_radius: float = 30.0, max_speed: float = 6.0, vel_index: int = 2,
                 path_index: int = 0, observe_radius: float = 100.0, observe_max: int = 20,
                 apply_after_latency: bool = False) -> None:
        if predictor is None:
            raise ValueError("the RVO planner needs a predictor (model=<name>)")
        self.predictor = predictor
        self.solve_radius, self.max_speed = float(solve_radius), float(max_speed)
        self.vel_index, self.path_index = int(vel_index), int(path_index)
        self.observe_radius, self.observe_max = float(observe_radius), int(observe_max)
        self.apply_after_latency = bool(apply_after_latency)

    def plan(self, ctx: PlanContext) -> PlanOutput:
        if max(self.vel_index, self.path_index) >= ctx.fut_len:
            raise ValueError(f"vel_index {self.vel_index} / path_index {self.path_index} beyond the "
                             f"{ctx.fut_len}-step prediction")
        rows = observed_rows(ctx)
        pred, seconds = predict_rows(self.predictor, ctx, rows)
        cmd, n_solve, infeasible = self.command(ctx, rows, pred.top()[0])
        out = output_of(rows, ctx, pred, seconds, cmd, {"solve_agents": n_solve, "infeasible": infeasible})
        if self.apply_after_latency and ctx.budget is not None:
            # The budget's clock says what the plan cost (virtual: the profiled call; wall: measured).
            return dataclasses.replace(out, delay_s=float(ctx.budget.elapsed))
        return out

    def command(self, ctx: PlanContext, rows: np.ndarray, top: np.ndarray) -> tuple[float, int, int]:
        """The ego's speed command from the most likely predicted trajectories `top` [P, T, 2] of `rows`.

        Returns (speed, agents in the solve with the ego, 1 if the ego's program was infeasible)."""
        wf = ctx.frame
        e = wf.ego_row
        d = np.hypot(wf.x - wf.x[e], wf.y - wf.y[e])
        near = np.flatnonzero(d <= self.solve_radius)
        near = np.concatenate([[e], near[near != e]])  # the ego is row 0 of the solve
        inputs = list(ctx.sim.gamma_inputs(ctx.sim.frame_slots[near]))
        pos, vel, pref, fwd = inputs[_POS], inputs[_VEL].copy(), inputs[_PREF].copy(), inputs[_FWD].copy()
        pref[1:] = vel[1:]  # unpredicted agents: their current velocity
        where = {int(r): i for i, r in enumerate(rows) if r != e}
        k = np.array([i for i, r in enumerate(near) if int(r) in where], np.int64)
        if k.size:
            p = np.array([where[int(near[i])] for i in k], np.int64)
            pref[k] = (top[p, self.vel_index] - pos[k]) / ((self.vel_index + 1) * ctx.frame_dt)
            # The ego's ORCA lines use the others' velocities, never their preferred ones: the
            # predicted velocity must be theirs in the solve, or the prediction has no effect.
            vel[k] = pref[k]
            to = top[p, self.path_index] - pos[k]
            n = np.hypot(to[:, 0], to[:, 1])[:, None]
            fwd[k] = np.where(n > 0, to / np.where(n > 0, n, 1.0), fwd[k])
        inputs[_VEL], inputs[_PREF], inputs[_FWD] = vel, pref, fwd
        v, infeasible = ctx.sim.gamma_velocities(tuple(inputs))
        return min(float(np.hypot(v[0, 0], v[0, 1])), self.max_speed), int(near.size), int(infeasible[0])
