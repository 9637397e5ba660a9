"""Spawning and removal of crowd agents (protocol 2.1), in numba.

Spawn (`do_spawn`): while a type is below its target count, up to `spawn_attempts` attempts per
spawn tick. An attempt draws spawn points uniformly (rejection sampling, `spawn_tries` draws) among
the type's points in the box of +-spawn_radius around the ego, rejecting those in the +-keepout box
and those inside any actor's axis-aligned box grown by the type's clearance (SUMMIT's
`aabb_occupancy`; new agents count at once, as SUMMIT adds each spawned actor to it). A vehicle
also needs a path of `path_min_points` from its point (SUMMIT draws another point otherwise). New
agents start at rest on their path point 0, heading along the path, with a preferred speed of
mean + U(-jitter, jitter) and a size drawn from the type's ranges. We never exceed the target
(SUMMIT can overshoot by up to two within one spawn loop).

Removal (`do_death`), every step: outside the +-spawn_radius box around the ego (SUMMIT's
simulation bounds follow the ego), a car or bike whose centre is off the drivable raster dilated by
`offroad_margin`, or stuck (speed below `stuck_speed` for `stuck_duration` s of sim-time; the
release's 25 s wall at its slow-motion tick, whose comment says 5 s real time: we read it as 5 s
of simulated time). A path that cannot be extended removes the agent where it is updated (sim.py).
"""

from __future__ import annotations

import numpy as np
import wm_bench.jitcache  # noqa: F401  (before any @njit: caches keyed on all numba sources)
from numba import njit

from wm_bench.sim.consts import (K_ALLOW, K_CLEARANCE, K_LEN_HI, K_LEN_LO, K_MEAN_SPEED, K_SPEED_JITTER,
                                        K_TARGET, K_WHEELBASE_RATIO, K_WID_HI, K_WID_LO)
from wm_bench.sim.paths import draw, plan_fill, resize, start_ped_path, start_vehicle_path
from wm_bench.sim.raster import RAS_MARGIN, raster_at
from wm_bench.sim.world import (EGO, F_HEADING, F_LENGTH, F_PREF_SPEED, F_SPEED,
                                       F_STUCK, F_VX, F_VY, F_WIDTH, F_X, F_Y, GI_NEXT_ID, GI_REM_BOUNDS,
                                       GI_REM_OFFROAD, GI_REM_STUCK, GI_SPAWN_CAR, I_ACTIVE, I_HAS_ERR, I_ID, I_KIND,
                                       KIND_PED, NF, F_WHEELBASE)


@njit(cache=True)
def aabb_half(length: float, width: float, heading: float) -> tuple[float, float]:
    """Half extents of the axis-aligned box around an oriented length x width box."""
    c, s = abs(np.cos(heading)), abs(np.sin(heading))
    return 0.5 * (c * length + s * width), 0.5 * (s * length + c * width)


@njit(cache=True)
def clear_of_agents(w, x: float, y: float, clearance: float) -> bool:
    """Whether (x, y) lies outside every live agent's AABB grown by `clearance`."""
    for b in range(w.ii.shape[1]):
        if w.ii[I_ACTIVE, b] == 0:
            continue
        hx, hy = aabb_half(w.f[F_LENGTH, b], w.f[F_WIDTH, b], w.f[F_HEADING, b])
        if abs(x - w.f[F_X, b]) < hx + clearance and abs(y - w.f[F_Y, b]) < hy + clearance:
            return False
    return True


@njit(cache=True)
def count_kind(w, kind: int) -> int:
    n = 0
    for a in range(1, w.ii.shape[1]):
        if w.ii[I_ACTIVE, a] != 0 and w.ii[I_KIND, a] == kind:
            n += 1
    return n


@njit(cache=True)
def free_slot(w) -> int:
    for a in range(1, w.ii.shape[1]):
        if w.ii[I_ACTIVE, a] == 0:
            return a
    return -1


@njit(cache=True)
def clear_slot(w, a: int) -> None:
    """Zero every per-agent array of slot a (fields, path and plan buffers) before an agent moves in.

    A dead slot keeps its last agent's values, and only what the new agent writes may be there: a
    car spawned where a walker died would otherwise inherit its walking direction (harmless to the
    car), while a world resumed from a snapshot, which stores live slots only, has zeros there, so
    that the two worlds, and their later snapshots, would differ.
    """
    for r in range(w.f.shape[0]):
        w.f[r, a] = 0.0
    for r in range(w.ii.shape[0]):
        w.ii[r, a] = 0
    w.path_xy[a, :, :] = 0.0
    w.path_ref[a, :] = 0
    w.path_s[a, :] = 0.0
    w.plan[a, :] = 0


