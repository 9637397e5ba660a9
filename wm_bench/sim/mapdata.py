"""A `LaneGraph` as the flat arrays the simulator kernels read (`MapData`: NamedTuples of arrays).

Built once per (graph, raster cell, removal margin, crossing-entry radius) and cached weakly on the
graph. Parts (a kernel takes only the parts it reads):

* `Lanes`: centerline CSR with per-point arc length (as `queries.lane_arclength`), lengths,
  successors, allowed bits, left/right neighbours;
* `Walks`: walk-line CSR, closed flag (closed = a sidewalk ring; open = a crossing line), the
  segments of the rings bucketed on a 5 m grid (lane-edge probes and road-crossing rays test
  against them: they are SUMMIT's `Sidewalk`, the road outline offset by 1.5 m), and the crossing
  entries for ``ped_crossing=junctions`` (per walk-line point the crossing line whose end is within
  `entry_radius`, or -1; per crossing line end the ring point where it lands);
* `Raster`: the drivable area (bit 1) and it dilated by the removal margin (bit 2);
* `Spawn`: spawn points per type (1 m apart on the lanes a type may use, the ring points for
  pedestrians), bucketed on a 10 m grid.
"""

from __future__ import annotations

import weakref
from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from wm_bench.sim.raster import RAS_DRIVABLE, RAS_MARGIN, bucket, dilate, polygon_edges, rasterize
from wm_bench.data.maps.lane_graph import ALLOW_BICYCLE, ALLOW_VEHICLE, LaneGraph
from wm_bench.data.maps.queries import lane_arclength, lane_lengths
from wm_bench.data.types import LaneKind
from wm_bench.errors import MapError

SEG_CELL = 5.0
SPAWN_CELL = 10.0
# Lanes each crowd type may spawn on and follow: cars on driving lanes open to vehicles; bikes on
# driving or bike lanes open to vehicles or bicycles (SUMMIT puts bikes wherever cars go, and the
# SUMMIT nets rarely mark bicycle permissions); pedestrians on the sidewalk rings.
CAR_ALLOW = ALLOW_VEHICLE
BIKE_ALLOW = ALLOW_VEHICLE | ALLOW_BICYCLE

_CACHE: weakref.WeakKeyDictionary[LaneGraph, dict] = weakref.WeakKeyDictionary()


class Lanes(NamedTuple):
    off: np.ndarray         # [L+1] int64 centerline CSR
    pts: np.ndarray         # [P, 2]
    s: np.ndarray           # [P] arc length of each point along its lane
    length: np.ndarray      # [L]
    succ_off: np.ndarray    # [L+1] int64
    succ: np.ndarray        # [E] int64
    allowed: np.ndarray     # [L] int64 ALLOW_* bits
    left: np.ndarray        # [L] int64
    right: np.ndarray       # [L] int64


class Walks(NamedTuple):
    off: np.ndarray         # [W+1] int64 walk-line CSR
    pts: np.ndarray         # [Q, 2]
    closed: np.ndarray      # [W] bool
    seg: np.ndarray         # [S, 4] ring segments (x0, y0, x1, y1)
    seg_w: np.ndarray       # [S] int64 walk line of the segment
    seg_k: np.ndarray       # [S] int64 index of its first point on that line
    seg_off: np.ndarray     # CSR of the segment grid
    seg_items: np.ndarray
    seg_origin: np.ndarray  # [2]
    seg_shape: np.ndarray   # [2] int64 (nx, ny)
    seg_cell: float
    entry_line: np.ndarray  # [Q] int64 crossing line entered at this walk point, -1 none
    entry_end: np.ndarray   # [Q] int64 0: its first point, 1: its last point
    land_w: np.ndarray      # [W, 2] walk line (ring) where a crossing line's first/last end lands
    land_k: np.ndarray      # [W, 2] point index on that ring


class Raster(NamedTuple):
    ras: np.ndarray         # [ny, nx] uint8 RAS_* bits
    origin: np.ndarray      # [2]
    cell: float


class Spawn(NamedTuple):
    xy: np.ndarray          # [N, 2] spawn points of all types, grouped by type then cell
    ref: np.ndarray         # [N] int64 lane (vehicles) or walk line (pedestrians)
    s: np.ndarray           # [N] arc length (vehicles) or point index (pedestrians)
    off: np.ndarray         # [3, ncell+1] int64 CSR per type into the points
    origin: np.ndarray      # [2]
    shape: np.ndarray       # [2] int64 (nx, ny)
    cell: float


class MapData(NamedTuple):
    """The parts; hot kernels take only the part they read (each array costs a refcount per call)."""

    lanes: Lanes
    walks: Walks
    raster: Raster
    spawn: Spawn
    bounds: np.ndarray      # [4] xmin, ymin, xmax, ymax of the drivable area


