"""Low-level control of the agents (protocol 2.4, 2.5) and their kinematics, in numba.

Crowd vehicles (`do_control`): target speed = |GAMMA velocity| clipped to
[speed - speed_down, min(speed + speed_up, speed_cap)]; a speed PID (the release's PD: ki = 0)
gives throttle or brake in [0, 1]; the wheel angle is steer_kp x the heading error (degrees,
between the GAMMA velocity and the vehicle's forward direction) clipped to +-max_steer.
The ego (`send_control_from_vel`, gamma mode): command = min(|GAMMA velocity|, max speed); the
speed error is clipped to [error_min, error_max], the integral decays, the PID output is scaled by
speed_gain; a command of ~0 below stop_speed brakes fully and resets the PID. It steers by pure
pursuit along its path (`pure_pursuit`; the release's planners all do: the GAMMA steering is
computed but not used) or, with ``ego.steering=gamma``, by ego_vehicle.py's gamma-mode P law
(`ego_steer`); both carry the release's second normalisation (x 45 / steer range).

CARLA turns throttle/brake into motion with its vehicle physics; we have none, so (ours) full
throttle gives max_accel and full brake max_decel, with no drag and no reverse gear, and the motion
is a kinematic bicycle about the box centre (slip angle beta = atan(tan(steer) / 2)).
Pedestrians take the GAMMA velocity with its norm clipped to their preferred speed (WalkerControl).
The controllers' dt is capped at `max_dt` (1/20 s, the release's cap).
"""

from __future__ import annotations

import numpy as np
import wm_bench.jitcache  # noqa: F401  (before any @njit: caches keyed on all numba sources)
from numba import njit


@njit(cache=True)
def wrap_angle(a: float) -> float:
    """Angle in [-pi, pi)."""
    return (a + np.pi) % (2.0 * np.pi) - np.pi


@njit(cache=True)
def heading_error(vx: float, vy: float, heading: float) -> float:
    """Signed angle (rad) from the heading to the direction of (vx, vy); 0 for a zero vector."""
    if vx == 0.0 and vy == 0.0:
        return 0.0
    return wrap_angle(np.arctan2(vy, vx) - heading)


@njit(cache=True)
def pedal(u: float, max_accel: float, max_decel: float) -> float:
    """Acceleration from a controller output: throttle = clip(u, 0, 1), brake = clip(-u, 0, 1)."""
    if u >= 0.0:
        return min(u, 1.0) * max_accel
    return -min(-u, 1.0) * max_decel


@njit(cache=True)
def crowd_target_speed(gamma_speed: float, speed: float, down: float, up: float, cap: float) -> float:
    """|v_gamma| clipped to [speed - down, min(speed + up, cap)] (the upper bound wins a conflict)."""
    return min(max(gamma_speed, speed - down), min(speed + up, cap))


@njit(cache=True)
def speed_pid(target: float, speed: float, integ: float, last_err: float, has_err: bool,
              kp: float, ki: float, kd: float, dt: float) -> tuple[float, float, float]:
    """PID output and the new (integral, error) of a crowd vehicle."""
    err = target - speed
    integ = integ + err * dt
    u = kp * err + ki * integ
    if has_err and dt > 0.0:
        u += kd * (err - last_err) / dt
    return u, integ, err


@njit(cache=True)
def crowd_steer(gvx: float, gvy: float, heading: float, kp: float, max_steer: float) -> float:
    """Wheel angle (rad): kp x heading error, clipped to +-max_steer."""
    e = heading_error(gvx, gvy, heading)
    return min(max(kp * e, -max_steer), max_steer)


@njit(cache=True)
def ego_speed_pid(command: float, speed: float, integ: float, last_err: float, has_err: bool, kp: float,
                  ki: float, kd: float, gain: float, decay: float, err_min: float, err_max: float,
                  stop_speed: float, dt: float) -> tuple[float, float, float, bool, bool]:
    """The ego's speed loop: (output u, integral, error, has_error, full_stop)."""
    if command < 1e-5 and speed < stop_speed:
        return 0.0, 0.0, 0.0, False, True
    err = min(max(command - speed, err_min), err_max)
    integ = err * dt + decay * integ
    u = kp * err + ki * integ
    if has_err and dt > 0.0:
        u += kd * (err - last_err) / dt
    return gain * u, integ, err, True, False


