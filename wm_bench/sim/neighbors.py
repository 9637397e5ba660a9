"""Agent neighbour search on a uniform grid (numba), with RVO2's selection rule.

RVO2 keeps, per agent, the `max_neighbors` nearest other agents with squared distance strictly
below `neighbor_dist**2`, sorted by squared distance. Its kd-tree breaks ties by traversal order;
here ties are broken by agent index, so the order is a pure function of the positions.

The grid is a counting sort of the agents into square cells over their bounding box. The cell
edge is at least the largest search radius (a 3 x 3 block of cells covers any query) and is
doubled until there are at most 4 N + 1024 cells, so memory stays O(N) however far apart the
agents are.
"""

from __future__ import annotations

import numpy as np
import wm_bench.jitcache  # noqa: F401  (before any @njit: caches keyed on all numba sources)
from numba import njit

# Below this many agents a plain scan beats building the grid (same result by construction).
BRUTE_FORCE_MAX = 64


@njit(cache=True)
def build_grid(positions: np.ndarray, min_cell: float):
    """Bin agents into square cells.

    Args:
        positions: [N, 2] float64.
        min_cell: smallest allowed cell edge (m), the largest query radius.

    Returns:
        (order [N] int64 agents sorted by cell (by index within a cell), start [C + 1] int64
        offsets of each cell in `order`, origin [2] float64, cell size, n_cols, n_rows);
        cell (cx, cy) is number cy * n_cols + cx.
    """
    n = positions.shape[0]
    origin = np.zeros(2)
    span_x = span_y = 0.0
    if n > 0:
        origin[0] = positions[:, 0].min()
        origin[1] = positions[:, 1].min()
        span_x = positions[:, 0].max() - origin[0]
        span_y = positions[:, 1].max() - origin[1]
    cell = max(min_cell, 1e-9)
    n_cols = int(span_x / cell) + 1
    n_rows = int(span_y / cell) + 1
    while n_cols * n_rows > 4 * n + 1024:
        cell *= 2.0
        n_cols = int(span_x / cell) + 1
        n_rows = int(span_y / cell) + 1
    n_cells = n_cols * n_rows
    cell_of = np.empty(n, dtype=np.int64)
    start = np.zeros(n_cells + 1, dtype=np.int64)
    for i in range(n):
        cx = min(int((positions[i, 0] - origin[0]) / cell), n_cols - 1)
        cy = min(int((positions[i, 1] - origin[1]) / cell), n_rows - 1)
        cell_of[i] = cy * n_cols + cx
        start[cell_of[i] + 1] += 1
    for c in range(n_cells):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(n, dtype=np.int64)
    for i in range(n):
        order[fill[cell_of[i]]] = i
        fill[cell_of[i]] += 1
    return order, start, origin, cell, n_cols, n_rows


@njit(cache=True, inline="always")
def _insert(i: int, d2: float, count: int, cap: int, idx: np.ndarray, dist: np.ndarray) -> int:
    """Insert (d2, i) into the sorted buffers of length `count` (at most `cap`); new count."""
    if count == cap and (d2 > dist[count - 1] or (d2 == dist[count - 1] and i > idx[count - 1])):
        return count
    k = count if count < cap else cap - 1
    while k > 0 and (dist[k - 1] > d2 or (dist[k - 1] == d2 and idx[k - 1] > i)):
        idx[k] = idx[k - 1]
        dist[k] = dist[k - 1]
        k -= 1
    idx[k] = i
    dist[k] = d2
    return count + 1 if count < cap else cap


@njit(cache=True, inline="always")
def query_neighbors(
    agent: int,
    positions: np.ndarray,
    range_sq: float,
    max_neighbors: int,
    order: np.ndarray,
    sorted_positions: np.ndarray,
    start: np.ndarray,
    origin: np.ndarray,
    cell: float,
    n_cols: int,
    n_rows: int,
    out_idx: np.ndarray,
    out_dist_sq: np.ndarray,
) -> int:
    """Nearest `max_neighbors` other agents with squared distance < `range_sq`.

    Writes them into out_idx [>= max_neighbors] int64 / out_dist_sq float64 sorted by
    (distance², index) and returns how many were found. sorted_positions [N, 2] is
    positions[order] (contiguous reads within a cell).
    """
    if max_neighbors <= 0:
        return 0
    px = positions[agent, 0]
    py = positions[agent, 1]
    r = np.sqrt(range_sq)
    # Agents lie inside the grid's box, so clamping the block to it loses nothing.
    cx0 = max(int(np.floor((px - r - origin[0]) / cell)), 0)
    cx1 = min(int(np.floor((px + r - origin[0]) / cell)), n_cols - 1)
    cy0 = max(int(np.floor((py - r - origin[1]) / cell)), 0)
    cy1 = min(int(np.floor((py + r - origin[1]) / cell)), n_rows - 1)
    count = 0
    for cy in range(cy0, cy1 + 1):
        row = cy * n_cols
        for s in range(start[row + cx0], start[row + cx1 + 1]):
            j = order[s]
            if j == agent:
                continue
            dx = px - sorted_positions[s, 0]
            dy = py - sorted_positions[s, 1]
            d2 = dx * dx + dy * dy
            if d2 < range_sq:
                count = _insert(j, d2, count, max_neighbors, out_idx, out_dist_sq)
    return count


@njit(cache=True, inline="always")
def _scan_all(agent, positions, range_sq, max_neighbors, out_idx, out_dist_sq) -> int:
    """query_neighbors by scanning every agent (faster below BRUTE_FORCE_MAX agents)."""
    if max_neighbors <= 0:
        return 0
    px = positions[agent, 0]
    py = positions[agent, 1]
    count = 0
    for j in range(positions.shape[0]):
        if j == agent:
            continue
        dx = px - positions[j, 0]
        dy = py - positions[j, 1]
        d2 = dx * dx + dy * dy
        if d2 < range_sq:
            count = _insert(j, d2, count, max_neighbors, out_idx, out_dist_sq)
    return count


@njit(cache=True)
def all_neighbors(positions: np.ndarray, neighbor_dist: np.ndarray, max_neighbors: np.ndarray):
    """Neighbour lists of every agent.

    Args:
        positions: [N, 2] float64.
        neighbor_dist: [N] float64 search radius per agent.
        max_neighbors: [N] int64.

    Returns:
        (idx [N, K] int64 padded with -1, count [N] int64), K = max(1, max(max_neighbors)).
    """
    n = positions.shape[0]
    k = 1
    reach = 0.0
    for i in range(n):
        k = max(k, max_neighbors[i])
        reach = max(reach, neighbor_dist[i])
    idx = np.full((n, k), -1, dtype=np.int64)
    dist = np.empty(k)
    count = np.zeros(n, dtype=np.int64)
    if n <= BRUTE_FORCE_MAX:
        for i in range(n):
            count[i] = _scan_all(i, positions, neighbor_dist[i] * neighbor_dist[i],
                                 max_neighbors[i], idx[i], dist)
        return idx, count
    order, start, origin, cell, n_cols, n_rows = build_grid(positions, reach)
    sorted_positions = np.empty((n, 2))
    for s in range(n):
        sorted_positions[s, 0] = positions[order[s], 0]
        sorted_positions[s, 1] = positions[order[s], 1]
    for i in range(n):
        count[i] = query_neighbors(
            i, positions, neighbor_dist[i] * neighbor_dist[i], max_neighbors[i],
            order, sorted_positions, start, origin, cell, n_cols, n_rows, idx[i], dist,
        )
    return idx, count
