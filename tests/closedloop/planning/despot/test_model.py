"""The DESPOT world model and tree kernels against hand-computed values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wm_bench.closedloop.planning.despot import model as M
from wm_bench.closedloop.planning.despot.tree import Tree, gather_history

PATH = np.stack([np.arange(0.0, 60.0), np.zeros(60)], -1)  # straight along +x


def params() -> np.ndarray:
    p = np.zeros(M.P_LEN)
    vals = {M.P_DT: 0.3, M.P_ACC: 3.0, M.P_VMAX: 6.0, M.P_NOISE: 0.05, M.P_WHEELBASE: 2.45,
            M.P_MAX_STEER: math.radians(70), M.P_PURSUIT: 5.0, M.P_EGO_HL: 1.9, M.P_EGO_HW: 0.975, M.P_M_SIDE: 0.8,
            M.P_M_FRONT: 3.0, M.P_M_BACK: 0.8, M.P_PED_EXTRA: 0.25, M.P_COS_FRONT: math.cos(math.radians(70)),
            M.P_CRASH: -3000.0, M.P_CRASH_BASE: 0.5, M.P_DECEL_PEN: -0.1, M.P_VEL_FACTOR: 4.0, M.P_DP_BRAKE: 2.0,
            M.P_DP_SLOW: 4.0, M.P_DP_LAT: 1.0, M.P_GAMMA: 0.95, M.P_CRASH_MIN_V: 0.001, M.P_DP_STOP: 0.0}
    for k, v in vals.items():
        p[k] = v
    return p


def test_ego_step_moves_at_the_current_speed_then_accelerates() -> None:
    p = params()
    x, y, h, v = M.ego_step(10.0, 0.0, 0.0, 4.0, M.A_ACC, 0.5, PATH, 60, p)
    assert (x, y, h) == pytest.approx((11.2, 0.0, 0.0), abs=1e-9)  # 4 m/s x 0.3 s on the straight path
    assert v == pytest.approx(4.9)  # + 3 m/s^2 x 0.3 s
    assert M.ego_step(10.0, 0.0, 0.0, 4.0, M.A_ACC, 0.01, PATH, 60, p)[3] == 4.0  # noise drops the acceleration
    assert M.ego_step(10.0, 0.0, 0.0, 5.5, M.A_ACC, 0.5, PATH, 60, p)[3] == 6.0   # clipped at VEL_MAX
    assert M.ego_step(10.0, 0.0, 0.0, 0.5, M.A_DEC, 0.5, PATH, 60, p)[3] == 0.0   # and at 0
    # Off the path to the left: pure pursuit turns right (heading decreases).
    assert M.ego_step(10.0, 1.0, 0.0, 4.0, M.A_KEEP, 0.5, PATH, 60, p)[2] < 0.0


def test_collision_margins_and_in_front_cone() -> None:
    p = params()
    hx, hy = np.array([2.5]), np.array([1.2])
    car = lambda x, y: (np.array([[x, y]]), np.array([0.0]))  # noqa: E731
    # Ego front + margin at 1.9 + 3.0 = 4.9 m; the car's rear corner at x - 2.5.
    assert M.in_collision(0.0, 0.0, 0.0, *car(7.3, 0.0), hx, hy, np.array([False]), p)
    assert not M.in_collision(0.0, 0.0, 0.0, *car(7.5, 0.0), hx, hy, np.array([False]), p)
    # Side margin 0.975 + 0.8 = 1.775 m; the car's near side at y - 1.2.
    assert M.in_collision(0.0, 0.0, 0.0, *car(3.0, 2.9), hx, hy, np.array([False]), p)
    assert not M.in_collision(0.0, 0.0, 0.0, *car(3.0, 3.1), hx, hy, np.array([False]), p)
    # Behind the ego (outside the 70 deg cone): never a search collision, however close.
    assert not M.in_collision(0.0, 0.0, 0.0, *car(-3.0, 0.0), hx, hy, np.array([False]), p)
    # Pedestrian: the point inside the grown box + 0.25 m.
    ped = np.array([True])
    assert M.in_collision(0.0, 0.0, 0.0, np.array([[5.1, 0.0]]), np.zeros(1), hx, hy, ped, p)
    assert not M.in_collision(0.0, 0.0, 0.0, np.array([[5.2, 0.0]]), np.zeros(1), hx, hy, ped, p)


def test_reward_and_upper_bound_by_hand() -> None:
    p = params()
    assert M.step_reward(True, 2.0, 1.1, M.A_DEC, p) == (pytest.approx(-3000 * 4.5), True)
    assert M.step_reward(True, 0.0, 0.0, M.A_KEEP, p) == (pytest.approx(-4.0), False)  # a stopped ego is not hit
    assert M.step_reward(False, 3.0, 2.1, M.A_DEC, p)[0] == pytest.approx(4 * (2.1 - 6) / 6 - 0.1)
    # From 4.2 m/s: 5.1, 6.0, 6.0 ... over 3 steps.
    assert M.upper_bound(4.2, 3, p) == pytest.approx(4 * (5.1 - 6) / 6)
    assert M.upper_bound(6.0, 5, p) == 0.0


def test_default_policy_bands() -> None:
    p = params()
    hx, hy = np.array([2.5]), np.array([1.0])
    # Gap = x - 1.9 - 3.0 - 2.5 from the front of the search box.
    act = lambda x, v=3.0: M.default_action(0.0, 0.0, 0.0, v, np.array([[x, 0.0]]), hx, hy, p)  # noqa: E731
    assert act(8.9) == M.A_DEC and act(10.9) == M.A_KEEP and act(12.0) == M.A_ACC and act(12.0, 6.0) == M.A_KEEP
    assert M.default_action(0.0, 0.0, 0.0, 3.0, np.array([[8.0, 4.5]]), hx, hy, p) == M.A_ACC  # beside, not ahead
    assert act(10.5) == M.A_KEEP  # gap 3.1 m
    p[M.P_DP_STOP] = 1.0
    assert act(10.5) == M.A_DEC  # gap 3.1 m - 1.5 m of braking distance from 3 m/s


def test_history_is_rebuilt_from_parent_pointers() -> None:
    """A depth-2 node: its last two frames are itself and its parent, before them the real history shifted."""
    K, N, T = 2, 1, 5
    t = Tree(16, K, N)
    scen = np.arange(K)
    z = np.zeros(K, np.bool_)
    t.add(-1, -1, scen, np.zeros((K, 4)), np.zeros((K, N, 2)), np.zeros((K, N)), z)
    e1 = np.array([[1.0, 0.0, 0.1, 3.0], [1.5, 0.0, 0.1, 3.0]])
    t.add(0, 0, scen, e1, np.full((K, N, 2), 10.0), np.zeros((K, N)), z)
    e2 = e1 + 1.0
    node = t.add(1, 0, scen[1:], e2[1:], np.full((1, N, 2), 12.0), np.zeros((1, N)), z[1:])
    hist = np.zeros((N + 1, T, 2))
    hist[:, :, 0] = np.arange(T) - 4.0  # real frames: x = -4 .. 0
    valid, hh, hv = np.ones((N + 1, T), np.bool_), np.zeros((N + 1, T)), np.zeros((N + 1, T, 2))
    xy, ok, h, v = np.empty((1, N + 1, T, 2)), np.empty((1, N + 1, T), np.bool_), np.empty((1, N + 1, T)), \
        np.empty((1, N + 1, T, 2))
    gather_history(np.array([node]), np.array([1]), 0, np.empty((1, 1, N + 1, 2)), np.empty((1, 1, N + 1)), t.parent,
                   t.depth, t.ego, t.exo, t.exo_h, hist, valid, hh, hv, 0.3, xy, ok, h, v)
    assert xy[0, 0, :, 0].tolist() == [-2.0, -1.0, 0.0, 10.0, 12.0]   # exo row
    assert xy[0, 1, :, 0].tolist() == [-2.0, -1.0, 0.0, 1.5, 2.5]     # the ego row (scenario 1's states)
    assert h[0, 1, 3:].tolist() == [0.1, 1.1]
    assert v[0, 0, 4].tolist() == pytest.approx([2.0 / 0.3, 2.0 / 0.3])  # (10, 10) -> (12, 12)
    assert ok.all()


def test_tree_memory_is_fixed_by_the_cap() -> None:
    small, big = Tree(100, 5, 20), Tree(1000, 5, 20)
    per_node = small.nbytes / 100
    assert big.nbytes == pytest.approx(1000 * per_node)
    assert 2000 < per_node < 3500  # ~2.7 kB with 5 scenarios and 20 agents (the conf's comment)
    with pytest.raises(ValueError):
        Tree(10, 5, 20)  # no room for one expansion


def test_steering_looks_ahead_from_where_the_ego_is_on_the_root_path() -> None:
    # The search keeps the root's path while its ego moves down it: 20 m along a straight path, the
    # ego still steers straight (the look-ahead is taken from the nearest point, not the path's start).
    p = params()
    assert M.nearest_ahead(20.2, 0.3, PATH, 60) == 20
    assert M.nearest_ahead(-3.0, 0.0, PATH, 60) == 0
    assert M.nearest_ahead(80.0, 0.0, PATH, 60) == 59
    x, y, h, v = M.ego_step(20.0, 0.0, 0.0, 5.0, M.A_KEEP, 0.5, PATH, 60, p)
    assert (y, h) == pytest.approx((0.0, 0.0), abs=1e-12) and x == pytest.approx(21.5)
    bent = np.stack([np.arange(0.0, 60.0), np.where(np.arange(60.0) > 30, np.arange(60.0) - 30, 0.0)], -1)
    assert M.ego_step(28.0, 0.0, 0.0, 5.0, M.A_KEEP, 0.5, bent, 60, p)[2] > 0.0  # turns into the left bend ahead


def test_a_rollout_along_known_positions_is_the_step_batch_loop() -> None:
    p = params()
    rng = np.random.default_rng(0)
    N, L = 3, 6
    exo0 = np.array([[30.0, 0.0], [12.0, 6.0], [40.0, -5.0]])
    traj = exo0[None, :, None, :] + np.cumsum(rng.normal(0.0, 0.4, (1, N, L, 2)), axis=2)
    u = np.array([0.5, 0.01, 0.7, 0.9, 0.02, 0.6])  # the noise fires at steps 1 and 4
    hx, hy, ped = np.full(N, 2.5), np.full(N, 1.2), np.zeros(N, bool)
    value, taken = M.rollout_one(10.0, 0.0, 0.0, 5.0, exo0, np.zeros(N), traj, 0, 0, L, u, hx, hy, ped, PATH, 60, p)
    ego, exo, exo_h, want = np.array([[10.0, 0.0, 0.0, 5.0]]), exo0[None].copy(), np.zeros((1, N)), 0.0
    for j in range(L):
        nxt = np.ascontiguousarray(traj[:, :, j])
        nh = np.empty((1, N))
        M.exo_headings(exo, exo_h, nxt, nh)
        out, r, term = np.empty((1, 4)), np.empty(1), np.empty(1, bool)
        M.step_batch(ego, np.full(1, -1), u[j:j + 1], exo, nxt, nh, hx, hy, ped, PATH, 60, p, out, r, term)
        want += 0.95 ** j * r[0]
        ego, exo, exo_h = out, nxt, nh
    assert taken == L and value == want


def test_equal_rollouts_of_a_node_are_copied_and_counted() -> None:
    # Scenarios of one node in the same state, meeting the same positions, whose noise fires at the
    # same steps have the same rollout: bounds_along copies it (and still counts its steps).
    from wm_bench.closedloop.planning.despot.tree import bounds_along

    p = params()
    K, N, L = 4, 2, 5
    t = Tree(16, K, N)
    t.add(-1, -1, np.arange(K), np.tile([10.0, 0.0, 0.0, 2.0], (K, 1)), np.tile([[30.0, 0.0], [15.0, 8.0]], (K, 1, 1)),
          np.zeros((K, N)), np.zeros(K, bool))
    paths = np.tile(np.array([[30.0, 0.0], [15.0, 8.0]])[None, :, None, :], (1, 1, L, 1))
    paths[0, 0, :, 0] += np.arange(1, L + 1) * 1.5  # the car ahead drives away: the ego accelerates
    u = np.full((K, L), 0.5)
    u[3, 2] = 0.01  # scenario 3's noise fires at step 2: a rollout of its own
    alive = np.zeros(L, np.int64)
    hx, hy, ped = np.full(N, 2.5), np.full(N, 1.2), np.zeros(N, bool)
    bounds_along(0, 1, paths, np.zeros(K, np.int64), 0, L, L, u, 0.25, hx, hy, ped, PATH, 60, p, t.member, t.term,
                 t.ego, t.exo, t.exo_h, t.l0, t.u0, t.lo, t.up, alive)
    one = [M.rollout_one(10.0, 0.0, 0.0, 2.0, t.exo[0, s], t.exo_h[0, s], paths, 0, 0, L, u[s], hx, hy, ped, PATH,
                         60, p) for s in range(K)]
    assert one[3][0] != one[0][0]
    assert t.l0[0] == 0.25 * (((one[0][0] + one[1][0]) + one[2][0]) + one[3][0])
    np.testing.assert_array_equal(alive, [sum(taken > j for _, taken in one) for j in range(L)])
