"""Agent paths (protocol 2.2) in numba: route points 1 m apart, `cut` and `resize` as SUMMIT does.

Vehicles (cars, bikes, the ego): points along their plan of lanes; a point is (lane, s). `resize`
appends points `path_interval` apart until the path has `min_points`; crossing a lane end takes the
plan's next lane, and a plan grows by a uniformly drawn successor (among those the agent's type may
use) only where there is a choice, so branches are decided as SUMMIT decides them (a random
`get_next_route_points` choice). Plans are kept `route_ahead` metres long so that the lanes an
agent will drive are known ahead (`Simulator.route_lane_ids`); deciding a branch earlier than
SUMMIT does changes no distribution.

Pedestrians: points along the sidewalk rings (walk lines) in a random direction. At each new point,
``ped_crossing=anywhere`` (the release): with `cross_probability` jump to the facing sidewalk
(first ring hit within `cross_max_distance` by the ray from the point across the road) and walk
there straight over the road, in a new random direction. Ours: a ray whose walk would not pass over
the road (its midpoint off it: a corner of the ring) is no crossing, and a walker has at most one
crossing pending (`_may_cross`). Each crossing is recorded from the decision (departure and landing
point in `ii`) until the walker is off the road on the far side (`end_crossing`), for the
scenario's `crossing` annotation. ``junctions`` (ours): at the first point of a crossing line's
entry take it with `junction_cross_probability`, walk along it, and land on the ring at its far end.

`cut`: among the first half of the points, drop those up to the last one within `cut_radius` of the
agent; if none is that close, drop up to the nearest one (SUMMIT's `cut`). A step runs
resize -> cut -> resize (SUMMIT's `do_gamma`); failing to resize ends the agent.

Random choices read pre-drawn uniforms: `draw(pool, cur)` returns ``pool[cur[0]]`` and advances
the cursor (wrapping, so an exhausted pool never fails; its size keeps that from happening).
"""

from __future__ import annotations

import numpy as np
import wm_bench.jitcache  # noqa: F401  (before any @njit: caches keyed on all numba sources)
from numba import njit

from wm_bench.sim.raster import RAS_DRIVABLE, RAS_MARGIN, first_hit, raster_at
from wm_bench.sim.world import (F_X, F_Y, I_ACTIVE, I_CROSS, I_DEP_K, I_DEP_LINE, I_KIND, I_LAND_K,
                                       I_LAND_LINE, I_PATH_LEN, I_PED_DIR, I_PED_MODE, I_PLAN_DEAD, I_PLAN_LEN,
                                       I_PLAN_TAIL, KIND_PED, PED_CROSSING, PED_RING)


@njit(cache=True)
def draw(pool: np.ndarray, cur: np.ndarray) -> float:
    u = pool[cur[0] % pool.shape[0]]
    cur[0] += 1
    return u


@njit(cache=True)
def lane_xy(ln, lane: int, s: float) -> tuple[float, float]:
    """Position at arc length s (clamped) along a lane's centerline."""
    a, b = ln.off[lane], ln.off[lane + 1]
    if s <= ln.s[a]:
        return ln.pts[a, 0], ln.pts[a, 1]
    if s >= ln.s[b - 1]:
        return ln.pts[b - 1, 0], ln.pts[b - 1, 1]
    lo, hi = a, b - 1  # s[lo] <= s < s[hi]
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if ln.s[mid] <= s:
            lo = mid
        else:
            hi = mid
    ds = ln.s[hi] - ln.s[lo]
    t = (s - ln.s[lo]) / ds if ds > 0.0 else 0.0
    return (ln.pts[lo, 0] + t * (ln.pts[hi, 0] - ln.pts[lo, 0]),
            ln.pts[lo, 1] + t * (ln.pts[hi, 1] - ln.pts[lo, 1]))


