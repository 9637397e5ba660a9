"""Lane-node graph (LaneGCN's map input): centerline segments as nodes, with predecessor/successor
edges at dilations 1, 2, 4, ... node steps and left/right neighbour edges.

Nodes are the rows of `wm_bench.data.lane_vectors.LaneVectors` (the same resampled segments, lane
by lane in driving order): node n has centre ``ctrs[n]`` (segment midpoint) and feature
``feats[n]`` (segment displacement), as LaneGCN's ``graph['ctrs']`` and ``graph['feats']``.

Edges are index pairs ``[2, E]`` int64, row 0 = u, row 1 = v, sorted by (u, v), with LaneGCN's
meaning: a LaneConv layer adds a transform of x[v] into u (``index_add_(0, u, W(x[v]))``).

* ``suc[k]``: v is reached from u in exactly 2**k node steps in driving direction, along a lane and
  from a lane's last node to the first node of each successor lane. LaneGCN squares the sparse
  1-hop matrix k times, so scale 2**k holds the paths of exactly that length (not "at most"); so
  do we, with scipy.sparse.
* ``pre[k]``: the same against driving direction; it is ``suc[k]`` with u and v swapped, because
  a `LaneGraph`'s predecessors mirror its successors.
* ``left``/``right``: LaneGCN's rule (its ``preprocess``): the lanes beside u's lane are its
  `LaneGraph` left (right) neighbour plus that neighbour's predecessors and successors; v is the
  node of those lanes whose centre is nearest to u's, kept when closer than `CROSS_DIST` and
  the two headings differ by less than `CROSS_ANGLE`. `LaneGraph` left/right are geometric on
  either handedness, so these are too. Zero-length nodes (SUMO has zero-length junction lanes)
  have no heading and take no part in left/right; they keep their pre/suc edges, so
  connectivity through them survives.

Where this departs from LaneGCN, and why: the graph is built once per map and cached (`lane_nodes`),
then cropped per scene (`crop_lane_nodes`), where LaneGCN rebuilds it for every sequence from the
lanes in a +-100 m box. Inside a crop, dilated edges are the whole map's between kept nodes (a
path may leave the crop and come back, which powers of the cropped matrix would miss), and a node
whose nearest left/right node lies outside the crop loses that edge instead of taking the nearest
one inside. Both happen only at the crop's border. The crop keeps the nodes within a radius (a
disc), not whole lanes in a box: SUMO lanes run to 2 km, and whole lanes would multiply the nodes.

N = nodes, E = edges, K = dilation scales, S = scenes of a batch.
"""

from __future__ import annotations

import weakref
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy import sparse
from scipy.spatial import cKDTree

from wm_bench.data.lane_vectors import LANE_SPACING, LaneVectors, TurnDirection, lane_vectors, wrap_angle
from wm_bench.data.maps.csr import csr_rows
from wm_bench.data.maps.lane_graph import NO_LANE, LaneGraph

if TYPE_CHECKING:
    import torch

# LaneGCN's config: num_scales = 6 (dilations 1, 2, 4, 8, 16, 32), cross_dist = 6 m, and the
# heading test of preprocess_data.py (|dt| < pi / 4).
NUM_SCALES = 6
CROSS_DIST = 6.0
CROSS_ANGLE = 0.25 * np.pi

_NODES: weakref.WeakKeyDictionary[LaneGraph, dict[tuple, LaneNodes]] = weakref.WeakKeyDictionary()


@dataclass(frozen=True, eq=False)
class LaneNodes:
    """A lane-node graph: a whole map's (`lane_nodes`) or a crop of it (`crop_lane_nodes`).

    Attributes:
        ctrs: [N, 2] float64 map-frame segment midpoints.
        feats: [N, 2] float64 segment displacements (travel direction; zero for a zero-length lane).
        turn: [N, 2] bool one-hot (left, right) of the lane's `TurnDirection` (derived from
            geometry, see `wm_bench.data.lane_vectors.turn_directions`).
        control: [N] bool, always False: `LaneGraph` has no traffic-control information
            (see `LaneVectors.traffic_control`).
        intersect: [N] bool, the lane lies inside a junction.
        kind: [N] int8 `LaneKind`; lane: [N] int32 lane index in the `LaneGraph`.
        node: [N] int64 index of each node in the map's full graph (arange for the full graph).
        pre, suc: K arrays [2, E_k] int64, scale 2**k at position k (module docstring).
        left, right: [2, E] int64, v = the nearest node of a left (right) lane of u.
    """

    ctrs: np.ndarray
    feats: np.ndarray
    turn: np.ndarray
    control: np.ndarray
    intersect: np.ndarray
    kind: np.ndarray
    lane: np.ndarray
    node: np.ndarray
    pre: tuple[np.ndarray, ...]
    suc: tuple[np.ndarray, ...]
    left: np.ndarray
    right: np.ndarray

    @property
    def num_nodes(self) -> int:
        return int(self.ctrs.shape[0])

    @property
    def num_scales(self) -> int:
        return len(self.suc)

    def meta(self) -> np.ndarray:
        """[N, 4] float32 (turn left, turn right, control, intersect): LaneGCN's A2M meta input."""
        return np.column_stack([self.turn, self.control, self.intersect]).astype(np.float32)


