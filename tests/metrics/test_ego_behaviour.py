"""Ego-behaviour statistics on hand-built scenarios whose every figure is known, then a tiny store."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wm_bench.data.maps.builtin import builtin_map
from wm_bench.data.maps.lane_graph import NO_LANE
from wm_bench.data.scenario import Scenario
from wm_bench.data.store import ScenarioStore, StoreWriter
from wm_bench.data.synthetic import synthetic_scenarios
from wm_bench.data.types import Category, ObjectType as OT
from wm_bench.metrics.collisions import exo_collisions
from wm_bench.metrics.ego_behaviour import (
    EgoParams,
    corridor_gaps,
    ego_distance,
    ego_lanes,
    ego_scenario_stats,
    lane_change_events,
    neighbour_side,
    stop_events,
    time_headway,
)
from wm_bench.metrics.ego_behaviour_summary import (
    ROW_COLUMNS,
    EgoBehaviourAccumulator,
    Histogram,
    bootstrap_differences,
    bootstrap_ratios,
    ego_behaviour_accumulate,
    ego_behaviour_stats,
    episode_rows,
)

DT, T, OBS = 0.3, 50, 20
TIME = np.arange(T) * DT
EGO_L, EGO_W = 4.0, 2.0
# builtin_straight: east lanes east_0/1/2 at y = -8.75 / -5.25 / -1.75 (east_2 is east_1's left,
# east_0 its right), west lanes at y = +1.75 / +5.25 / +8.75.
EAST_1 = -5.25


def track(x, y, vx=None, vy=None, heading=None, type=OT.VEHICLE, cat=Category.SCORED, length=None, width=None,
          valid=None) -> dict:
    """One track: x, y scalars or [T]; velocity defaults to the finite differences' exact values only
    where given (None: NaN, speed from positions); heading defaults to the direction of motion."""
    x, y = np.broadcast_to(np.asarray(x, float), (T,)).copy(), np.broadcast_to(np.asarray(y, float), (T,)).copy()
    vx = np.full(T, np.nan) if vx is None else np.broadcast_to(np.asarray(vx, float), (T,)).copy()
    vy = np.full(T, np.nan) if vy is None else np.broadcast_to(np.asarray(vy, float), (T,)).copy()
    if heading is None:
        heading = np.arctan2(np.gradient(y), np.gradient(x))
    default = {OT.PEDESTRIAN: (0.5, 0.5), OT.CYCLIST: (1.8, 0.7)}.get(type, (4.5, 1.8))
    if cat == Category.EGO:
        default = (EGO_L, EGO_W)
    return dict(x=x, y=y, vx=vx, vy=vy, heading=np.broadcast_to(np.asarray(heading, float), (T,)).copy(),
                length=np.full(T, default[0] if length is None else length),
                width=np.full(T, default[1] if width is None else width), type=type, cat=cat,
                valid=np.ones(T, bool) if valid is None else np.asarray(valid, bool))


def ego(x, y, vx=None, vy=None, heading=None) -> dict:
    return track(x, y, vx, vy, heading, type=OT.VEHICLE, cat=Category.EGO)


def scenario(tracks: list[dict], sid: str = "s", map_id: str = "builtin_straight", split: str = "val") -> Scenario:
    A = len(tracks)
    f = {k: np.stack([t[k] for t in tracks]) for k in ("x", "y", "heading", "vx", "vy", "length", "width")}
    valid = np.stack([t["valid"] for t in tracks])
    for k in f:
        f[k][~valid] = np.nan
    return Scenario(
        scenario_id=sid, map_id=map_id, frame_dt=DT, obs_len=OBS, timestamps_ns=(TIME * 1e9).astype(np.int64),
        track_ids=np.array([str(a) for a in range(A)], dtype=object),
        object_type=np.array([t["type"] for t in tracks], np.int8), source_type=np.array(["x"] * A, dtype=object),
        category=np.array([t["cat"] for t in tracks], np.int8), **f, valid=valid, observed=valid.copy(),
        routes=((),) * A, split=split, source="test", logging_policy="hand")


def cruise(x0: float = 20.0, y: float = EAST_1, v: float = 8.0) -> dict:
    """An ego at constant speed v along +x."""
    return ego(x0 + v * TIME, y, vx=v, vy=0.0)


@pytest.fixture(scope="module")
def straight():
    return builtin_map("builtin_straight")


@pytest.fixture(scope="module")
def four_way():
    return builtin_map("builtin_4way")


# --- stops ----------------------------------------------------------------------------------------


def test_stop_events_count_moving_to_stopped_switches():
    assert stop_events(np.array([5, 5, 0, 0, 5, 5, 0, 0.0])) == 2
    assert stop_events(np.array([0, 0, 5, 5, 0.0])) == 1  # the stop it starts in is not "after moving"
    assert stop_events(np.array([5, 5, 5.0])) == 0
    assert stop_events(np.array([0.1, 0.2, 0.3])) == 0
    # noise around the stop threshold: one stop with hysteresis, two without
    noisy = np.array([5, 0.4, 0.6, 0.4, 0.6, 5.0])
    assert stop_events(noisy) == 1
    assert stop_events(noisy, stop_speed=0.5, resume_speed=0.5) == 2
    assert stop_events(np.array([5, np.nan, np.nan, 0.0])) == 1  # invalid frames keep the state
    np.testing.assert_array_equal(stop_events(np.array([[5, 0, 5, 0.0], [0, 0, 0, 0.0]])), [2, 0])
    with pytest.raises(ValueError):
        stop_events(np.zeros(3), stop_speed=1.0, resume_speed=0.5)


def test_constant_speed_ego_has_no_stop_and_no_lane_change(straight):
    st = ego_scenario_stats(scenario([cruise()]), straight)
    np.testing.assert_allclose(st.speed, 8.0)
    np.testing.assert_allclose(st.accel, 0.0, atol=1e-9)
    assert st.stopped.sum() == 0 and st.stop_events == 0
    assert st.lane_changes == 0 and st.lane_frames == T
    assert st.distance_m == pytest.approx(8.0 * DT * (T - 1))
    assert np.isnan(st.gap).all() and np.isnan(st.headway).all()  # nobody ahead


def test_stop_and_go_ego_counts_two_stops(straight):
    # 10 frames at 5 m/s, 10 stopped, 10 at 5, 10 stopped, 10 at 5: two stops after moving
    v = np.where((np.arange(T) // 10) % 2 == 0, 5.0, 0.0)
    x = 20.0 + np.concatenate([[0.0], np.cumsum(v[:-1] * DT)])
    st = ego_scenario_stats(scenario([ego(x, EAST_1, vx=v, vy=0.0, heading=0.0)]), straight)
    assert st.stop_events == 2
    assert st.stopped.sum() == 20
    assert st.lane_changes == 0


# --- lane changes ----------------------------------------------------------------------------------


def _shift(y0: float, y1: float, t0: int = 20, t1: int = 30, v: float = 8.0) -> dict:
    """An ego at v along +x whose y goes linearly from y0 to y1 between frames t0 and t1."""
    y = np.interp(np.arange(T), [t0, t1], [y0, y1])
    x = 20.0 + v * TIME
    return ego(x, y, vx=v, vy=np.gradient(y, DT))


@pytest.mark.parametrize("y1, side", [(-1.75, 1), (-8.75, -1)])
def test_shift_to_the_neighbour_lane_is_one_lane_change(straight, y1, side):
    sc = scenario([_shift(EAST_1, y1)])
    lanes = ego_lanes(straight, sc.positions()[0], sc.heading[0])
    ids = straight.lane_ids[lanes].tolist()
    assert ids[0] == "east_1" and ids[-1] == ("east_2" if side > 0 else "east_0")
    frame, sides = lane_change_events(straight, lanes)
    assert sides.tolist() == [side] and 20 < frame[0] < 30
    st = ego_scenario_stats(sc, straight)
    assert st.lane_changes == 1
    assert (st.lane_changes_left, st.lane_changes_right) == ((1, 0) if side > 0 else (0, 1))


def test_two_lanes_in_a_row_are_two_changes_and_a_flicker_is_none(straight):
    sc = scenario([_shift(-8.75, -1.75, 10, 40)])  # east_0 -> east_1 -> east_2
    assert ego_scenario_stats(sc, straight).lane_changes == 2
    a, b = 1, 2  # east_1 and its left neighbour east_2
    assert straight.left[a] == b
    flicker = np.array([a, a, a, b, a, a, a])  # one frame on b: noise, merged away
    assert lane_change_events(straight, flicker)[1].size == 0
    there_and_back = np.array([a, a, b, b, a, a])
    assert lane_change_events(straight, there_and_back)[1].tolist() == [1, -1]
    gaps = np.array([a, NO_LANE, NO_LANE, a, b, b])  # frames without a lane are skipped
    assert lane_change_events(straight, gaps)[1].tolist() == [1]
    wrong_way = np.array([a, a, 4, 4])  # to the opposite carriageway: not a neighbour
    assert lane_change_events(straight, wrong_way)[1].size == 0


def test_successor_transitions_are_not_lane_changes(four_way):
    # straight through the junction on arm2_in_0 (y = -5.25): approach -> junction -> exit lanes,
    # passing the right-turn lane that starts on top of the straight one
    sc = scenario([ego(-70.0 + 10.0 * TIME, -5.25, vx=10.0, vy=0.0)], map_id="builtin_4way")
    lanes = ego_lanes(four_way, sc.positions()[0], sc.heading[0])
    names = set(four_way.lane_ids[lanes].tolist())
    assert {"arm2_in_0", "arm0_out_0"} <= names and len(names) >= 3
    assert ego_scenario_stats(sc, four_way).lane_changes == 0


def test_lane_change_across_an_edge_boundary(four_way):
    idx = {name: i for i, name in enumerate(four_way.lane_ids.tolist())}
    a, left = idx["arm2_in_0"], idx["arm2_in_1"]
    succ_of_left = idx[":C_9_0"]  # straight on from arm2_in_1
    succ_of_a = idx[":C_8_0"]
    sides = neighbour_side(four_way, np.array([a, a, a, left]), np.array([left, succ_of_left, succ_of_a, a]))
    assert sides.tolist() == [1, 1, 0, -1]
    # leaving the junction: :C_8_0 runs into arm0_out_0, whose left neighbour is arm0_out_1
    j, out0, out1 = idx[":C_8_0"], idx["arm0_out_0"], idx["arm0_out_1"]
    assert four_way.left[out0] == out1
    assert neighbour_side(four_way, np.array([j, j]), np.array([out1, out0])).tolist() == [1, 0]


def test_off_lane_and_wrong_way_frames_have_no_lane(straight):
    xy = np.array([[100.0, -5.25], [100.0, -30.0], [100.0, -5.25]])
    lanes = ego_lanes(straight, xy, np.array([0.0, 0.0, np.pi]))
    assert straight.lane_ids[lanes[0]] == "east_1"
    assert lanes[1] == NO_LANE  # 20 m off the road
    assert lanes[2] == NO_LANE  # heading west: the nearest westbound lane (west_2) is 7 m away
    lanes = ego_lanes(straight, xy, np.array([0.0, 0.0, np.pi]), lane_slack=6.0)
    assert straight.lane_ids[lanes[2]] == "west_2"  # within 1.75 + 6 m


# --- distance kept ---------------------------------------------------------------------------------


def test_lead_vehicle_at_a_known_gap(straight):
    e = cruise()
    lead = track(e["x"] + 20.0, EAST_1, vx=8.0, vy=0.0, length=4.5)  # centres 20 m apart
    beside = track(e["x"] + 5.0, EAST_1 + 3.5, vx=8.0, vy=0.0)  # next lane, closer: not in the corridor
    behind = track(e["x"] - 8.0, EAST_1, vx=8.0, vy=0.0)
    far = track(e["x"] + 70.0, EAST_1, vx=8.0, vy=0.0)
    sc = scenario([e, beside, behind, lead, far])
    gap, row = corridor_gaps(sc)
    np.testing.assert_allclose(gap, 20.0 - EGO_L / 2 - 4.5 / 2)
    assert (row == 3).all()
    st = ego_scenario_stats(sc, straight)
    np.testing.assert_allclose(st.gap, 15.75)
    np.testing.assert_allclose(st.headway, 15.75 / 8.0)
    np.testing.assert_allclose(st.vehicle_gap, 15.75)
    # without the lead, the vehicle 70 m ahead is beyond the 50 m range
    assert np.isnan(corridor_gaps(scenario([e, beside, behind, far]))[0]).all()


def test_gap_is_the_nearest_point_of_the_box_inside_the_corridor():
    e = ego(100.0, 0.0, vx=0.0, vy=0.0, heading=0.0)
    # a 2 x 2 square turned 45 deg, centred 10 m ahead and 3.2 m left: its lowest corner (lat 1.786)
    # is in the band at lon 10, but the edge towards the rear corner crosses the band's side
    # (lat 2) earlier, 0.214 m before
    diamond = track(110.0, 3.2, heading=np.pi / 4, length=2.0, width=2.0, type=OT.STATIC)
    depth = 2.0 - (3.2 - np.sqrt(2.0))
    gap, _ = corridor_gaps(scenario([e, diamond]), types=(OT.STATIC,))
    np.testing.assert_allclose(gap, 10.0 - depth - EGO_L / 2)
    # a perpendicular bus reaching into the band from the left: its near long side, 1.25 m before
    # its centre
    bus = track(110.0, 5.0, heading=np.pi / 2, length=12.0, width=2.5, type=OT.BUS)
    gap, _ = corridor_gaps(scenario([e, bus]))
    np.testing.assert_allclose(gap, 10.0 - 1.25 - EGO_L / 2)
    # a pedestrian touching the ego's front: gap 0; one overlapping it, or a car alongside reaching
    # into the band beside the ego's front, are not ahead
    touching = track(100.0 + EGO_L / 2 + 0.25, 0.0, type=OT.PEDESTRIAN, heading=0.0)
    np.testing.assert_allclose(corridor_gaps(scenario([e, touching]))[0], 0.0, atol=1e-12)
    overlapping = track(100.0 + EGO_L / 2, 0.0, type=OT.PEDESTRIAN, heading=0.0)
    assert np.isnan(corridor_gaps(scenario([e, overlapping]))[0]).all()
    alongside = track(103.6, -2.5, heading=0.0)  # its rear-left corner at lon 1.35, lat -1.6
    assert np.isnan(corridor_gaps(scenario([e, alongside]))[0]).all()
    assert not np.isnan(corridor_gaps(scenario([e, track(105.0, -2.5, heading=0.0)]))[0]).any()
    # the vehicle-only gap skips a pedestrian ahead
    ped = track(106.0, 0.0, type=OT.PEDESTRIAN, heading=0.0)
    car = track(120.0, 0.0, heading=0.0)
    gap, row = corridor_gaps(scenario([e, ped, car]))
    np.testing.assert_allclose(gap, 6.0 - 0.25 - 2.0)
    assert (row == 1).all()
    gap, row = corridor_gaps(scenario([e, ped, car]), types=(OT.VEHICLE,))
    np.testing.assert_allclose(gap, 20.0 - 2.25 - 2.0)


def test_time_headway_only_when_moving():
    np.testing.assert_allclose(time_headway(np.array([10.0, 10.0, np.nan, 10.0]), np.array([5.0, 0.2, 5.0, 0.5])),
                               [2.0, np.nan, np.nan, 20.0])


# --- the others ------------------------------------------------------------------------------------


def test_exo_speed_change_near_and_far(straight):
    e = ego(100.0, EAST_1, vx=0.0, vy=0.0, heading=0.0)  # parked
    # near: within 10 m of the ego all the time (3.5 m to the side, -8..+8.4 m along), braking at 0.12
    v0, a = 2.0, 0.12
    near = track(92.0 + v0 * TIME - a / 2 * TIME ** 2, EAST_1 + 3.5, vx=v0 - a * TIME, vy=0.0, heading=0.0)
    # far: more than 30 m away all the time, speeding up at 0.3 (westbound)
    far = track(300.0 - (2.0 * TIME + 0.15 * TIME ** 2), 5.25, vx=-(2.0 + 0.3 * TIME), vy=0.0, heading=np.pi)
    mid = track(120.0, EAST_1, vx=0.0, vy=0.0, heading=0.0)  # 20 m: neither near nor far
    ped = track(100.0, -12.0, type=OT.PEDESTRIAN, vx=0.0, vy=0.0, heading=0.0)  # 6.75 m: near, standing
    sc = scenario([e, near, far, mid, ped])
    d = ego_distance(sc)
    assert np.isnan(d[0]).all() and (d[1] <= 10).all() and (d[2] > 30).all()
    st = ego_scenario_stats(sc, straight)
    veh = st.reaction[0, 0]  # raw, vehicles
    assert veh[0, 0] == T and veh[1, 0] == T  # near frames, far frames
    assert veh[0, 4] / veh[0, 3] == pytest.approx(-a)  # mean acceleration near
    assert veh[0, 5] / veh[0, 3] == pytest.approx(a)  # mean deceleration near
    assert veh[1, 4] / veh[1, 3] == pytest.approx(0.3)
    assert veh[1, 5] == pytest.approx(0.0)
    assert veh[0, 2] / veh[0, 1] == pytest.approx(np.mean(v0 - a * TIME))  # mean speed near
    assert st.reaction_frames[0].tolist() == [3 * T, 0, T]  # vehicle, cyclist, pedestrian
    assert st.reaction_frames[1].tolist() == [3 * (T - 10), 0, T - 10]  # settled: first 3 s left out

    acc = EgoBehaviourAccumulator()
    acc.add(st)
    fig = acc.summary(n_boot=0)["figures"]
    assert fig["vehicle_accel_mean_mps2_near"]["value"] == pytest.approx(-a)
    assert fig["vehicle_accel_mean_mps2_far"]["value"] == pytest.approx(0.3)
    assert fig["vehicle_accel_mean_mps2_near_minus_far"]["value"] == pytest.approx(-a - 0.3)
    assert fig["vehicle_decel_mean_mps2_near_minus_far"]["value"] == pytest.approx(a)
    assert fig["vehicle_speed_mean_mps_far"]["value"] == pytest.approx(np.mean(2.0 + 0.3 * TIME))
    assert fig["vehicle_near_frame_share"]["value"] == pytest.approx(1 / 3)
    assert fig["pedestrian_near_frame_share"]["value"] == 1.0
    assert fig["cyclist_near_frame_share"]["value"] is None  # no cyclist
    assert fig["all_near_frame_share"]["value"] == pytest.approx(2 / 4)
    assert fig["stop_frame_rate"]["value"] == 1.0 and fig["stop_events_per_scenario"]["value"] == 0.0


def test_settled_figures_leave_out_the_entry_transient(straight):
    e = ego(100.0, EAST_1, vx=0.0, vy=0.0, heading=0.0)
    # enters at frame 30, 150 m away, speeding up at 1 m/s^2 for 3 s, then cruising
    k = np.arange(T)
    v = np.where(k < 40, 1.0 + 1.0 * (k - 30) * DT, 1.0 + 9 * DT)
    entering = track(250.0 - np.cumsum(v) * DT, 5.25, vx=-v, vy=0.0, heading=np.pi, valid=k >= 30)
    steady = track(300.0 - (2.0 * TIME + 0.15 * TIME ** 2), 5.25, vx=-(2.0 + 0.3 * TIME), vy=0.0, heading=np.pi)
    acc = EgoBehaviourAccumulator()
    acc.add(ego_scenario_stats(scenario([e, entering, steady]), straight))
    fig = acc.summary(n_boot=0)["figures"]
    # raw: the entering agent's 1 m/s^2 counts (forward difference at frame 30, central to 38, half at
    # 39, 0 after); settled: its frames 30-39 and the steady agent's 0-9 are left out
    assert fig["vehicle_accel_mean_mps2_far"]["value"] == pytest.approx((50 * 0.3 + 9.5) / 70)
    assert fig["settled_vehicle_accel_mean_mps2_far"]["value"] == pytest.approx(40 * 0.3 / 50)
    assert fig["settled_all_accel_mean_mps2_far"]["value"] == pytest.approx(40 * 0.3 / 50)
    assert fig["settled_vehicle_accel_mean_mps2_near"]["value"] is None  # nobody near


def test_collisions_match_metrics_collisions(straight):
    e = cruise()
    a = track(200.0, 5.25, vx=0.0, vy=0.0, heading=0.0)
    b = track(201.0, 6.0, vx=0.0, vy=0.0, heading=0.0)  # overlaps a
    c = track(e["x"] + 3.0, EAST_1, vx=8.0, vy=0.0)  # overlaps the ego
    sc = scenario([e, a, b, c])
    st = ego_scenario_stats(sc, straight)
    assert st.exo_hit == int(exo_collisions(sc).sum()) == 2
    assert st.exo_eligible == 3 and st.ego_collision
    assert not ego_scenario_stats(scenario([e, a, b]), straight).ego_collision


def test_scenario_without_ego_is_counted_and_skipped(straight):
    sc = scenario([track(10.0 + 5 * TIME, EAST_1, vx=5.0, vy=0.0)])
    assert ego_scenario_stats(sc, straight) is None
    acc = EgoBehaviourAccumulator()
    acc.add(None)
    out = acc.summary(n_boot=10)
    assert out["num_scenarios"] == 1 and out["scenarios_with_ego"] == 0 and out["ego_frames"] == 0
    assert out["figures"]["ego_speed_mean_mps"] == {"value": None, "ci": [None, None]}


# --- aggregation -----------------------------------------------------------------------------------


def test_histogram_quantiles():
    h = Histogram(0.0, 10.0, 0.01)
    h.add(np.array([1.0] * 90 + [9.0] * 10 + [np.nan]))
    s = h.summary()
    assert s["count"] == 100 and s["mean"] == pytest.approx(1.8)
    assert abs(s["p50"] - 1.0) <= 0.01 and abs(s["p95"] - 9.0) <= 0.01
    h.add(np.array([-1.0, 11.0]))
    assert h.counts[0] == 1 and h.counts[-1] == 1


def test_bootstrap_intervals():
    col = {c: i for i, c in enumerate(ROW_COLUMNS)}
    rows = np.zeros((200, len(ROW_COLUMNS)))
    rows[:, col["one"]] = 1
    rows[:, col["ego_frames"]] = 50
    rows[:, col["speed_sum"]] = 50 * 6.0  # every scenario at 6 m/s: the interval collapses
    rng = np.random.default_rng(1)
    rows[:, col["stop_events"]] = rng.poisson(2.0, 200)
    ci = bootstrap_ratios(rows, n_boot=500, seed=3)
    assert ci["ego_speed_mean_mps"] == pytest.approx((6.0, 6.0))
    mean, sd = rows[:, col["stop_events"]].mean(), rows[:, col["stop_events"]].std()
    lo, hi = ci["stop_events_per_scenario"]
    assert lo < mean < hi
    assert hi - lo == pytest.approx(2 * 1.96 * sd / np.sqrt(200), rel=0.2)  # the normal interval's width
    assert bootstrap_ratios(rows, n_boot=500, seed=3) == ci  # fixed seed, same interval
    assert ci["gap_mean_m"] == (None, None)  # no lead anywhere
    assert bootstrap_ratios(rows[:0])["ego_speed_mean_mps"] == (None, None)


def test_episode_rows_sum_the_windows_of_an_episode():
    rows = np.arange(4 * len(ROW_COLUMNS), dtype=float).reshape(4, -1)
    out = episode_rows(rows, ["b", "a", "b", ("s", 1)])
    np.testing.assert_array_equal(out, np.stack([rows[0] + rows[2], rows[1], rows[3]]))
    assert episode_rows(rows[:0], []).shape == (0, len(ROW_COLUMNS))


def test_bootstrap_difference_of_two_stores():
    col = {c: i for i, c in enumerate(ROW_COLUMNS)}

    def rows(speed: np.ndarray) -> np.ndarray:
        r = np.zeros((speed.size, len(ROW_COLUMNS)))
        r[:, col["one"]] = 1
        r[:, col["ego_frames"]] = 50
        r[:, col["speed_sum"]] = 50 * speed
        return r

    rng = np.random.default_rng(2)
    a, b = rows(rng.normal(5.0, 1.0, 300)), rows(rng.normal(5.5, 1.0, 400))
    d = bootstrap_differences(a, b, n_boot=500)
    true = b[:, col["speed_sum"]].sum() / (50 * 400) - a[:, col["speed_sum"]].sum() / (50 * 300)
    fig = d["ego_speed_mean_mps"]
    assert fig["value"] == pytest.approx(true)
    lo, hi = fig["ci"]
    assert lo < true < hi and lo > 0  # half a m/s apart: the interval excludes 0
    assert hi - lo == pytest.approx(2 * 1.96 * np.sqrt(1 / 300 + 1 / 400), rel=0.2)
    same = bootstrap_differences(a, a, n_boot=200)["ego_speed_mean_mps"]
    assert same["value"] == 0.0 and same["ci"][0] < 0 < same["ci"][1]
    assert d["gap_mean_m"] == {"value": None, "ci": [None, None]}


def test_store_smoke(tmp_path, straight):
    root = tmp_path / "store"
    w = StoreWriter(root)
    w.write_map(straight)
    e = cruise()
    lead = track(e["x"] + 20.0, EAST_1, vx=8.0, vy=0.0, length=4.5)
    shift = _shift(EAST_1, -1.75)
    hand = [scenario([shift], sid="a"), scenario([e, lead], sid="b", split="train"),
            scenario([cruise(v=4.0)], sid="c", map_id="not_in_store", split="train")]
    w.write_shard("a", hand)
    w.write_map(builtin_map("builtin_4way"))
    w.write_shard("b", synthetic_scenarios(builtin_map("builtin_4way"), 3, rng_seed=0, T=T, obs_len=OBS,
                                           frame_dt=DT, split="val"))
    store = ScenarioStore(root)
    d = ego_behaviour_stats(store, progress=False, n_boot=50)
    json.dumps(d, allow_nan=False)
    o = d["overall"]
    assert d["num_scenarios"] == o["num_scenarios"] == 6 and o["ego_frames"] == 6 * T
    assert d["maps_missing"] == ["not_in_store"] and o["scenarios_with_map"] == 5
    # the three hand-built scenarios have no seed (one episode each); the synthetic ones share seed 0
    assert o["bootstrap_episodes"] == 4 and d["per_map"]["builtin_4way"]["bootstrap_episodes"] == 1
    assert sorted(d["per_map"]) == ["builtin_4way", "builtin_straight", "not_in_store"]
    s = d["per_map"]["builtin_straight"]
    assert s["num_scenarios"] == 2 and s["ego_frames"] == 2 * T
    expected = (np.hypot(shift["vx"], shift["vy"]).sum() + 8.0 * T) / (2 * T)
    assert s["figures"]["ego_speed_mean_mps"]["value"] == pytest.approx(expected)
    assert s["lane_changes"] == {"left": 1, "right": 0}
    assert s["figures"]["lane_changes_per_scenario"]["value"] == 0.5
    assert s["figures"]["lead_frame_rate"]["value"] == 0.5
    assert s["gap_m"]["count"] == T and abs(s["gap_m"]["p50"] - 15.75) <= 0.01
    lo, hi = o["figures"]["ego_speed_mean_mps"]["ci"]
    assert lo <= o["figures"]["ego_speed_mean_mps"]["value"] <= hi
    assert d["per_map"]["not_in_store"]["figures"]["lane_changes_per_scenario"]["value"] is None
    assert d["per_map"]["not_in_store"]["figures"]["ego_speed_mean_mps"]["value"] == pytest.approx(4.0)
    assert ego_behaviour_accumulate(store).rows().shape == (6, len(ROW_COLUMNS))
    assert ego_behaviour_accumulate(store).rows("builtin_straight").shape == (2, len(ROW_COLUMNS))
    assert ego_behaviour_accumulate(store).episode_rows().shape == (4, len(ROW_COLUMNS))
    val = ego_behaviour_stats(store, split="val", progress=False, n_boot=0)
    assert val["num_scenarios"] == 4 and list(val["per_map"]) == ["builtin_4way", "builtin_straight"]
    assert EgoParams().stop_speed == d["params"]["stop_speed"] == 0.5