@njit(cache=True)
def project_to_lane(ln, lane: int, x: float, y: float) -> float:
    """Arc length of the point of a lane's centerline nearest to (x, y) (first segment on ties)."""
    best_d, best_s = np.inf, 0.0
    for j in range(ln.off[lane], ln.off[lane + 1] - 1):
        ax, ay = ln.pts[j, 0], ln.pts[j, 1]
        dx, dy = ln.pts[j + 1, 0] - ax, ln.pts[j + 1, 1] - ay
        l2 = dx * dx + dy * dy
        t = 0.0 if l2 == 0.0 else min(1.0, max(0.0, ((x - ax) * dx + (y - ay) * dy) / l2))
        ex, ey = x - ax - t * dx, y - ay - t * dy
        d = ex * ex + ey * ey
        if d < best_d:
            best_d, best_s = d, ln.s[j] + t * (ln.s[j + 1] - ln.s[j])
    return best_s


# ---------------------------------------------------------------------------------------- plans

@njit(cache=True)
def plan_extend(w, ln, a: int, allow: int, pool, cur) -> bool:
    """Append one successor lane (uniform among the allowed ones) to agent a's plan."""
    n = w.ii[I_PLAN_LEN, a]
    if n == 0 or n >= w.plan.shape[1] or w.ii[I_PLAN_DEAD, a] != 0:
        return False
    last = w.plan[a, n - 1]
    count = 0
    for e in range(ln.succ_off[last], ln.succ_off[last + 1]):
        if ln.allowed[ln.succ[e]] & allow:
            count += 1
    if count == 0:
        w.ii[I_PLAN_DEAD, a] = 1
        return False
    pick = 0 if count == 1 else min(int(draw(pool, cur) * count), count - 1)
    for e in range(ln.succ_off[last], ln.succ_off[last + 1]):
        if ln.allowed[ln.succ[e]] & allow:
            if pick == 0:
                w.plan[a, n] = ln.succ[e]
                w.ii[I_PLAN_LEN, a] = n + 1
                return True
            pick -= 1
    return False


@njit(cache=True)
def plan_fill(w, ln, a: int, allow: int, ahead: float, pool, cur) -> None:
    """Grow the plan until it reaches `ahead` metres beyond path point 0 (or a dead end / full buffer)."""
    n = w.ii[I_PLAN_LEN, a]
    rem = ln.length[w.plan[a, 0]] - w.path_s[a, 0]
    for k in range(1, n):
        rem += ln.length[w.plan[a, k]]
    while rem < ahead and plan_extend(w, ln, a, allow, pool, cur):
        rem += ln.length[w.plan[a, w.ii[I_PLAN_LEN, a] - 1]]


@njit(cache=True)
def plan_pop(path_ref, plan, ii, a: int) -> None:
    """Drop plan lanes behind the lane of path point 0."""
    drop = 0
    while drop < ii[I_PLAN_TAIL, a] and plan[a, drop] != path_ref[a, 0]:
        drop += 1
    if drop:
        n = ii[I_PLAN_LEN, a]
        for k in range(n - drop):
            plan[a, k] = plan[a, k + drop]
        ii[I_PLAN_LEN, a] = n - drop
        ii[I_PLAN_TAIL, a] -= drop


@njit(cache=True)
def start_vehicle_path(w, ln, a: int, lane: int, s: float) -> None:
    """Reset agent a's path and plan to the single point (lane, s)."""
    w.plan[a, 0] = lane
    w.ii[I_PLAN_LEN, a] = 1
    w.ii[I_PLAN_TAIL, a] = 0
    w.ii[I_PLAN_DEAD, a] = 0
    w.ii[I_PATH_LEN, a] = 0
    _append(w, a, lane, s, lane_xy(ln, lane, s))


@njit(cache=True)
def _append(w, a: int, ref: int, s: float, xy: tuple[float, float]) -> None:
    n = w.ii[I_PATH_LEN, a]
    w.path_ref[a, n] = ref
    w.path_s[a, n] = s
    w.path_xy[a, n, 0] = xy[0]
    w.path_xy[a, n, 1] = xy[1]
    w.ii[I_PATH_LEN, a] = n + 1


