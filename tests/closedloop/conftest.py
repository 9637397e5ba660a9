"""Fixtures of the closed-loop tests: a small simulated store (the simulator's fixtures are in tests/conftest.py)."""

from __future__ import annotations

import pytest
from wm_bench.conf import CONF_DIR


@pytest.fixture(scope="session")
def cl_store(tmp_path_factory: pytest.TempPathFactory, warm_sim: None):
    """A small simulated store with simulator states (conf/data/tiny.yaml, 6 episodes), for the closed loop."""

    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from wm_bench.closedloop.collection.generate import GenerateConfig, generate
    from wm_bench.data.store import ScenarioStore

    conf = CONF_DIR
    with initialize_config_dir(version_base="1.3", config_dir=str(conf)):
        cfg = compose("generate", overrides=["data=tiny", "data.num_episodes=6", "data.episodes_per_shard=3"])
    root = tmp_path_factory.mktemp("closedloop") / "store"
    generate(GenerateConfig.from_dict(OmegaConf.to_container(cfg.data, resolve=True)), root, progress=False)
    return ScenarioStore(root)
