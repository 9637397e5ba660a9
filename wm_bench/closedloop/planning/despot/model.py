"""DESPOT's world model in numba: the ego step, the search collision test, the reward, the default
policy and the upper bound (spec/protocol.md 4.2-4.5).

One *scenario state* is the ego (x, y, heading, speed; box centre, world frame) and the N exo agents'
positions [N, 2] and headings [N]. Exo agents move by the predictor (`search.py`); here only their
geometry is used. Every number comes from `params` [P_LEN] float64 (indices P_*, filled by
`planner.model_params` from conf/planner/despot.yaml).

Actions are the release's legal set: accelerations ACTIONS = (0, +acc, -acc) m/s^2 with the steering
fixed to pure pursuit toward the reference path (5 m look-ahead, `GetSteerToPath`).
"""

from __future__ import annotations

import numpy as np
import wm_bench.jitcache  # noqa: F401  (before any @njit: caches keyed on all numba sources)
from numba import njit

from wm_bench.sim.control import pure_pursuit, wrap_angle

ACTION_ACC = np.array([0.0, 1.0, -1.0])  # x acc: keep, accelerate, decelerate (the release's order)
A_KEEP, A_ACC, A_DEC = 0, 1, 2
NUM_ACTIONS = 3

(P_DT, P_ACC, P_VMAX, P_NOISE, P_WHEELBASE, P_MAX_STEER, P_PURSUIT, P_EGO_HL, P_EGO_HW, P_M_SIDE, P_M_FRONT,
 P_M_BACK, P_PED_EXTRA, P_COS_FRONT, P_CRASH, P_CRASH_BASE, P_DECEL_PEN, P_VEL_FACTOR, P_DP_BRAKE, P_DP_SLOW,
 P_DP_LAT, P_GAMMA, P_CRASH_MIN_V, P_DP_STOP, P_LEN) = range(25)


@njit(cache=True)
def nearest_ahead(x: float, y: float, path: np.ndarray, n_path: int) -> int:
    """Index of the path point nearest to (x, y), found walking forward from the path's start to the
    first local minimum of the distance (the search's ego only moves forward along the root's path)."""
    best = np.hypot(path[0, 0] - x, path[0, 1] - y)
    for k in range(1, n_path):
        d = np.hypot(path[k, 0] - x, path[k, 1] - y)
        if d > best:
            return k - 1
        best = d
    return n_path - 1


@njit(cache=True)
def ego_step(x: float, y: float, h: float, v: float, action: int, u_noise: float, path: np.ndarray, n_path: int,
             p: np.ndarray) -> tuple[float, float, float, float]:
    """One search step of the ego: rear-axle bicycle at the current speed with pure-pursuit steering,
    then speed += acc x dt unless the noise drops it (u_noise < NOISE_ROBVEL), clipped to [0, VEL_MAX].

    The path is the root's, fixed for the whole search, while `pure_pursuit` expects a path that
    starts at the vehicle (the simulator cuts it every frame): steering looks ahead from the path
    point nearest the ego, as the release's `GetSteerToPath` does from the car's position along the
    path. (Scanning from the root's first point made a search ego more than ~5 m down the path steer
    back toward it.)"""
    dt, wb = p[P_DT], p[P_WHEELBASE]
    k0 = nearest_ahead(x, y, path, n_path)
    steer = pure_pursuit(x, y, h, wb, path[k0:], n_path - k0, p[P_PURSUIT], 1.0, p[P_MAX_STEER])
    c, s = np.cos(h), np.sin(h)
    rx, ry = x - 0.5 * wb * c + v * c * dt, y - 0.5 * wb * s + v * s * dt
    if wb > 0.0:
        h = wrap_angle(h + v / wb * np.tan(steer) * dt)
    x, y = rx + 0.5 * wb * np.cos(h), ry + 0.5 * wb * np.sin(h)
    acc = ACTION_ACC[action] * p[P_ACC]
    if u_noise < p[P_NOISE]:
        acc = 0.0
    v = min(max(v + acc * dt, 0.0), p[P_VMAX])
    return x, y, h, v


@njit(cache=True)
def _inside(px: float, py: float, cx: float, cy: float, c: float, s: float, front: float, back: float,
            side: float) -> bool:
    lon = (px - cx) * c + (py - cy) * s
    lat = -(px - cx) * s + (py - cy) * c
    return -back <= lon <= front and abs(lat) <= side