@njit(cache=True)
def vehicle_extend(w, ln, a: int, allow: int, interval: float, pool, cur) -> bool:
    """Append the point `interval` beyond the last one along the plan."""
    n = w.ii[I_PATH_LEN, a]
    lane = w.path_ref[a, n - 1]
    s = w.path_s[a, n - 1] + interval
    tail = w.ii[I_PLAN_TAIL, a]
    while s > ln.length[lane]:
        if tail + 1 >= w.ii[I_PLAN_LEN, a] and not plan_extend(w, ln, a, allow, pool, cur):
            return False
        s -= ln.length[lane]
        tail += 1
        lane = w.plan[a, tail]
    w.ii[I_PLAN_TAIL, a] = tail
    _append(w, a, lane, s, lane_xy(ln, lane, s))
    return True


# ----------------------------------------------------------------------------------- pedestrians

@njit(cache=True)
def walk_xy(wk, line: int, k: int) -> tuple[float, float]:
    q = wk.off[line] + k
    return wk.pts[q, 0], wk.pts[q, 1]


@njit(cache=True)
def start_ped_path(w, wk, a: int, line: int, k: int, direction: int) -> None:
    w.ii[I_PATH_LEN, a] = 0
    w.ii[I_PLAN_LEN, a] = 0
    w.ii[I_PED_DIR, a] = direction
    w.ii[I_PED_MODE, a] = PED_RING
    _append(w, a, line, float(k), walk_xy(wk, line, k))


@njit(cache=True)
def across_road(wk, rs, line: int, k: int, max_dist: float) -> tuple[int, int]:
    """The ring point facing point k of ring `line` across the road, or (-1, 0) when none.

    The ray leaves along the ring's normal on the road side (the side whose point 2 m out is on
    the drivable raster; rings lie 1.5 m off the road) and stops at the first ring segment it
    meets within max_dist; the nearer end of that segment is the landing point, provided the
    midpoint of the walk there is on the road.
    """
    n = wk.off[line + 1] - wk.off[line] - 1  # distinct points of the closed ring
    px, py = walk_xy(wk, line, k)
    ax, ay = walk_xy(wk, line, (k - 1) % n)
    bx, by = walk_xy(wk, line, (k + 1) % n)
    tx, ty = bx - ax, by - ay
    tl = np.hypot(tx, ty)
    if tl == 0.0:
        return -1, 0
    nx, ny = -ty / tl, tx / tl
    o = rs.origin
    left = raster_at(rs.ras, o[0], o[1], rs.cell, px + 2.0 * nx, py + 2.0 * ny, RAS_DRIVABLE)
    right = raster_at(rs.ras, o[0], o[1], rs.cell, px - 2.0 * nx, py - 2.0 * ny, RAS_DRIVABLE)
    if left == right:
        return -1, 0
    if right:
        nx, ny = -nx, -ny
    ex, ey = px + max_dist * nx, py + max_dist * ny
    t, s = first_hit(px, py, ex, ey, 0.5 / max_dist, wk.seg, wk.seg_off, wk.seg_items, wk.seg_origin,
                     wk.seg_cell, wk.seg_shape[0], wk.seg_shape[1])
    if s < 0:
        return -1, 0
    hx, hy = px + t * (ex - px), py + t * (ey - py)
    w2, k2 = wk.seg_w[s], wk.seg_k[s]
    n2 = wk.off[w2 + 1] - wk.off[w2] - 1
    x0, y0 = walk_xy(wk, w2, k2)
    x1, y1 = walk_xy(wk, w2, (k2 + 1) % n2)
    if (hx - x1) ** 2 + (hy - y1) ** 2 < (hx - x0) ** 2 + (hy - y0) ** 2:
        k2 = (k2 + 1) % n2
        x0, y0 = x1, y1
    # Across the road means over it: a ray that only cuts a corner of the sidewalk ring (its
    # midpoint off the road) is no crossing.
    if not raster_at(rs.ras, o[0], o[1], rs.cell, 0.5 * (px + x0), 0.5 * (py + y0), RAS_DRIVABLE):
        return -1, 0
    return w2, k2


