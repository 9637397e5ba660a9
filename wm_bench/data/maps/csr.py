"""Helpers that turn per-lane Python lists into `LaneGraph` arrays.

Readers (SUMO, built-in generators) collect one small array per lane; these functions pack them
into the CSR form of `LaneGraph`, build successor/predecessor adjacency from (from, to) pairs, and
decide left/right neighbours from geometry. Shapes: L lanes, P points, E links.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely

from wm_bench.data.maps.lane_graph import NO_LANE, LaneGraph
from wm_bench.data.types import LaneKind

# Lane kinds that make up the road surface (`LaneGraph.drivable`) and may be lane-change neighbours.
ROAD_KINDS = (LaneKind.DRIVING, LaneKind.BUS, LaneKind.BIKE)


def pack_csr(parts: Sequence[np.ndarray], width: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate `parts` ([n_i, width] each) into CSR: offsets [N+1] int64, flat [sum n_i, width] float64."""
    lengths = np.fromiter((len(p) for p in parts), dtype=np.int64, count=len(parts))
    offsets = np.zeros(len(parts) + 1, dtype=np.int64)
    np.cumsum(lengths, out=offsets[1:])
    flat = np.concatenate(parts).astype(np.float64) if parts else np.zeros((0, width), np.float64)
    return offsets, flat.reshape(-1, width)


