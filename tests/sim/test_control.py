"""Low-level control and kinematics (wm_bench.sim.control) against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from wm_bench.sim.consts import make_consts
from wm_bench.sim.control import (bicycle_step, crowd_steer, crowd_target_speed, ego_speed_pid, ego_steer,
                                         heading_error, pedal, ped_velocity, pure_pursuit, speed_pid, wrap_angle)
from wm_bench.sim.gamma import box_corners
from wm_bench.sim.simulator import _corners


def test_target_speed_clip_of_do_control():
    # cars: [speed - 2, min(speed + 1, 4)]
    assert crowd_target_speed(10.0, 3.0, 2.0, 1.0, 4.0) == 4.0
    assert crowd_target_speed(0.0, 3.0, 2.0, 1.0, 4.0) == 1.0
    assert crowd_target_speed(2.5, 3.0, 2.0, 1.0, 4.0) == 2.5
    # above the cap the upper bound wins over the lower one (6 - 2 = 4 > min(7, 4) = 4 -> 4)
    assert crowd_target_speed(6.0, 6.5, 2.0, 1.0, 4.0) == 4.0
    # bikes: [speed - 1.5, min(speed + 1, 2)]
    assert crowd_target_speed(5.0, 0.5, 1.5, 1.0, 2.0) == 1.5


def test_speed_pid_and_pedals():
    u, integ, err = speed_pid(4.0, 3.0, 0.5, 2.0, True, 0.96, 0.4, 0.16, 0.05)
    # err 1; integral 0.5 + 1 * 0.05; derivative (1 - 2) / 0.05 = -20
    assert err == 1.0 and integ == pytest.approx(0.55)
    assert u == pytest.approx(0.96 + 0.4 * 0.55 - 0.16 * 20.0)
    u0, _, _ = speed_pid(4.0, 3.0, 0.0, 0.0, False, 0.96, 0.0, 0.16, 0.05)  # no derivative before a first error
    assert u0 == pytest.approx(0.96)
    assert pedal(u, 3.0, 6.0) == -6.0  # brake saturates at 1
    assert pedal(0.5, 3.0, 6.0) == 1.5
    assert pedal(1.7, 3.0, 6.0) == 3.0
    assert pedal(-0.25, 3.0, 6.0) == -1.5


def test_ego_speed_pid():
    u, integ, err, has, stop = ego_speed_pid(0.0, 0.3, 1.0, 1.0, True, 1.2, 0.5, 0.2, 0.8, 0.99, -6, 2, 0.5, 0.05)
    assert stop and not has and (u, integ, err) == (0.0, 0.0, 0.0)  # full brake, PID reset
    u, integ, err, has, stop = ego_speed_pid(10.0, 0.0, 1.0, 0.0, False, 1.2, 0.5, 0.2, 0.8, 0.99, -6, 2, 0.5, 0.05)
    assert not stop and has and err == 2.0  # error clipped to [-6, 2]
    assert integ == pytest.approx(2.0 * 0.05 + 0.99 * 1.0)
    assert u == pytest.approx(0.8 * (1.2 * 2.0 + 0.5 * integ))


def test_angles_and_steering():
    assert wrap_angle(1.5 * np.pi) == pytest.approx(-0.5 * np.pi)
    assert heading_error(np.cos(-3.0), np.sin(-3.0), 3.0) == pytest.approx(2 * np.pi - 6.0)
    assert heading_error(0.0, 0.0, 1.0) == 0.0
    g = np.deg2rad(20.0)
    assert crowd_steer(np.cos(g), np.sin(g), 0.0, 1.5, np.pi / 4) == pytest.approx(np.deg2rad(30.0))
    assert crowd_steer(np.cos(-2 * g), np.sin(-2 * g), 0.0, 1.5, np.pi / 4) == pytest.approx(-np.pi / 4)
    # ego gamma-mode law: clip(1.5 * 40 deg, 45 deg) * 0.643, under the 70 deg range
    assert ego_steer(np.cos(2 * g), np.sin(2 * g), 0.0, 1.5, 0.643, np.deg2rad(70)) == pytest.approx(np.pi / 4 * 0.643)


def test_pure_pursuit_geometry():
    path = np.stack([np.arange(1.0, 50.0), np.zeros(49)], axis=1)
    assert pure_pursuit(0.0, 0.0, 0.0, 2.0, path, len(path), 5.0, 1.0, 1.2) == pytest.approx(0.0)
    # 1 m right of the path: rear axle (-1, -1), the 5 m circle meets y = 0 at x = -1 + sqrt(24),
    # local offset (sqrt(24), 1), wheel angle atan(2 * 2 * 1 / 25), times the second normalisation.
    got = pure_pursuit(0.0, -1.0, 0.0, 2.0, path, len(path), 5.0, 0.643, 1.2)
    assert got == pytest.approx(np.arctan(4.0 / 25.0) * 0.643)
    assert pure_pursuit(0.0, -1.0, 0.0, 2.0, path, len(path), 5.0, 1.0, 0.1) == pytest.approx(0.1)  # clipped


def test_bicycle_straight_and_circle():
    x, y, h, v, vx, vy = bicycle_step(0.0, 0.0, 0.0, 2.0, 0.0, 1.0, 2.7, 0.1)
    assert (v, x, y, h) == (pytest.approx(2.1), pytest.approx(0.21), 0.0, 0.0)
    assert (vx, vy) == (pytest.approx(2.1), 0.0)
    assert bicycle_step(0.0, 0.0, 0.0, 0.5, 0.0, -6.0, 2.7, 0.1)[3] == 0.0  # no reverse
    # Constant steering: the centre moves on a circle of radius (L / 2) / sin(beta).
    L, steer, speed, dt = 2.7, 0.3, 4.0, 1e-3
    beta = np.arctan(0.5 * np.tan(steer))
    R = 0.5 * L / np.sin(beta)
    centre = np.array([-R * np.sin(beta), R * np.cos(beta)])  # left of the initial velocity direction
    x, y, h = 0.0, 0.0, 0.0
    for _ in range(int(2 * np.pi * R / speed / dt)):
        x, y, h, _, _, _ = bicycle_step(x, y, h, speed, steer, 0.0, L, dt)
        assert abs(np.hypot(x - centre[0], y - centre[1]) - R) < 0.02
    assert np.hypot(x, y) < 0.05  # back at the start after one turn


def test_ped_velocity_clip():
    assert ped_velocity(3.0, 4.0, 1.0) == (pytest.approx(0.6), pytest.approx(0.8))
    assert ped_velocity(0.3, 0.4, 1.0) == (0.3, 0.4)
    assert ped_velocity(0.0, 0.0, 1.0) == (0.0, 0.0)


@pytest.mark.parametrize("ped", [False, True])
def test_kernel_boxes_match_gamma_box_corners(sim_params, ped):
    c = make_consts(sim_params, "gamma")
    pos, h, L, W = np.array([[3.0, -2.0]]), np.array([0.7]), np.array([4.4]), np.array([1.9])
    kind = np.array([2 if ped else 0])
    want = box_corners(pos, h, L, W, kind, sim_params.gamma)[0]
    out = np.empty((4, 2))
    _corners(3.0, -2.0, 0.7, 4.4, 1.9, ped, c, out)
    np.testing.assert_allclose(out, want, atol=1e-12)
