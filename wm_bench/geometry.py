"""Oriented boxes of road users: corners, shapely polygons, and the ego-box overlap test.

The lowest layer: the metrics (collisions, driving safety) and the simulator (an agent placed on
the ego) share one definition of a road user's box, a rectangle of full size length x width centred
on the track position, long side along the heading.
"""

from __future__ import annotations

import numpy as np
import shapely


def box_corners(xy: np.ndarray, heading: np.ndarray, length: np.ndarray, width: np.ndarray) -> np.ndarray:
    """[N, 4, 2] corners (front-left, rear-left, rear-right, front-right) of boxes centred at
    `xy` [N, 2] with `heading` [N] rad and full `length`, `width` [N] metres."""
    c, s = np.cos(heading), np.sin(heading)
    fwd = np.stack([c, s], -1) * (np.asarray(length) / 2)[..., None]
    left = np.stack([-s, c], -1) * (np.asarray(width) / 2)[..., None]
    signs = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=np.float64)
    return xy[..., None, :] + signs[:, 0, None] * fwd[..., None, :] + signs[:, 1, None] * left[..., None, :]


def box_polygons(xy: np.ndarray, heading: np.ndarray, length: np.ndarray, width: np.ndarray) -> np.ndarray:
    """[N] shapely polygons of finite boxes (xy [N, 2], the rest [N])."""
    return shapely.polygons(box_corners(xy, heading, length, width))


def ego_box_hits(ego_xy: np.ndarray, ego_heading: float, ego_length: float, ego_width: float,
                 exo_xy: np.ndarray, exo_heading: np.ndarray, exo_length: np.ndarray, exo_width: np.ndarray,
                 grow: float) -> np.ndarray:
    """[M] bool: the ego's full-size box buffered by `grow` metres (negative shrinks) intersects each
    exo full-size box.

    Args:
        ego_xy: [2] centre; ego_heading rad; ego_length, ego_width full extents, metres.
        exo_xy: [M, 2]; exo_heading, exo_length, exo_width: [M].

    Exo boxes with any NaN input are False (so is everything for a NaN ego).
    """
    exo_xy = np.asarray(exo_xy, np.float64).reshape(-1, 2)
    m = exo_xy.shape[0]
    hit = np.zeros(m, bool)
    ego = (np.asarray(ego_xy, np.float64).reshape(1, 2), *(np.array([v], np.float64)
                                                         for v in (ego_heading, ego_length, ego_width)))
    if m == 0 or not all(np.isfinite(v).all() for v in ego):
        return hit
    exo = (exo_xy, *(np.broadcast_to(np.asarray(v, np.float64), (m,)) for v in (exo_heading, exo_length, exo_width)))
    half = (np.hypot(ego[2], ego[3]) + np.hypot(exo[2], exo[3])) / 2 + max(grow, 0.0)
    cand = np.flatnonzero((np.hypot(*(exo_xy - ego[0]).T) < half) & np.isfinite(exo[1]))
    if cand.size:
        poly = box_polygons(*ego)[0]
        if grow:
            poly = shapely.buffer(poly, grow)
        shapely.prepare(poly)
        hit[cand] = shapely.intersects(poly, box_polygons(*(v[cand] for v in exo)))
    return hit
