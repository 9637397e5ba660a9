"""Shared fixtures: where the real inputs of ../shared/realdata are, and how their absence is handled.

Tests that need real data take the `realdata` fixture. Locally they skip with a reason when
../shared/realdata is missing; with WM_BENCH_REQUIRE_REALDATA=1 (set by .ci/run) they fail instead,
so CI can never pass by skipping them.
"""

from __future__ import annotations

import os
from pathlib import Path

# One thread per process (DESIGN.md): on a 2-core CI machine torch's default of 2 intra-op threads
# made small-model training ~10x slower under load. Set before anything imports torch or numba.
for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import pytest  # noqa: E402

REALDATA = (Path(__file__).resolve().parents[1] / ".." / "shared" / "realdata").resolve()


@pytest.fixture(scope="session")
def realdata() -> Path:
    if not REALDATA.is_dir():
        msg = f"real inputs not found at {REALDATA} (clone wm_bench beside ../shared)"
        if os.environ.get("WM_BENCH_REQUIRE_REALDATA") == "1":
            pytest.fail(msg)
        pytest.skip(msg)
    return REALDATA


@pytest.fixture(scope="session")
def summit_maps(realdata: Path) -> dict[str, Path]:
    """The SUMMIT networks by name (six: beijing, chandni_chowk, highway, magic, meskel_square, shi_men_er_lu)."""
    folder = realdata / "summit_maps"
    return {p.name.removesuffix(".net.xml"): p for p in sorted(folder.glob("*.net.xml"))}


# The simulator's fixtures (parameters, maps, a session-wide numba warm-up), for tests/sim and
# tests/closedloop. Compiling the kernels takes about a minute on these machines; numba caches them
# on disk (`cache=True`), so only the first run of the suite pays it. `warm_sim` runs every kernel
# once (init, spawn, step, lane changes, snapshot/resume, scripted placement).
from wm_bench.data.maps.builtin import builtin_map  # noqa: E402
from wm_bench.data.maps.lane_graph import LaneGraph  # noqa: E402
from wm_bench.sim.params import SimParams, load_sim_params  # noqa: E402


@pytest.fixture(scope="session")
def sim_params() -> SimParams:
    return load_sim_params()


@pytest.fixture(scope="session")
def four_way() -> LaneGraph:
    return builtin_map("builtin_4way")


@pytest.fixture(scope="session")
def straight() -> LaneGraph:
    return builtin_map("builtin_straight")


@pytest.fixture(scope="session")
def warm_sim(four_way: LaneGraph, sim_params: SimParams) -> None:
    from wm_bench.sim.scene import place_agent, place_ego
    from wm_bench.sim.simulator import Simulator

    sim = Simulator(four_way, sim_params, seed=0)
    sim.step(3)
    Simulator.from_state(four_way, sim_params, sim.snapshot("warm", 0)).step(1)
    scripted = Simulator.empty(four_way, sim_params, seed=0, ego_policy="constant_velocity")
    place_ego(scripted, 0, 0.0, 1.0)
    place_agent(scripted, "car", 1, 0.0)
    scripted.step(1)


@pytest.fixture(scope="session")
def cl_store(tmp_path_factory: pytest.TempPathFactory, warm_sim: None):
    """A small simulated store with simulator states (conf/data/tiny.yaml, 6 episodes), for the closed
    loop and the study."""

    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from wm_bench.closedloop.collection.generate import GenerateConfig, generate
    from wm_bench.data.store import ScenarioStore

    from wm_bench.conf import CONF_DIR

    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        cfg = compose("generate", overrides=["data=tiny", "data.num_episodes=6", "data.episodes_per_shard=3"])
    root = tmp_path_factory.mktemp("closedloop") / "store"
    generate(GenerateConfig.from_dict(OmegaConf.to_container(cfg.data, resolve=True)), root, progress=False)
    return ScenarioStore(root)
