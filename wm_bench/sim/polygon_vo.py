"""Velocity obstacles of convex polygons (GAMMA's heterogeneous shapes), in numba.

Two agents with oriented boxes A and B (absolute corners, counter-clockwise) collide at time t
when the relative velocity v_A - v_B times t lies in the Minkowski difference
M = B (+) (-A) = {b - a}. The velocity obstacle truncated at tau is {w : w t in M, 0 < t <= tau};
its boundary is the part of M / tau facing the origin (from the left-most to the right-most
vertex seen from the origin) plus the two rays from those vertices away from the origin.

The half-plane's normal is the outward normal of the nearest boundary feature (edge or leg); at
a corner it is +-u, the sign from an exact membership test (ray clipping against M). GAMMA's
release (Agent.cpp as read; its Minkowski helper was not) tests the relative velocity against
the *unscaled* edge of M, which would flip the constraint when the velocity lies between
M / tau and M; we do not reproduce that.
"""

from __future__ import annotations

import numpy as np
import wm_bench.jitcache  # noqa: F401  (before any @njit: caches keyed on all numba sources)
from numba import njit

_TINY = 1e-12


@njit(cache=True, inline="always")
def _lowest(poly: np.ndarray, k: int, sign: float) -> int:
    """Index of the vertex with the smallest (y, x) of sign * poly."""
    best = 0
    for i in range(1, k):
        y, by = sign * poly[i, 1], sign * poly[best, 1]
        if y < by or (y == by and sign * poly[i, 0] < sign * poly[best, 0]):
            best = i
    return best


@njit(cache=True, inline="always")
def minkowski_diff(b: np.ndarray, a: np.ndarray, out: np.ndarray) -> int:
    """Vertices of B (+) (-A) for convex counter-clockwise polygons b [n, 2], a [m, 2].

    Writes the counter-clockwise vertices into out [>= n + m, 2] (parallel edges merged) and
    returns their count.
    """
    n, m = b.shape[0], a.shape[0]
    i0 = _lowest(b, n, 1.0)
    j0 = _lowest(a, m, -1.0)  # lowest vertex of -A is the highest of A
    i = 0
    j = 0
    k = 0
    while i < n or j < m:
        bi = (i0 + i) % n
        aj = (j0 + j) % m
        out[k, 0] = b[bi, 0] - a[aj, 0]
        out[k, 1] = b[bi, 1] - a[aj, 1]
        k += 1
        ex = b[(bi + 1) % n, 0] - b[bi, 0]
        ey = b[(bi + 1) % n, 1] - b[bi, 1]
        fx = a[aj, 0] - a[(aj + 1) % m, 0]  # edge of -A
        fy = a[aj, 1] - a[(aj + 1) % m, 1]
        cross = ex * fy - ey * fx
        if i >= n:
            j += 1
        elif j >= m:
            i += 1
        else:
            if cross >= 0.0:
                i += 1
            if cross <= 0.0:
                j += 1
    return k


@njit(cache=True, inline="always")
def _closest_on_segment(ax, ay, bx, by, px, py):
    """(qx, qy, t) of the point of segment a-b closest to p, t in [0, 1]."""
    ex, ey = bx - ax, by - ay
    len_sq = ex * ex + ey * ey
    t = 0.0
    if len_sq > 0.0:
        t = ((px - ax) * ex + (py - ay) * ey) / len_sq
        t = min(max(t, 0.0), 1.0)
    return ax + t * ex, ay + t * ey, t


@njit(cache=True, inline="always")
def contains_origin(poly: np.ndarray, k: int) -> bool:
    """Whether the origin lies in (or on) the counter-clockwise convex polygon poly[:k]."""
    for e in range(k):
        ax, ay = poly[e, 0], poly[e, 1]
        bx, by = poly[(e + 1) % k, 0], poly[(e + 1) % k, 1]
        if (bx - ax) * (-ay) - (by - ay) * (-ax) < 0.0:
            return False
    return True


@njit(cache=True, inline="always")
def polygon_dist_sq(poly: np.ndarray, px: float, py: float) -> float:
    """Squared distance from (px, py) to the counter-clockwise convex polygon poly [k, 2]; 0 inside."""
    k = poly.shape[0]
    inside = True
    best = np.inf
    for e in range(k):
        ax, ay = poly[e, 0], poly[e, 1]
        bx, by = poly[(e + 1) % k, 0], poly[(e + 1) % k, 1]
        if (bx - ax) * (py - ay) - (by - ay) * (px - ax) < 0.0:
            inside = False
        cx, cy, _ = _closest_on_segment(ax, ay, bx, by, px, py)
        best = min(best, (cx - px) ** 2 + (cy - py) ** 2)
    return 0.0 if inside else best


