# @package _global_
# No compute budget: a planner does what it does (RVO: one predictor call per step, synchronous).
budget:
  kind: none
  clock: ${clock}