@njit(cache=True)
def in_collision(x: float, y: float, h: float, exo_xy: np.ndarray, exo_h: np.ndarray, hx: np.ndarray,
                 hy: np.ndarray, is_ped: np.ndarray, p: np.ndarray) -> bool:
    """The search's collision test (`InCollision`): an agent in front of the ego (within the in-front
    cone) that is, for a pedestrian, inside the ego rectangle grown by the margins + 0.25 m, or, for a
    vehicle, has a corner inside the grown ego box or a grown-box corner inside its own box."""
    c, s = np.cos(h), np.sin(h)
    hl, hw = p[P_EGO_HL], p[P_EGO_HW]
    front, back, side = hl + p[P_M_FRONT], hl + p[P_M_BACK], hw + p[P_M_SIDE]
    for j in range(exo_xy.shape[0]):
        dx, dy = exo_xy[j, 0] - x, exo_xy[j, 1] - y
        d = np.hypot(dx, dy)
        if d > 0.0 and dx * c + dy * s < d * p[P_COS_FRONT]:
            continue  # not in front
        if is_ped[j]:
            e = p[P_PED_EXTRA]
            if _inside(exo_xy[j, 0], exo_xy[j, 1], x, y, c, s, front + e, back + e, side + e):
                return True
            continue
        cj, sj = np.cos(exo_h[j]), np.sin(exo_h[j])
        for a in (-1.0, 1.0):
            for b in (-1.0, 1.0):
                px = exo_xy[j, 0] + a * hx[j] * cj - b * hy[j] * sj
                py = exo_xy[j, 1] + a * hx[j] * sj + b * hy[j] * cj
                if _inside(px, py, x, y, c, s, front, back, side):
                    return True
                qx = x + (front if a > 0 else -back) * c - b * side * s
                qy = y + (front if a > 0 else -back) * s + b * side * c
                if _inside(qx, qy, exo_xy[j, 0], exo_xy[j, 1], cj, sj, hx[j], hx[j], hy[j]):
                    return True
    return False


@njit(cache=True)
def step_reward(collided: bool, v_moved: float, v_new: float, action: int, p: np.ndarray) -> tuple[float, bool]:
    """(reward, terminal) of a step that moved at `v_moved` and ends at `v_new`: a collision at speed
    costs CRASH x (v^2 + BASE) and ends the scenario; otherwise -0.1 for a deceleration action plus
    the efficiency term VEL_FACTOR x (v - VEL_MAX) / VEL_MAX."""
    if collided and v_moved > p[P_CRASH_MIN_V]:
        return p[P_CRASH] * (v_moved * v_moved + p[P_CRASH_BASE]), True
    r = p[P_VEL_FACTOR] * (v_new - p[P_VMAX]) / p[P_VMAX]
    if action == A_DEC:
        r += p[P_DECEL_PEN]
    return r, False


@njit(cache=True)
def default_action(x: float, y: float, h: float, v: float, exo_xy: np.ndarray, hx: np.ndarray, hy: np.ndarray,
                   p: np.ndarray) -> int:
    """The rule-based default policy: decelerate if an agent ahead (in the cone, laterally within
    DP_LAT of the ego's side) is closer than DP_BRAKE to the front of the search collision box, keep
    the speed within DP_SLOW, otherwise accelerate up to VEL_MAX. With DP_STOP = 1 (ours) the gap is
    counted after the ego's braking distance v^2 / (2 acc), so that the rule brakes in time at speed."""
    c, s = np.cos(h), np.sin(h)
    gap = np.inf
    for j in range(exo_xy.shape[0]):
        dx, dy = exo_xy[j, 0] - x, exo_xy[j, 1] - y
        d = np.hypot(dx, dy)
        lon = dx * c + dy * s
        if d > 0.0 and lon < d * p[P_COS_FRONT]:
            continue
        lat = abs(-dx * s + dy * c) - p[P_EGO_HW] - hy[j]
        if lat > p[P_DP_LAT]:
            continue
        gap = min(gap, lon - p[P_EGO_HL] - p[P_M_FRONT] - hx[j])
    if p[P_DP_STOP] > 0.0:
        gap -= 0.5 * v * v / p[P_ACC]
    if gap < p[P_DP_BRAKE]:
        return A_DEC
    if gap < p[P_DP_SLOW] or v >= p[P_VMAX]:
        return A_KEEP
    return A_ACC


@njit(cache=True)
def upper_bound(v: float, steps: int, p: np.ndarray) -> float:
    """An upper bound of the discounted return over `steps` steps from speed v: no collision, no
    deceleration, and the fastest possible speed every step (full acceleration, no noise)."""
    total, disc = 0.0, 1.0
    dv = p[P_ACC] * p[P_DT]
    for t in range(steps):
        vt = min(p[P_VMAX], v + (t + 1) * dv)
        total += disc * p[P_VEL_FACTOR] * (vt - p[P_VMAX]) / p[P_VMAX]
        disc *= p[P_GAMMA]
    return total


