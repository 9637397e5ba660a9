"""The closed-loop episode: exact replay under the logging policy, RVO determinism, failures, a scripted yield."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from wm_bench.sim.observe import observed_ranked
from wm_bench.closedloop.episode import EpisodeConfig, run_episode, run_world
from wm_bench.closedloop.planning.history import History
from wm_bench.closedloop.planning.logging import LoggingPlanner
from wm_bench.closedloop.planning.rvo import RVOPlanner
from wm_bench.sim.simulator import Simulator
from wm_bench.models.cv import ConstantVelocity

from tests.closedloop._toy_predictors import NaNs

TIMING = ("predictor_s", "planner_s")


def _cv() -> ConstantVelocity:
    return ConstantVelocity(frame_dt=0.3, obs_len=20, fut_len=30, num_modes=1, windows=[20])


def _scenarios(store, n: int = 3) -> list[str]:
    ids = store.scenario_ids()
    assert len(ids) >= n
    return ids[:n]


def test_observed_ranked_nearest_within_radius() -> None:
    x = np.array([0.0, 5.0, -3.0, 60.0, 4.0])
    y = np.zeros(5)
    seen, rank = observed_ranked(x, y, 0, radius=50.0, max_agents=2)
    assert seen.tolist() == [False, False, True, False, True]
    assert rank.tolist() == [-1, -1, 0, -1, 1]


def test_logging_policy_replays_the_logged_future(cl_store, sim_params) -> None:
    """Resumed from the stored state, the data-collection policy reproduces every logged track."""
    for sid in _scenarios(cl_store):
        s, st = cl_store.load(sid), cl_store.sim_state(sid)
        log = run_episode(s, st, cl_store.map(s.map_id), sim_params, LoggingPlanner(_cv()),
                          EpisodeConfig(time_limit=s.fut_len * s.frame_dt, end_on_collision=False))
        assert log.meta["n_steps"] == s.fut_len + 1
        fr = log.frames.set_index(["step", "agent_id"]).sort_index()
        ids = np.array([int(t) for t in s.track_ids])
        worst, pairs = 0.0, 0
        for k in range(s.fut_len + 1):
            f = s.obs_len - 1 + k
            a = np.flatnonzero(s.valid[:, f])
            got = fr.loc[[(k, int(i)) for i in ids[a]], ["x", "y"]].to_numpy()
            worst = max(worst, float(np.abs(got - np.stack([s.x[a, f], s.y[a, f]], -1)).max()))
            pairs += a.size
        assert pairs > 100 and worst <= 1e-6, (sid, worst)
        assert len(log.predictions) > 0  # the passive predictor was asked every step


def test_rvo_same_seed_same_log(cl_store, sim_params) -> None:
    sid = _scenarios(cl_store, 1)[0]
    s, st = cl_store.load(sid), cl_store.sim_state(sid)
    logs = [run_episode(s, st, cl_store.map(s.map_id), sim_params, RVOPlanner(_cv()), EpisodeConfig(time_limit=9.0),
                        seed=3) for _ in range(2)]
    assert logs[0].meta["n_steps"] > 5
    pd.testing.assert_frame_equal(logs[0].frames, logs[1].frames)
    pd.testing.assert_frame_equal(logs[0].predictions, logs[1].predictions)
    a, b = (lg.steps.drop(columns=list(TIMING)) for lg in logs)
    pd.testing.assert_frame_equal(a, b)
    assert np.isfinite(logs[0].steps["cmd_speed"].iloc[:-1]).all()
    assert (logs[0].steps["cmd_speed"].iloc[:-1] <= 6.0).all()


def test_rvo_drives_differently_from_the_logging_policy(cl_store, sim_params) -> None:
    sid = _scenarios(cl_store, 1)[0]
    s, st = cl_store.load(sid), cl_store.sim_state(sid)
    cfg = EpisodeConfig(time_limit=9.0, end_on_collision=False)
    rvo = run_episode(s, st, cl_store.map(s.map_id), sim_params, RVOPlanner(_cv()), cfg)
    log = run_episode(s, st, cl_store.map(s.map_id), sim_params, LoggingPlanner(None), cfg)
    n = min(len(rvo.steps), len(log.steps))
    assert not np.allclose(rvo.steps["ego_x"][:n], log.steps["ego_x"][:n])
    assert len(log.predictions) == 0


def test_nan_prediction_fails_the_episode_with_its_reason(cl_store, sim_params) -> None:
    sid = _scenarios(cl_store, 1)[0]
    s, st = cl_store.load(sid), cl_store.sim_state(sid)
    log = run_episode(s, st, cl_store.map(s.map_id), sim_params, RVOPlanner(NaNs(frame_dt=0.3)),
                      EpisodeConfig(time_limit=9.0))
    assert log.meta["end_reason"] == "predictor_nan" and log.meta["failed"]
    assert log.meta["n_steps"] == 2 and "step 1" in log.meta["error"]


def _crossing_scene(four_way, ego_speed: float = 5.0, pedestrian: bool = True) -> Simulator:
    """The ego on arm 0 (y = 1.8, heading -x) toward the crossing at x = 13.5, a pedestrian walking
    across it (walk line 1, +y, 1 m/s) so that, at constant speeds, both reach the ego's lane together."""
    from wm_bench.sim.scene import place_agent, place_ego

    from wm_bench.sim.params import load_sim_params

    params = load_sim_params({"num_cars": 0, "num_bikes": 0, "num_peds": 1})  # nothing spawns beside it
    sim = Simulator.empty(four_way, params, seed=0, ego_policy="external")
    place_ego(sim, "arm0_in_1", 60.0, ego_speed)
    if pedestrian:
        place_agent(sim, "pedestrian", 1, 5, speed=1.0, pref_speed=1.0, direction=1)
    return sim


