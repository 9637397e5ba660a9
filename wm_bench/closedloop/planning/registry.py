"""The planners of the closed loop by name: ``planner=logging | rvo | despot``."""

from __future__ import annotations

from typing import Any

PLANNERS = ("logging", "rvo", "despot")


def build_planner(planner_cfg: dict[str, Any], predictor: Any, driver: dict[str, Any] | None = None) -> Any:
    """The planner of a config; `driver`: the store's planner-driven logging policy (planner=logging)."""
    from wm_bench.closedloop.planning.logging import LoggingPlanner
    from wm_bench.closedloop.planning.rvo import RVOPlanner

    kind = planner_cfg["name"]
    kwargs = {k: v for k, v in planner_cfg.items() if k != "name"}
    if kind == "logging":
        return LoggingPlanner(predictor, driver=driver, build_planner=build_planner, **kwargs)
    if kind == "rvo":
        return RVOPlanner(predictor, **kwargs)
    if kind == "despot":
        from wm_bench.closedloop.planning.despot import DespotPlanner  # numba kernels: compiled only when used

        return DespotPlanner(predictor, **kwargs)
    raise ValueError(f"planner={kind!r}: expected logging | rvo | despot")
