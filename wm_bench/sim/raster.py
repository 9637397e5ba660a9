"""Grids the simulator kernels test against instead of shapely: polygon rasters and cell buckets.

* `rasterize`: even-odd scanline fill of polygon rings into a uint8 raster (cell centres inside).
* `dilate`: grow a raster's set cells by a disc of r metres (stamped from the boundary cells).
* `bucket`: a dense cell grid (CSR) of items by their bounding boxes, for segment and point lookups.
* `segment_hits`: does a segment cross any bucketed segment (the lane-edge probes).

The raster of the drivable area answers "is this centre on the road" to within half a cell; the
removal margin (conf `offroad_margin`) is several cells, so that error never decides a removal.
"""

from __future__ import annotations

import numpy as np
import shapely
import wm_bench.jitcache  # noqa: F401  (before any @njit: caches keyed on all numba sources)
from numba import njit

# Bits of the map raster.
RAS_DRIVABLE = 1  # cell centre inside the drivable area
RAS_MARGIN = 2  # ... or within the removal margin of it


def polygon_edges(geom: shapely.Geometry) -> np.ndarray:
    """[E, 4] float64 (x0, y0, x1, y1) of every ring edge (exteriors and holes) of a (Multi)Polygon."""
    rings = shapely.get_rings(shapely.get_parts(geom)) if not geom.is_empty else np.zeros(0, dtype=object)
    edges = []
    for ring in rings:
        c = shapely.get_coordinates(ring)
        if len(c) >= 2:
            edges.append(np.concatenate([c[:-1], c[1:]], axis=1))
    return np.concatenate(edges) if edges else np.zeros((0, 4))


@njit(cache=True)
def rasterize(edges: np.ndarray, ox: float, oy: float, cell: float, nx: int, ny: int) -> np.ndarray:
    """[ny, nx] uint8: 1 where the cell centre lies inside the rings (even-odd rule)."""
    out = np.zeros((ny, nx), dtype=np.uint8)
    count = np.zeros(ny + 1, dtype=np.int64)
    for pass_no in range(2):
        if pass_no == 1:
            start = np.zeros(ny + 1, dtype=np.int64)
            for j in range(ny):
                start[j + 1] = start[j] + count[j]
            xs = np.empty(start[ny])
            fill = start[:ny].copy()
        for e in range(edges.shape[0]):
            x0, y0, x1, y1 = edges[e, 0], edges[e, 1], edges[e, 2], edges[e, 3]
            if y0 == y1:
                continue
            lo, hi = min(y0, y1), max(y0, y1)
            # Rows whose centre y_c satisfies lo <= y_c < hi (half-open: a vertex counts once).
            j0 = max(0, int(np.ceil((lo - oy) / cell - 0.5)))
            j1 = min(ny, int(np.ceil((hi - oy) / cell - 0.5)))
            for j in range(j0, j1):
                if pass_no == 0:
                    count[j] += 1
                else:
                    yc = oy + (j + 0.5) * cell
                    xs[fill[j]] = x0 + (yc - y0) * (x1 - x0) / (y1 - y0)
                    fill[j] += 1
    for j in range(ny):
        row = np.sort(xs[start[j]:start[j + 1]])
        for k in range(0, row.shape[0] - 1, 2):
            i0 = max(0, int(np.ceil((row[k] - ox) / cell - 0.5)))
            i1 = min(nx, int(np.ceil((row[k + 1] - ox) / cell - 0.5)))
            for i in range(i0, i1):
                out[j, i] = 1
    return out


@njit(cache=True)
def dilate(mask: np.ndarray, radius_cells: float) -> np.ndarray:
    """Set cells within `radius_cells` (centre distance, in cells) of a set cell of `mask`."""
    ny, nx = mask.shape
    out = mask.copy()
    r = int(np.floor(radius_cells))
    if r <= 0:
        return out
    r2 = radius_cells * radius_cells
    for j in range(ny):
        for i in range(nx):
            if mask[j, i] == 0:
                continue
            # Only boundary cells can reach unset cells.
            inner = (0 < i < nx - 1 and 0 < j < ny - 1 and mask[j, i - 1] and mask[j, i + 1]
                     and mask[j - 1, i] and mask[j + 1, i])
            if inner:
                continue
            for dj in range(-r, r + 1):
                jj = j + dj
                if jj < 0 or jj >= ny:
                    continue
                for di in range(-r, r + 1):
                    ii = i + di
                    if 0 <= ii < nx and di * di + dj * dj <= r2:
                        out[jj, ii] = 1
    return out


@njit(cache=True)
def raster_at(ras: np.ndarray, ox: float, oy: float, cell: float, x: float, y: float, bit: int) -> bool:
    """Whether the cell holding (x, y) has `bit` set (False outside the raster)."""
    i = int(np.floor((x - ox) / cell))
    j = int(np.floor((y - oy) / cell))
    if i < 0 or j < 0 or j >= ras.shape[0] or i >= ras.shape[1]:
        return False
    return (ras[j, i] & bit) != 0


