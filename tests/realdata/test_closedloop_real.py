"""The closed loop on real inputs: scenarios simulated on a SUMMIT network, and the Argoverse 2 sample
(imported, no simulator state: the world is initialised from its observed tracks)."""

from __future__ import annotations

import numpy as np
from omegaconf import OmegaConf

from wm_bench.closedloop.episode import EpisodeConfig, run_episode
from wm_bench.sim.from_tracks import state_from_tracks
from wm_bench.closedloop.collection.generate import GenerateConfig, generate
from wm_bench.conf import CONF_DIR
from wm_bench.sim.params import load_sim_params
from wm_bench.closedloop.planning.logging import LoggingPlanner
from wm_bench.closedloop.planning.rvo import RVOPlanner
from wm_bench.sim.simulator import Simulator
from wm_bench.data.importers import read_av2_map, read_av2_scenario
from wm_bench.data.store import ScenarioStore
from wm_bench.metrics.driving import driving_metrics
from wm_bench.metrics.dynamic import dynamic_metrics
from wm_bench.models.cv import ConstantVelocity


def test_closed_loop_on_a_summit_network(summit_maps, tmp_path):
    data = OmegaConf.to_container(OmegaConf.load(CONF_DIR / "data" / "demo.yaml"), resolve=True)
    data.update(name="cl_beijing", maps=[str(summit_maps["beijing"])], num_episodes=1, episodes_per_shard=1,
                episode_s=24.0)
    generate(GenerateConfig.from_dict(data), tmp_path / "store", progress=False)
    store = ScenarioStore(tmp_path / "store")
    sid = store.scenario_ids()[0]
    s, st, g = store.load(sid), store.sim_state(sid), store.map("beijing")
    params = load_sim_params()
    cv = ConstantVelocity(frame_dt=s.frame_dt, obs_len=s.obs_len, fut_len=s.fut_len, num_modes=1, windows=[20])
    replay = run_episode(s, st, g, params, LoggingPlanner(cv), EpisodeConfig(time_limit=9.0, end_on_collision=False))
    ego = replay.frames[replay.frames.is_ego].sort_values("step")
    assert np.abs(ego.x.to_numpy()[1:] - s.x[0, s.obs_len:]).max() <= 1e-6
    rvo = run_episode(s, st, g, params, RVOPlanner(cv), EpisodeConfig(time_limit=30.0))
    assert rvo.meta["n_steps"] > 10 and rvo.steps["n_observed"].max() >= 5
    assert np.isfinite(dynamic_metrics(rvo)["ade"]) and driving_metrics(rvo)["avg_speed"] > 0.5


def test_closed_loop_from_the_observed_tracks_of_av2(realdata):
    folder = next((realdata / "av2_motion_forecasting").glob("scenario_*"))
    sc = read_av2_scenario(next(folder.glob("scenario_*.parquet")), split="val")
    graph = read_av2_map(next(folder.glob("log_map_archive_*.json")), map_id=sc.map_id)
    params = load_sim_params()
    state, renamed, counts = state_from_tracks(sc, graph, params, Simulator)
    assert counts["placed"] >= 10
    # placed agents keep their observed positions
    f = sc.obs_len - 1
    ids = np.array([int(t) for t in renamed.track_ids])
    rows = np.flatnonzero(ids >= 0)
    got = {int(a): (x, y) for a, x, y in zip(state.agent_id, state.x, state.y)}
    kept = [r for r in rows if int(ids[r]) in got]
    assert len(kept) == counts["placed"]
    assert all(np.allclose(got[int(ids[r])], (sc.x[r, f], sc.y[r, f])) for r in kept)
    cv = ConstantVelocity(frame_dt=sc.frame_dt, obs_len=sc.obs_len, fut_len=sc.fut_len, num_modes=1, windows=[20])
    log = run_episode(renamed, state, graph, params, RVOPlanner(cv), EpisodeConfig(time_limit=3.0))
    assert log.meta["n_steps"] == 31 and log.meta["end_reason"] == "time_limit"