@njit(cache=True)
def activate(w, a: int, kind: int, x: float, y: float, heading: float, length: float, width: float,
             wheelbase: float, pref_speed: float) -> None:
    """Write every per-agent field of slot a (paths are written by the caller)."""
    for r in range(NF):
        w.f[r, a] = 0.0
    w.f[F_X, a], w.f[F_Y, a], w.f[F_HEADING, a] = x, y, heading
    w.f[F_LENGTH, a], w.f[F_WIDTH, a], w.f[F_WHEELBASE, a] = length, width, wheelbase
    w.f[F_PREF_SPEED, a] = pref_speed
    w.ii[I_ACTIVE, a] = 1
    w.ii[I_KIND, a] = kind
    w.ii[I_HAS_ERR, a] = 0
    w.ii[I_ID, a] = w.gi[GI_NEXT_ID]
    w.gi[GI_NEXT_ID] += 1


@njit(cache=True)
def _candidates(sp, kind: int, x0: float, y0: float, x1: float, y1: float) -> tuple[int, int, int, int, int]:
    """Cell range of the spawn grid covering the box, and the number of points listed there."""
    o, nx, ny, cell = sp.origin, sp.shape[0], sp.shape[1], sp.cell
    i0 = max(0, int(np.floor((x0 - o[0]) / cell)))
    i1 = min(nx - 1, int(np.floor((x1 - o[0]) / cell)))
    j0 = max(0, int(np.floor((y0 - o[1]) / cell)))
    j1 = min(ny - 1, int(np.floor((y1 - o[1]) / cell)))
    total = 0
    if i1 >= i0:
        for j in range(j0, j1 + 1):
            total += sp.off[kind, j * nx + i1 + 1] - sp.off[kind, j * nx + i0]
    return i0, i1, j0, j1, total


@njit(cache=True)
def _pick(sp, kind: int, i0: int, i1: int, j0: int, j1: int, r: int) -> int:
    """Flat index of the r-th listed point of the cell range (rows of cells are contiguous)."""
    nx = sp.shape[0]
    for j in range(j0, j1 + 1):
        lo, hi = sp.off[kind, j * nx + i0], sp.off[kind, j * nx + i1 + 1]
        if r < hi - lo:
            return lo + r
        r -= hi - lo
    return -1


@njit(cache=True)
def spawn_attempt(w, m, c, kind: int, pool, cur) -> bool:
    """One spawn attempt of a crowd agent of `kind` around the ego; True when one was added."""
    ex, ey = w.f[F_X, EGO], w.f[F_Y, EGO]
    R, K = c.spawn_radius, c.keepout
    sp, ln, kt = m.spawn, m.lanes, c.kt
    i0, i1, j0, j1, total = _candidates(sp, kind, ex - R, ey - R, ex + R, ey + R)
    slot = free_slot(w)
    if total == 0 or slot < 0:
        return False
    for _ in range(c.spawn_tries):
        q = _pick(sp, kind, i0, i1, j0, j1, min(int(draw(pool, cur) * total), total - 1))
        px, py = sp.xy[q, 0], sp.xy[q, 1]
        if abs(px - ex) > R or abs(py - ey) > R or (abs(px - ex) < K and abs(py - ey) < K):
            continue
        if not clear_of_agents(w, px, py, kt[K_CLEARANCE, kind]):
            continue
        clear_slot(w, slot)  # nothing of a failed try or of the slot's last agent stays
        w.ii[I_KIND, slot] = kind
        w.f[F_X, slot], w.f[F_Y, slot] = px, py  # read by the path code before `activate`
        if kind == KIND_PED:
            direction = 1 if draw(pool, cur) < 0.5 else -1
            start_ped_path(w, m.walks, slot, sp.ref[q], int(sp.s[q]), direction)
        else:
            start_vehicle_path(w, ln, slot, sp.ref[q], sp.s[q])
        allow = int(kt[K_ALLOW, kind])
        if not resize(w, ln, m.walks, m.raster, c, slot, c.path_min_points, allow, pool, cur):
            continue
        p = w.path_xy[slot]
        heading = np.arctan2(p[1, 1] - p[0, 1], p[1, 0] - p[0, 0])
        length = kt[K_LEN_LO, kind] + draw(pool, cur) * (kt[K_LEN_HI, kind] - kt[K_LEN_LO, kind])
        width = kt[K_WID_LO, kind] + draw(pool, cur) * (kt[K_WID_HI, kind] - kt[K_WID_LO, kind])
        pref = kt[K_MEAN_SPEED, kind] + (2.0 * draw(pool, cur) - 1.0) * kt[K_SPEED_JITTER, kind]
        activate(w, slot, kind, px, py, heading, length, width, kt[K_WHEELBASE_RATIO, kind] * length, pref)
        if kind != KIND_PED:
            plan_fill(w, ln, slot, allow, c.route_ahead, pool, cur)
        w.gi[GI_SPAWN_CAR + kind] += 1
        return True
    return False


