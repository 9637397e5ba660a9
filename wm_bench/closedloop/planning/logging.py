"""``planner=logging``: the ego drives by the policy that collected the data.

Resumed from a scenario's stored simulator state, the world then replays the scenario's logged
future exactly, so any gap between a run's dynamic and static metrics is the ego planner's doing,
not the replay's. The policy is the store's: the ego as a GAMMA agent (the default logging
policy; it lives in the simulator), or a planner-driven logging policy (``logging=despot_gamma``:
`driver.PlannerDriver`), rebuilt here from the store's generation config and re-run with the seed
and frame index its states carry. With a predictor it is asked every step, exactly as by the RVO
planner, and its predictions are logged for the dynamic metrics; they never reach the ego or the world.
"""

from __future__ import annotations

import json
import math
from typing import Any, Mapping

import numpy as np

from wm_bench.closedloop.planning.driver import PlannerDriver
from wm_bench.closedloop.planning.base import PlanContext, PlanOutput, observed_rows, output_of, predict_rows


class LoggingPlanner:
    """The data-collection policy in the ego's seat, with an optional passive predictor."""

    name = "logging"

    def __init__(self, predictor: Any | None = None, observe_radius: float = 50.0, observe_max: int = 20,
                 driver: Mapping[str, Any] | None = None, build_planner: Any = None) -> None:
        self.predictor = predictor
        self.observe_radius, self.observe_max = float(observe_radius), int(observe_max)
        self.driver_cfg = dict(driver) if driver else None
        if self.driver_cfg and build_planner is None:
            raise ValueError("a planner-driven logging policy needs the planner registry's build_planner")
        self._build_planner = build_planner
        # gamma: the simulator drives the ego itself; external: the driver's planner commands it.
        self.ego_policy = "external" if self.driver_cfg else "gamma"
        self._driver: Any = None
        self._driver_key: tuple = ()
        self._frame0 = 0

    def reset(self, scenario: Any, state: Any) -> None:
        """Before an episode: the driver of this scenario (its seed and frame come with the state)."""
        if not self.driver_cfg:
            return
        info = json.loads(state.extra).get("info", {})
        if "driver_seed" not in info:
            raise ValueError(f"scenario {scenario.scenario_id!r}: its state has no driver seed; the store was "
                             "not collected with a planner-driven logging policy")
        key = (float(scenario.frame_dt), int(scenario.obs_len), int(scenario.fut_len))
        if self._driver is None or self._driver_key != key:  # the planner and its predictor, once per store
            self._driver = PlannerDriver(self.driver_cfg, None, *key, 0, self.observe_radius, self.observe_max,
                                         self._build_planner)
            self._driver_key = key
        self._driver.seed = int(info["driver_seed"])
        self._frame0 = int(info["episode_frame"])

    def plan(self, ctx: PlanContext) -> PlanOutput:
        cmd = math.nan
        if self._driver is not None:
            cmd = self._driver.plan(ctx, self._frame0 + ctx.step).cmd_speed
        if self.predictor is None:
            return PlanOutput(cmd_speed=cmd, pred_ids=np.zeros(0, np.int64),
                              pred_xy=np.zeros((0, 1, ctx.fut_len, 2)), pred_prob=np.zeros((0, 1)))
        rows = observed_rows(ctx)
        pred, seconds = predict_rows(self.predictor, ctx, rows)
        return output_of(rows, ctx, pred, seconds, cmd)