@njit(cache=True)
def ego_steer(gvx: float, gvy: float, heading: float, kp: float, scale: float, max_steer: float) -> float:
    """Wheel angle (rad) of the ego: clip(clip(kp x error, +-45 deg) x scale, +-max_steer)."""
    e = heading_error(gvx, gvy, heading)
    lim = np.pi / 4.0
    return min(max(min(max(kp * e, -lim), lim) * scale, -max_steer), max_steer)


@njit(cache=True)
def bicycle_step(x: float, y: float, heading: float, speed: float, steer: float, accel: float,
                 wheelbase: float, dt: float) -> tuple[float, float, float, float, float, float]:
    """Kinematic bicycle about the box centre: new (x, y, heading, speed, vx, vy).

    The speed is updated first (no reverse), then the pose moves with it; the centre lies half a
    wheelbase behind the front axle, so the slip angle is atan(tan(steer) / 2).
    """
    speed = max(0.0, speed + accel * dt)
    beta = np.arctan(0.5 * np.tan(steer))
    if wheelbase > 0.0:
        heading = wrap_angle(heading + speed / (0.5 * wheelbase) * np.sin(beta) * dt)
    cx, cy = np.cos(heading + beta), np.sin(heading + beta)
    x += speed * cx * dt
    y += speed * cy * dt
    return x, y, heading, speed, speed * cx, speed * cy


@njit(cache=True)
def ped_velocity(gvx: float, gvy: float, pref_speed: float) -> tuple[float, float]:
    """GAMMA velocity with its norm clipped to the preferred speed."""
    n = np.hypot(gvx, gvy)
    if n <= pref_speed or n == 0.0:
        return gvx, gvy
    return gvx * pref_speed / n, gvy * pref_speed / n


@njit(cache=True)
def pure_pursuit(x: float, y: float, heading: float, wheelbase: float, path: np.ndarray, n: int,
                 distance: float, scale: float, max_steer: float) -> float:
    """Wheel angle (rad) of the release's pure pursuit toward path [n, 2] (protocol 3).

    The look-ahead point is where the path first leaves the circle of radius `distance` about the
    rear axle (half a wheelbase behind the centre); with its lateral offset y_l in the vehicle
    frame the arc through it has radius R = d^2 / (2 y_l) and the wheel angle atan(wheelbase / R),
    clipped to +-max_steer, then scaled by `scale` (the ego node's second normalisation).
    """
    ch, sh = np.cos(heading), np.sin(heading)
    rx, ry = x - 0.5 * wheelbase * ch, y - 0.5 * wheelbase * sh
    tx, ty = path[n - 1, 0], path[n - 1, 1]
    px, py = x, y  # the path starts at the vehicle (the release's /plan does)
    for k in range(n):
        qx, qy = path[k, 0], path[k, 1]
        if np.hypot(qx - rx, qy - ry) >= distance:
            # Circle-segment intersection on p -> q (p inside the circle).
            dx, dy = qx - px, qy - py
            fx, fy = px - rx, py - ry
            a = dx * dx + dy * dy
            b = 2.0 * (fx * dx + fy * dy)
            cc = fx * fx + fy * fy - distance * distance
            disc = max(b * b - 4.0 * a * cc, 0.0)
            t = 1.0 if a == 0.0 else min(1.0, max(0.0, (-b + np.sqrt(disc)) / (2.0 * a)))
            tx, ty = px + t * dx, py + t * dy
            break
        px, py = qx, qy
    lx = (tx - rx) * ch + (ty - ry) * sh
    ly = -(tx - rx) * sh + (ty - ry) * ch
    d2 = lx * lx + ly * ly
    if d2 == 0.0:
        return 0.0
    steer = np.arctan(2.0 * wheelbase * ly / d2)
    return min(max(steer, -max_steer), max_steer) * scale
