"""``planner=despot``: DESPOT (Somani et al. 2013, Ye et al. 2017) as the release's Context-POMDP ran it.

`model` (ego step, collision, reward, default policy, in numba), `tree` (belief-node arrays with
parent pointers), `exo` (the predictor call, protocol or rollout kernel), `search` (trials, bounds,
WEU, backup, pruning), `planner` (`DespotPlanner`, the closed loop's interface).
"""

from wm_bench.closedloop.planning.despot.planner import DespotPlanner

__all__ = ["DespotPlanner"]