def map_data(graph: LaneGraph, raster_cell: float, margin: float, entry_radius: float) -> MapData:
    """The (cached) kernel arrays of a graph."""
    per = _CACHE.setdefault(graph, {})
    key = (float(raster_cell), float(margin), float(entry_radius))
    if key not in per:
        per[key] = _build(graph, *key)
    return per[key]


def _grid(lo: np.ndarray, hi: np.ndarray, cell: float) -> tuple[np.ndarray, tuple[int, int]]:
    origin = lo - cell
    n = np.floor((hi + cell - origin) / cell).astype(np.int64) + 1
    return origin, (int(n[0]), int(n[1]))


def _build(graph: LaneGraph, cell: float, margin: float, entry_radius: float) -> MapData:
    if graph.drivable.is_empty:
        raise MapError("no drivable area", file=f"map {graph.map_id!r}", field="drivable",
                       expected="a non-empty polygon")
    lo_d, hi_d = np.array(graph.drivable.bounds[:2]), np.array(graph.drivable.bounds[2:])
    lo, hi = lo_d.copy(), hi_d.copy()
    if len(graph.walk_lines):
        lo, hi = np.minimum(lo, graph.walk_lines.min(0)), np.maximum(hi, graph.walk_lines.max(0))

    # Drivable raster, padded by the margin and one cell.
    pad = margin + 2 * cell
    ras_origin = lo_d - pad
    nx, ny = (np.ceil((hi_d + pad - ras_origin) / cell).astype(np.int64) + 1).tolist()
    drv = rasterize(polygon_edges(graph.drivable), ras_origin[0], ras_origin[1], cell, nx, ny)
    ras = drv * RAS_DRIVABLE + dilate(drv, margin / cell) * RAS_MARGIN

    # Walk lines and their ring segments.
    w_off = np.asarray(graph.walk_line_offsets, dtype=np.int64)
    w_pts = np.asarray(graph.walk_lines, dtype=np.float64).reshape(-1, 2)
    W = len(w_off) - 1
    n_w = np.diff(w_off)
    first, last = w_pts[w_off[:-1].clip(max=max(len(w_pts) - 1, 0))], w_pts[(w_off[1:] - 1).clip(min=0)]
    closed = (n_w >= 4) & (np.abs(first - last).max(axis=1) <= 1e-6) if W else np.zeros(0, bool)
    seg_rows = [(w, k) for w in np.flatnonzero(closed) for k in range(n_w[w] - 1)]
    seg_w = np.array([r[0] for r in seg_rows], dtype=np.int64)
    seg_k = np.array([r[1] for r in seg_rows], dtype=np.int64)
    a = w_pts[w_off[seg_w] + seg_k] if len(seg_w) else np.zeros((0, 2))
    b = w_pts[w_off[seg_w] + seg_k + 1] if len(seg_w) else np.zeros((0, 2))
    seg = np.concatenate([a, b], axis=1)
    seg_origin, seg_shape = _grid(lo, hi, SEG_CELL)
    seg_off, seg_items = bucket(np.minimum(a, b), np.maximum(a, b), seg_origin, SEG_CELL, seg_shape)

    # Spawn points.
    lane_len = lane_lengths(graph)
    kinds_car = graph.kind == LaneKind.DRIVING
    kinds_bike = np.isin(graph.kind, (LaneKind.DRIVING, LaneKind.BIKE))
    sets = [_lane_points(graph, lane_len, kinds_car & ((graph.allowed & CAR_ALLOW) != 0)),
            _lane_points(graph, lane_len, kinds_bike & ((graph.allowed & BIKE_ALLOW) != 0))]
    ring_w = np.repeat(np.flatnonzero(closed), n_w[closed] - 1)
    ring_k = np.arange(len(ring_w)) - np.repeat(np.cumsum(n_w[closed] - 1) - (n_w[closed] - 1), n_w[closed] - 1)
    sets.append((w_pts[w_off[ring_w] + ring_k] if len(ring_w) else np.zeros((0, 2)), ring_w, ring_k.astype(np.float64)))
    sp_origin, sp_shape = _grid(lo, hi, SPAWN_CELL)
    ncell = sp_shape[0] * sp_shape[1]
    xy_all, ref_all, s_all, offs, base = [], [], [], [], 0
    for xy, ref, s in sets:
        cxy = np.clip(np.floor((xy - sp_origin) / SPAWN_CELL).astype(np.int64), 0, [sp_shape[0] - 1, sp_shape[1] - 1])
        key = cxy[:, 1] * sp_shape[0] + cxy[:, 0]
        order = np.argsort(key, kind="stable")
        xy_all.append(xy[order])
        ref_all.append(ref[order])
        s_all.append(s[order])
        offs.append(base + np.concatenate([[0], np.cumsum(np.bincount(key, minlength=ncell))]))
        base += len(xy)

    entry_line, entry_end, land_w, land_k = _crossing_entries(w_off, w_pts, closed, entry_radius)
    lanes = Lanes(
        off=np.asarray(graph.centerline_offsets, dtype=np.int64),
        pts=np.ascontiguousarray(graph.centerline, dtype=np.float64), s=np.ascontiguousarray(lane_arclength(graph)),
        length=np.ascontiguousarray(lane_len), succ_off=np.asarray(graph.successor_offsets, dtype=np.int64),
        succ=np.asarray(graph.successors, dtype=np.int64), allowed=graph.allowed.astype(np.int64),
        left=graph.left.astype(np.int64), right=graph.right.astype(np.int64),
    )
    walks = Walks(
        off=w_off, pts=w_pts, closed=closed, seg=np.ascontiguousarray(seg), seg_w=seg_w, seg_k=seg_k,
        seg_off=seg_off, seg_items=seg_items, seg_origin=seg_origin, seg_shape=np.array(seg_shape, dtype=np.int64),
        seg_cell=SEG_CELL, entry_line=entry_line, entry_end=entry_end, land_w=land_w, land_k=land_k,
    )
    spawn = Spawn(
        xy=np.ascontiguousarray(np.concatenate(xy_all)).reshape(-1, 2), ref=np.concatenate(ref_all).astype(np.int64),
        s=np.concatenate(s_all).astype(np.float64), off=np.stack(offs).astype(np.int64), origin=sp_origin,
        shape=np.array(sp_shape, dtype=np.int64), cell=SPAWN_CELL,
    )
    return MapData(lanes=lanes, walks=walks, raster=Raster(ras.astype(np.uint8), ras_origin, float(cell)),
                   spawn=spawn, bounds=np.concatenate([lo_d, hi_d]))


