"""A planner-driven logging policy (logging=despot_gamma): generated data that planner=logging replays exactly."""

from __future__ import annotations


import numpy as np
import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from wm_bench.closedloop.episode import EpisodeConfig, run_episode
from wm_bench.closedloop.collection.generate import GenerateConfig, generate
from wm_bench.closedloop.collection.store_config import store_driver
from wm_bench.closedloop.planning.registry import build_planner
from wm_bench.data.store import ScenarioStore
from wm_bench.conf import CONF_DIR

CONF = CONF_DIR


@pytest.fixture(scope="module")
def despot_store(tmp_path_factory, warm_sim) -> ScenarioStore:
    """One 18 s episode on the 4-way, the ego driven by DESPOT with GAMMA as its model (a small budget)."""
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF)):
        cfg = compose("generate", overrides=["data=tiny", "logging=despot_gamma", "data.num_episodes=1",
                                             "data.episodes_per_shard=1", "data.episode_s=18.0",
                                             "data.maps=[builtin_4way]", "data.ego_planner.planner.node_cap=20",
                                             "data.ego_planner.budget.kind=calls", "+data.ego_planner.budget.calls=4"])
    root = tmp_path_factory.mktemp("despot_gamma") / "store"
    generate(GenerateConfig.from_dict(OmegaConf.to_container(cfg.data, resolve=True)), root, progress=False)
    return ScenarioStore(root)


def test_logging_replays_a_planner_driven_store(despot_store, sim_params) -> None:
    ids = despot_store.scenario_ids()
    assert ids and despot_store.load(ids[0]).logging_policy == "despot_gamma"
    driver = store_driver(despot_store)
    assert driver["planner"]["name"] == "despot" and driver["model"]["name"] == "gamma"
    for sid in ids[:2]:
        s, st = despot_store.load(sid), despot_store.sim_state(sid)
        planner = build_planner({"name": "logging", "observe_radius": 50.0, "observe_max": 20}, None, driver)
        assert planner.ego_policy == "external"
        log = run_episode(s, st, despot_store.map(s.map_id), sim_params, planner,
                          EpisodeConfig(time_limit=s.fut_len * s.frame_dt, end_on_collision=False))
        fr = log.frames.set_index(["step", "agent_id"]).sort_index()
        tid = np.array([int(t) for t in s.track_ids])
        worst = 0.0
        for k in range(1, s.fut_len + 1):
            f = s.obs_len - 1 + k
            a = np.flatnonzero(s.valid[:, f])
            got = fr.loc[[(k, int(i)) for i in tid[a]], ["x", "y"]].to_numpy()
            worst = max(worst, float(np.abs(got - np.stack([s.x[a, f], s.y[a, f]], -1)).max()))
        assert worst <= 1e-6, (sid, worst)
        assert np.isfinite(log.steps["cmd_speed"].iloc[:-1]).all()  # the driver commanded every step


def test_without_the_driver_the_replay_diverges(despot_store, sim_params) -> None:
    """The GAMMA logging policy in the seat of a DESPOT-collected scenario drives otherwise."""
    sid = despot_store.scenario_ids()[0]
    s, st = despot_store.load(sid), despot_store.sim_state(sid)
    planner = build_planner({"name": "logging"}, None, None)
    log = run_episode(s, st, despot_store.map(s.map_id), sim_params, planner,
                      EpisodeConfig(time_limit=s.fut_len * s.frame_dt, end_on_collision=False))
    ego = log.frames[log.frames.is_ego].sort_values("step")
    n = min(len(ego) - 1, s.fut_len)
    assert np.abs(ego.x.to_numpy()[1:n + 1] - s.x[0, s.obs_len:s.obs_len + n]).max() > 1e-3
