"""Dataset statistics: a hand-built store whose every figure is known, then a synthetic store."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wm_bench.data.maps.builtin import builtin_map, builtin_maps
from wm_bench.data.scenario import Scenario
from wm_bench.data.store import ScenarioStore, StoreWriter
from wm_bench.data.synthetic import synthetic_scenarios
from wm_bench.data.types import Category, ObjectType as OT
from wm_bench.metrics.dataset_stats import coarse_edges, dataset_stats, finite_difference, track_speed

DT, T = 0.1, 30


def _make(sid: str, map_id: str, tracks: list[dict]) -> Scenario:
    """Straight constant-velocity tracks: each dict has type, x0, y0, vx, vy, and optionally
    given_velocity (default True), invalid (frames), cat."""
    A = len(tracks)
    t = np.arange(T) * DT
    f = {k: np.full((A, T), np.nan) for k in ("x", "y", "heading", "vx", "vy", "length", "width")}
    valid = np.ones((A, T), bool)
    for a, tr in enumerate(tracks):
        valid[a, tr.get("invalid", [])] = False
        f["x"][a], f["y"][a] = tr["x0"] + tr["vx"] * t, tr["y0"] + tr["vy"] * t
        if tr.get("given_velocity", True):
            f["vx"][a], f["vy"][a] = tr["vx"], tr["vy"]
        f["heading"][a] = np.arctan2(tr["vy"], tr["vx"])
    for k in f:
        f[k][~valid] = np.nan
    return Scenario(
        scenario_id=sid, map_id=map_id, frame_dt=DT, obs_len=10, timestamps_ns=np.arange(T, dtype=np.int64) * 10**8,
        track_ids=np.array([str(a) for a in range(A)], dtype=object),
        object_type=np.array([tr["type"] for tr in tracks], np.int8), source_type=np.array(["x"] * A, dtype=object),
        category=np.array([tr.get("cat", Category.SCORED) for tr in tracks], np.int8), **f, valid=valid,
        observed=valid.copy(), routes=((),) * A, split="val")


V = OT.VEHICLE
P = OT.PEDESTRIAN
# On builtin_straight (road |y| <= 10.5, sidewalk 11..13 on both sides), every vehicle at 8 m/s.
SCENE_A = [
    dict(type=V, x0=10, y0=-1.75, vx=8, vy=0, cat=Category.EGO),
    dict(type=V, x0=300, y0=1.75, vx=-8, vy=0, given_velocity=False, invalid=[10, 11, 12]),  # speed by differences
    dict(type=V, x0=150, y0=5.25, vx=8, vy=0),  # 4 and 5 overlap (1 m apart sideways, 1.8 m wide)
    dict(type=V, x0=152, y0=6.25, vx=8, vy=0),
    dict(type=P, x0=100, y0=12.0, vx=1.2, vy=0),  # on the sidewalk
    dict(type=P, x0=200, y0=-3.0, vx=0, vy=1.2, given_velocity=False),  # crossing mid-block: on the road
]
SCENE_B = [dict(type=V, x0=0, y0=0, vx=8, vy=0, cat=Category.EGO), dict(type=V, x0=50, y0=0, vx=0, vy=8)]


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    root = tmp_path_factory.mktemp("hand") / "store"
    w = StoreWriter(root)
    w.write_map(builtin_map("builtin_straight"))
    w.write_shard("a", [_make("a", "builtin_straight", SCENE_A), _make("b", "not_in_store", SCENE_B)])
    return ScenarioStore(root)


def test_finite_difference_gaps_and_ends():
    v = np.array([[0.0, 1.0, 2.0, 3.0, 4.0, 5.0]])
    ok = np.array([[True, True, False, True, True, False]])
    d = finite_difference(v ** 2, ok, 0.5)
    # t0 forward (1-0)/0.5; t1 backward (1-0)/0.5 (t2 invalid); t3 forward (16-9)/0.5; t4 backward.
    np.testing.assert_allclose(d, [[2.0, 2.0, np.nan, 14.0, 14.0, np.nan]])
    d = finite_difference(v ** 2, np.array([[True, True, True, False, True, False]]), 1.0)
    np.testing.assert_allclose(d, [[1.0, 2.0, 3.0, np.nan, np.nan, np.nan]])  # central at t1; t4 alone


def test_speed_from_velocity_or_positions():
    sc = _make("s", "m", SCENE_A)
    s = track_speed(sc)
    assert np.isnan(s[1, [10, 11, 12]]).all()
    np.testing.assert_allclose(s[:4][sc.valid[:4]], 8.0, atol=1e-9)
    np.testing.assert_allclose(s[4:], 1.2, atol=1e-9)


def test_counts_per_map_and_type(store):
    d = dataset_stats(store, progress=False)
    json.dumps(d, allow_nan=False)
    assert d["num_scenarios"] == 2 and d["scenarios_per_map"] == {"builtin_straight": 1, "not_in_store": 1}
    assert d["maps_missing"] == ["not_in_store"] and d["scenarios_per_split"] == {"val": 2}
    types = d["overall"]["types"]
    assert list(types) == ["ego", "vehicle", "pedestrian"]
    assert types["vehicle"]["agents"] == 4 and types["pedestrian"]["agents"] == 2
    # vehicles per scenario 3 and 1; pedestrians 2 and 0 (zeros count); p95 linear between the two.
    assert types["vehicle"]["agents_per_scenario"] == {"mean": 2.0, "median": 2.0, "p95": pytest.approx(2.9)}
    assert types["pedestrian"]["agents_per_scenario"] == {"mean": 1.0, "median": 1.0, "p95": pytest.approx(1.9)}
    assert d["per_map"]["builtin_straight"]["types"]["vehicle"]["agents_per_scenario"]["mean"] == 3.0
    assert dataset_stats(store, split="train", progress=False)["num_scenarios"] == 0


def test_constant_speed_peaks_at_that_speed(store):
    d = dataset_stats(store, progress=False)
    edges = coarse_edges("speed_mps")
    for name, speed, n in (("vehicle", 8.0, 4 * T - 3), ("ego", 8.0, 2 * T), ("pedestrian", 1.2, 2 * T)):
        sp = d["overall"]["types"][name]["speed_mps"]
        assert sp["count"] == n
        assert sp["mean"] == pytest.approx(speed, abs=1e-9)
        assert abs(sp["p50"] - speed) <= 0.01 and abs(sp["p95"] - speed) <= 0.01
        counts = np.asarray(sp["counts"])
        assert counts.sum() == n and edges[counts.argmax()] <= speed < edges[counts.argmax() + 1]
        acc = d["overall"]["types"][name]["accel_mps2"]
        assert acc["count"] == n and abs(acc["mean"]) < 1e-6 and abs(acc["p50"]) <= 0.01 and abs(acc["p95"]) <= 0.01
    assert d["histograms"]["speed_mps"]["bin_edges"][:3] == [0.0, 0.5, 1.0]


def test_collisions_and_offroad(store):
    d = dataset_stats(store, progress=False)
    types = d["overall"]["types"]
    assert types["ego"]["exo_collision_agent_rate"] is None
    assert types["vehicle"]["exo_collision_agents"] == 2
    assert types["vehicle"]["exo_collision_agent_rate"] == 0.5  # two of the four exo vehicles
    per_map = d["per_map"]["builtin_straight"]["types"]["vehicle"]
    assert per_map["exo_collision_agent_rate"] == pytest.approx(2 / 3)  # two of scenario a's three
    assert types["pedestrian"]["exo_collision_agent_rate"] == 0.0
    assert d["overall"]["scenario_exo_collision_rate"] == 0.5
    # Off-road only on the map in the store: the crossing pedestrian is on the road every frame.
    ped = types["pedestrian"]["offroad"]
    assert ped["agent_frames"] == 2 * T and ped["agents"] == 2 and ped["other_area"] == "road"
    assert ped["offroad_frame_rate"] == 0.5 and ped["offroad_agent_rate"] == 0.5
    assert ped["offroad_other_area_frame_rate"] == 0.5 and ped["offroad_nowhere_frame_rate"] == 0.0
    assert ped["offroad_other_area_agent_rate"] == 0.5 and ped["offroad_nowhere_agent_rate"] == 0.0
    veh = types["vehicle"]["offroad"]
    assert veh["agent_frames"] == 3 * T - 3 and veh["offroad_frame_rate"] == 0.0 and veh["other_area"] == "walkway"
    assert types["ego"]["offroad"]["agent_frames"] == T


def test_wider_margin_and_sidewalk_vehicle(tmp_path):
    # A vehicle on the sidewalk (other area), one 10 m beyond (nowhere), over a 10-frame half.
    w = StoreWriter(tmp_path / "s")
    w.write_map(builtin_map("builtin_straight"))
    w.write_shard("a", [_make("c", "builtin_straight", [dict(type=V, x0=100, y0=12, vx=5, vy=0),
                                                         dict(type=V, x0=100, y0=30, vx=5, vy=0),
                                                         dict(type=V, x0=100, y0=0, vx=5, vy=0)])])
    veh = dataset_stats(ScenarioStore(tmp_path / "s"), progress=False)["overall"]["types"]["vehicle"]["offroad"]
    assert veh["offroad_frame_rate"] == pytest.approx(2 / 3) and veh["offroad_agent_rate"] == pytest.approx(2 / 3)
    assert veh["offroad_other_area_frame_rate"] == pytest.approx(1 / 3)
    assert veh["offroad_nowhere_agent_rate"] == pytest.approx(1 / 3)
    veh = dataset_stats(ScenarioStore(tmp_path / "s"), margin=2.0, progress=False)["overall"]["types"]["vehicle"]
    assert veh["offroad"]["offroad_frame_rate"] == pytest.approx(1 / 3)  # y = 12 is within 2 m of the road


def test_synthetic_store(tmp_path):
    w = StoreWriter(tmp_path / "s")
    scen = []
    for k, g in enumerate(builtin_maps().values()):
        w.write_map(g)
        scen += synthetic_scenarios(g, 3, rng_seed=k)
    w.write_shard("syn", scen)
    d = dataset_stats(ScenarioStore(tmp_path / "s"), progress=False)
    json.dumps(d, allow_nan=False)
    assert sum(d["scenarios_per_map"].values()) == 9 and d["maps_missing"] == []
    types = d["overall"]["types"]
    assert types["ego"]["agents"] == 9
    present = sum(int(sc.valid[1:].any(axis=1).sum()) for sc in scen)  # a track may never be valid
    assert types["vehicle"]["agents"] + types["pedestrian"]["agents"] == present > 9 * 17
    # synthetic speeds: vehicles 3-12 m/s, pedestrians 0.8-1.6 m/s, nearly constant
    assert 3 < types["vehicle"]["speed_mps"]["p50"] < 12 and 0.8 < types["pedestrian"]["speed_mps"]["p50"] < 1.6
    assert abs(types["vehicle"]["accel_mps2"]["p50"]) < 0.1
    # lane followers and walkers stay in their areas; nobody avoids anybody, so boxes overlap
    for name in ("ego", "vehicle", "pedestrian"):
        assert types[name]["offroad"]["offroad_frame_rate"] < 0.01
    assert types["vehicle"]["exo_collision_agent_rate"] > 0


def test_av2_sample_against_pandas(realdata, tmp_path):
    """Counts and mean speeds of the Argoverse 2 sample agree with a pandas reading of the raw file."""
    import pandas as pd

    from wm_bench.data.importers import read_av2_map, read_av2_scenario

    folder = next((realdata / "av2_motion_forecasting").glob("scenario_*"))
    parquet = next(folder.glob("scenario_*.parquet"))
    sc = read_av2_scenario(parquet, split="val")
    w = StoreWriter(tmp_path / "s")
    w.write_map(read_av2_map(next(folder.glob("log_map_archive_*.json")), map_id=sc.map_id))
    w.write_shard("av2", [sc])
    types = dataset_stats(ScenarioStore(tmp_path / "s"), progress=False)["overall"]["types"]
    raw = pd.read_parquet(parquet)
    raw["speed"] = np.hypot(raw["velocity_x"], raw["velocity_y"])
    exo = raw[raw["track_id"] != "AV"]
    for name, src in (("vehicle", ["vehicle"]), ("pedestrian", ["pedestrian"]),
                      ("static", ["static", "construction", "riderless_bicycle"])):
        rows = exo[exo["object_type"].isin(src)]
        assert types[name]["agents"] == rows["track_id"].nunique()
        assert types[name]["speed_mps"]["count"] == len(rows)
        assert types[name]["speed_mps"]["mean"] == pytest.approx(rows["speed"].mean(), rel=1e-9)
    assert types["ego"]["speed_mps"]["mean"] == pytest.approx(raw[raw["track_id"] == "AV"]["speed"].mean())
    for name in ("vehicle", "pedestrian"):
        off = types[name]["offroad"]
        assert 0 <= off["offroad_nowhere_frame_rate"] <= off["offroad_frame_rate"] <= 1
        assert off["offroad_frame_rate"] == pytest.approx(
            off["offroad_other_area_frame_rate"] + off["offroad_nowhere_frame_rate"])
    assert types["static"]["offroad"] is None and types["static"]["exo_collision_agent_rate"] is None


def test_a_walker_on_its_mid_block_crossing_is_not_off_road(tmp_path):
    import dataclasses

    scene = [dict(type=V, x0=10, y0=-1.75, vx=8, vy=0, cat=Category.EGO),
             dict(type=P, x0=200, y0=-3.0, vx=0, vy=1.2),  # on its crossing
             dict(type=P, x0=230, y0=-3.0, vx=0, vy=1.2),  # on the road 30 m from its crossing
             dict(type=P, x0=100, y0=12.0, vx=1.2, vy=0)]  # on the sidewalk, on no crossing
    s = _make("x", "builtin_straight", scene)
    crossing = np.full((4, T, 4), np.nan)
    crossing[1:3] = [200.0, -12.0, 200.0, 12.0]
    w = StoreWriter(tmp_path / "s")
    w.write_map(builtin_map("builtin_straight"))
    w.write_shard("a", [dataclasses.replace(s, crossing=crossing)])
    w.write_shard("b", [dataclasses.replace(s, scenario_id="y")])  # the same without the annotation
    d = dataset_stats(ScenarioStore(tmp_path / "s"), progress=False)
    assert d["overall"]["crossing_annotated_scenarios"] == 1
    ped = d["overall"]["types"]["pedestrian"]["offroad"]
    assert ped["agent_frames"] == 6 * T
    # Annotated: only the stray walker is off-road; unannotated: both walkers on the road are.
    assert ped["offroad_frame_rate"] == pytest.approx(3 / 6) and ped["offroad_agent_rate"] == pytest.approx(3 / 6)
    assert ped["midblock_frame_rate"] == pytest.approx(1 / 6) and ped["midblock_agent_rate"] == pytest.approx(1 / 6)
    assert d["overall"]["types"]["ego"]["offroad"]["midblock_frame_rate"] is None
