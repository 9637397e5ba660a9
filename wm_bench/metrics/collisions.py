"""Oriented-box overlap between road users, and exo-exo collisions in a scenario.

Boxes are rectangles of full size length x width centred on the track position, long side along
the heading. Two boxes collide when their interiors overlap (positive area): boxes that only touch
along an edge or at a corner do not. The narrow phase is the separating axis theorem on the four
edge normals; a broad phase (centre distance against the sum of half-diagonals) skips the pairs
that cannot touch, which is most of them in a scenario.

Sources without extents (Argoverse 2, ETH/UCY) get the type defaults of `DEFAULT_EXTENT`.
Pedestrians use the release's GAMMA box, 0.5 x 0.5 m (protocol.md 2.3); vehicles use the actual
box, not GAMMA's inflated one, because a collision is a physical overlap.
"""

from __future__ import annotations

import numpy as np

from wm_bench.data.scenario import Scenario
from wm_bench.geometry import box_corners  # noqa: F401  (re-exported: the collision tests use it)
from wm_bench.data.types import Category, ObjectType

# (length, width) in metres where a track has no extent. Typical sizes, chosen by us: a mid-size
# car, a 12 m city bus, a rigid two-axle truck, a motorbike, a bicycle; pedestrians as GAMMA.
DEFAULT_EXTENT: dict[int, tuple[float, float]] = {
    ObjectType.VEHICLE: (4.5, 1.8),
    ObjectType.BUS: (12.0, 2.5),
    ObjectType.TRUCK: (8.0, 2.5),
    ObjectType.MOTORCYCLIST: (2.0, 0.8),
    ObjectType.CYCLIST: (1.8, 0.7),
    ObjectType.PEDESTRIAN: (0.5, 0.5),
}
# Static and unknown objects (cones, av2 "background") have no meaningful default box: they are
# left out of collision counts unless a caller passes them in `types`.
ROAD_USER_TYPES = tuple(DEFAULT_EXTENT)
_EPS = 1e-9  # m; overlaps thinner than this are contact, not collision (float noise on touching)


def boxes_overlap(xy_a: np.ndarray, heading_a: np.ndarray, length_a: np.ndarray, width_a: np.ndarray,
                  xy_b: np.ndarray, heading_b: np.ndarray, length_b: np.ndarray, width_b: np.ndarray,
                  eps: float = _EPS) -> np.ndarray:
    """[N] bool: box a[i] and box b[i] overlap with positive area (separating axis theorem).

    Args:
        xy_a, xy_b: [N, 2] float64 centres.
        heading_a, heading_b: [N] rad.
        length_a, width_a, length_b, width_b: [N] full extents, metres.
        eps: overlap depth below which the boxes count as touching, not colliding.

    Any NaN input makes that pair False.
    """
    ca, sa, cb, sb = np.cos(heading_a), np.sin(heading_a), np.cos(heading_b), np.sin(heading_b)
    dx, dy = xy_b[..., 0] - xy_a[..., 0], xy_b[..., 1] - xy_a[..., 1]
    hla, hwa, hlb, hwb = length_a / 2, width_a / 2, length_b / 2, width_b / 2
    # cos of the angles between the axes: a's long axis vs b's long / lateral axis, and so on.
    ll = np.abs(ca * cb + sa * sb)
    lw = np.abs(-ca * sb + sa * cb)
    ok = np.ones(np.shape(dx), bool)
    # On each of a's axes: a's radius is its half-extent, b's is its projected half-extents.
    ok &= np.abs(dx * ca + dy * sa) < hla + hlb * ll + hwb * lw - eps
    ok &= np.abs(-dx * sa + dy * ca) < hwa + hlb * lw + hwb * ll - eps
    # On each of b's axes, symmetrically (|a_long . b_lat| = lw, |a_lat . b_long| = lw).
    ok &= np.abs(dx * cb + dy * sb) < hlb + hla * ll + hwa * lw - eps
    ok &= np.abs(-dx * sb + dy * cb) < hwb + hla * lw + hwa * ll - eps
    return ok


def track_extents(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """[A, T] length and width, NaN entries filled with the type default (NaN for types without one)."""
    default = np.array([DEFAULT_EXTENT.get(int(o), (np.nan, np.nan)) for o in scenario.object_type],
                       dtype=np.float64).reshape(-1, 2)
    length = np.where(np.isfinite(scenario.length), scenario.length, default[:, :1])
    width = np.where(np.isfinite(scenario.width), scenario.width, default[:, 1:])
    return length, width


def track_headings(scenario: Scenario) -> np.ndarray:
    """[A, T] heading, falling back to the velocity direction, then to 0 (only boxes of unknown
    orientation and no motion; for the square pedestrian box the choice hardly matters)."""
    h = np.where(np.isfinite(scenario.heading), scenario.heading, np.arctan2(scenario.vy, scenario.vx))
    return np.where(np.isfinite(h), h, 0.0)


def collision_pairs(scenario: Scenario, types: tuple[int, ...] = ROAD_USER_TYPES,
                    include_ego: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every (track i, track j, frame t) with i < j whose boxes overlap at a frame where both are valid.

    Only tracks of `types` take part; the ego takes part only with `include_ego`.
    Returns three [K] int64 arrays i, j, t, sorted by (i, j, t).
    """
    rows = np.flatnonzero(np.isin(scenario.object_type, types)
                          & (include_ego | (scenario.category != Category.EGO))
                          & scenario.valid.any(axis=1))
    empty = np.zeros(0, np.int64)
    if rows.size < 2:
        return empty, empty, empty
    length, width = track_extents(scenario)
    heading = track_headings(scenario)
    x, y, L, W, H, V = (a[rows] for a in (scenario.x, scenario.y, length, width, heading, scenario.valid))
    i, j = np.triu_indices(rows.size, k=1)
    # Broad phase on [P, T]: the boxes can touch only if the centres are closer than the sum of
    # the half-diagonals. NaN (invalid frames) compares False and drops out here.
    half_diag = np.hypot(L, W) / 2
    d2 = (x[i] - x[j]) ** 2 + (y[i] - y[j]) ** 2
    p, t = np.nonzero(V[i] & V[j] & (d2 < (half_diag[i] + half_diag[j]) ** 2))
    a, b = i[p], j[p]
    hit = boxes_overlap(np.stack([x[a, t], y[a, t]], -1), H[a, t], L[a, t], W[a, t],
                        np.stack([x[b, t], y[b, t]], -1), H[b, t], L[b, t], W[b, t])
    ia, ib, it = rows[a[hit]], rows[b[hit]], t[hit]
    order = np.lexsort((it, ib, ia))
    return ia[order].astype(np.int64), ib[order].astype(np.int64), it[order].astype(np.int64)


def exo_collisions(scenario: Scenario, types: tuple[int, ...] = ROAD_USER_TYPES) -> np.ndarray:
    """[A] bool: the non-ego track's box overlaps another non-ego track's box at least once in the
    window (valid frames of both). The ego row, and tracks outside `types`, are False."""
    i, j, _ = collision_pairs(scenario, types=types, include_ego=False)
    hit = np.zeros(scenario.num_tracks, bool)
    hit[i] = True
    hit[j] = True
    return hit