@njit(cache=True)
def _jump_ahead(path_xy, n: int, a: int, interval: float) -> bool:
    """Walker a's path (n points) still holds a road crossing's jump (a gap between points)."""
    gap = 1.5 * interval
    for k in range(n - 1):
        if np.hypot(path_xy[a, k + 1, 0] - path_xy[a, k, 0], path_xy[a, k + 1, 1] - path_xy[a, k, 1]) > gap:
            return True
    return False


@njit(cache=True)
def _between_crossings(w, a: int, interval: float, cut_radius: float) -> bool:
    """No road crossing is pending in walker a's path (no gap between points) and it is not on one
    (it is near path point 0)."""
    if _jump_ahead(w.path_xy, w.ii[I_PATH_LEN, a], a, interval):
        return False
    return np.hypot(w.f[F_X, a] - w.path_xy[a, 0, 0], w.f[F_Y, a] - w.path_xy[a, 0, 1]) <= 2.0 * interval + cut_radius


@njit(cache=True)
def crossing_segments(ii, path_xy, pts, off, slots, interval: float) -> np.ndarray:
    """[M, 4] the mid-block crossings of the agents in `slots` (`WorldFrame.crossing`): departure
    point, then the landing point while the jump is still ahead in the path, and path point 0 once
    the walker is on the road (SUMMIT's cut re-aims it at the nearest far sidewalk point every step,
    so that is where it walks); NaN where an agent is on none. Takes bare arrays (`walk_xy` needs
    the walk-line points `pts` and offsets `off` only)."""
    out = np.full((slots.shape[0], 4), np.nan)
    for r in range(slots.shape[0]):
        a = slots[r]
        if ii[I_CROSS, a] == 0:
            continue
        q = off[ii[I_DEP_LINE, a]] + ii[I_DEP_K, a]
        out[r, 0], out[r, 1] = pts[q, 0], pts[q, 1]
        if _jump_ahead(path_xy, ii[I_PATH_LEN, a], a, interval):
            q = off[ii[I_LAND_LINE, a]] + ii[I_LAND_K, a]
            out[r, 2], out[r, 3] = pts[q, 0], pts[q, 1]
        else:
            out[r, 2], out[r, 3] = path_xy[a, 0, 0], path_xy[a, 0, 1]
    return out


@njit(cache=True)
def _may_cross(w, a: int, interval: float, cut_radius: float) -> bool:
    """Walker a may start a road crossing: it is between crossings, and the last one is over.

    One crossing at a time is ours: SUMMIT draws a crossing at every new point, and with two
    jumps in the first half of a path its cut-to-nearest sends walkers diagonally over ground
    that is neither sidewalk nor road.
    """
    return w.ii[I_CROSS, a] == 0 and _between_crossings(w, a, interval, cut_radius)


@njit(cache=True)
def end_crossing(w, rs, c, a: int) -> None:
    """Clear the mid-block crossing of walker a (on one: ``ii[I_CROSS, a] != 0``) once it is over:
    nothing pending, near path point 0 on the far sidewalk, and clear of the road by the removal
    margin (a raster cell's centre test alone would end it up to half a cell inside the road, short
    of the sidewalk band). Cut-to-nearest may drop the planned landing point while the walker is
    still on the road, so the landing point's presence cannot tell."""
    if not _between_crossings(w, a, c.path_interval, c.cut_radius):
        return
    o = rs.origin
    if not raster_at(rs.ras, o[0], o[1], rs.cell, w.f[F_X, a], w.f[F_Y, a], RAS_MARGIN):
        w.ii[I_CROSS, a] = 0


@njit(cache=True)
def _random_dir(pool, cur) -> int:
    return 1 if draw(pool, cur) < 0.5 else -1