def _edges(m: sparse.csr_array) -> np.ndarray:
    """[2, nnz] int64 (row, col) of a CSR matrix, sorted by row then column."""
    m.sort_indices()
    rows = np.repeat(np.arange(m.shape[0], dtype=np.int64), np.diff(m.indptr))
    return np.stack([rows, m.indices.astype(np.int64)])


def _swap(e: np.ndarray) -> np.ndarray:
    """Edges [2, E] reversed, re-sorted by (u, v)."""
    r = e[::-1]
    return np.ascontiguousarray(r[:, np.lexsort((r[1], r[0]))])


def successor_edges(vectors: LaneVectors, graph: LaneGraph) -> np.ndarray:
    """[2, E] int64 1-hop successor edges: node k -> k+1 within a lane, and each lane's last node ->
    the first node of every successor lane (lanes without nodes, i.e. of a kind left out, drop)."""
    N, L = vectors.num_vectors, graph.num_lanes
    lane, off = vectors.lane, vectors.lane_offsets
    k = np.flatnonzero(lane[1:] == lane[:-1])
    has = np.diff(off) > 0
    src = np.repeat(np.arange(L), np.diff(graph.successor_offsets))
    dst = graph.successors.astype(np.int64)
    ok = has[src] & has[dst]
    u = np.concatenate([k, off[src[ok] + 1] - 1])
    v = np.concatenate([k + 1, off[dst[ok]]])
    key = np.unique(u * N + v)  # sorted (u, v), duplicates of parallel links removed
    return np.stack([key // N, key % N]).astype(np.int64)


def dilate(edges: np.ndarray, num_nodes: int, num_scales: int = NUM_SCALES) -> tuple[np.ndarray, ...]:
    """`num_scales` edge arrays [2, E_k]: the 1-hop `edges` [2, E] and its boolean powers 2, 4, ...,
    2**(num_scales-1) (LaneGCN's ``dilated_nbrs``: repeated squaring of the sparse matrix)."""
    m = sparse.csr_array((np.ones(edges.shape[1]), (edges[0], edges[1])), shape=(num_nodes, num_nodes))
    out = [_edges(m)]
    for _ in range(1, num_scales):
        m = m @ m
        m.data[:] = 1.0  # reachability, not path counts (which grow without bound through junctions)
        out.append(_edges(m))
    return tuple(out)


def _beside_lanes(graph: LaneGraph, side: np.ndarray) -> np.ndarray:
    """Sorted keys ``i * L + j`` [K] of the lanes j beside lane i: `side[i]` and its pred/successors."""
    L = graph.num_lanes
    i = np.flatnonzero(side != NO_LANE)
    j = side[i].astype(np.int64)
    wp, p = csr_rows(graph.predecessor_offsets, graph.predecessors, j)
    ws, s = csr_rows(graph.successor_offsets, graph.successors, j)
    return np.unique(np.concatenate([i * L + j, i[wp] * L + p, i[ws] * L + s]))


def neighbour_edges(ctrs: np.ndarray, feats: np.ndarray, lane: np.ndarray, graph: LaneGraph, side: np.ndarray,
                    pairs: np.ndarray, cross_dist: float = CROSS_DIST, cross_angle: float = CROSS_ANGLE) -> np.ndarray:
    """[2, E] int64 left (side = `graph.left`) or right (`graph.right`) node edges (module docstring).

    Args:
        ctrs, feats: [N, 2]; lane: [N] lane index of each node.
        pairs: [M, 2] unordered node pairs whose centres lie within `cross_dist` (any superset works:
            they are filtered again), among nodes with a heading.
    """
    L = graph.num_lanes
    allowed = _beside_lanes(graph, side)
    u = np.concatenate([pairs[:, 0], pairs[:, 1]]).astype(np.int64)
    v = np.concatenate([pairs[:, 1], pairs[:, 0]]).astype(np.int64)
    key = lane[u].astype(np.int64) * L + lane[v]
    at = np.minimum(np.searchsorted(allowed, key), max(allowed.shape[0] - 1, 0))
    ok = allowed[at] == key if allowed.shape[0] else np.zeros(key.shape[0], bool)
    u, v = u[ok], v[ok]
    d = np.hypot(ctrs[u, 0] - ctrs[v, 0], ctrs[u, 1] - ctrs[v, 1])
    # Nearest first, ties to the lower node index (torch's min in LaneGCN picks the first).
    order = np.lexsort((v, d, u))
    u, v, d = u[order], v[order], d[order]
    first = np.ones(u.shape[0], bool)
    first[1:] = u[1:] != u[:-1]
    u, v, d = u[first], v[first], d[first]
    h = np.arctan2(feats[:, 1], feats[:, 0])
    dt = np.abs(wrap_angle(h[u] - h[v]))
    keep = (d < cross_dist) & (dt < cross_angle)
    return np.stack([u[keep], v[keep]])


def build_lane_nodes(graph: LaneGraph, spacing: float = LANE_SPACING, kinds: Iterable[int] | None = None,
                     num_scales: int = NUM_SCALES, cross_dist: float = CROSS_DIST,
                     cross_angle: float = CROSS_ANGLE) -> LaneNodes:
    """The full lane-node graph of `graph` over its lanes of `kinds` (None = every lane)."""
    vec = lane_vectors(graph, spacing, kinds)
    N = vec.num_vectors
    ctrs, feats = vec.midpoint, vec.delta
    suc = dilate(successor_edges(vec, graph), N, num_scales)
    moving = np.flatnonzero((feats != 0).any(axis=1))
    pairs = (moving[cKDTree(ctrs[moving]).query_pairs(cross_dist, output_type="ndarray")]
             if moving.shape[0] > 1 else np.zeros((0, 2), np.int64))
    left = neighbour_edges(ctrs, feats, vec.lane, graph, graph.left, pairs, cross_dist, cross_angle)
    right = neighbour_edges(ctrs, feats, vec.lane, graph, graph.right, pairs, cross_dist, cross_angle)
    turn = np.column_stack([vec.turn == TurnDirection.LEFT, vec.turn == TurnDirection.RIGHT])
    return LaneNodes(ctrs=ctrs, feats=feats, turn=turn, control=vec.traffic_control.copy(),
                     intersect=vec.is_intersection.copy(), kind=vec.kind.copy(), lane=vec.lane.copy(),
                     node=np.arange(N, dtype=np.int64), pre=tuple(_swap(e) for e in suc), suc=suc,
                     left=left, right=right)


def lane_nodes(graph: LaneGraph, spacing: float = LANE_SPACING, kinds: Iterable[int] | None = None,
               num_scales: int = NUM_SCALES, cross_dist: float = CROSS_DIST,
               cross_angle: float = CROSS_ANGLE) -> LaneNodes:
    """`build_lane_nodes`, built on first use and cached per graph object and parameters (weakly:
    the entry dies with the graph, as `lane_vectors`)."""
    key = (float(spacing), None if kinds is None else tuple(sorted({int(k) for k in kinds})), int(num_scales),
           float(cross_dist), float(cross_angle))
    per_graph = _NODES.setdefault(graph, {})
    hit = per_graph.get(key)
    if hit is None:
        hit = per_graph[key] = build_lane_nodes(graph, *key)
    return hit


def crop_lane_nodes(nodes: LaneNodes, points: np.ndarray, radius: float) -> LaneNodes:
    """The nodes whose centre lies within `radius` (<=) of any of `points` ([2] or [R, 2]; NaN rows
    ignored), renumbered in their original order, with the edges between kept nodes.

    ``out.node`` maps the crop's nodes back to `nodes`' own numbering composed with theirs, i.e. to
    the full map graph. LaneGCN's crop is the map within +-100 m of the target agent.
    """
    q = np.asarray(points, np.float64).reshape(-1, 2)
    q = q[np.isfinite(q).all(axis=1)]
    c = nodes.ctrs
    keep = np.zeros(nodes.num_nodes, bool)
    if q.shape[0]:
        lo, hi = q.min(axis=0) - radius, q.max(axis=0) + radius
        box = np.flatnonzero((c[:, 0] >= lo[0]) & (c[:, 0] <= hi[0]) & (c[:, 1] >= lo[1]) & (c[:, 1] <= hi[1]))
        dx = c[box, None, 0] - q[None, :, 0]
        dy = c[box, None, 1] - q[None, :, 1]
        keep[box[(dx * dx + dy * dy <= radius * radius).any(axis=1)]] = True
    idx = np.flatnonzero(keep)
    remap = np.full(nodes.num_nodes, -1, np.int64)
    remap[idx] = np.arange(idx.shape[0])

    def sub(e: np.ndarray) -> np.ndarray:
        # remap is increasing on kept nodes, so the (u, v) order survives.
        return remap[e[:, keep[e[0]] & keep[e[1]]]]

    return LaneNodes(ctrs=c[idx], feats=nodes.feats[idx], turn=nodes.turn[idx], control=nodes.control[idx],
                     intersect=nodes.intersect[idx], kind=nodes.kind[idx], lane=nodes.lane[idx],
                     node=nodes.node[idx], pre=tuple(sub(e) for e in nodes.pre),
                     suc=tuple(sub(e) for e in nodes.suc), left=sub(nodes.left), right=sub(nodes.right))


@dataclass(frozen=True, eq=False)
class LaneNodesBatch:
    """Several scenes' `LaneNodes` concatenated (torch; N and E summed over the S scenes).

    Every edge index is offset by the number of nodes of the scenes before its own, so edges index
    the batch's node rows. Field meanings as `LaneNodes`; ctrs/feats stay float64 (map frame: a
    model subtracts its origin before casting), flags are bool.

    Attributes:
        ctrs, feats: [N, 2] float64. turn: [N, 2] bool. control, intersect: [N] bool.
        kind, lane, node: [N] int64.
        pre, suc: K tensors [2, E_k] int64. left, right: [2, E] int64.
        batch: [N] int64 scene of each node. num_nodes: [S] int64.
    """

    ctrs: torch.Tensor
    feats: torch.Tensor
    turn: torch.Tensor
    control: torch.Tensor
    intersect: torch.Tensor
    kind: torch.Tensor
    lane: torch.Tensor
    node: torch.Tensor
    pre: tuple[torch.Tensor, ...]
    suc: tuple[torch.Tensor, ...]
    left: torch.Tensor
    right: torch.Tensor
    batch: torch.Tensor
    num_nodes: torch.Tensor

    def to(self, device: torch.device | str, non_blocking: bool = False) -> LaneNodesBatch:
        def mv(x):  # noqa: ANN001, ANN202
            return tuple(mv(t) for t in x) if isinstance(x, tuple) else x.to(device, non_blocking=non_blocking)

        return LaneNodesBatch(**{k: mv(v) for k, v in vars(self).items()})


def collate_lane_nodes(graphs: Sequence[LaneNodes]) -> LaneNodesBatch:
    """Concatenate scenes' graphs into one batch (all with the same number of scales)."""
    import torch  # here, not at the top: the simulator imports wm_bench.data and must never load torch

    if not graphs or len({g.num_scales for g in graphs}) != 1:
        raise ValueError(f"collate_lane_nodes needs one or more graphs with one number of scales, got "
                         f"{[g.num_scales for g in graphs]}")
    n = np.array([g.num_nodes for g in graphs], np.int64)
    shift = np.cumsum(n) - n

    def cat(name: str, dtype: type | None = None) -> torch.Tensor:
        a = np.concatenate([getattr(g, name) for g in graphs])
        return torch.from_numpy(a if dtype is None else a.astype(dtype, copy=False))

    def edges(pick) -> torch.Tensor:  # noqa: ANN001
        return torch.from_numpy(np.concatenate([pick(g) + s for g, s in zip(graphs, shift)], axis=1))

    K = graphs[0].num_scales
    return LaneNodesBatch(
        ctrs=cat("ctrs"), feats=cat("feats"), turn=cat("turn"), control=cat("control"), intersect=cat("intersect"),
        kind=cat("kind", np.int64), lane=cat("lane", np.int64), node=cat("node", np.int64),
        pre=tuple(edges(lambda g, k=k: g.pre[k]) for k in range(K)),
        suc=tuple(edges(lambda g, k=k: g.suc[k]) for k in range(K)),
        left=edges(lambda g: g.left), right=edges(lambda g: g.right),
        batch=torch.from_numpy(np.repeat(np.arange(len(graphs), dtype=np.int64), n)),
        num_nodes=torch.from_numpy(n))
