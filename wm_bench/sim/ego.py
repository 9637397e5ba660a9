"""The ego vehicle (protocol 2.5): spawn, reference path, lane decision and preferred velocity.

Spawn: a uniformly drawn point of the lanes open to vehicles that has `spawn_route_points` of route
ahead (`min_safe_points`); the path keeps `route_points` (50 m) and is extended every step like the
crowd's, so the goal keeps moving. `Simulator.ego_done` is set when it cannot be extended or the
ego leaves the map's bounds.

Lane decision (`update_gamma_lane_decision`, every step): free distance ahead = distance to the
nearest vehicle (pedestrians not counted) in a front_length x box_width box ahead (front_length when
none). For each existing neighbour lane (`LaneGraph.left/right` of the lane of path point 0; the
release asks whether the nearest route point 4 m to the side is on the same edge, another lane),
the free distance in a side_length x box_width box shifted `lateral` m sideways and starting
`side_back` m behind, pedestrians included, measured from the shifted position (-1 when the lane
does not exist). Keep the lane while the front is clear for keep_if_clear m; otherwise change to
the better side when its free distance beats the front's by more than `margin`. A change is
carried out when the decision differs from the last one and is not a direct left <-> right flip:
the path restarts at the new lane's point nearest to the position shifted `lateral` m sideways
(if the new lane cannot give a full path the old one is kept).

For the crowd the ego is one more car: GAMMA sees its current velocity (pref velocity = current
velocity, max speed = the type's mean speed: those two only matter for the ego's own solution,
which the crowd discards). With the `gamma` logging policy the ego's own solution, from the same
joint GAMMA step, is its command: pref velocity = max_speed x unit vector to path point 5.
"""

from __future__ import annotations

import numpy as np
import wm_bench.jitcache  # noqa: F401  (before any @njit: caches keyed on all numba sources)
from numba import njit

from wm_bench.sim.consts import K_ALLOW
from wm_bench.sim.paths import (draw, plan_fill, project_to_lane, resize, start_vehicle_path,
                                       truncate_path)
from wm_bench.sim.spawn import activate, clear_slot
from wm_bench.sim.world import (EGO, F_HEADING, F_X, F_Y, GI_LANE_CHANGES, GI_LANE_DECISION, I_ACTIVE,
                                       I_KIND, I_PATH_LEN, I_PLAN_DEAD, I_PLAN_LEN, I_PLAN_TAIL, KIND_CAR, KIND_PED)

CHANGE_LEFT, REMAIN, CHANGE_RIGHT = -1, 0, 1


@njit(cache=True)
def spawn_ego(w, m, c, pool, cur, tries: int) -> bool:
    """Place the ego (slot 0) on a random vehicle lane point with enough route ahead."""
    sp, ln = m.spawn, m.lanes
    base = sp.off[KIND_CAR, 0]
    n_all = sp.off[KIND_CAR, sp.off.shape[1] - 1] - base
    if n_all <= 0:
        return False
    allow = int(c.kt[K_ALLOW, KIND_CAR])
    for _ in range(tries):
        q = base + min(int(draw(pool, cur) * n_all), n_all - 1)
        clear_slot(w, EGO)
        w.ii[I_KIND, EGO] = KIND_CAR
        start_vehicle_path(w, ln, EGO, sp.ref[q], sp.s[q])
        if not resize(w, ln, m.walks, m.raster, c, EGO, c.ego_spawn_points, allow, pool, cur):
            continue
        truncate_path(w, EGO, c.ego_route_points)
        heading = np.arctan2(w.path_xy[EGO, 1, 1] - w.path_xy[EGO, 0, 1], w.path_xy[EGO, 1, 0] - w.path_xy[EGO, 0, 0])
        activate(w, EGO, KIND_CAR, w.path_xy[EGO, 0, 0], w.path_xy[EGO, 0, 1], heading, c.ego_length,
                 c.ego_width, c.ego_wheelbase, c.ego_max_speed)
        plan_fill(w, ln, EGO, allow, c.route_ahead, pool, cur)
        return True
    return False


@njit(cache=True)
def free_distance(w, rx: float, ry: float, fx: float, fy: float, length: float, width: float,
                  ox: float, oy: float, with_peds: bool) -> float:
    """Distance from (ox, oy) to the nearest other agent strictly inside the box from (rx, ry)
    `length` m along (fx, fy) and +-width/2 across; `length` when the box is empty."""
    d = length
    for b in range(1, w.ii.shape[1]):
        if w.ii[I_ACTIVE, b] == 0 or (not with_peds and w.ii[I_KIND, b] == KIND_PED):
            continue
        px, py = w.f[F_X, b] - rx, w.f[F_Y, b] - ry
        u = px * fx + py * fy
        v = -px * fy + py * fx
        if 0.0 < u < length and abs(v) < 0.5 * width:
            d = min(d, np.hypot(w.f[F_X, b] - ox, w.f[F_Y, b] - oy))
    return d