def adjacency_csr(num_nodes: int, src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Directed links as CSR, duplicates removed, targets sorted per source.

    Args:
        num_nodes: L.
        src, dst: [E] int link endpoints.

    Returns:
        offsets [L+1] int64 and targets [E'] int32.
    """
    pairs = np.unique(np.stack([np.asarray(src, np.int64), np.asarray(dst, np.int64)], axis=1).reshape(-1, 2),
                      axis=0)
    counts = np.bincount(pairs[:, 0], minlength=num_nodes) if len(pairs) else np.zeros(num_nodes, np.int64)
    offsets = np.zeros(num_nodes + 1, dtype=np.int64)
    np.cumsum(counts, out=offsets[1:])
    return offsets, pairs[:, 1].astype(np.int32)


def csr_rows(offsets: np.ndarray, values: np.ndarray, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The entries of CSR rows `rows` [R], flattened: (position in `rows` [K] int64, value [K] int64)
    (e.g. the successors of many lanes at once: ``csr_rows(g.successor_offsets, g.successors, lanes)``)."""
    cnt = offsets[rows + 1] - offsets[rows]
    which = np.repeat(np.arange(rows.shape[0]), cnt)
    pos = offsets[rows][which] + np.arange(which.shape[0]) - (np.cumsum(cnt) - cnt)[which]
    return which, values[pos].astype(np.int64)


def dedupe_points(points: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """[n, 2] -> [m, 2] without consecutive duplicates; a degenerate (zero-length) lane keeps its ends."""
    if len(points) < 2:
        return points
    keep = np.ones(len(points), dtype=bool)
    keep[1:] = np.linalg.norm(np.diff(points, axis=0), axis=1) > tol
    out = points[keep]
    return out if len(out) >= 2 else points[[0, -1]]


def polyline_midpoint(points: np.ndarray) -> np.ndarray:
    """[n, 2] -> [2], the point at half the arc length."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    half = 0.5 * s[-1]
    return np.array([np.interp(half, s, points[:, 0]), np.interp(half, s, points[:, 1])])


def signed_lateral_offset(polyline: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Signed distance of `points` [m, 2] from `polyline` [n, 2]: > 0 left of its direction, < 0 right.

    Each point is measured against its nearest segment, so curved lanes are handled locally.
    """
    a, b = polyline[:-1], polyline[1:]  # [S, 2]
    d = b - a
    dd = np.maximum((d * d).sum(axis=1), 1e-18)
    rel = points[:, None, :] - a[None, :, :]  # [m, S, 2]
    t = np.clip((rel * d[None]).sum(axis=2) / dd[None], 0.0, 1.0)
    foot = a[None] + t[..., None] * d[None]
    dist = np.linalg.norm(points[:, None, :] - foot, axis=2)
    k = dist.argmin(axis=1)
    rows = np.arange(len(points))
    cross = d[k, 0] * rel[rows, k, 1] - d[k, 1] * rel[rows, k, 0]
    return np.sign(cross) * dist[rows, k]


def geometric_neighbours(
    centerlines: Sequence[np.ndarray], groups: Sequence[Sequence[int]], num_lanes: int, min_offset: float = 0.1
) -> tuple[np.ndarray, np.ndarray]:
    """Left/right neighbours among lanes of the same group (e.g. the lanes of one SUMO edge).

    For lane i, every other lane j of its group is placed by the signed lateral offset of j's
    centerline midpoint from i's centerline; the left neighbour is the nearest with a positive offset,
    the right one the nearest with a negative offset. Index order is never used, so left- and
    right-hand networks come out the same way.

    Returns:
        left, right: [L] int32, `NO_LANE` where none.
    """
    left = np.full(num_lanes, NO_LANE, dtype=np.int32)
    right = np.full(num_lanes, NO_LANE, dtype=np.int32)
    for group in groups:
        if len(group) < 2:
            continue
        members = np.asarray(group)
        mids = np.stack([polyline_midpoint(centerlines[j]) for j in members])
        for i in members:
            off = signed_lateral_offset(centerlines[i], mids)
            off[members == i] = 0.0
            pos = np.where(off > min_offset, off, np.inf)
            neg = np.where(off < -min_offset, -off, np.inf)
            if np.isfinite(pos).any():
                left[i] = members[pos.argmin()]
            if np.isfinite(neg).any():
                right[i] = members[neg.argmin()]
    return left, right


def build_lane_graph(
    *,
    map_id: str,
    lane_ids: Sequence[str],
    kind: Sequence[int],
    centerlines: Sequence[np.ndarray],
    width: Sequence[float],
    allowed: Sequence[int],
    speed_limit: Sequence[float],
    is_intersection: Sequence[bool],
    links: tuple[np.ndarray, np.ndarray],
    left: np.ndarray,
    right: np.ndarray,
    lefthand: bool,
    drivable: shapely.Geometry,
    sidewalk: shapely.Geometry | None = None,
    crossing: shapely.Geometry | None = None,
    walk_lines: Sequence[np.ndarray] = (),
    source: str = "",
) -> LaneGraph:
    """Pack per-lane lists into a `LaneGraph`; `links` = (src [E], dst [E]) successor pairs."""
    L = len(lane_ids)
    c_off, c_pts = pack_csr(list(centerlines))
    src, dst = links
    s_off, succ = adjacency_csr(L, src, dst)
    p_off, pred = adjacency_csr(L, dst, src)
    w_off, w_pts = pack_csr(list(walk_lines))
    empty = shapely.MultiPolygon()
    return LaneGraph(
        map_id=map_id,
        lane_ids=np.asarray(list(lane_ids), dtype=object),
        kind=np.asarray(kind, dtype=np.int8),
        centerline_offsets=c_off,
        centerline=c_pts,
        width=np.asarray(width, dtype=np.float64),
        allowed=np.asarray(allowed, dtype=np.uint8),
        speed_limit=np.asarray(speed_limit, dtype=np.float64),
        is_intersection=np.asarray(is_intersection, dtype=bool),
        successor_offsets=s_off,
        successors=succ,
        predecessor_offsets=p_off,
        predecessors=pred,
        left=np.asarray(left, dtype=np.int32),
        right=np.asarray(right, dtype=np.int32),
        lefthand=bool(lefthand),
        drivable=drivable,
        sidewalk=empty if sidewalk is None else sidewalk,
        crossing=empty if crossing is None else crossing,
        walk_line_offsets=w_off,
        walk_lines=w_pts,
        source=source,
    )


def lane_polygons(offsets: np.ndarray, points: np.ndarray, width: np.ndarray) -> np.ndarray:
    """[L] shapely Polygons: each CSR centerline (offsets [L+1], points [P, 2]) buffered by width/2, flat caps."""
    if len(offsets) < 2:
        return np.empty(0, dtype=object)
    index = np.repeat(np.arange(len(offsets) - 1), np.diff(offsets))
    lines = shapely.linestrings(points, indices=index)
    return shapely.buffer(lines, np.asarray(width) / 2.0, cap_style="flat", join_style="round")


def polygonal(geom: shapely.Geometry) -> shapely.Geometry:
    """The polygonal part of `geom` as a Polygon or MultiPolygon (empty MultiPolygon when none)."""
    if geom is None or geom.is_empty:
        return shapely.MultiPolygon()
    if geom.geom_type in ("Polygon", "MultiPolygon"):
        return geom
    parts = [g for g in shapely.get_parts(geom) if g.geom_type in ("Polygon", "MultiPolygon")]
    return shapely.union_all(parts) if parts else shapely.MultiPolygon()


def fill_slivers(geom: shapely.Geometry, min_width: float = 0.2) -> shapely.Geometry:
    """`geom` without holes thinner than `min_width` everywhere (gaps left between touching lane buffers).

    A hole is a sliver when eroding it by min_width/2 leaves nothing.
    """
    polys = shapely.get_parts(polygonal(geom))
    if len(polys) == 0:
        return shapely.MultiPolygon()
    out = []
    for poly in polys:
        holes = np.asarray(shapely.get_interior_ring(poly, np.arange(shapely.get_num_interior_rings(poly))))
        keep = ~shapely.is_empty(shapely.buffer(shapely.polygons(holes), -min_width / 2)) if len(holes) else []
        out.append(shapely.Polygon(poly.exterior, [h for h, k in zip(holes, keep) if k]))
    return polygonal(shapely.union_all(out))
