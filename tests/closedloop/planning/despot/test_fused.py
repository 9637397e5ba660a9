"""The fused search (fused.py) is `Search` in one numba call: the same tree, bounds, clock and action,
node for node, wherever it applies; elsewhere it steps aside, or refuses with fused=on."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from wm_bench.closedloop.gamma_predictor import GammaPredictor
from wm_bench.closedloop.planning.budget import BudgetConfig, StepBudget, load_profile
from wm_bench.closedloop.planning.despot import DespotPlanner
from wm_bench.sim.simulator import Simulator

from tests.closedloop.planning.despot._scene import context, cv

# The logging preset's search (wm_bench/conf/logging/despot_gamma.yaml).
PRESET = {"num_scenarios": 5, "search_depth": 12, "max_trials": 20, "node_cap": 400, "rollout_exo": "hold_prediction"}


def _planner(fused: str, **kw) -> DespotPlanner:
    return DespotPlanner(GammaPredictor(frame_dt=0.3, substeps=1), **{**PRESET, **kw, "fused": fused})


def _busy_context(graph, sim_params, seed: int, planner):
    sim = Simulator(graph, sim_params, seed=seed, ego_policy="external")
    return context(sim, graph, planner, warm_steps=4)


def _search(planner, ctx, budget_cfg):
    budget = None if budget_cfg is None else StepBudget(budget_cfg, load_profile("paper", "gamma"))
    search, _ = planner.make_search(dataclasses.replace(ctx, rng=np.random.default_rng(7), budget=budget))
    return search, search.run(), budget


@pytest.mark.parametrize("budget_cfg, extra", [
    (BudgetConfig(kind="time", tick_rate=30.0), {}),                 # the preset: stops on max_trials or the clock
    (BudgetConfig(kind="time", tick_rate=30.0), {"max_trials": None, "node_cap": 160}),  # the node cap
    (BudgetConfig(kind="calls", calls=25), {"max_trials": None}),     # fixed prediction
    (None, {"max_trials": 6}),                                         # no budget at all
])
def test_fused_search_equals_the_python_search(four_way, sim_params, warm_sim, budget_cfg, extra) -> None:
    seen_stops = set()
    for seed in (1, 2, 3):
        py, fu = _planner("off", **extra), _planner("on", **extra)
        ctx = _busy_context(four_way, sim_params, seed, py)
        assert ctx.observed.sum() >= 3, "the scene should have agents to predict"
        s_py, a_py, b_py = _search(py, ctx, budget_cfg)
        s_fu, a_fu, b_fu = _search(fu, ctx, budget_cfg)
        assert not s_py.fused and s_fu.fused
        assert a_fu == a_py
        st_py, st_fu = s_py.stats(), s_fu.stats()
        assert st_fu == st_py
        seen_stops.add(s_py.stop)
        n = s_py.tree.n
        for name, arr in vars(s_py.tree).items():
            if isinstance(arr, np.ndarray):
                np.testing.assert_array_equal(getattr(s_fu.tree, name)[:n], arr[:n], err_msg=name)
        if budget_cfg is not None:
            assert (b_fu.calls, b_fu.rows, b_fu.sim_steps, b_fu.charged) == \
                (b_py.calls, b_py.rows, b_py.sim_steps, b_py.charged)
    assert st_py["expanded"] > 3
    if extra.get("node_cap"):
        assert "node_cap" in seen_stops


def test_fused_applies_only_where_it_is_the_same_search(four_way, sim_params, warm_sim) -> None:
    ctx = _busy_context(four_way, sim_params, 1, _planner("auto"))
    wall = BudgetConfig(kind="time", clock="wall")
    assert _search(_planner("auto"), ctx, BudgetConfig(kind="time"))[0].fused
    assert not _search(_planner("auto"), ctx, wall)[0].fused  # a wall clock: the Python search
    assert not _search(_planner("auto", rollout_exo="predictor"), ctx, None)[0].fused
    assert not _search(DespotPlanner(cv(), fused="auto", rollout_exo="hold_prediction"), ctx, None)[0].fused
    with pytest.raises(ValueError, match="fused=on"):
        _search(_planner("on"), ctx, wall)
    with pytest.raises(ValueError, match="fused"):
        _planner("sometimes")
