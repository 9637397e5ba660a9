"""DESPOT in the closed loop: it brakes for a stopped car, degrades to its default policy without
budget, is reproducible under the virtual clock, scales with the budget and stays within its node cap."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

from wm_bench.closedloop.planning.budget import BudgetConfig, StepBudget
from wm_bench.closedloop.planning.despot import DespotPlanner
from wm_bench.closedloop.planning.despot.search import STOP_REASONS
from wm_bench.closedloop.planning.despot.tree import Tree
from wm_bench.closedloop.episode import EpisodeConfig, run_world
from wm_bench.closedloop.planning.history import History
from wm_bench.closedloop.planning.base import PredictorFailure
from wm_bench.models.cv import ConstantVelocity
from wm_bench.models.knn import KNearestNeighbors, SocialKNN
from wm_bench.models.lstm import LSTMPredictor
from wm_bench.models.slstm import SocialFeaturesLSTM

from tests.closedloop._toy_predictors import NaNs
from tests.closedloop.planning.despot._scene import CAR_S, CV_PROFILE, context, cv, stopped_car_scene

TIMING = ("predictor_s", "planner_s")


def _episode(graph, planner, seconds: float, budget: BudgetConfig, car: bool = True):
    return run_world(stopped_car_scene(graph, car), History(20), graph, planner, EpisodeConfig(time_limit=seconds),
                     0.3, 30, np.random.default_rng(0), {"episode_id": "stopped_car", "scenario_id": "stopped_car"},
                     budget=_budget(budget))


def test_brakes_for_a_stopped_car_and_does_not_collide(straight, warm_sim) -> None:
    planner, budget = DespotPlanner(cv()), BudgetConfig(kind="calls", calls=150)
    log = _episode(straight, planner, 9.0, budget)
    free = _episode(straight, planner, 9.0, budget, car=False)
    st = log.steps.set_index("step")
    assert log.meta["end_reason"] == "time_limit"
    ego = log.frames[log.frames.is_ego].set_index("step")
    car = log.frames[~log.frames.is_ego].set_index("step")
    assert (car.x == CAR_S).all()  # it stood there the whole episode
    gap = (car.x - 0.5 * car.length) - (ego.x + 0.5 * ego.length)
    assert gap.min() > 0.5  # bumper to bumper
    assert st.ego_speed.iloc[-1] < 0.5 and (st.plan_action.dropna() == 2).any()
    assert free.steps.ego_speed.iloc[-10:].min() > 5.5  # alone, it drives at VEL_MAX
    # The logged prediction: every observed agent and the ego, 30 steps, scenario 0's rollout.
    pred = log.predictions[log.predictions.step == 0]
    assert set(pred.agent_id) == {int(ego.agent_id.iloc[0]), int(car.agent_id.iloc[0])}
    assert pred.groupby("agent_id").t.max().tolist() == [29, 29]
    assert (st.plan_log_calls.dropna() == 30).all()


def test_tiny_budget_falls_back_to_the_default_policy(straight, warm_sim) -> None:
    planner = DespotPlanner(cv())
    ctx = context(stopped_car_scene(straight), straight, planner, _budget(BudgetConfig(kind="calls", calls=1)))
    tiny = planner.plan(ctx)
    assert tiny.stats["default_policy"] == 1.0 and tiny.stats["trials"] == 0.0 and tiny.stats["expanded"] == 0.0
    assert tiny.stats["nodes"] == 1.0 and tiny.stats["budget_calls"] >= 1.0
    speed = float(np.hypot(ctx.frame.vx[0], ctx.frame.vy[0]))
    assert tiny.cmd_speed == pytest.approx(min(speed + 1.0, 6.0))  # the car is far: the rule accelerates
    enough = planner.plan(context(stopped_car_scene(straight), straight, planner,
                                  _budget(BudgetConfig(kind="calls", calls=300))))
    assert enough.stats["default_policy"] == 0.0 and enough.stats["trials"] > 5


def _budget(cfg: BudgetConfig) -> StepBudget:
    return StepBudget(cfg, CV_PROFILE)  # the paper's CV latency: 1 ms per call, 10 us per simulated step


def test_virtual_clock_runs_give_identical_logs(straight, warm_sim) -> None:
    budget = BudgetConfig(kind="time", tick_rate=90.0, clock="virtual")  # 0.1 s per step
    a, b = (_episode(straight, DespotPlanner(cv()), 3.0, budget) for _ in range(2))
    assert a.meta["n_steps"] == 11 and (a.steps.plan_trials.dropna() > 0).all()
    pd.testing.assert_frame_equal(a.frames, b.frames)
    pd.testing.assert_frame_equal(a.predictions, b.predictions)
    pd.testing.assert_frame_equal(a.steps.drop(columns=list(TIMING)), b.steps.drop(columns=list(TIMING)))


@pytest.mark.parametrize("kernel", ["on", "off"])
def test_doubling_the_budget_gives_more_trials(straight, warm_sim, kernel: str) -> None:
    planner = DespotPlanner(cv(), node_cap=50_000, kernel=kernel)
    trials = []
    for tick in (30.0, 15.0):  # 0.3 s and 0.6 s of virtual time
        out = planner.plan(context(stopped_car_scene(straight), straight, planner,
                                   _budget(BudgetConfig(kind="time", tick_rate=tick, clock="virtual"))))
        assert out.stats["time_charged"] >= 0.03 * 300.0 / tick
        trials.append(out.stats["trials"])
    assert trials[0] > 5 and trials[1] >= 1.6 * trials[0]


def test_kernel_and_protocol_build_the_same_tree(straight, warm_sim) -> None:
    outs = []
    for kernel in ("on", "off"):
        planner = DespotPlanner(cv(), kernel=kernel)
        outs.append(planner.plan(context(stopped_car_scene(straight), straight, planner,
                                         _budget(BudgetConfig(kind="calls", calls=200)))))
    assert outs[0].stats == outs[1].stats and outs[0].cmd_speed == outs[1].cmd_speed
    np.testing.assert_array_equal(outs[0].pred_xy, outs[1].pred_xy)


def _fitted_sknn() -> SocialKNN:
    """S-KNN fitted on straight tracks at assorted speeds, each with two neighbours beside it."""
    rng = np.random.default_rng(1)
    speed = rng.uniform(0.0, 1.5, (300, 1, 1))
    hist = np.cumsum(speed * [1.0, 0.0] + rng.normal(0.0, 0.02, (300, 50, 2)), axis=1)
    nb = hist[:, None, :20] + rng.uniform(-8, 8, (300, 2, 1, 2))
    return SocialKNN(0.3).fit(hist[:, :20], np.ones((300, 20), bool), hist[:, 20:], nb, np.ones((300, 2, 20), bool))


@pytest.mark.parametrize("make", [lambda: LSTMPredictor(0.3), lambda: SocialFeaturesLSTM(0.3), _fitted_sknn],
                         ids=["lstm", "slstm_features", "sknn"])
def test_top_mode_rows_and_protocol_build_the_same_tree(straight, warm_sim, make) -> None:
    # The fast path (predict_top_rows) draws and returns what predict_steps / predict does.
    outs = []
    for kernel in ("on", "off"):
        torch.manual_seed(0)
        planner = DespotPlanner(make(), kernel=kernel)
        assert planner.use_kernel == (kernel == "on")
        outs.append(planner.plan(context(stopped_car_scene(straight), straight, planner,
                                         _budget(BudgetConfig(kind="calls", calls=40)))))
    timing = ("exo_s",)
    a, b = ({k: v for k, v in o.stats.items() if k not in timing} for o in outs)
    assert a == b and a["tree_calls"] + a["rollout_calls"] >= 30 and outs[0].cmd_speed == outs[1].cmd_speed
    assert outs[0].pred_xy.tobytes() == outs[1].pred_xy.tobytes()


def test_distinct_rows_and_protocol_build_the_same_tree(straight, warm_sim) -> None:
    # KNN (rows_independent): each distinct row history predicted once per step, the ego's row skipped.
    rng = np.random.default_rng(0)
    speed = rng.uniform(0.0, 1.5, (400, 1, 1)) * (rng.random((400, 1, 1)) < 0.7)  # some stand still
    hist = np.cumsum(speed * [1.0, 0.0] + rng.normal(0.0, 0.02, (400, 50, 2)) * (speed > 0), axis=1)
    knn = KNearestNeighbors(0.3).fit(hist[:, :20], np.ones((400, 20), bool), hist[:, 20:])
    outs, asked = [], []
    for kernel in ("on", "off"):
        planner = DespotPlanner(knn, kernel=kernel)
        ctx = context(stopped_car_scene(straight), straight, planner, _budget(BudgetConfig(kind="calls", calls=300)))
        search, _ = planner.make_search(ctx)
        assert (search.exo.memo is not None) == (kernel == "on")
        outs.append(planner.plan(ctx))
        asked.append(outs[-1].stats["tree_calls"] + outs[-1].stats["rollout_calls"])
    a, b = outs[0].stats, outs[1].stats
    assert a == b, {k: (a[k], b.get(k)) for k in a if a[k] != b.get(k)}
    assert a["trials"] >= 3 and asked[0] >= 200 and outs[0].cmd_speed == outs[1].cmd_speed
    assert outs[0].pred_xy.tobytes() == outs[1].pred_xy.tobytes()
    exo = planner.make_search(ctx)[0].exo  # kernel=off: the protocol; now the same model's distinct rows
    fast = type(exo)(knn, use_kernel=True, sample=False, object_type=exo.object_type, length=exo.length,
                     width=exo.width, graph=exo.graph, frame_dt=0.3, fut_len=30, rng=exo.rng, timeout_s=None, step=0)
    hist = search.root
    xy, valid = np.repeat(hist.hist_xy[None], 3, 0), np.repeat(hist.hist_valid[None], 3, 0)
    h, v = np.repeat(hist.hist_h[None], 3, 0), np.repeat(hist.hist_v[None], 3, 0)
    assert fast(xy, valid, h, v, 4, None).tobytes() == exo(xy, valid, h, v, 4, None).tobytes()
    skip = fast(xy, valid, h, v, 4, None, need_ego=False)
    assert not skip[:, -1].any() and skip[:, :-1].tobytes() == exo(xy, valid, h, v, 4, None)[:, :-1].tobytes()
    ego = fast(xy[:, -1:], valid[:, -1:], h[:, -1:], v[:, -1:], 1, None, need_ego=False)  # nobody observed
    assert ego.shape == (3, 1, 1, 2) and not ego.any()


def test_node_cap_bounds_the_tree(straight, warm_sim) -> None:
    small = DespotPlanner(cv(), node_cap=150)
    out = small.plan(context(stopped_car_scene(straight), straight, small))  # no budget: the cap stops it
    assert 100 < out.stats["nodes"] <= 150 and STOP_REASONS[int(out.stats["stop"])] == "node_cap"
    assert out.stats["tree_bytes"] == Tree(150, 5, 1).nbytes
    big = DespotPlanner(cv(), node_cap=600)
    assert big.plan(context(stopped_car_scene(straight), straight, big)).stats["nodes"] > 450


def test_max_trials_bounds_the_search(straight, warm_sim) -> None:
    capped = DespotPlanner(cv(), max_trials=20)  # the release's gamma_1threads trees: ~20 trials
    out = capped.plan(context(stopped_car_scene(straight), straight, capped))
    assert out.stats["trials"] == 20 and out.stats["nodes"] < 4000
    assert STOP_REASONS[int(out.stats["stop"])] == "max_trials"
    free = DespotPlanner(cv())  # no cap: the node cap stops it (694 trials measured)
    assert free.plan(context(stopped_car_scene(straight), straight, free)).stats["trials"] > 100
    with pytest.raises(ValueError, match="max_trials"):
        DespotPlanner(cv(), max_trials=0)


def test_options_trajectory_hold_and_sample(straight, warm_sim) -> None:
    budget = BudgetConfig(kind="calls", calls=100)
    traj = DespotPlanner(cv(), exo_step="trajectory", node_cap=300)
    out = traj.plan(context(stopped_car_scene(straight), straight, traj))
    assert out.stats["tree_calls"] == 1 and out.stats["rollout_calls"] == 0 and out.stats["nodes"] > 100
    hold = DespotPlanner(cv(), rollout_exo="hold_prediction")
    out = hold.plan(context(stopped_car_scene(straight), straight, hold, _budget(budget)))
    # One call for the root's rollouts (its prediction over search_depth steps), one per expansion after.
    assert out.stats["rollout_calls"] == 1 and out.stats["tree_calls"] == out.stats["expanded"] == 100 - 1
    assert STOP_REASONS[int(out.stats["stop"])] == "budget"
    two = ConstantVelocity(frame_dt=0.3, obs_len=20, fut_len=30, num_modes=2, windows=[20, 3])
    sample = DespotPlanner(two, exo_mode="sample")
    assert not sample.use_kernel
    out = sample.plan(context(stopped_car_scene(straight), straight, sample, _budget(budget)))
    assert np.isfinite(out.cmd_speed) and out.stats["trials"] > 0
    with pytest.raises(ValueError):
        DespotPlanner(cv(), exo_mode="best")


def test_a_nan_predictor_fails_the_step(straight, warm_sim) -> None:
    planner = DespotPlanner(NaNs(frame_dt=0.3), kernel="off")
    with pytest.raises(PredictorFailure) as err:
        planner.plan(context(stopped_car_scene(straight), straight, planner, _budget(BudgetConfig(kind="calls"))))
    assert err.value.reason == "predictor_nan"


def test_the_virtual_timeout_reaches_the_search_calls(straight, warm_sim) -> None:
    # Inside DESPOT the predictor is called per node; on the virtual clock those calls fail by what
    # the profile charges (here 1 s per row over a 0.5 s bound), not by the machine's seconds.
    import dataclasses

    from wm_bench.closedloop.planning.base import PredictorFailure

    planner = DespotPlanner(cv(), kernel="off", node_cap=50)
    ctx = context(stopped_car_scene(straight), straight, planner)
    with pytest.raises(PredictorFailure, match="virtual clock") as err:
        planner.plan(dataclasses.replace(ctx, timeout_s=0.5, timeout_cost=lambda rows: 1.0 * rows))
    assert err.value.reason == "predictor_timeout"
    planner = DespotPlanner(cv(), kernel="off", node_cap=50)  # charged nothing: a wall bound of 0 s would fail
    out = planner.plan(dataclasses.replace(ctx, timeout_s=0.0, timeout_cost=lambda rows: 0.0))
    assert out.stats["expanded"] > 0