@njit(cache=True)
def ped_extend(w, wk, rs, c, a: int, pool, cur) -> bool:
    """Append the next sidewalk point of pedestrian a (with the chance of crossing the road)."""
    n = w.ii[I_PATH_LEN, a]
    line = w.path_ref[a, n - 1]
    k = int(w.path_s[a, n - 1])
    direction = w.ii[I_PED_DIR, a]
    if w.ii[I_PED_MODE, a] == PED_CROSSING:
        nc = wk.off[line + 1] - wk.off[line]
        k2 = k + direction
        if 0 <= k2 < nc:
            _append(w, a, line, float(k2), walk_xy(wk, line, k2))
            return True
        end = 1 if direction > 0 else 0
        line2, k2 = wk.land_w[line, end], wk.land_k[line, end]
        w.ii[I_PED_MODE, a] = PED_RING
        w.ii[I_PED_DIR, a] = _random_dir(pool, cur)
        _append(w, a, line2, float(k2), walk_xy(wk, line2, k2))
        return True
    if c.ped_mode == 0:
        if draw(pool, cur) <= c.cross_p and _may_cross(w, a, c.path_interval, c.cut_radius):
            line2, k2 = across_road(wk, rs, line, k, c.cross_max)
            if line2 >= 0:
                w.ii[I_CROSS, a], w.ii[I_DEP_LINE, a], w.ii[I_DEP_K, a] = 1, line, k
                w.ii[I_LAND_LINE, a], w.ii[I_LAND_K, a] = line2, k2
                w.ii[I_PED_DIR, a] = _random_dir(pool, cur)
                _append(w, a, line2, float(k2), walk_xy(wk, line2, k2))
                return True
    else:
        q = wk.off[line] + k
        cl = wk.entry_line[q]
        # One draw per pass: only at the first point of a crossing's entry, reached along the ring
        # (not at the landing of the crossing just taken, nor further inside its entry).
        first = n == 1 or (w.path_ref[a, n - 2] == line
                           and wk.entry_line[wk.off[line] + int(w.path_s[a, n - 2])] != cl)
        if cl >= 0 and first and draw(pool, cur) <= c.junction_p:
            end = wk.entry_end[q]
            nc = wk.off[cl + 1] - wk.off[cl]
            k2 = 0 if end == 0 else nc - 1
            w.ii[I_PED_MODE, a] = PED_CROSSING
            w.ii[I_PED_DIR, a] = 1 if end == 0 else -1
            _append(w, a, cl, float(k2), walk_xy(wk, cl, k2))
            return True
    nr = wk.off[line + 1] - wk.off[line] - 1
    k2 = (k + direction) % nr
    _append(w, a, line, float(k2), walk_xy(wk, line, k2))
    return True


# ------------------------------------------------------------------------------------ cut/resize

