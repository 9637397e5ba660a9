"""Ego planners of the closed loop: `logging` (the data-collection policy) and `rvo` (protocol 3)."""

from wm_bench.closedloop.planning.base import PlanContext, PlanOutput, Planner, PredictorFailure

__all__ = ["PlanContext", "PlanOutput", "Planner", "PredictorFailure"]
