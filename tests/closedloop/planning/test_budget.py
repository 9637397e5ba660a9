"""Budgets and clocks of a planning step, and RVO's command applied after the charged latency."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from wm_bench.closedloop.planning.budget import BudgetConfig, LatencyProfile, StepBudget, load_profile
from wm_bench.closedloop.episode import EpisodeConfig, run_episode
from wm_bench.closedloop.planning.rvo import RVOPlanner
from wm_bench.errors import DataError
from wm_bench.models.cv import ConstantVelocity

PROFILE = LatencyProfile("toy", a=0.002, b=0.001, sim_step_s=1e-4, source="test")


def test_fixed_planning_seconds_follow_the_tick_rate() -> None:
    assert [BudgetConfig(kind="time", tick_rate=r).seconds for r in (30, 3, 1)] == pytest.approx([0.3, 3.0, 9.0])


def test_virtual_clock_charges_the_profile_and_never_the_timer() -> None:
    b = StepBudget(BudgetConfig(kind="time", tick_rate=30, clock="virtual"), PROFILE)
    b.charge_predictor(rows=21)          # 0.002 + 0.021
    b.charge_sim(steps=100)              # 0.01
    assert b.elapsed == pytest.approx(0.033) and not b.exhausted()
    for _ in range(12):
        b.charge_predictor(rows=21)
    assert b.exhausted() and b.stats()["budget_calls"] == 13
    b.start()
    assert b.elapsed == 0.0 and b.calls == 0


def test_calls_budget_counts_calls_whatever_they_cost() -> None:
    b = StepBudget(BudgetConfig(kind="calls", calls=3), LatencyProfile("slow", 10.0, 0.0, 0.0, "test"))
    b.charge_predictor(5, calls=2)
    assert not b.exhausted()
    b.charge_predictor(5)
    assert b.exhausted()


def test_paper_profile_and_measured_profile_errors(tmp_path) -> None:
    assert load_profile("paper", "knn").a == pytest.approx(0.224)
    assert load_profile("paper", "lstm").predictor_cost(21) == pytest.approx(0.010)
    with pytest.raises(DataError, match="no paper latency"):
        load_profile("paper", "mystery")
    with pytest.raises(DataError, match="closedloop.json"):
        load_profile("measured", "cv", tmp_path)
    (tmp_path / "closedloop.json").write_text(json.dumps({"sim_step_s": 2e-5}))
    (tmp_path / "cv.json").write_text(json.dumps({"fit": {"a_ms": 0.02, "b_ms_per_row": 0.001}}))
    p = load_profile("measured", "cv", tmp_path)
    assert p.predictor_cost(10) == pytest.approx(3e-5) and p.sim_step_s == 2e-5


def test_rvo_applies_its_command_after_the_charged_latency(cl_store, sim_params) -> None:
    sid = cl_store.scenario_ids()[0]
    s, st = cl_store.load(sid), cl_store.sim_state(sid)
    cv = ConstantVelocity(frame_dt=0.3, obs_len=20, fut_len=30, num_modes=1, windows=[20])
    slow = LatencyProfile("slow", 0.2, 0.0, 0.0, "test")  # 0.2 s: the command lands 6 of 9 steps late
    cfg = EpisodeConfig(time_limit=6.0, end_on_collision=False)

    def run(late: bool):
        budget = StepBudget(BudgetConfig(kind="time"), slow)
        return run_episode(s, st, cl_store.map(s.map_id), sim_params, RVOPlanner(cv, apply_after_latency=late), cfg,
                           budget=budget)

    sync, a, b = run(False), run(True), run(True)
    pd.testing.assert_frame_equal(a.frames, b.frames)  # virtual clock: reproducible
    assert sync.steps["plan_time_charged"].iloc[:-1].to_numpy() == pytest.approx(0.2)
    n = min(len(sync.steps), len(a.steps))
    assert not np.allclose(sync.steps["ego_x"][:n], a.steps["ego_x"][:n])