@njit(cache=True)
def cut(path_xy, path_ref, path_s, ii, a: int, px: float, py: float, radius: float) -> None:
    """SUMMIT's cut of agent a's path at position (px, py) (arrays of `WorldState`)."""
    n = ii[I_PATH_LEN, a]
    best_d, best_i, cut_i = np.inf, 0, 0
    for i in range(n // 2):
        d = np.hypot(px - path_xy[a, i, 0], py - path_xy[a, i, 1])
        if d < best_d:
            best_d, best_i = d, i
        if d <= radius:
            cut_i = i + 1
    k = best_i if best_d > radius else cut_i
    if k == 0:
        return
    for i in range(n - k):
        path_xy[a, i, 0] = path_xy[a, i + k, 0]
        path_xy[a, i, 1] = path_xy[a, i + k, 1]
        path_ref[a, i] = path_ref[a, i + k]
        path_s[a, i] = path_s[a, i + k]
    ii[I_PATH_LEN, a] = n - k


@njit(cache=True)
def plan_ahead(plan, path_s, ii, length, a: int) -> float:
    """Metres of plan beyond path point 0 of vehicle a."""
    rem = length[plan[a, 0]] - path_s[a, 0]
    for k in range(1, ii[I_PLAN_LEN, a]):
        rem += length[plan[a, k]]
    return rem


@njit(cache=True)
def upkeep_fast(path_xy, path_ref, path_s, plan, ii, length, a: int, px: float, py: float, min_points: int,
                radius: float, ahead: float) -> int:
    """The part of `update_path` that needs no map but the lane lengths (the common case).

    Returns 2 when the path is short to begin with (nothing done: run `update_path`), else cuts,
    drops passed plan lanes, and returns 1 when the path or the plan must grow (`grow_path`), 0
    when done. Takes bare arrays: a kernel call costs a reference-count update per array passed.
    """
    if ii[I_PATH_LEN, a] < min_points:
        return 2
    cut(path_xy, path_ref, path_s, ii, a, px, py, radius)
    if ii[I_KIND, a] == KIND_PED:
        return 1 if ii[I_PATH_LEN, a] < min_points else 0
    if plan[a, 0] != path_ref[a, 0]:
        plan_pop(path_ref, plan, ii, a)
    if ii[I_PATH_LEN, a] < min_points:
        return 1
    if ii[I_PLAN_DEAD, a] != 0 or ii[I_PLAN_LEN, a] >= plan.shape[1]:
        return 0
    return 1 if plan_ahead(plan, path_s, ii, length, a) < ahead else 0


@njit(cache=True)
def grow_path(w, ln, wk, rs, c, a: int, min_points: int, allow: int, pool, cur) -> bool:
    """The second resize of `update_path` and the plan upkeep; False at a dead end."""
    if not resize(w, ln, wk, rs, c, a, min_points, allow, pool, cur):
        return False
    if w.ii[I_KIND, a] != KIND_PED:
        plan_fill(w, ln, a, allow, c.route_ahead, pool, cur)
    return True


@njit(cache=True)
def resize(w, ln, wk, rs, c, a: int, min_points: int, allow: int, pool, cur) -> bool:
    """Extend agent a's path to `min_points`; False at a dead end."""
    ped = w.ii[I_KIND, a] == KIND_PED
    while w.ii[I_PATH_LEN, a] < min_points:
        if ped:
            ok = ped_extend(w, wk, rs, c, a, pool, cur)
        else:
            ok = vehicle_extend(w, ln, a, allow, c.path_interval, pool, cur)
        if not ok:
            return False
    return True


@njit(cache=True)
def update_path(w, ln, wk, rs, c, a: int, px: float, py: float, min_points: int, allow: int, pool, cur) -> bool:
    """One step of path upkeep: resize, cut at (px, py), resize, keep the plan ahead."""
    state = upkeep_fast(w.path_xy, w.path_ref, w.path_s, w.plan, w.ii, ln.length, a, px, py, min_points,
                        c.cut_radius, c.route_ahead)
    if state == 2:
        if not resize(w, ln, wk, rs, c, a, min_points, allow, pool, cur):
            return False
        state = upkeep_fast(w.path_xy, w.path_ref, w.path_s, w.plan, w.ii, ln.length, a, px, py, min_points,
                            c.cut_radius, c.route_ahead)
    return grow_path(w, ln, wk, rs, c, a, min_points, allow, pool, cur) if state == 1 else True


@njit(cache=True)
def refresh_path_xy(w, m) -> None:
    """Recompute every live path position from its (lane, s) or (walk line, index)."""
    for a in range(w.ii.shape[1]):
        if w.ii[I_ACTIVE, a] == 0:
            continue
        ped = w.ii[I_KIND, a] == KIND_PED
        for k in range(w.ii[I_PATH_LEN, a]):
            if ped:
                x, y = walk_xy(m.walks, w.path_ref[a, k], int(w.path_s[a, k]))
            else:
                x, y = lane_xy(m.lanes, w.path_ref[a, k], w.path_s[a, k])
            w.path_xy[a, k, 0] = x
            w.path_xy[a, k, 1] = y


@njit(cache=True)
def truncate_path(w, a: int, n: int) -> None:
    """Keep the first n points of a vehicle path and point the plan tail at the last one's lane."""
    n = min(n, w.ii[I_PATH_LEN, a])
    w.ii[I_PATH_LEN, a] = n
    j = 0
    for k in range(1, n):
        while w.path_ref[a, k] != w.plan[a, j] and j + 1 < w.ii[I_PLAN_LEN, a]:
            j += 1
    w.ii[I_PLAN_TAIL, a] = j
