"""The simulator as a whole: reactions to the ego, staying on the map, determinism, exact resume."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from wm_bench.sim.params import load_sim_params
from wm_bench.sim.scene import place_agent, place_ego, set_ego_velocity
from wm_bench.sim.simulator import Simulator, WorldFrame
from wm_bench.data.maps.builtin import BUILTIN, builtin_map
from wm_bench.data.maps.queries import lane_lengths
from wm_bench.data.maps.sumo import read_sumo_net
from wm_bench.data.scenario import Scenario
from wm_bench.data.store import ScenarioStore, StoreWriter
from wm_bench.data.types import Category, ObjectType
from wm_bench.metrics.offroad import Place, place_codes

pytestmark = pytest.mark.usefixtures("warm_sim")
FRAME_FIELDS = ("agent_id", "object_type", "x", "y", "heading", "vx", "vy", "length", "width", "lane")


def _cut_in(graph, with_ego: bool, car_lane: str = "east_1") -> tuple[np.ndarray, np.ndarray]:
    """A car at 4 m/s on `car_lane`; the ego (constant velocity) cuts in 6 m ahead of it from the
    lane to its left, or is parked far away. Returns the car's speed and y over 5 s."""
    p = load_sim_params({"num_cars": 1, "num_bikes": 0, "num_peds": 0})
    sim = Simulator.empty(graph, p, seed=0, ego_policy="constant_velocity")
    left = {"east_1": "east_2", "east_0": "east_1"}[car_lane]
    if with_ego:
        place_ego(sim, left, 56.0, 2.0)
        set_ego_velocity(sim, 2.0, -1.2)
    else:
        place_ego(sim, "west_2", 300.0)
    car = place_agent(sim, "car", car_lane, 50.0, speed=4.0, pref_speed=4.0)
    speed, y = [], []
    for _ in range(150):
        sim.step(1)
        fr = sim.frame()
        r = int(np.flatnonzero(fr.agent_id == car)[0])
        speed.append(np.hypot(fr.vx[r], fr.vy[r]))
        y.append(fr.y[r])
        assert place_codes(graph, fr.object_type[r:r + 1], np.array([[fr.x[r], fr.y[r]]]))[0] == Place.OWN
    return np.array(speed), np.array(y)


def test_car_yields_to_an_ego_cutting_in(straight):
    v_alone, y_alone = _cut_in(straight, with_ego=False)
    v_ego, y_ego = _cut_in(straight, with_ego=True)
    assert v_alone.min() > 3.9 and np.ptp(y_alone) < 0.01  # undisturbed: cruises in its lane
    # With the ego cutting in it brakes hard and gives way sideways.
    assert v_ego.min() < v_alone.min() - 2.0
    assert np.abs(y_ego - y_alone[0]).max() > 1.0


def test_the_lane_edge_holds_a_car_pushed_toward_the_sidewalk(straight):
    # Same cut-in against the outermost lane: it may only brake; the sidewalk probe forbids sideways escape.
    v, y = _cut_in(straight, with_ego=True, car_lane="east_0")
    assert v.min() < 2.0
    assert y.min() > -10.5 + 0.6  # the road edge is at y = -10.5; the car (half width ~1 m) stays on it


@pytest.mark.parametrize("ped_crossing", ["anywhere", "junctions"])
def test_nobody_goes_off_road_in_a_minute(four_way, ped_crossing):
    """Off-road by the issue's definition (margin 0.5 m): a car, bike or the ego whose centre is more
    than 0.5 m outside the drivable area; a pedestrian more than 0.5 m outside sidewalk and
    crossings, where the crossing of a walker on a mid-block crossing (ped_crossing=anywhere) is its
    4 m corridor (`WorldFrame.crossing`)."""
    p = load_sim_params({"ped_crossing": ped_crossing})
    sim = Simulator(four_way, p, seed=0)
    midblock = 0
    for _ in range(60 * 30):
        sim.step(1)
        fr = sim.frame()
        xy = np.stack([fr.x, fr.y], axis=1)
        codes = place_codes(four_way, fr.object_type, xy, crossing=fr.crossing)
        ped = fr.object_type == ObjectType.PEDESTRIAN
        assert np.all(codes[~ped] == Place.OWN), fr.agent_id[~ped][codes[~ped] != Place.OWN]
        assert np.isnan(fr.crossing[~ped]).all()
        ok = (codes[ped] == Place.OWN) | (codes[ped] == Place.MIDBLOCK)
        assert ok.all(), (fr.agent_id[ped][~ok], xy[ped][~ok], fr.crossing[ped][~ok])
        midblock += int((codes[ped] == Place.MIDBLOCK).sum())
    stats = sim.stats
    assert 0 < stats["max_draws_per_step"] < p.uniforms_per_step  # the uniform pool never wraps
    vehicles = stats["spawned_cars"] + stats["spawned_bikes"]
    assert stats["removed_offroad"] <= 0.02 * vehicles  # the release's safety net, seldom needed
    if ped_crossing == "anywhere":
        assert midblock > 0  # mid-block crossings do happen
    else:
        assert midblock == 0


