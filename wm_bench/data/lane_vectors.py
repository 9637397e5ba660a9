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

Flat vectors (HiVT-style, `LaneVectors`): the same resampled segments, one row each (V of them),
with the per-lane attributes of Argoverse's map API that HiVT and LaneGCN embed. Turn direction is
derived from geometry (`lane_turn_angles`); traffic control has no source in `LaneGraph` and is a
constant False. `scene_lane_vectors` selects the vectors near a scene's agents and their
(agent, vector) edges; `collate_scene_lanes` batches scenes. The lane-node graph that LaneGCN
convolves over is built from these vectors in `wm_bench.data.lane_nodes`. Vectors are cached per
`LaneGraph` object (weakly, like the indices of `maps.queries`): a store or a planner hands out one
object per map, so each map is resampled once per process. U = selected vectors, E = edges,
A = agents of a scene, S = scenes of a batch.
"""

from __future__ import annotations

import weakref
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from enum import IntEnum
from typing import TYPE_CHECKING

import numpy as np
import wm_bench.jitcache  # noqa: F401  (before any @njit: caches keyed on all numba sources)
from numba import njit

from wm_bench.data.maps.lane_graph import LaneGraph

if TYPE_CHECKING:
    import torch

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


def select_lanes(pieces: LanePieces, poses: np.ndarray, radius: float, max_lanes: int) -> tuple[np.ndarray, np.ndarray]:
    """The pieces near poses [R, 3] (x, y used), nearest first: sel [R, max_lanes] int64 piece
    indices (-1 padded), counts [R]. Same selection as `query_pieces`."""
    q = np.ascontiguousarray(np.asarray(poses, dtype=np.float64)[:, :2])
    return _select_kernel(pieces.start, pieces.delta, pieces.mask, pieces.center, pieces.reach, q,
                          float(radius), int(max_lanes))


def _fill(pieces: LanePieces, origin: np.ndarray, cos_h: np.ndarray, sin_h: np.ndarray, sel: np.ndarray,
          counts: np.ndarray, radius: float, num_features: int, dtype: type) -> tuple[np.ndarray, np.ndarray]:
    """Features [R, L, P, F] and mask [R, L, P] of the selected pieces in the frames at origin [R, 2]
    with headings (cos_h, sin_h) [R]; L = the largest count."""
    R, L = origin.shape[0], int(counts.max()) if origin.shape[0] else 0
    out = np.zeros((R, L, pieces.points, num_features), dtype=dtype)
    out_mask = np.zeros((R, L, pieces.points), dtype=np.bool_)
    _fill_kernel(pieces.start, pieces.delta, pieces.mask, pieces.kind, pieces.is_intersection,
                 np.ascontiguousarray(origin, dtype=np.float64), np.ascontiguousarray(cos_h),
                 np.ascontiguousarray(sin_h), np.ascontiguousarray(sel, dtype=np.int64),
                 np.asarray(counts, dtype=np.int64), float(radius), out, out_mask)
    return out, out_mask


def fill_lanes(pieces: LanePieces, world_from_agent: np.ndarray, sel: np.ndarray, counts: np.ndarray, radius: float,
               num_features: int, dtype: type = np.float64) -> tuple[np.ndarray, np.ndarray]:
    """Features [R, L, P, F] and mask [R, L, P] of the selected pieces sel [R, >=L] in the frames
    world_from_agent [R, 3, 3] (L = the largest count). The frame's cos / sin are read from the
    matrix, which holds exactly the values `lane_features_into` computes from the poses."""
    W = np.asarray(world_from_agent, dtype=np.float64)
    return _fill(pieces, W[:, :2, 2], W[:, 0, 0], W[:, 1, 0], sel, counts, radius, num_features, dtype)


def lane_features_into(pieces: LanePieces, poses: np.ndarray, radius: float, max_lanes: int,
                       num_features: int, dtype: type = np.float64) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Lane vectors near poses [R, 3] in each pose's frame: features [R, L, P, F], mask [R, L, P], counts [R].

    Features are (x, y, dx, dy, kind, is_intersection, valid) of every vector within `radius`
    (zeros elsewhere); L = the largest count. Same selection as `query_pieces`.
    """
    poses = np.ascontiguousarray(poses, dtype=np.float64)
    sel, counts = select_lanes(pieces, poses, radius, max_lanes)
    out, out_mask = _fill(pieces, poses[:, :2], np.cos(poses[:, 2]), np.sin(poses[:, 2]), sel, counts, radius,
                          num_features, dtype)
    return out, out_mask, counts