@njit(cache=True)
def exo_headings(prev_xy: np.ndarray, prev_h: np.ndarray, new_xy: np.ndarray, out_h: np.ndarray) -> None:
    """Headings [B, N] of agents that jumped from prev_xy to new_xy [B, N, 2]: the direction of the
    jump, or the old heading when it is shorter than 5 cm (a stopped agent keeps its heading)."""
    for b in range(new_xy.shape[0]):
        for j in range(new_xy.shape[1]):
            dx, dy = new_xy[b, j, 0] - prev_xy[b, j, 0], new_xy[b, j, 1] - prev_xy[b, j, 1]
            out_h[b, j] = np.arctan2(dy, dx) if dx * dx + dy * dy > 0.0025 else prev_h[b, j]


@njit(cache=True)
def step_batch(ego: np.ndarray, actions: np.ndarray, u_noise: np.ndarray, seen_xy: np.ndarray,
               exo_xy: np.ndarray, exo_h: np.ndarray, hx: np.ndarray, hy: np.ndarray, is_ped: np.ndarray,
               path: np.ndarray, n_path: int, p: np.ndarray, out_ego: np.ndarray, out_r: np.ndarray,
               out_term: np.ndarray) -> None:
    """Step B scenarios: ego [B, 4] by actions [B] (noise uniforms [B]) into out_ego [B, 4]; the exo
    agents are already at their new positions exo_xy [B, N, 2] / exo_h [B, N]; rewards and terminal
    flags into out_r / out_term [B]. actions[b] < 0: the default policy chooses, from the ego's state
    and the agents where they were before the step (seen_xy [B, N, 2])."""
    for b in range(ego.shape[0]):
        x, y, h, v = ego[b, 0], ego[b, 1], ego[b, 2], ego[b, 3]
        a = actions[b]
        if a < 0:
            a = default_action(x, y, h, v, seen_xy[b], hx, hy, p)
        nx, ny, nh, nv = ego_step(x, y, h, v, a, u_noise[b], path, n_path, p)
        hit = in_collision(nx, ny, nh, exo_xy[b], exo_h[b], hx, hy, is_ped, p)
        out_r[b], out_term[b] = step_reward(hit, v, nv, a, p)
        out_ego[b, 0], out_ego[b, 1], out_ego[b, 2], out_ego[b, 3] = nx, ny, nh, nv


@njit(cache=True)
def upper_bounds(v: np.ndarray, steps: int, p: np.ndarray) -> np.ndarray:
    """`upper_bound` of every speed in v [B]."""
    out = np.empty(v.size)
    for i in range(v.size):
        out[i] = upper_bound(v[i], steps, p)
    return out



@njit(cache=True)
def rollout_one(x: float, y: float, h: float, v: float, exo0: np.ndarray, exo_h0: np.ndarray, paths: np.ndarray,
                k: int, col0: int, steps: int, u_noise: np.ndarray, hx: np.ndarray, hy: np.ndarray,
                is_ped: np.ndarray, path: np.ndarray, n_path: int, p: np.ndarray) -> tuple[float, int]:
    """(discounted default-policy return, steps taken) of one scenario whose exo agents follow known
    positions: the ego (x, y, h, v) and the agents exo0 [N, 2] / exo_h0 [N] now; after step j the
    agents are at paths[k, :, min(col0 + j, F - 1)] (paths [P, N, F, 2]); u_noise [>= steps] the ego's
    noise uniforms. Stops at the first collision (a terminal step). The arithmetic of `steps` rounds
    of `step_batch` with the default action."""
    N, F = paths.shape[1], paths.shape[2]
    prev, prev_h = exo0.copy(), exo_h0.copy()
    nxt, nh = np.empty((N, 2)), np.empty(N)
    value, disc = 0.0, 1.0
    for j in range(steps):
        col = min(col0 + j, F - 1)
        for i in range(N):
            nxt[i, 0], nxt[i, 1] = paths[k, i, col, 0], paths[k, i, col, 1]
            dx, dy = nxt[i, 0] - prev[i, 0], nxt[i, 1] - prev[i, 1]
            nh[i] = np.arctan2(dy, dx) if dx * dx + dy * dy > 0.0025 else prev_h[i]
        a = default_action(x, y, h, v, prev, hx, hy, p)
        nx_, ny_, nh_, nv = ego_step(x, y, h, v, a, u_noise[j], path, n_path, p)
        hit = in_collision(nx_, ny_, nh_, nxt, nh, hx, hy, is_ped, p)
        r, term = step_reward(hit, v, nv, a, p)
        value += disc * r
        if term:
            return value, j + 1
        x, y, h, v = nx_, ny_, nh_, nv
        prev[:, :] = nxt
        prev_h[:] = nh
        disc *= p[P_GAMMA]
    return value, steps
