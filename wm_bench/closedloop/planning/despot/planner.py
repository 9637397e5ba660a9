"""``planner=despot``: the release's Context-POMDP ego planner, DESPOT over K scenarios (protocol 4).

Each planning step: the state is the ego and its observed set (the `observe_max` agents nearest
within `observe_radius` m, by distance); the search (`search.py`) picks an acceleration in
{0, +acc, -acc} with pure-pursuit steering; the command is the release's execution of it, the
current speed +- acc / control_freq (1 m/s), clipped to [0, vel_max] (the simulator steers by pure
pursuit). Then scenario 0's root is rolled forward `fut_len` steps with the predictor (the ego row
too) and logged as the step's prediction for the dynamic metrics (the release's
``predicted_car_j`` / ``predicted_agents_j``), outside the budget; not when the context says no
prediction is wanted (a data-collection driver, which uses the command only).

A started `StepBudget` in `PlanContext.budget` bounds the search (every predictor call charged with
its S x N rows, every simulated scenario step charged); without one it runs to the node cap. No
timer decides anything unless the budget's own clock is the wall clock.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from wm_bench.closedloop.planning.despot import model as M
from wm_bench.closedloop.planning.despot.exo import ExoPredictor, has_kernel
from wm_bench.closedloop.planning.despot.search import Root, Search, SearchConfig
from wm_bench.closedloop.planning.despot.tree import gather_history
from wm_bench.closedloop.planning.base import PlanContext, PlanOutput, observed_rows
from wm_bench.sim.world import EGO, I_PATH_LEN
from wm_bench.data.types import ObjectType

_SEARCH_KEYS = set(SearchConfig.__dataclass_fields__)


class DespotPlanner:
    """DESPOT with the exo agents' transition from a predictor (see the module docstring)."""

    name = "despot"
    ego_policy = "external"

    def __init__(self, predictor: Any, *, observe_radius: float = 50.0, observe_max: int = 20, kernel: str = "auto",
                 acc: float = 3.0, vel_max: float = 6.0, noise: float = 0.05, control_freq: float = 3.0,
                 pursuit_distance: float = 5.0, margin_side: float = 0.8, margin_front: float = 3.0,
                 margin_back: float = 0.8, ped_extra: float = 0.25, infront_angle: float = 70.0,
                 exo_grow: float = 0.3, ped_min_half: float = 0.3, crash_penalty: float = -3000.0,
                 crash_base: float = 0.5, crash_min_speed: float = 0.001, decel_penalty: float = -0.1,
                 vel_factor: float = 4.0, dp_brake: float = 2.0, dp_slow: float = 4.0, dp_lateral: float = 1.0,
                 dp_stopping_distance: bool = True,
                 **search: Any) -> None:
        if predictor is None:
            raise ValueError("the DESPOT planner needs a predictor (model=<name>)")
        unknown = set(search) - _SEARCH_KEYS
        if unknown:
            raise ValueError(f"despot: unknown options {sorted(unknown)}")
        if kernel not in ("auto", "on", "off"):
            raise ValueError(f"despot kernel={kernel!r}: expected auto | on | off")
        self.predictor = predictor
        self.search_cfg = SearchConfig(**search)
        self.observe_radius, self.observe_max = float(observe_radius), int(observe_max)
        self.use_kernel = kernel != "off" and has_kernel(predictor) and self.search_cfg.exo_mode == "top"
        if kernel == "on" and not self.use_kernel:
            raise ValueError(f"despot kernel=on: predictor {getattr(predictor, 'name', predictor)!r} has no rollout "
                             "kernel or top-mode rows (or exo_mode=sample needs its probabilities)")
        self.acc, self.vel_max, self.control_freq = float(acc), float(vel_max), float(control_freq)
        self.exo_grow, self.ped_min_half = float(exo_grow), float(ped_min_half)
        self._p = {M.P_ACC: acc, M.P_VMAX: vel_max, M.P_NOISE: noise, M.P_PURSUIT: pursuit_distance,
                   M.P_M_SIDE: margin_side, M.P_M_FRONT: margin_front, M.P_M_BACK: margin_back,
                   M.P_PED_EXTRA: ped_extra, M.P_COS_FRONT: math.cos(math.radians(infront_angle)),
                   M.P_CRASH: crash_penalty, M.P_CRASH_BASE: crash_base, M.P_DECEL_PEN: decel_penalty,
                   M.P_VEL_FACTOR: vel_factor, M.P_DP_BRAKE: dp_brake, M.P_DP_SLOW: dp_slow, M.P_DP_LAT: dp_lateral,
                   M.P_GAMMA: self.search_cfg.discount, M.P_DP_STOP: float(bool(dp_stopping_distance)),
                   M.P_CRASH_MIN_V: crash_min_speed}

    def model_params(self, ctx: PlanContext) -> np.ndarray:
        """The model's `P_*` array for this step (the ego's geometry from the frame and the simulator)."""
        p = np.zeros(M.P_LEN)
        for k, v in self._p.items():
            p[k] = float(v)
        e = ctx.frame.ego_row
        ego = ctx.sim.params.ego
        p[M.P_DT] = ctx.frame_dt
        p[M.P_WHEELBASE] = float(ego.wheelbase)
        p[M.P_MAX_STEER] = math.radians(float(ego.max_steer))
        p[M.P_EGO_HL], p[M.P_EGO_HW] = 0.5 * float(ctx.frame.length[e]), 0.5 * float(ctx.frame.width[e])
        return p

    def plan(self, ctx: PlanContext) -> PlanOutput:
        search, rows = self.make_search(ctx)
        action = search.run()
        stats = search.stats()
        if ctx.budget is not None:
            stats.update(ctx.budget.stats())
        if ctx.want_prediction:
            pred_xy, log_calls = self._log_prediction(search, search.exo, ctx.fut_len)
        else:  # a driver: the rollout's fut_len predictor calls would be thrown away
            rows, pred_xy, log_calls = rows[:0], np.zeros((0, 1, ctx.fut_len, 2)), 0
        stats["log_calls"] = float(log_calls)
        stats["action"] = float(action)
        speed = float(search.root.ego[3])
        cmd = min(max(speed + M.ACTION_ACC[action] * self.acc / self.control_freq, 0.0), self.vel_max)
        calls = int(stats["tree_calls"] + stats["rollout_calls"]) + log_calls
        return PlanOutput(cmd_speed=cmd, pred_ids=ctx.frame.agent_id[rows].astype(np.int64), pred_xy=pred_xy,
                          pred_prob=np.ones((rows.size, 1)), predictor_calls=calls, predictor_s=search.exo.seconds,
                          stats=stats)

    def make_search(self, ctx: PlanContext) -> tuple[Search, np.ndarray]:
        """This step's search (not run yet) and the frame rows it plans with (exo by distance, then the ego)."""
        wf, e = ctx.frame, ctx.frame.ego_row
        rows = observed_rows(ctx)  # the observed set by distance, then the ego
        N = rows.size - 1
        exo_rows = rows[:N]
        obs = ctx.history.observation(wf.agent_id[rows], wf.object_type[rows], wf.length[rows], wf.width[rows], N,
                                      ctx.graph, ctx.frame_dt, ctx.fut_len, ctx.rng)
        otype = wf.object_type[exo_rows]
        is_ped = otype == ObjectType.PEDESTRIAN
        hx = 0.5 * wf.length[exo_rows] + self.exo_grow
        hy = 0.5 * wf.width[exo_rows] + self.exo_grow
        hx[is_ped], hy[is_ped] = np.maximum(hx[is_ped], self.ped_min_half), np.maximum(hy[is_ped], self.ped_min_half)
        n_path = int(ctx.sim.world.ii[I_PATH_LEN, EGO])
        speed = float(np.hypot(wf.vx[e], wf.vy[e]))
        root = Root(ego=np.array([wf.x[e], wf.y[e], wf.heading[e], speed]),
                    exo=np.ascontiguousarray(np.stack([wf.x[exo_rows], wf.y[exo_rows]], -1).reshape(N, 2)),
                    exo_h=np.ascontiguousarray(wf.heading[exo_rows], dtype=np.float64), hx=hx, hy=hy, is_ped=is_ped,
                    path=np.ascontiguousarray(ctx.sim.world.path_xy[EGO, :n_path]),
                    hist_xy=np.ascontiguousarray(obs.xy[0]), hist_valid=np.ascontiguousarray(obs.valid[0]),
                    hist_h=np.ascontiguousarray(obs.heading[0]), hist_v=np.ascontiguousarray(obs.velocity[0]),
                    params=self.model_params(ctx))
        exo = ExoPredictor(self.predictor, use_kernel=self.use_kernel, sample=self.search_cfg.exo_mode == "sample",
                           object_type=wf.object_type[rows], length=wf.length[rows], width=wf.width[rows],
                           graph=ctx.graph, frame_dt=ctx.frame_dt, fut_len=ctx.fut_len, rng=ctx.rng,
                           timeout_s=ctx.timeout_s, step=ctx.step, timeout_cost=ctx.timeout_cost)
        return Search(self.search_cfg, root, exo, ctx.rng, ctx.budget), rows

    def _log_prediction(self, search: Search, exo: ExoPredictor, steps: int) -> tuple[np.ndarray, int]:
        """[N + 1, 1, steps, 2] scenario 0 rolled forward from the root with the predictor (every row,
        the ego included, moves to its predicted point), and the number of calls it took."""
        t, r = search.tree, search.root
        R, T = search.N + 1, search.T
        if search.cfg.exo_step == "trajectory":
            xy, valid, h, v = (np.empty((1, R, T, 2)), np.empty((1, R, T), np.bool_), np.empty((1, R, T)),
                               np.empty((1, R, T, 2)))
            gather_history(np.zeros(1, np.int64), np.zeros(1, np.int64), 0, np.empty((1, 1, R, 2)),
                           np.empty((1, 1, R)), t.parent, t.depth, t.ego, t.exo, t.exo_h, r.hist_xy, r.hist_valid,
                           r.hist_h, r.hist_v, float(r.params[M.P_DT]), xy, valid, h, v)
            fut = exo(xy, valid, h, v, steps, None)[0]
            return fut[:, None, :steps], 1
        roll_xy, roll_h = np.empty((1, steps, R, 2)), np.empty((1, steps, R))
        prev = np.concatenate([r.exo, r.ego[None, :2]])
        prev_h = np.concatenate([r.exo_h, r.ego[2:3]])
        xy, valid = np.empty((1, R, T, 2)), np.empty((1, R, T), np.bool_)
        h, v = np.empty((1, R, T)), np.empty((1, R, T, 2))
        for j in range(steps):
            gather_history(np.zeros(1, np.int64), np.zeros(1, np.int64), j, roll_xy, roll_h, t.parent, t.depth, t.ego,
                           t.exo, t.exo_h, r.hist_xy, r.hist_valid, r.hist_h, r.hist_v, float(r.params[M.P_DT]), xy,
                           valid, h, v)
            nxt = np.ascontiguousarray(exo(xy, valid, h, v, 1, None)[:, :, 0])
            nh = np.empty((1, R))
            M.exo_headings(prev[None], prev_h[None], nxt, nh)
            roll_xy[0, j], roll_h[0, j] = nxt[0], nh[0]
            prev, prev_h = nxt[0], nh[0]
        return roll_xy[0].transpose(1, 0, 2)[:, None], steps