@njit(cache=True)
def spawn_tick(w, m, c, attempts: int, pool, cur) -> None:
    """Up to `attempts` attempts per type for every type below its target."""
    for kind in range(3):
        for _ in range(attempts):
            if count_kind(w, kind) >= c.kt[K_TARGET, kind]:
                break
            spawn_attempt(w, m, c, kind, pool, cur)


@njit(cache=True)
def remove_agents(w, m, c) -> None:
    """SUMMIT's do_death for every crowd agent; also advances the stuck timers."""
    ex, ey = w.f[F_X, EGO], w.f[F_Y, EGO]
    R = c.spawn_radius
    rs = m.raster
    for a in range(1, w.ii.shape[1]):
        if w.ii[I_ACTIVE, a] == 0:
            continue
        x, y = w.f[F_X, a], w.f[F_Y, a]
        ped = w.ii[I_KIND, a] == KIND_PED
        speed = np.hypot(w.f[F_VX, a], w.f[F_VY, a]) if ped else w.f[F_SPEED, a]
        if speed < c.stuck_speed:
            w.f[F_STUCK, a] += c.dt
        else:
            w.f[F_STUCK, a] = 0.0
        cause = -1
        if abs(x - ex) > R or abs(y - ey) > R:
            cause = GI_REM_BOUNDS
        elif not ped and not raster_at(rs.ras, rs.origin[0], rs.origin[1], rs.cell, x, y, RAS_MARGIN):
            cause = GI_REM_OFFROAD
        elif w.f[F_STUCK, a] >= c.stuck_duration:
            cause = GI_REM_STUCK
        if cause >= 0:
            w.ii[I_ACTIVE, a] = 0
            w.gi[cause] += 1


@njit(cache=True)
def place_agent(w, m, c, slot: int, kind: int, ref: int, s: float, direction: int, speed: float,
                length: float, width: float, wheelbase: float, pref: float, min_points: int, pool, cur) -> bool:
    """Put an agent of `kind` into `slot` at path point (ref, s) (a lane and arc length, or a walk line
    and point index with a walking direction), moving at `speed` along its path; False when no path
    of `min_points` can be built there. For scripted scenes; every field is written."""
    clear_slot(w, slot)
    w.ii[I_KIND, slot] = kind
    ln = m.lanes
    if kind == KIND_PED:
        start_ped_path(w, m.walks, slot, ref, int(s), direction)
    else:
        start_vehicle_path(w, ln, slot, ref, s)
    w.f[F_X, slot], w.f[F_Y, slot] = w.path_xy[slot, 0, 0], w.path_xy[slot, 0, 1]
    allow = int(c.kt[K_ALLOW, kind])
    if not resize(w, ln, m.walks, m.raster, c, slot, min_points, allow, pool, cur):
        return False
    px, py = w.path_xy[slot, 0, 0], w.path_xy[slot, 0, 1]
    heading = np.arctan2(w.path_xy[slot, 1, 1] - py, w.path_xy[slot, 1, 0] - px)
    activate(w, slot, kind, px, py, heading, length, width, wheelbase, pref)
    w.f[F_SPEED, slot] = speed
    w.f[F_VX, slot], w.f[F_VY, slot] = speed * np.cos(heading), speed * np.sin(heading)
    if kind != KIND_PED:
        plan_fill(w, ln, slot, allow, c.route_ahead, pool, cur)
    return True