@njit(cache=True, inline="always")
def in_truncated_vo(poly: np.ndarray, k: int, wx: float, wy: float, tau: float) -> bool:
    """Whether w t lies in poly[:k] for some t in [0, tau] (origin outside poly)."""
    lo, hi = 0.0, tau
    for e in range(k):
        ax, ay = poly[e, 0], poly[e, 1]
        nx = poly[(e + 1) % k, 1] - ay  # outward (right) normal of the edge
        ny = -(poly[(e + 1) % k, 0] - ax)
        den = nx * wx + ny * wy
        c = nx * ax + ny * ay
        if den == 0.0:
            if c < 0.0:
                return False
        elif den > 0.0:
            hi = min(hi, c / den)
        else:
            lo = max(lo, c / den)
        if lo > hi:
            return False
    return True


@njit(cache=True, inline="always")
def polygon_orca_line(
    poly: np.ndarray,
    k: int,
    rel_vx: float,
    rel_vy: float,
    inv_time_horizon: float,
    vx: float,
    vy: float,
    resp: float,
    out: np.ndarray,
) -> None:
    """ORCA line [4] for the Minkowski difference poly[:k] (relative positions, CCW).

    rel_v = v_self - v_other, v = own velocity. Not overlapping: u = nearest point of the
    truncated VO boundary - rel_v, line through v + resp * u with the VO outside its half-plane.
    Overlapping (origin in poly): a line through 0 that forbids moving against the shortest way
    out (the nearest edge), as GAMMA does.
    """
    if contains_origin(poly, k):
        best = np.inf
        qx = qy = nx = ny = 0.0
        for e in range(k):
            ax, ay = poly[e, 0], poly[e, 1]
            bx, by = poly[(e + 1) % k, 0], poly[(e + 1) % k, 1]
            cx, cy, _ = _closest_on_segment(ax, ay, bx, by, 0.0, 0.0)
            d2 = cx * cx + cy * cy
            if d2 < best:
                best = d2
                qx, qy = cx, cy
                ln = np.sqrt((bx - ax) ** 2 + (by - ay) ** 2)
                nx, ny = (by - ay) / ln, -(bx - ax) / ln
        if best > _TINY * _TINY:
            ln = np.sqrt(best)
            nx, ny = qx / ln, qy / ln
        out[0] = 0.0
        out[1] = 0.0
        out[2] = ny
        out[3] = -nx
        return

    # Tangent vertices seen from the origin.
    left = 0
    right = 0
    for e in range(1, k):
        if poly[left, 0] * poly[e, 1] - poly[left, 1] * poly[e, 0] > 0.0:
            left = e
        if poly[right, 0] * poly[e, 1] - poly[right, 1] * poly[e, 0] < 0.0:
            right = e
    s = inv_time_horizon
    best = np.inf
    qx = qy = nx = ny = 0.0
    at_vertex = False
    # Near chain of poly / tau: counter-clockwise from the left-most to the right-most vertex.
    e = left
    while e != right:
        f = (e + 1) % k
        ax, ay, bx, by = s * poly[e, 0], s * poly[e, 1], s * poly[f, 0], s * poly[f, 1]
        cx, cy, t = _closest_on_segment(ax, ay, bx, by, rel_vx, rel_vy)
        d2 = (cx - rel_vx) ** 2 + (cy - rel_vy) ** 2
        if d2 < best:
            ln = np.sqrt((bx - ax) ** 2 + (by - ay) ** 2)
            best, qx, qy = d2, cx, cy
            nx, ny = (by - ay) / ln, -(bx - ax) / ln
            at_vertex = t <= 0.0 or t >= 1.0
        e = f
    # The two legs: rays from the tangent vertices of poly / tau away from the origin.
    for side in range(2):
        vtx = left if side == 0 else right
        ax, ay = s * poly[vtx, 0], s * poly[vtx, 1]
        ln = np.sqrt(ax * ax + ay * ay)
        dx, dy = ax / ln, ay / ln
        t = max((rel_vx - ax) * dx + (rel_vy - ay) * dy, 0.0)
        cx, cy = ax + t * dx, ay + t * dy
        d2 = (cx - rel_vx) ** 2 + (cy - rel_vy) ** 2
        if d2 < best:
            best, qx, qy = d2, cx, cy
            nx, ny = (-dy, dx) if side == 0 else (dy, -dx)
            at_vertex = t <= 0.0
    ux, uy = qx - rel_vx, qy - rel_vy
    if at_vertex and best > _TINY * _TINY:
        # At a corner the outward normal is along u (inside) or against it (outside).
        inside = in_truncated_vo(poly, k, rel_vx, rel_vy, 1.0 / inv_time_horizon)
        ln = np.sqrt(best)
        sign = 1.0 if inside else -1.0
        nx, ny = sign * ux / ln, sign * uy / ln
    out[0] = vx + resp * ux
    out[1] = vy + resp * uy
    out[2] = ny
    out[3] = -nx