@njit(cache=True)
def lane_decision(w, m, c) -> int:
    """CHANGE_LEFT, REMAIN or CHANGE_RIGHT from the free distances around the ego."""
    x, y, h = w.f[F_X, EGO], w.f[F_Y, EGO], w.f[F_HEADING, EGO]
    fx, fy = np.cos(h), np.sin(h)
    lx, ly = -fy, fx
    lane = w.path_ref[EGO, 0]
    front = free_distance(w, x, y, fx, fy, c.lc_front, c.lc_width, x, y, False)
    sides = np.array([-1.0, -1.0])
    for k in range(2):
        sign = 1.0 if k == 0 else -1.0
        if (m.lanes.left[lane] if k == 0 else m.lanes.right[lane]) < 0:
            continue
        ox, oy = x + sign * c.lc_lateral * lx, y + sign * c.lc_lateral * ly
        sides[k] = free_distance(w, ox - c.lc_back * fx, oy - c.lc_back * fy, fx, fy, c.lc_side, c.lc_width,
                                 ox, oy, True)
    if front >= c.lc_keep:
        return REMAIN
    if sides[0] > sides[1]:
        return CHANGE_LEFT if sides[0] > front + c.lc_margin else REMAIN
    return CHANGE_RIGHT if sides[1] > front + c.lc_margin else REMAIN


@njit(cache=True)
def change_lane(w, m, c, decision: int, pool, cur) -> bool:
    """Restart the ego's path on the neighbour lane; keeps the old path when that fails."""
    lane = w.path_ref[EGO, 0]
    ln = m.lanes
    new = ln.left[lane] if decision == CHANGE_LEFT else ln.right[lane]
    if new < 0:
        return False
    sign = 1.0 if decision == CHANGE_LEFT else -1.0
    h = w.f[F_HEADING, EGO]
    px = w.f[F_X, EGO] - sign * c.lc_lateral * np.sin(h)
    py = w.f[F_Y, EGO] + sign * c.lc_lateral * np.cos(h)
    saved = (w.path_xy[EGO].copy(), w.path_ref[EGO].copy(), w.path_s[EGO].copy(), w.plan[EGO].copy(),
             w.ii[I_PATH_LEN, EGO], w.ii[I_PLAN_LEN, EGO], w.ii[I_PLAN_TAIL, EGO], w.ii[I_PLAN_DEAD, EGO])
    start_vehicle_path(w, ln, EGO, new, project_to_lane(ln, new, px, py))
    allow = int(c.kt[K_ALLOW, KIND_CAR])
    if resize(w, ln, m.walks, m.raster, c, EGO, c.ego_route_points, allow, pool, cur):
        plan_fill(w, ln, EGO, allow, c.route_ahead, pool, cur)
        w.gi[GI_LANE_CHANGES] += 1
        return True
    w.path_xy[EGO], w.path_ref[EGO], w.path_s[EGO], w.plan[EGO] = saved[0], saved[1], saved[2], saved[3]
    w.ii[I_PATH_LEN, EGO], w.ii[I_PLAN_LEN, EGO], w.ii[I_PLAN_TAIL, EGO], w.ii[I_PLAN_DEAD, EGO] = \
        saved[4], saved[5], saved[6], saved[7]
    return False


@njit(cache=True)
def update_lane(w, m, c, pool, cur) -> None:
    """The ego's lane decision of this step, carried out as the release does."""
    decision = lane_decision(w, m, c)
    last = w.gi[GI_LANE_DECISION]
    if decision != last and decision * last != -1 and decision != REMAIN:
        change_lane(w, m, c, decision, pool, cur)
    w.gi[GI_LANE_DECISION] = decision


@njit(cache=True)
def ego_pref_velocity(w, c) -> tuple[float, float]:
    """max_speed x unit vector from the ego to its path point `target_index` (or the last one)."""
    k = min(c.target_index, w.ii[I_PATH_LEN, EGO] - 1)
    dx, dy = w.path_xy[EGO, k, 0] - w.f[F_X, EGO], w.path_xy[EGO, k, 1] - w.f[F_Y, EGO]
    n = np.hypot(dx, dy)
    if n == 0.0:
        return 0.0, 0.0
    return c.ego_max_speed * dx / n, c.ego_max_speed * dy / n
