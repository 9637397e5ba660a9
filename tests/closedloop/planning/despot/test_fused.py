"""The fused searches (fused.py: GAMMA with hold_prediction, CV / CA with the release's rollouts) are
`Search` in one numba call: the same tree, bounds, clock and action, node for node, wherever they
apply; elsewhere they step aside, or refuse with fused=on."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from wm_bench.closedloop.gamma_predictor import GammaPredictor
from wm_bench.closedloop.planning.budget import BudgetConfig, StepBudget, load_profile
from wm_bench.closedloop.planning.despot import DespotPlanner
from wm_bench.closedloop.planning.base import PredictorFailure
from wm_bench.models.ca import ConstantAcceleration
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


def _analytic(name: str):
    if name == "cv":
        return cv()
    return ConstantAcceleration(0.3, ca_release_quirk=name == "ca_release")


@pytest.mark.parametrize("model", ["cv", "ca", "ca_release"])
@pytest.mark.parametrize("budget_cfg, extra", [
    (BudgetConfig(kind="time", tick_rate=3.0), {"node_cap": 600}),   # fixed planning: the clock or the cap
    (BudgetConfig(kind="calls", calls=120), {}),                      # fixed prediction
    (None, {"max_trials": 8}),                                         # no budget at all
])
def test_kernel_fused_search_equals_the_python_search(four_way, sim_params, warm_sim, model, budget_cfg,
                                                      extra) -> None:
    # The closed loop's DESPOT with CV / CA: the release's rollouts, one kernel call per rollout step.
    seen_stops, expanded = set(), 0
    for seed in (1, 2):
        py = DespotPlanner(_analytic(model), fused="off", **extra)
        fu = DespotPlanner(_analytic(model), fused="on", **extra)
        ctx = _busy_context(four_way, sim_params, seed, py)
        assert ctx.observed.sum() >= 3, "the scene should have agents to predict"
        budget = lambda: None if budget_cfg is None else StepBudget(budget_cfg, load_profile("paper", "cv"))  # noqa: E731
        s_py, s_fu = (p.make_search(dataclasses.replace(ctx, rng=np.random.default_rng(7), budget=budget()))[0]
                      for p in (py, fu))
        a_py, a_fu = s_py.run(), s_fu.run()
        assert not s_py.fused and s_fu.fused
        assert a_fu == a_py and s_fu.stats() == s_py.stats()
        n = s_py.tree.n
        for name, arr in vars(s_py.tree).items():
            if isinstance(arr, np.ndarray):
                np.testing.assert_array_equal(getattr(s_fu.tree, name)[:n], arr[:n], err_msg=name)
        if budget_cfg is not None:
            b_py, b_fu = s_py.budget, s_fu.budget
            assert (b_fu.calls, b_fu.rows, b_fu.sim_steps, b_fu.charged) == \
                (b_py.calls, b_py.rows, b_py.sim_steps, b_py.charged)
        seen_stops.add(s_py.stop)
        expanded += s_py.stats()["expanded"]
        assert s_py.stats()["rollout_calls"] > s_py.stats()["tree_calls"]  # the release's rollouts ran
    assert expanded >= 6
    if extra.get("node_cap") and model == "cv":  # CA closes the root's gap in a few trials here
        assert seen_stops & {"node_cap", "budget"}


def test_a_non_finite_kernel_prediction_fails_the_fused_step(four_way, sim_params, warm_sim) -> None:
    planner = DespotPlanner(cv(), fused="on", max_trials=4)
    ctx = _busy_context(four_way, sim_params, 1, planner)
    search, _ = planner.make_search(dataclasses.replace(ctx, rng=np.random.default_rng(7)))
    search.root.hist_xy[0, -1] = np.nan
    with pytest.raises(PredictorFailure, match="non-finite"):
        search.run()


def test_fused_applies_only_where_it_is_the_same_search(four_way, sim_params, warm_sim) -> None:
    ctx = _busy_context(four_way, sim_params, 1, _planner("auto"))
    wall = BudgetConfig(kind="time", clock="wall")
    assert _search(_planner("auto"), ctx, BudgetConfig(kind="time"))[0].fused
    assert not _search(_planner("auto"), ctx, wall)[0].fused  # a wall clock: the Python search
    assert not _search(_planner("auto", rollout_exo="predictor"), ctx, None)[0].fused
    assert not _search(DespotPlanner(cv(), fused="auto", rollout_exo="hold_prediction"), ctx, None)[0].fused
    assert _search(DespotPlanner(cv(), fused="auto"), ctx, None)[0].fused  # CV's kernel, the release's rollouts
    assert not _search(DespotPlanner(cv(), fused="auto", kernel="off"), ctx, None)[0].fused
    assert not _search(DespotPlanner(cv(), fused="auto"), ctx, wall)[0].fused
    with pytest.raises(ValueError, match="fused=on"):
        _search(_planner("on"), ctx, wall)
    with pytest.raises(ValueError, match="fused"):
        _planner("sometimes")
