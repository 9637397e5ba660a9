"""GAMMA velocity step: reduction to ORCA, polygon VO by hand, responsibility, attention,
kinematic cone, lane constraints and fixed (ego-like) agents."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from wm_bench.sim.gamma import (
    AgentKind,
    GammaFlags,
    box_corners,
    gamma_velocities,
    load_gamma_params,
    responsibility_share,
)
from wm_bench.sim.orca import orca_velocities
from wm_bench.sim.polygon_vo import minkowski_diff, polygon_orca_line
from wm_bench.errors import ValidationError

CAR, BIKE, PED = AgentKind.CAR, AgentKind.BICYCLE, AgentKind.PEDESTRIAN
SIZE = {CAR: (4.5, 1.9), BIKE: (1.8, 0.7), PED: (0.5, 0.5)}
DT = 0.1


@pytest.fixture(scope="module")
def params():
    return load_gamma_params()


def step(params, kind, pos, vel, pref, heading, flags=GammaFlags(), corners=None, ap=None, **kw):
    kind = np.asarray(kind, dtype=np.int64)
    pos, vel, pref = (np.asarray(a, dtype=float).reshape(-1, 2) for a in (pos, vel, pref))
    heading = np.asarray(heading, dtype=float)
    if corners is None:
        length = np.array([SIZE[k][0] for k in kind])
        width = np.array([SIZE[k][1] for k in kind])
        corners = box_corners(pos, heading, length, width, kind, params)
    ap = params.for_agents(kind) if ap is None else ap
    return gamma_velocities(pos, vel, pref, heading, corners, kind, ap, DT,
                            max_sideward_speed=params.max_sideward_speed, flags=flags, **kw)


def random_scene(params, n=60, seed=1):
    rng = np.random.default_rng(seed)
    kind = rng.integers(0, 3, n)
    pos = rng.uniform(0, 40, (n, 2))
    heading = rng.uniform(-np.pi, np.pi, n)
    speed = params.table["untracked_max_speed"][kind] * rng.uniform(0.5, 1.0, n)
    vel = np.stack([np.cos(heading), np.sin(heading)], axis=1) * speed[:, None]
    pref = vel * 1.2 + rng.normal(0, 0.3, (n, 2))
    return kind, pos, vel, pref, heading


def test_config_matches_protocol_table(params) -> None:
    t = params.table
    np.testing.assert_array_equal(t["neighbor_dist"], [11, 8, 8])
    np.testing.assert_array_equal(params.max_neighbors, [20, 20, 20])  # ours; the release: 5 (docs/fidelity.md)
    np.testing.assert_array_equal(t["time_horizon"], [4, 5, 3])
    np.testing.assert_array_equal(t["radius"], [2.5, 1.0, 0.25])
    np.testing.assert_array_equal(t["r_front"], [8, 8, 6])
    np.testing.assert_array_equal(t["r_rear"], [4, 3, 2])
    np.testing.assert_allclose(np.rad2deg(t["max_tracking_angle"]), [45, 45, 90])
    assert params.flags == GammaFlags() and params.max_sideward_speed == 0.05
    with pytest.raises(ValidationError, match="types.car.neighbor_dist"):
        bad = {"types": {"car": {}, "bicycle": {}, "pedestrian": {}}}
        type(params).from_dict(bad, source="x.yaml")


def test_all_off_is_orca_bit_for_bit(params) -> None:
    kind, pos, vel, pref, heading = random_scene(params)
    ap = params.for_agents(kind)
    ours = step(params, kind, pos, vel, pref, heading, flags=GammaFlags.off())
    orca = orca_velocities(pos, vel, pref, ap.radius, ap.max_speed, ap.neighbor_dist,
                           ap.max_neighbors, ap.time_horizon, DT)
    assert ours.tobytes() == orca.tobytes()
    assert not np.allclose(orca, pref)  # agents interact in this scene
    full = step(params, kind, pos, vel, pref, heading)
    assert full.tobytes() == step(params, kind, pos, vel, pref, heading).tobytes()  # deterministic
    assert not np.allclose(full, orca)


def test_minkowski_difference_of_two_boxes() -> None:
    a = np.array([[-1.0, -1], [1, -1], [1, 1], [-1, 1]])
    out = np.empty((8, 2))
    k = minkowski_diff(a + [10.0, 0.0], a, out)
    m = out[:k]
    assert sorted(map(tuple, m)) == [(8, -2), (8, 2), (12, -2), (12, 2)]
    area = 0.5 * np.sum(m[:, 0] * np.roll(m[:, 1], -1) - np.roll(m[:, 0], -1) * m[:, 1])
    assert area == pytest.approx(16.0)  # counter-clockwise


def _line(m: np.ndarray, w, v, inv_tau=0.5, resp=0.5) -> np.ndarray:
    out = np.empty(4)
    polygon_orca_line(m, len(m), w[0], w[1], inv_tau, v[0], v[1], resp, out)
    return out


def test_polygon_vo_lines_by_hand() -> None:
    # Unit-half-width boxes, B 10 m ahead: M = [8, 12] x [-2, 2]; tau = 2 s so M / tau is
    # [4, 6] x [-1, 1], tangent vertices (8, +-2), legs along (8, +-2).
    m = np.array([[8.0, -2], [12, -2], [12, 2], [8, 2]])
    # Inside the VO, between M / tau and M (collision in 1.6 s): nearest is the near edge
    # x = 4, u = (-1, 0); the line x <= 4.5 passes through v + u / 2.
    np.testing.assert_allclose(_line(m, (5, 0), (5, 0)), [4.5, 0, 0, 1], atol=1e-12)
    # Same direction but slow (collision only after 8 s > tau): outside, u = (3, 0), x <= 2.5.
    np.testing.assert_allclose(_line(m, (1, 0), (1, 0)), [2.5, 0, 0, 1], atol=1e-12)
    # Outside the cone above the left leg: q = ((w.d) d), u = q - w, normal = leg's left normal.
    d = np.array([8.0, 2.0]) / np.sqrt(68.0)
    w = np.array([4.0, 3.0])
    u = (w @ d) * d - w
    np.testing.assert_allclose(_line(m, w, w), [*(w + 0.5 * u), *d], atol=1e-12)
    # Nearest boundary point is the corner (4, 1) of M / tau: the normal is along w - corner.
    s = np.sqrt(0.5)
    np.testing.assert_allclose(_line(m, (3.5, 1.5), (3.5, 1.5)), [3.75, 1.25, s, s], atol=1e-12)
    # Overlapping boxes (B at (1.5, 0.5)): M = [-0.5, 3.5] x [-1.5, 2.5]; the nearest edge is
    # x = -0.5, so the line through 0 forbids any velocity towards +x.
    m2 = m - [10.0, 0.0] + [1.5, 0.5]
    np.testing.assert_allclose(_line(m2, (1, 0), (1, 0)), [0, 0, 0, 1], atol=1e-12)


def test_polygon_vo_in_the_full_step(params) -> None:
    a = np.array([[-1.0, -1], [1, -1], [1, 1], [-1, 1]])
    corners = np.stack([a, a + [10.0, 0.0]])
    ap = params.for_agents(np.array([CAR, CAR]))
    ap = replace(ap, time_horizon=np.array([2.0, 2.0]))
    out = step(params, [CAR, CAR], [(0, 0), (10, 0)], [(5, 0), (0, 0)], [(5, 0), (0, 0)],
               [0.0, 0.0], flags=GammaFlags(polygon=True, kinematics=False, responsibility=True,
                                             attention=False),
               corners=corners, ap=ap, fixed=np.array([False, True]))
    np.testing.assert_allclose(out, [(4.5, 0), (0, 0)], atol=1e-12)


def test_car_behind_stopped_car_decelerates(params) -> None:
    fixed = np.array([False, True])  # the stopped car keeps its (zero) velocity
    args = ([CAR, CAR], [(0, 0), (7, 0)], [(4, 0), (0, 0)], [(4, 0), (0, 0)], [0.0, 0.0])
    free = step(params, [CAR], [(0, 0)], [(4, 0)], [(4, 0)], [0.0])
    np.testing.assert_array_equal(free, [(4, 0)])
    out = step(params, *args, fixed=fixed)
    assert np.linalg.norm(out[0]) < 3.0 and out[0, 0] < 3.0
    np.testing.assert_array_equal(out[1], (0, 0))
    # Kerbs on both sides: no room to swerve, so it must brake harder and stay in lane.
    both = np.array([True, False])
    out = step(params, *args, fixed=fixed, lane_left=both, lane_right=both,
               path_forward=np.array([(1.0, 0), (1.0, 0)]))
    assert abs(out[0, 1]) <= 0.05 + 1e-12 and out[0, 0] < 2.1


def test_car_cutting_in_makes_car_slow_or_swerve(params) -> None:
    # B crosses A's path 6 m ahead (it reaches y = 0 in 1 s, while A's front is at x = 7.25).
    out = step(params, [CAR, CAR], [(0, 0), (6, -4)], [(4, 0), (0, 4)], [(4, 0), (0, 4)],
               [0.0, np.pi / 2])
    speed = np.linalg.norm(out[0])
    turn = abs(np.degrees(np.arctan2(out[0, 1], out[0, 0])))
    assert speed < 3.9 or turn > 2.0, out
    assert turn <= 45.0 + 1e-9  # the kinematic cone still holds


def test_responsibility_by_hand() -> None:
    car, ped = 0.3, 0.6
    # d = 5: car weight 1 + 0.75 - 1.5 = 0.25, pedestrian max(0.1, 1 + 1.5 - 3) = 0.1.
    assert responsibility_share(car, ped, 5.0) == pytest.approx(0.25 / 0.35)
    assert responsibility_share(ped, car, 5.0) == pytest.approx(0.1 / 0.35)
    assert responsibility_share(car, ped, 2.5) == pytest.approx(0.5)  # equal weights
    assert responsibility_share(car, ped, 0.0) == pytest.approx(1.75 / 4.25)
    assert responsibility_share(car, ped, 20.0) == pytest.approx(0.5)  # both floored


@pytest.mark.parametrize("polygon", [False, True])
def test_responsibility_splits_the_avoidance(params, polygon: bool) -> None:
    # Head-on car and pedestrian, pref = current velocity and equal horizons: both see the same
    # u (opposite signs), so each one's change is its share times u.
    kind = np.array([CAR, PED])
    pos, vel = [(0, 0), (5, 0.5)], [(2, 0), (-1, 0)]
    ap = replace(params.for_agents(kind), time_horizon=np.array([4.0, 4.0]))
    flags = GammaFlags(polygon=polygon, kinematics=False, responsibility=True, attention=False)
    out = step(params, kind, pos, vel, vel, [0.0, np.pi], flags=flags, ap=ap)
    dv_car, dv_ped = out[0] - vel[0], out[1] - vel[1]
    d = np.hypot(5.0, 0.5)
    share = responsibility_share(0.3, 0.6, d)
    assert np.linalg.norm(dv_car) > 0.1
    np.testing.assert_allclose(dv_car, -share / (1 - share) * dv_ped, atol=1e-9)
    out = step(params, kind, pos, vel, vel, [0.0, np.pi], ap=ap,
               flags=replace(flags, responsibility=False))
    np.testing.assert_allclose(out[0] - vel[0], -(out[1] - vel[1]), atol=1e-9)


def test_attention_ignores_a_car_behind_beyond_r_rear(params) -> None:
    # B is 8 m behind and closing at 4 m/s; the front of its grown box is 4.75 m from A (r_rear = 4).
    args = ([CAR, CAR], [(0, 0), (-8, 0)], [(2, 0), (6, 0)], [(2, 0), (6, 0)], [0.0, 0.0])
    out = step(params, *args)
    np.testing.assert_array_equal(out[0], (2, 0))
    assert out[1, 0] < 5.0  # B sees A ahead (within r_front = 8) and reacts
    out = step(params, *args, flags=replace(GammaFlags(), attention=False))
    assert not np.array_equal(out[0], (2, 0))


def test_kinematic_cone_bounds_car_direction(params) -> None:
    out = step(params, [CAR], [(0, 0)], [(2, 0)], [(0, 3)], [0.0])
    np.testing.assert_allclose(out[0], (1.5, 1.5), atol=1e-12)  # pref projected on the 45° ray
    out = step(params, [CAR], [(0, 0)], [(2, 0)], [(0, 3)], [0.0],
               flags=replace(GammaFlags(), kinematics=False))
    np.testing.assert_array_equal(out[0], (0, 3))
    for k in (BIKE, PED):  # the release adds the cone for tag Car only (of our types)
        np.testing.assert_array_equal(step(params, [k], [(0, 0)], [(1, 0)], [(0, 2)], [0.0])[0],
                                      (0, 2))
    # In a crowd every car's new velocity stays within 45° of its heading where its program is
    # feasible; where it is not, with hard_cone (ours) too, while the release (the cone added
    # after numObstLines) lets LP3 trade it off.
    kind, pos, vel, pref, heading = random_scene(params, n=80, seed=5)
    pos *= 0.5  # crowded: infeasible programs
    for hard in (True, False):
        out, infeasible = step(params, kind, pos, vel, pref, heading, return_infeasible=True,
                               flags=replace(GammaFlags(), hard_cone=hard))
        cars = (kind == CAR) & (np.linalg.norm(out, axis=1) > 1e-9)
        ang = np.abs(np.angle(np.exp(1j * (np.arctan2(out[:, 1], out[:, 0]) - heading))))
        assert np.all(ang[cars & ~infeasible] <= np.pi / 4 + 1e-9)
        assert np.sum(cars & ~infeasible) >= 5 and np.sum(cars & infeasible) >= 3
        assert np.all(ang[cars & infeasible] <= np.pi / 4 + 1e-9) == hard, ang[cars & infeasible]


def test_attention_to_box_sees_a_long_car_beside_a_pedestrian(params) -> None:
    # A stopped car behind-left of a pedestrian: its centre is 3.0 m away (r_rear = 2 m) but its
    # grown box (front 0.75 m ahead of the pedestrian, side 0.35 m to its left) is within reach.
    args = ([PED, CAR], [(0, 0), (-2.5, 1.6)], [(1, 0), (0, 0)], [(0, 1), (0, 0)], [0.0, 0.0])
    fixed = np.array([False, True])
    out = step(params, *args, fixed=fixed)
    assert out[0, 1] < 0.5  # it does not walk into the car's side
    out = step(params, *args, fixed=fixed, flags=replace(GammaFlags(), attention_to_box=False))
    np.testing.assert_array_equal(out[0], (0, 1))  # the release: centre to centre, ignored


def test_lane_constraint_limits_sideways_speed(params) -> None:
    fwd = np.array([(1.0, 0.0)])
    t = np.array([True])
    f = np.array([False])
    out = step(params, [CAR], [(0, 0)], [(3, 0)], [(3, 1)], [0.0], lane_left=t, path_forward=fwd)
    np.testing.assert_allclose(out[0], (3, 0.05), atol=1e-12)
    out = step(params, [CAR], [(0, 0)], [(3, 0)], [(3, -1)], [0.0], lane_right=t, lane_left=f,
               path_forward=fwd)
    np.testing.assert_allclose(out[0], (3, -0.05), atol=1e-12)
    out = step(params, [CAR], [(0, 0)], [(3, 0)], [(3, -1)], [0.0], lane_left=t, path_forward=fwd)
    np.testing.assert_array_equal(out[0], (3, -1))  # only the blocked side is limited
    out = step(params, [CAR], [(0, 0)], [(3, 0)], [(3, 1)], [0.0], lane_left=t,
               path_forward=np.zeros((1, 2)))
    np.testing.assert_array_equal(out[0], (3, 1))  # no route direction, no constraint
    # Lane lines are hard even when the agent constraints are infeasible (LP3).
    kind, pos, vel, pref, heading = random_scene(params, n=80, seed=7)
    pos *= 0.3  # crowded: overlaps and infeasible programs
    rng = np.random.default_rng(0)
    left, right = rng.random(80) < 0.5, rng.random(80) < 0.5
    fwd = np.stack([np.cos(heading), np.sin(heading)], axis=1)
    out = step(params, kind, pos, vel, pref, heading, lane_left=left, lane_right=right,
               path_forward=fwd)
    side = out[:, 1] * fwd[:, 0] - out[:, 0] * fwd[:, 1]  # velocity component to the left
    assert np.all(side[left] <= 0.05 + 1e-9) and np.all(side[right] >= -0.05 - 1e-9)
    assert np.any(np.abs(side[left | right]) > 0.049)  # the constraint was binding somewhere


def test_fixed_agent_keeps_velocity_and_is_still_avoided(params) -> None:
    kind, pos, vel, pref, heading = random_scene(params, seed=2)
    fixed = np.zeros(len(kind), dtype=bool)
    fixed[[0, 5]] = True
    free = step(params, kind, pos, vel, pref, heading)
    out = step(params, kind, pos, vel, pref, heading, fixed=fixed)
    assert out[fixed].tobytes() == vel[fixed].tobytes()
    assert out[~fixed].tobytes() == free[~fixed].tobytes()


def test_control_holds_only_the_keys_the_simulator_reads(params):
    # sim.consts reads max_dt and the car / bicycle speed bounds; pedestrians always clip to their
    # preferred speed (sim.control.ped_velocity), so there is no pedestrian setting
    assert set(params.control) == {"max_dt", "car", "bicycle"}
    assert all(set(params.control[k]) == {"speed_down", "speed_up", "speed_cap"} for k in ("car", "bicycle"))
