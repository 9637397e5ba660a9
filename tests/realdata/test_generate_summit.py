"""Generation on the real SUMMIT networks, named by path (any SUMO network works the same way)."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
from omegaconf import OmegaConf

from wm_bench.closedloop.collection.generate import GenerateConfig, generate
from wm_bench.conf import CONF_DIR
from wm_bench.data.store import ScenarioStore
from wm_bench.data.types import Category

NETS = ["beijing", "chandni_chowk", "highway", "meskel_square"]


@pytest.mark.parametrize("name", NETS)
def test_generation_on_a_summit_network_given_by_path(summit_maps, tmp_path, name):
    # a copy under another name and folder: nothing about the file is special to wm_bench
    net = tmp_path / "nets" / f"my_{name}.net.xml"
    net.parent.mkdir()
    shutil.copy(summit_maps[name], net)
    data = OmegaConf.to_container(OmegaConf.load(CONF_DIR / "data" / "demo.yaml"), resolve=True)
    data.update(name=f"t_{name}", maps=[str(net)], num_episodes=2, episodes_per_shard=2, episode_s=24.0,
                window={**data["window"], "min_separation": 10})
    summary = generate(GenerateConfig.from_dict(data), tmp_path / "store", progress=False)
    store = ScenarioStore(tmp_path / "store")
    assert summary.scenarios_written == len(store) > 0 and store.verify() == []
    assert store.map_ids() == [f"my_{name}"]
    for sid in store.scenario_ids():
        sc = store.load(sid)
        assert sc.map_id == f"my_{name}" and sc.num_frames == 50 and sc.obs_len == 20
        assert sc.category[sc.ego_index] == Category.EGO and sc.valid[sc.ego_index].all()
        f = sc.focal_index
        assert f is not None and sc.observed[f].all()
        state = store.sim_state(sid)
        assert state is not None and state.frame == 19
        ego = int(np.flatnonzero(state.agent_id == int(sc.track_ids[sc.ego_index]))[0])
        assert (state.x[ego], state.y[ego]) == (sc.x[sc.ego_index, 19], sc.y[sc.ego_index, 19])
