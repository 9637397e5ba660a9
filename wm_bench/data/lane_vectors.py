"""Lane vectors: a map's centerlines cut into fixed-size pieces, and the pieces near a point.

Representation (VectorNet-style, chosen for batching): every lane centerline is resampled by arc
length into ``n = max(1, ceil(length / spacing))`` equal segments (so the real spacing is at most
`spacing`), and the segments are split, in driving order, into pieces of `points` segments; the
last piece of a lane is padded (mask False). A piece is one "lane" row of a batch, ``[P, F_lane]``,
and each of its P rows is a vector: start point and displacement to the next resampled point.
Defaults (2 m, 10 segments) give pieces of at most 20 m.

Query: a vector is *within radius r* of a point when the point-to-segment distance is <= r; a
piece is returned when at least one of its vectors is, with only those vectors masked valid.
Pieces are ordered by their nearest vector (ties keep map order) and truncated to `max_lanes`.
`query_pieces` is the vectorised numpy reference; `lane_features_into` does the same selection and
writes agent-frame features with two numba kernels (the loader's hot path: no [R, M] temporaries,
one pass). Both evaluate the same float expressions in the same order, so they agree to the bit.
M = pieces of a map, P = vectors per piece, R = query points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import wm_bench.jitcache  # noqa: F401  (before any @njit: caches keyed on all numba sources)
from numba import njit

from wm_bench.data.maps.lane_graph import LaneGraph

LANE_SPACING = 2.0
LANE_POINTS = 10


@dataclass(frozen=True, eq=False)
class LanePieces:
    """A map's lane pieces in the map frame.

    Attributes:
        start: [M, P, 2] float64 segment start points (0 where padded).
        delta: [M, P, 2] float64 segment displacements (0 where padded).
        mask: [M, P] bool, the segment exists.
        lane: [M] int32 lane index in the `LaneGraph`.
        kind: [M] int8 `LaneKind` of the lane.
        is_intersection: [M] bool.
        center: [M, 2] float64, mean of the piece's segment endpoints (for the coarse test).
        reach: [M] float64, largest distance from `center` to a point of the piece.
    """

    start: np.ndarray
    delta: np.ndarray
    mask: np.ndarray
    lane: np.ndarray
    kind: np.ndarray
    is_intersection: np.ndarray
    center: np.ndarray
    reach: np.ndarray

    @property
    def num_pieces(self) -> int:
        return int(self.lane.shape[0])

    @property
    def points(self) -> int:
        return int(self.mask.shape[1])


def resample_polyline(points: np.ndarray, spacing: float) -> np.ndarray:
    """[n, 2] polyline -> [k+1, 2] points at equal arc-length steps of at most `spacing` metres."""
    seg = np.hypot(*np.diff(points, axis=0).T)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    k = max(1, int(np.ceil(s[-1] / spacing)))
    t = np.linspace(0.0, s[-1], k + 1)
    return np.stack([np.interp(t, s, points[:, 0]), np.interp(t, s, points[:, 1])], axis=-1)


def lane_pieces_of(points: np.ndarray, spacing: float, size: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One lane's pieces: start [m, size, 2], delta [m, size, 2], mask [m, size]."""
    q = resample_polyline(points, spacing)
    n = q.shape[0] - 1
    m = -(-n // size)
    start = np.zeros((m * size, 2))
    delta = np.zeros((m * size, 2))
    start[:n] = q[:-1]
    delta[:n] = q[1:] - q[:-1]
    mask = np.arange(m * size) < n
    return start.reshape(m, size, 2), delta.reshape(m, size, 2), mask.reshape(m, size)


def build_lane_pieces(graph: LaneGraph, spacing: float = LANE_SPACING, points: int = LANE_POINTS) -> LanePieces:
    """Cut every lane of `graph` into pieces (once per map; the loop over lanes is not a hot path)."""
    starts, deltas, masks, lanes = [], [], [], []
    for i in range(graph.num_lanes):
        st, de, ma = lane_pieces_of(graph.lane_points(i), spacing, points)
        starts.append(st)
        deltas.append(de)
        masks.append(ma)
        lanes.append(np.full(st.shape[0], i, dtype=np.int32))
    if not starts:
        empty = np.zeros((0, points, 2))
        return LanePieces(empty, empty.copy(), np.zeros((0, points), bool), np.zeros(0, np.int32),
                          np.zeros(0, np.int8), np.zeros(0, bool), np.zeros((0, 2)), np.zeros(0))
    start, delta, mask = np.concatenate(starts), np.concatenate(deltas), np.concatenate(masks)
    lane = np.concatenate(lanes)
    ends = start + delta
    cnt = mask.sum(axis=1)
    center = ((start + ends) * mask[..., None]).sum(axis=1) / (2.0 * cnt[:, None])
    far = np.maximum(np.hypot(*(start - center[:, None]).transpose(2, 0, 1)),
                     np.hypot(*(ends - center[:, None]).transpose(2, 0, 1)))
    reach = np.where(mask, far, 0.0).max(axis=1)
    return LanePieces(start, delta, mask, lane, graph.kind[lane].astype(np.int8),
                      graph.is_intersection[lane].astype(bool), center, reach)


def segment_sq_distance(q: np.ndarray, start: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """Squared distance from points q [..., 2] to segments (start, delta) [..., 2] -> [...].

    The naive loader in bench/ uses this same formula so both produce identical bits.
    """
    # Components, not (a * b).sum(-1): numpy reductions over a length-2 axis are slow.
    rx, ry = q[..., 0] - start[..., 0], q[..., 1] - start[..., 1]
    dx, dy = delta[..., 0], delta[..., 1]
    dd = dx * dx + dy * dy
    t = np.clip((rx * dx + ry * dy) / np.where(dd > 0, dd, 1.0), 0.0, 1.0)
    ex, ey = rx - t * dx, ry - t * dy
    return ex * ex + ey * ey


@dataclass(frozen=True, eq=False)
class LaneQuery:
    """Pieces near R query points, ragged: pair k is (row[k], piece[k]) with valid vectors mask[k].

    Pairs are sorted by row, then by nearest-vector distance (ties by piece index).
    """

    row: np.ndarray  # [K] int64
    piece: np.ndarray  # [K] int64
    mask: np.ndarray  # [K, P] bool
    counts: np.ndarray  # [R] int64 pieces per row


def query_pieces(pieces: LanePieces, q: np.ndarray, radius: float, max_lanes: int) -> LaneQuery:
    """The pieces within `radius` of each point q [R, 2], nearest first, at most `max_lanes` each."""
    R = q.shape[0]
    cx, cy = q[:, None, 0] - pieces.center[None, :, 0], q[:, None, 1] - pieces.center[None, :, 1]
    lim = radius + pieces.reach[None, :]
    row, piece = np.nonzero(cx * cx + cy * cy <= lim * lim)  # coarse: bounding circles
    d2 = segment_sq_distance(q[row][:, None, :], pieces.start[piece], pieces.delta[piece])
    vmask = (d2 <= radius * radius) & pieces.mask[piece]
    keep = vmask.any(axis=1)
    row, piece, vmask = row[keep], piece[keep], vmask[keep]
    dmin = np.where(vmask, d2[keep], np.inf).min(axis=1)
    order = np.lexsort((piece, dmin, row))
    row, piece, vmask = row[order], piece[order], vmask[order]
    first = np.searchsorted(row, np.arange(R))
    rank = np.arange(row.shape[0]) - first[row]
    sel = rank < max_lanes
    row, piece, vmask = row[sel], piece[sel], vmask[sel]
    return LaneQuery(row.astype(np.int64), piece.astype(np.int64), vmask, np.bincount(row, minlength=R))


@njit(cache=True)
def _seg_d2(qx, qy, sx, sy, dx, dy):  # pragma: no cover - compiled; same expression as segment_sq_distance
    rx, ry = qx - sx, qy - sy
    dd = dx * dx + dy * dy
    t = (rx * dx + ry * dy) / (dd if dd > 0 else 1.0)
    t = min(max(t, 0.0), 1.0)
    ex, ey = rx - t * dx, ry - t * dy
    return ex * ex + ey * ey


@njit(cache=True)
def _select_kernel(start, delta, mask, center, reach, q, radius, max_lanes):  # pragma: no cover - compiled
    """sel [R, max_lanes] piece indices (-1 padded), nearest first, ties by index; counts [R]."""
    R, M, P = q.shape[0], mask.shape[0], mask.shape[1]
    sel = np.full((R, max_lanes), -1, np.int64)
    counts = np.zeros(R, np.int64)
    dmin = np.empty(M)
    cand = np.empty(M, np.int64)
    r2 = radius * radius
    for r in range(R):
        qx, qy = q[r, 0], q[r, 1]
        n = 0
        for m in range(M):
            cx, cy = qx - center[m, 0], qy - center[m, 1]
            lim = radius + reach[m]
            if cx * cx + cy * cy > lim * lim:
                continue
            best = np.inf
            for k in range(P):
                if mask[m, k]:
                    d2 = _seg_d2(qx, qy, start[m, k, 0], start[m, k, 1], delta[m, k, 0], delta[m, k, 1])
                    if d2 <= r2 and d2 < best:
                        best = d2
            if best < np.inf:
                dmin[n] = best
                cand[n] = m
                n += 1
        order = np.argsort(dmin[:n], kind="mergesort")
        c = min(n, max_lanes)
        for j in range(c):
            sel[r, j] = cand[order[j]]
        counts[r] = c
    return sel, counts


@njit(cache=True)
def _fill_kernel(start, delta, mask, kind, inter, poses, cos_h, sin_h, sel, counts, radius, out, out_mask):  # pragma: no cover
    r2 = radius * radius
    for r in range(sel.shape[0]):
        ox, oy, c, s = poses[r, 0], poses[r, 1], cos_h[r], sin_h[r]
        for j in range(counts[r]):
            m = sel[r, j]
            for k in range(mask.shape[1]):
                if not mask[m, k]:
                    continue
                sx, sy, dx, dy = start[m, k, 0], start[m, k, 1], delta[m, k, 0], delta[m, k, 1]
                if _seg_d2(ox, oy, sx, sy, dx, dy) > r2:
                    continue
                x, y = sx - ox, sy - oy
                out[r, j, k, 0] = c * x + s * y
                out[r, j, k, 1] = c * y - s * x
                out[r, j, k, 2] = c * dx + s * dy
                out[r, j, k, 3] = c * dy - s * dx
                out[r, j, k, 4] = kind[m]
                out[r, j, k, 5] = inter[m]
                out[r, j, k, 6] = 1.0
                out_mask[r, j, k] = True


def lane_features_into(pieces: LanePieces, poses: np.ndarray, radius: float, max_lanes: int,
                       num_features: int, dtype: type = np.float64) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lane vectors near poses [R, 3] in each pose's frame: features [R, L, P, F], mask [R, L, P], counts [R].

    Features are (x, y, dx, dy, kind, is_intersection, valid) of every vector within `radius`
    (zeros elsewhere); L = the largest count. Same selection as `query_pieces`.
    """
    poses = np.ascontiguousarray(poses, dtype=np.float64)
    q = np.ascontiguousarray(poses[:, :2])
    sel, counts = _select_kernel(pieces.start, pieces.delta, pieces.mask, pieces.center, pieces.reach, q,
                                 float(radius), int(max_lanes))
    R, L = poses.shape[0], int(counts.max()) if poses.shape[0] else 0
    out = np.zeros((R, L, pieces.points, num_features), dtype=dtype)
    out_mask = np.zeros((R, L, pieces.points), dtype=np.bool_)
    _fill_kernel(pieces.start, pieces.delta, pieces.mask, pieces.kind, pieces.is_intersection, poses, np.cos(poses[:, 2]), np.sin(poses[:, 2]),
                 sel, counts, float(radius), out, out_mask)
    return out, out_mask, counts