# --- Flat lane vectors with Argoverse-style attributes (HiVT, LaneGCN) ------------------------------


class TurnDirection(IntEnum):
    """Argoverse's `turn_direction` of a lane, here derived from geometry; values in HiVT's order."""

    NONE = 0
    LEFT = 1
    RIGHT = 2


# A lane turns when driving through it changes the heading by more than this. On the SUMMIT nets,
# 30 deg recovers every SUMO left/right connection label of beijing (22 of 22; chandni_chowk 10 of
# 11) while calling 88 of its 96 straight ones straight; 45 deg loses turns whose curve SUMO draws
# partly outside the junction, 20 deg calls gently curved straight-ahead lanes turns.
TURN_THRESHOLD_DEG = 30.0
# HiVT's `local_radius`: agent-lane edges are the vectors that start within 50 m of an agent.
HIVT_RADIUS = 50.0

_VECTORS: weakref.WeakKeyDictionary[LaneGraph, dict[tuple, LaneVectors]] = weakref.WeakKeyDictionary()


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles [...] wrapped to [-pi, pi)."""
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def _circular_mean(n: int, group: np.ndarray, angle: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    """[n] circular mean of `angle` [K] per `group` [K] (NaN angles ignored); `fallback` [n] where none."""
    ok = np.isfinite(angle)
    c = np.bincount(group[ok], np.cos(angle[ok]), minlength=n)
    s = np.bincount(group[ok], np.sin(angle[ok]), minlength=n)
    cnt = np.bincount(group[ok], minlength=n)
    return np.where(cnt > 0, np.arctan2(s, c), fallback)


def lane_turn_angles(graph: LaneGraph) -> np.ndarray:
    """[L] float64 signed heading change (rad; > 0 counter-clockwise, i.e. a left turn) of driving
    through each lane, NaN for a lane of zero length.

    The change is the lane's own corners plus the kinks where it joins its predecessors (from their
    exit heading) and its successors (to their entry heading; circular means when there are several):
    a SUMO junction lane often starts or ends with such a kink, and the turn a driver makes includes
    it. Corners are wrapped one at a time, so a U-turn sums to about +-pi instead of folding over.
    Measured on the original centerline, not the resampled one (chords would cut the corners).
    Handedness plays no part: left is counter-clockwise on either network.
    """
    L = graph.num_lanes
    if L == 0:
        return np.zeros(0)
    off = graph.centerline_offsets
    d = np.diff(graph.centerline, axis=0)  # entry j joins points j and j+1
    lane = np.repeat(np.arange(L), np.diff(off))[:-1]
    keep = np.hypot(d[:, 0], d[:, 1]) > 0  # repeated points have no heading
    keep[off[1:-1] - 1] = False  # the step from one lane's last point to the next lane's first
    j = np.flatnonzero(keep)
    lane, h = lane[j], np.arctan2(d[j, 1], d[j, 0])
    same = lane[1:] == lane[:-1]
    corners = np.bincount(lane[1:][same], wrap_angle(h[1:] - h[:-1])[same], minlength=L)
    count = np.bincount(lane, minlength=L)
    first = np.minimum(np.searchsorted(lane, np.arange(L)), max(len(h) - 1, 0))
    last = np.minimum(first + count - 1, max(len(h) - 1, 0))
    h_first = np.where(count > 0, h[first] if len(h) else np.nan, np.nan)
    h_last = np.where(count > 0, h[last] if len(h) else np.nan, np.nan)
    pred_of = np.repeat(np.arange(L), np.diff(graph.predecessor_offsets))
    succ_of = np.repeat(np.arange(L), np.diff(graph.successor_offsets))
    h_in = _circular_mean(L, pred_of, h_last[graph.predecessors], h_first)
    h_out = _circular_mean(L, succ_of, h_first[graph.successors], h_last)
    return wrap_angle(h_first - h_in) + corners + wrap_angle(h_out - h_last)


def turn_directions(graph: LaneGraph, threshold_deg: float = TURN_THRESHOLD_DEG,
                    intersection_only: bool = True) -> np.ndarray:
    """[L] int8 `TurnDirection` of every lane: LEFT when `lane_turn_angles` > threshold, RIGHT when
    < -threshold, else NONE (and NONE for zero-length lanes).

    With `intersection_only` (the default) lanes outside junctions are NONE, as in Argoverse, whose
    map labels turns on intersection lanes only; a curved road is not a turn.
    """
    a = lane_turn_angles(graph)
    th = np.radians(threshold_deg)
    t = np.where(a > th, TurnDirection.LEFT, np.where(a < -th, TurnDirection.RIGHT, TurnDirection.NONE))
    if intersection_only:
        t[~np.asarray(graph.is_intersection, bool)] = TurnDirection.NONE
    return t.astype(np.int8)


@dataclass(frozen=True, eq=False)
class LaneVectors:
    """Every resampled centerline segment of a map's lanes, one row each, lane by lane in driving order.

    The segments are those of `build_lane_pieces` with the same spacing (`resample_polyline`), so a
    lane's vectors chain exactly: ``start[k] + delta[k] == start[k + 1]`` within a lane.

    Attributes:
        start: [V, 2] float64 map-frame start point (HiVT's lane position).
        delta: [V, 2] float64 displacement to the next resampled point: the travel direction, on
            left- and right-hand networks alike (centerlines run in driving direction).
        lane: [V] int32 lane index in the `LaneGraph`.
        lane_offsets: [L+1] int64 CSR over the graph's lanes: vectors of lane i are
            ``lane_offsets[i]:lane_offsets[i+1]`` (empty for lanes of a kind left out).
        kind: [V] int8 `LaneKind` of the lane.
        is_intersection: [V] bool, the lane lies inside a junction.
        turn: [V] int8 `TurnDirection` of the lane (`turn_directions`).
        traffic_control: [V] bool, always False. Argoverse's `has_traffic_control` has no source in
            `LaneGraph` (the SUMO reader does not keep signal or stop information), so it stands as
            a constant: a model that embeds it learns nothing from it, and nothing is invented.
        lefthand: the network drives on the left (`LaneGraph.lefthand`), for models that care;
            none of the features above depends on it.
        spacing: the resampling spacing (m); a lane of length s has max(1, ceil(s / spacing)) vectors,
            a zero-length lane one zero vector.
    """

    start: np.ndarray
    delta: np.ndarray
    lane: np.ndarray
    lane_offsets: np.ndarray
    kind: np.ndarray
    is_intersection: np.ndarray
    turn: np.ndarray
    traffic_control: np.ndarray
    lefthand: bool
    spacing: float

    @property
    def num_vectors(self) -> int:
        return int(self.lane.shape[0])

    @property
    def midpoint(self) -> np.ndarray:
        """[V, 2] float64 segment midpoints (LaneGCN's node centres)."""
        return self.start + 0.5 * self.delta


def _kinds_key(kinds: Iterable[int] | None) -> tuple[int, ...] | None:
    return None if kinds is None else tuple(sorted({int(k) for k in kinds}))


def build_lane_vectors(graph: LaneGraph, spacing: float = LANE_SPACING, kinds: Iterable[int] | None = None,
                       turn_threshold_deg: float = TURN_THRESHOLD_DEG,
                       turn_intersection_only: bool = True) -> LaneVectors:
    """The `LaneVectors` of the lanes of `graph` whose kind is in `kinds` (None = every lane).

    Once per map (`lane_vectors` caches it); the loop over lanes is not a hot path.
    """
    key = _kinds_key(kinds)
    L = graph.num_lanes
    keep = np.ones(L, bool) if key is None else np.isin(graph.kind, key)
    counts = np.zeros(L, np.int64)
    parts = []
    for i in np.flatnonzero(keep):
        q = resample_polyline(graph.lane_points(i), spacing)
        parts.append(q)
        counts[i] = q.shape[0] - 1
    offsets = np.zeros(L + 1, np.int64)
    np.cumsum(counts, out=offsets[1:])
    start = np.concatenate([q[:-1] for q in parts]) if parts else np.zeros((0, 2))
    # Same expression as lane_pieces_of, so these are the pieces' vectors to the bit.
    delta = np.concatenate([q[1:] - q[:-1] for q in parts]) if parts else np.zeros((0, 2))
    lane = np.repeat(np.arange(L, dtype=np.int32), counts)
    turn = turn_directions(graph, turn_threshold_deg, turn_intersection_only)
    return LaneVectors(start=start, delta=delta, lane=lane, lane_offsets=offsets,
                       kind=np.asarray(graph.kind, np.int8)[lane],
                       is_intersection=np.asarray(graph.is_intersection, bool)[lane], turn=turn[lane],
                       traffic_control=np.zeros(lane.shape[0], bool), lefthand=bool(graph.lefthand),
                       spacing=float(spacing))


def lane_vectors(graph: LaneGraph, spacing: float = LANE_SPACING, kinds: Iterable[int] | None = None,
                 turn_threshold_deg: float = TURN_THRESHOLD_DEG, turn_intersection_only: bool = True) -> LaneVectors:
    """`build_lane_vectors`, built on first use and cached per graph object and parameters (the cache
    entry dies with the graph; a DataLoader worker builds its own)."""
    key = (float(spacing), _kinds_key(kinds), float(turn_threshold_deg), bool(turn_intersection_only))
    per_graph = _VECTORS.setdefault(graph, {})
    hit = per_graph.get(key)
    if hit is None:
        hit = per_graph[key] = build_lane_vectors(graph, *key)
    return hit


@dataclass(frozen=True, eq=False)
class SceneLanes:
    """The lane vectors near the agents of one scene, and the agent-lane edges (HiVT's lane input).

    Map frame, float64: a model subtracts its own origin before casting (SUMMIT coordinates reach
    thousands of metres). Vector rows are a subset of a `LaneVectors`, in map order.

    Attributes:
        vector: [U] int64 row of each selected vector in the `LaneVectors`.
        position: [U, 2] float64 start points.
        delta: [U, 2] float64 displacements.
        lane: [U] int32 lane index; kind: [U] int8; is_intersection: [U] bool; turn: [U] int8;
            traffic_control: [U] bool (always False, see `LaneVectors`).
        edge_index: [2, E] int64, column e = (agent index, row of the vector in U): the vector starts
            within the radius of the agent. Sorted by agent, then vector. HiVT's PyG edge index for
            lane -> actor messages is ``edge_index[::-1]``.
        num_agents: A, the number of agent rows queried (rows with a NaN position have no edges).
    """

    vector: np.ndarray
    position: np.ndarray
    delta: np.ndarray
    lane: np.ndarray
    kind: np.ndarray
    is_intersection: np.ndarray
    turn: np.ndarray
    traffic_control: np.ndarray
    edge_index: np.ndarray
    num_agents: int

    @property
    def num_vectors(self) -> int:
        return int(self.vector.shape[0])


def scene_lane_vectors(vectors: LaneVectors, agents: np.ndarray, radius: float = HIVT_RADIUS) -> SceneLanes:
    """The vectors whose start lies within `radius` of at least one of `agents` [A, 2] (strictly,
    ``|start - agent| < radius``, HiVT's test), with every such (agent, vector) pair as an edge.

    An agent alone is a scene with A = 1. Vectorised: a bounding-box cut of the map's vectors, then
    one dense [A, candidates] distance test.
    """
    q = np.asarray(agents, np.float64).reshape(-1, 2)
    A = q.shape[0]
    fin = np.isfinite(q).all(axis=1)
    st = vectors.start
    if fin.any() and st.shape[0]:
        lo, hi = q[fin].min(axis=0) - radius, q[fin].max(axis=0) + radius
        box = np.flatnonzero((st[:, 0] >= lo[0]) & (st[:, 0] <= hi[0]) & (st[:, 1] >= lo[1]) & (st[:, 1] <= hi[1]))
    else:
        box = np.zeros(0, np.int64)
    dx = q[:, None, 0] - st[None, box, 0]
    dy = q[:, None, 1] - st[None, box, 1]
    near = dx * dx + dy * dy < radius * radius  # [A, B]; NaN rows compare False
    used = near.any(axis=0)
    local = np.cumsum(used) - 1
    agent, col = np.nonzero(near)  # row-major: sorted by agent, then vector
    sel = box[used].astype(np.int64)
    return SceneLanes(vector=sel, position=st[sel], delta=vectors.delta[sel], lane=vectors.lane[sel],
                      kind=vectors.kind[sel], is_intersection=vectors.is_intersection[sel],
                      turn=vectors.turn[sel], traffic_control=vectors.traffic_control[sel],
                      edge_index=np.stack([agent, local[col]]).astype(np.int64).reshape(2, -1), num_agents=A)


@dataclass(frozen=True, eq=False)
class SceneLanesBatch:
    """Several scenes' `SceneLanes` concatenated (torch; U, E and A summed over the S scenes).

    Attributes:
        position, delta: [U, 2] float64 (map frame, see `SceneLanes`).
        kind, is_intersection, turn, traffic_control: [U] int64, ready for `nn.Embedding`.
        vector, lane: [U] int64 rows in each scene's map `LaneVectors` / lane indices.
        edge_index: [2, E] int64 (agent, vector): agents numbered across the batch in scene order
            (scene s's agents start at ``num_agents[:s].sum()``), vectors likewise.
        batch: [U] int64 scene of each vector.
        num_vectors, num_agents: [S] int64.
    """

    position: torch.Tensor
    delta: torch.Tensor
    kind: torch.Tensor
    is_intersection: torch.Tensor
    turn: torch.Tensor
    traffic_control: torch.Tensor
    vector: torch.Tensor
    lane: torch.Tensor
    edge_index: torch.Tensor
    batch: torch.Tensor
    num_vectors: torch.Tensor
    num_agents: torch.Tensor

    def to(self, device: torch.device | str, non_blocking: bool = False) -> SceneLanesBatch:
        return SceneLanesBatch(**{k: v.to(device, non_blocking=non_blocking) for k, v in vars(self).items()})


def collate_scene_lanes(scenes: Sequence[SceneLanes]) -> SceneLanesBatch:
    """Concatenate scenes, offsetting each scene's edge agents and vectors by the counts before it."""
    import torch  # here, not at the top: the simulator imports this module and must never load torch

    if not scenes:
        raise ValueError("collate_scene_lanes needs at least one scene")
    nv = np.array([s.num_vectors for s in scenes], np.int64)
    na = np.array([s.num_agents for s in scenes], np.int64)
    shift = np.stack([np.cumsum(na) - na, np.cumsum(nv) - nv])  # [2, S]
    edges = [s.edge_index + shift[:, i:i + 1] for i, s in enumerate(scenes)]

    def cat(name: str, dtype: type) -> torch.Tensor:
        return torch.from_numpy(np.concatenate([getattr(s, name) for s in scenes]).astype(dtype, copy=False))

    return SceneLanesBatch(
        position=torch.from_numpy(np.concatenate([s.position for s in scenes]).reshape(-1, 2)),
        delta=torch.from_numpy(np.concatenate([s.delta for s in scenes]).reshape(-1, 2)),
        kind=cat("kind", np.int64), is_intersection=cat("is_intersection", np.int64), turn=cat("turn", np.int64),
        traffic_control=cat("traffic_control", np.int64), vector=cat("vector", np.int64), lane=cat("lane", np.int64),
        edge_index=torch.from_numpy(np.concatenate(edges, axis=1)),
        batch=torch.from_numpy(np.repeat(np.arange(len(scenes), dtype=np.int64), nv)),
        num_vectors=torch.from_numpy(nv), num_agents=torch.from_numpy(na))