def _frame_bytes(fr: WorldFrame) -> bytes:
    arrays = b"".join(np.ascontiguousarray(getattr(fr, k)).tobytes() for k in FRAME_FIELDS)
    return arrays + np.float64(fr.time).tobytes()


def _run(sim: Simulator, n: int) -> list[bytes]:
    out = []
    for _ in range(n):
        sim.step(1)
        out.append(_frame_bytes(sim.frame()))
    return out


def _ego_scenario(sid: str, fr: WorldFrame, map_id: str) -> Scenario:
    one = lambda v: np.array([[v]], dtype=np.float64)  # noqa: E731
    e = fr.ego_row
    return Scenario(
        scenario_id=sid, map_id=map_id, frame_dt=1 / 30, obs_len=1, timestamps_ns=np.array([0], np.int64),
        track_ids=np.array([str(fr.agent_id[e])], dtype=object), object_type=np.array([ObjectType.VEHICLE], np.int8),
        source_type=np.array(["AV"], dtype=object), category=np.array([Category.EGO], np.int8),
        x=one(fr.x[e]), y=one(fr.y[e]), heading=one(fr.heading[e]), vx=one(fr.vx[e]), vy=one(fr.vy[e]),
        length=one(fr.length[e]), width=one(fr.width[e]), valid=np.ones((1, 1), bool), observed=np.ones((1, 1), bool),
        routes=((),), source="sim", seed=0, logging_policy="gamma",
    )


def test_same_seed_same_bytes_and_exact_resume_through_the_store(four_way, sim_params, tmp_path):
    a = Simulator(four_way, sim_params, seed=7)
    first = _run(a, 150)
    state = a.snapshot("s150", 0)
    rest = _run(a, 150)
    b = Simulator(four_way, sim_params, seed=7)
    assert _run(b, 300) == first + rest
    assert _run(Simulator(four_way, sim_params, seed=8), 1) != first[:1]
    # Through Parquet and back, then resume: steps 150..300 again, to the bit.
    StoreWriter(tmp_path).write_shard("s", [_ego_scenario("s150", Simulator.from_state(four_way, sim_params, state)
                                                          .frame(), four_way.map_id)], [state])
    loaded = ScenarioStore(tmp_path).sim_state("s150")
    assert loaded.equals(state)
    resumed = Simulator.from_state(four_way, sim_params, loaded)
    assert resumed.time == state.sim_time
    assert _run(resumed, 150) == rest
    assert resumed.stats == a.stats


def test_frame_and_routes(four_way, sim_params):
    sim = Simulator(four_way, sim_params, seed=1)
    sim.step(90)
    fr = sim.frame()
    M = len(fr.agent_id)
    assert fr.ego_row == 0 and len(set(fr.agent_id.tolist())) == M and fr.agent_id.dtype == np.int64
    assert fr.lane.dtype == np.int32 and fr.object_type.dtype == np.int8 and fr.x.shape == (M,)
    ped = fr.object_type == ObjectType.PEDESTRIAN
    assert np.all(fr.lane[ped] == -1) and np.all(fr.lane[~ped] >= 0)
    lengths = lane_lengths(four_way)
    index = {lid: i for i, lid in enumerate(four_way.lane_ids)}
    routes = sim.route_lane_ids(np.arange(M))
    for r in range(M):
        if ped[r]:
            assert routes[r] == ()
            continue
        lanes = [index[x] for x in routes[r]]
        assert lanes[0] == fr.lane[r]
        for prev, nxt in zip(lanes[:-1], lanes[1:]):
            assert nxt in four_way.lane_successors(prev)
        ends_dead = len(four_way.lane_successors(lanes[-1])) == 0
        assert ends_dead or lengths[lanes].sum() >= 50.0  # lanes ahead: >= 50 m or up to a dead end


def _maps(summit_maps) -> dict:
    out = {name: builtin_map(name) for name in BUILTIN}
    out.update({name: read_sumo_net(path) for name, path in summit_maps.items()})
    return out


def test_every_map_runs_and_keeps_its_population(summit_maps, sim_params):
    assert set(summit_maps) == {"beijing", "chandni_chowk", "highway", "magic", "meskel_square", "shi_men_er_lu"}
    target = sim_params.num_cars + sim_params.num_bikes + sim_params.num_peds
    for name, graph in _maps(summit_maps).items():
        sim = Simulator(graph, sim_params, seed=0)
        start = sum(sim.world.counts().values())
        totals = []
        for _ in range(20):
            sim.step(30)
            c = sim.world.counts()
            assert c["cars"] <= sim_params.num_cars and c["bikes"] <= sim_params.num_bikes, name
            assert c["peds"] == sim_params.num_peds, name  # sidewalks have room for all of them
            totals.append(sum(c.values()))
        # Vehicles come and go: on shi_men_er_lu (seed 0) the total peaks at 57 and ends at 47 of 60,
        # on magic (seeds 0-2, 60 s) it swings between 35 and 60. A map must not drain: after the
        # first 10 s the total stays within 3 of min(start, half the target).
        assert min(totals[10:]) >= min(start, target // 2) - 3, (name, start, totals)
        assert np.isfinite(sim.frame().x).all()
