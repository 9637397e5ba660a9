"""Maps from other sources as simulation maps: generation, the store round trip and a closed loop."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import shapely
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from tests._sumo_nets import build_crossroads
from wm_bench.closedloop.collection.generate import GenerateConfig, generate, locate_map
from wm_bench.closedloop.runner import register_resolvers, run_closed_loop, run_config
from wm_bench.conf import CONF_DIR
from wm_bench.data.store import ScenarioStore
from wm_bench.data.types import ObjectType

register_resolvers()


def _tiny(maps: list[str], episodes: int, *overrides: str) -> GenerateConfig:
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        cfg = compose("generate", overrides=["data=tiny", *overrides])
    gen = GenerateConfig.from_dict(OmegaConf.to_container(cfg.data, resolve=True))
    return dataclasses.replace(gen, maps=tuple(maps), num_episodes=episodes, episodes_per_shard=episodes)


def _pedestrian_points(store: ScenarioStore) -> np.ndarray:
    """[n] shapely points of every valid pedestrian state of the store."""
    pts = []
    for sid in store.scenario_ids():
        s = store.load(sid)
        m = (s.object_type == ObjectType.PEDESTRIAN)[:, None] & s.valid
        pts.append(shapely.points(s.x[m], s.y[m]))
    return np.concatenate(pts)


@pytest.mark.realdata
def test_pedestrians_walk_the_sidewalk_lanes_of_ingolstadt_and_cross(realdata: Path, tmp_path: Path) -> None:
    net = realdata / "sumo_nets" / "ingolstadt1.net.xml"
    root = tmp_path / "store"
    generate(_tiny([str(net)], 4, "data.episode_s=60"), root, progress=False)
    store = ScenarioStore(root)
    graph = store.map("ingolstadt1")
    p = _pedestrian_points(store)
    assert len(p) > 500  # they spawn (none did before the network's sidewalks were walked)
    on_walk = shapely.contains(graph.sidewalk.buffer(0.3), p)
    on_road = shapely.contains(graph.drivable, p)
    assert on_walk.mean() > 0.9 and (on_walk | on_road).mean() > 0.99
    assert on_road.sum() > 20  # and cross the road


def test_pedestrians_use_a_networks_own_crossings(tmp_path: Path) -> None:
    net = build_crossroads(tmp_path)
    root = tmp_path / "store"
    generate(_tiny([str(net)], 3, "data.episode_s=60", "+data.sim.ped_crossing=junctions",
                   "+data.sim.num_peds=30"), root, progress=False)
    store = ScenarioStore(root)
    graph = store.map("crossroads")
    p = _pedestrian_points(store)
    on_crossing = shapely.contains(graph.crossing, p)
    assert len(p) > 500 and on_crossing.sum() >= 5  # a crossing takes ~10 frames; walkers meet few of them
    assert (shapely.contains(graph.sidewalk.buffer(0.3), p) | on_crossing).mean() > 0.99


@pytest.fixture(scope="module")
def av2_map(realdata: Path) -> Path:
    (path,) = (realdata / "av2_sensor_annotations").glob("*/map/log_map_archive_*.json")
    return path


def test_an_argoverse2_map_archive_is_a_simulation_map(av2_map: Path, tmp_path_factory) -> None:
    map_id, path = locate_map(str(av2_map), ())
    assert map_id.startswith("av2_") and path == av2_map.resolve()
    with pytest.raises(FileNotFoundError, match="Argoverse 2 map archive"):
        locate_map(str(av2_map.with_name("missing.json")), ())
    root = tmp_path_factory.mktemp("av2") / "store"
    generate(_tiny([str(av2_map)], 3), root, progress=False)
    store = ScenarioStore(root)
    assert store.verify() == [] and store.map_ids() == [map_id] and len(store) >= 3
    graph = store.map(map_id)
    assert graph.num_lanes > 100 and not graph.crossing.is_empty  # its own crosswalks
    types = np.concatenate([store.load(s).object_type for s in store.scenario_ids()])
    # cars, cyclists and pedestrians: the walkers spawn on the space derived beside the drivable area
    assert {ObjectType.VEHICLE, ObjectType.PEDESTRIAN} <= set(types.tolist())
    split = max(store.splits(), key=lambda s: len(store.scenario_ids(s)))
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        cfg = compose("closedloop", overrides=["planner=rvo", "model=cv", "ckpt=null", f"split={split}",
                                               "max_episodes=1", "episode.time_limit=6.0"])
    out = tmp_path_factory.mktemp("av2cl")
    summary = run_closed_loop(run_config(OmegaConf.to_container(cfg, resolve=True)), root, out, progress=False)
    assert summary["finished"] == 1 and summary["failed"] == []
    assert list((out / "recordings").glob("*.rrd"))


@pytest.mark.realdata
def test_a_lanelet2_map_is_a_simulation_map(realdata: Path, tmp_path: Path) -> None:
    pytest.importorskip("lanelet2")
    osm = realdata / "lanelet2_mapping_example" / "mapping_example.osm"
    root = tmp_path / "store"
    generate(_tiny([str(osm)], 3, "data.map_origins={mapping_example: [49.0, 8.4]}"), root, progress=False)
    store = ScenarioStore(root)
    assert store.verify() == [] and store.map_ids() == ["mapping_example"] and len(store) >= 3
    again = ScenarioStore(root).map("mapping_example")  # the stored graph reads back whole
    assert again.num_lanes == 359 and again.sidewalk.equals(store.map("mapping_example").sidewalk)
    types = set(np.concatenate([store.load(s).object_type for s in store.scenario_ids()]).tolist())
    assert {ObjectType.VEHICLE, ObjectType.PEDESTRIAN, ObjectType.CYCLIST} <= types
    split = max(store.splits(), key=lambda s: len(store.scenario_ids(s)))
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        cfg = compose("closedloop", overrides=["planner=rvo", "model=cv", "ckpt=null", f"split={split}",
                                               "max_episodes=1", "episode.time_limit=6.0"])
    summary = run_closed_loop(run_config(OmegaConf.to_container(cfg, resolve=True)), root, tmp_path / "cl",
                              progress=False)
    assert summary["finished"] == 1 and summary["failed"] == []