def bucket(lo: np.ndarray, hi: np.ndarray, origin: np.ndarray, cell: float, shape: tuple[int, int]
           ) -> tuple[np.ndarray, np.ndarray]:
    """Dense cell grid of items with bounding boxes lo/hi [N, 2]: (offsets [nx*ny+1], items [K]).

    Cell (cx, cy) has key cy * nx + cx; an item is listed in every cell its box overlaps (clipped
    to the grid). Items of a cell are in increasing index order.
    """
    nx, ny = shape
    c0 = np.clip(np.floor((lo - origin) / cell).astype(np.int64), 0, [nx - 1, ny - 1])
    c1 = np.clip(np.floor((hi - origin) / cell).astype(np.int64), 0, [nx - 1, ny - 1])
    wx, wy = c1[:, 0] - c0[:, 0] + 1, c1[:, 1] - c0[:, 1] + 1
    n = wx * wy
    item = np.repeat(np.arange(len(lo)), n)
    k = np.arange(n.sum()) - np.repeat(np.cumsum(n) - n, n)
    cx = c0[item, 0] + k % wx[item]
    cy = c0[item, 1] + k // wx[item]
    key = cy * nx + cx
    order = np.lexsort((item, key))
    counts = np.bincount(key, minlength=nx * ny)
    return np.concatenate([[0], np.cumsum(counts)]).astype(np.int64), item[order].astype(np.int64)


@njit(cache=True)
def segments_cross(ax: float, ay: float, bx: float, by: float,
                   cx: float, cy: float, dx: float, dy: float) -> float:
    """Parameter t in [0, 1] along a->b where it meets segment c->d, or -1 when they do not meet."""
    rx, ry = bx - ax, by - ay
    sx, sy = dx - cx, dy - cy
    den = rx * sy - ry * sx
    if den == 0.0:
        return -1.0  # parallel (collinear overlaps cannot be a probe's first hit that matters)
    qx, qy = cx - ax, cy - ay
    t = (qx * sy - qy * sx) / den
    u = (qx * ry - qy * rx) / den
    if 0.0 <= t <= 1.0 and 0.0 <= u <= 1.0:
        return t
    return -1.0


@njit(cache=True)
def segment_hits(ax: float, ay: float, bx: float, by: float, seg: np.ndarray, off: np.ndarray,
                 items: np.ndarray, origin: np.ndarray, cell: float, nx: int, ny: int) -> bool:
    """Whether segment a->b crosses any segment of `seg` [S, 4] bucketed as (off, items)."""
    i0 = max(0, int(np.floor((min(ax, bx) - origin[0]) / cell)))
    i1 = min(nx - 1, int(np.floor((max(ax, bx) - origin[0]) / cell)))
    j0 = max(0, int(np.floor((min(ay, by) - origin[1]) / cell)))
    j1 = min(ny - 1, int(np.floor((max(ay, by) - origin[1]) / cell)))
    for j in range(j0, j1 + 1):
        for i in range(i0, i1 + 1):
            key = j * nx + i
            for q in range(off[key], off[key + 1]):
                s = items[q]
                if segments_cross(ax, ay, bx, by, seg[s, 0], seg[s, 1], seg[s, 2], seg[s, 3]) >= 0.0:
                    return True
    return False


@njit(cache=True)
def first_hit(ax: float, ay: float, bx: float, by: float, t_min: float, seg: np.ndarray, off: np.ndarray,
              items: np.ndarray, origin: np.ndarray, cell: float, nx: int, ny: int) -> tuple[float, int]:
    """Smallest t >= t_min along a->b where it meets a bucketed segment, and that segment (-1: none)."""
    i0 = max(0, int(np.floor((min(ax, bx) - origin[0]) / cell)))
    i1 = min(nx - 1, int(np.floor((max(ax, bx) - origin[0]) / cell)))
    j0 = max(0, int(np.floor((min(ay, by) - origin[1]) / cell)))
    j1 = min(ny - 1, int(np.floor((max(ay, by) - origin[1]) / cell)))
    best_t, best_s = 2.0, -1
    length = np.hypot(bx - ax, by - ay)
    # Cells of the segment's bounding box that lie within one cell diagonal of the segment.
    reach = cell * 0.7072
    for j in range(j0, j1 + 1):
        for i in range(i0, i1 + 1):
            mx = origin[0] + (i + 0.5) * cell
            my = origin[1] + (j + 0.5) * cell
            if length > 0.0 and abs((bx - ax) * (my - ay) - (by - ay) * (mx - ax)) / length > reach:
                continue
            key = j * nx + i
            for q in range(off[key], off[key + 1]):
                s = items[q]
                t = segments_cross(ax, ay, bx, by, seg[s, 0], seg[s, 1], seg[s, 2], seg[s, 3])
                if t >= t_min and (t < best_t or (t == best_t and s < best_s)):
                    best_t, best_s = t, s
    return best_t, best_s