def test_rvo_ego_yields_to_a_crossing_pedestrian(four_way, warm_sim) -> None:
    from wm_bench.metrics.driving import driving_metrics, ego_box_hits

    def run(pedestrian: bool):
        return run_world(_crossing_scene(four_way, pedestrian=pedestrian), History(20), four_way, RVOPlanner(_cv()),
                         EpisodeConfig(time_limit=15.0), 0.3, 30, np.random.default_rng(0),
                         {"episode_id": "crossing", "scenario_id": "crossing"})

    log, free = run(True), run(False)
    st, fr = log.steps, log.frames
    assert log.meta["end_reason"] != "collision"
    ped = fr[~fr.is_ego].set_index("step")
    ego = fr[fr.is_ego].set_index("step")
    # While the pedestrian is on the ego's lane (|y - 1.8| < 2.5 m) in front of it, the ego slows down
    # (the release's attention radius, 8 m ahead for a car, makes it brake late); alone it keeps ~6 m/s.
    on_lane = (ped.y - 1.8).abs() < 2.5
    ahead = ped.x < ego.x
    conflict = on_lane & ahead
    assert conflict.any()
    during = conflict[conflict].index
    assert st.set_index("step").ego_speed[during].min() < 4.0
    assert free.meta["end_reason"] == "time_limit"
    assert free.steps.set_index("step").ego_speed[during].min() > 5.5
    # Near misses: recount from the geometry (ego box grown by 1 m against the full pedestrian box).
    steps = sorted(set(ped.index) & set(ego.index))
    expected = sum(bool(ego_box_hits(np.array([ego.x[k], ego.y[k]]), ego.heading[k], ego.length[k], ego.width[k],
                                     np.array([[ped.x[k], ped.y[k]]]), np.array([ped.heading[k]]),
                                     np.array([ped.length[k]]), np.array([ped.width[k]]), 1.0)[0]) for k in steps)
    m = driving_metrics(log)
    assert m["near_miss_rate"] == pytest.approx(expected / len(st))


class _StandStill:
    """Predicts that every agent stays where it is."""

    name, frame_dt, obs_len, fut_len, num_modes = "stand_still", 0.3, 20, 30, 1

    def predict(self, obs):
        from wm_bench.models.protocol import Prediction

        S, N, T = obs.shape
        last = np.repeat(obs.xy[:, :, -1:, :], 30, axis=2)
        return Prediction(last[:, :, None], np.ones((S, N, 1)))


def test_the_prediction_reaches_the_rvo_ego(four_way, warm_sim) -> None:
    """The ego's ORCA constraints use the predicted velocities: another predictor, another drive
    (the crossing pedestrian predicted walking, or predicted standing still)."""
    logs = [run_world(_crossing_scene(four_way), History(20), four_way, RVOPlanner(p), EpisodeConfig(time_limit=9.0),
                      0.3, 30, np.random.default_rng(0), {"episode_id": "x", "scenario_id": "x"})
            for p in (_cv(), _StandStill())]
    n = min(len(lg.steps) for lg in logs)
    speed = [lg.steps["ego_speed"][:n].to_numpy() for lg in logs]
    assert np.abs(speed[0] - speed[1]).max() > 0.05  # 0.12 m/s here; exactly 0 with preferred velocities only