def _lane_points(graph: LaneGraph, lane_len: np.ndarray, sel: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points every 1 m (s = 0, 1, ... < length) along the selected lanes: (xy [N, 2], lane [N], s [N])."""
    from wm_bench.data.maps.queries import lane_polyline_at

    lanes = np.flatnonzero(sel & (lane_len > 0))
    n = np.ceil(lane_len[lanes]).astype(np.int64)
    lane = np.repeat(lanes, n)
    s = (np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)).astype(np.float64)
    if not len(lane):
        return np.zeros((0, 2)), lane.astype(np.int64), s
    xy, _ = lane_polyline_at(graph, lane, s)
    return xy, lane.astype(np.int64), s


def _crossing_entries(w_off: np.ndarray, w_pts: np.ndarray, closed: np.ndarray, radius: float
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    W, Q = len(w_off) - 1, len(w_pts)
    entry_line = np.full(Q, -1, dtype=np.int64)
    entry_end = np.zeros(Q, dtype=np.int64)
    land_w = np.full((W, 2), -1, dtype=np.int64)
    land_k = np.zeros((W, 2), dtype=np.int64)
    ring = np.concatenate([np.arange(w_off[w], w_off[w + 1] - 1) for w in np.flatnonzero(closed)]) \
        if closed.any() else np.zeros(0, dtype=np.int64)
    cross = np.flatnonzero(~closed & (np.diff(w_off) >= 2))
    if not len(ring) or not len(cross):
        return entry_line, entry_end, land_w, land_k
    ring_line = np.searchsorted(w_off, ring, side="right") - 1
    tree = cKDTree(w_pts[ring])
    ends = np.stack([w_off[cross], w_off[cross + 1] - 1], axis=1)  # [C, 2] flat point index
    d, j = tree.query(w_pts[ends.ravel()])
    d, j = d.reshape(-1, 2), j.reshape(-1, 2)
    ok = d <= radius
    # A crossing is usable when both of its ends reach a ring.
    usable = ok.all(axis=1)
    for c, w in enumerate(cross):
        if not usable[c]:
            continue
        for e in range(2):
            q = ring[j[c, e]]
            land_w[w, e], land_k[w, e] = ring_line[j[c, e]], q - w_off[ring_line[j[c, e]]]
            # Entry: every ring point within the radius of this end (the first crossing listed wins).
            for p in tree.query_ball_point(w_pts[ends[c, e]], radius):
                rp = ring[p]
                if entry_line[rp] < 0:
                    entry_line[rp], entry_end[rp] = w, e
    return entry_line, entry_end, land_w, land_k
