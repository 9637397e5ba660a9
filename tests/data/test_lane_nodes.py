"""The lane-node graph (`wm_bench.data.lane_nodes`) on the real SUMMIT networks beijing (right-hand)
and chandni_chowk (left-hand) and on hand-built graphs.

Each property is checked against a reference built another way: edge sets from plain loops over
the `LaneGraph`, dilations by joining edge lists, neighbours by a dense per-lane search, directions
from shapely's projection onto the original centerline.
"""

from __future__ import annotations

import weakref
from collections import defaultdict

import numpy as np
import pytest
import shapely

from tests.data._nets import NETS
from tests.data.maps._graphs import junction, make_graph, straight_road
from wm_bench.data.lane_nodes import (CROSS_ANGLE, CROSS_DIST, NUM_SCALES, collate_lane_nodes, crop_lane_nodes,
                                      lane_nodes)
from wm_bench.data.lane_vectors import TurnDirection, lane_vectors
from wm_bench.data.maps.lane_graph import NO_LANE
from wm_bench.data.types import LaneKind

# SUMO puts a connection's end exactly on the successor's first point (0.000 m on the SUMMIT nets,
# see tests/data/maps/test_sumo.py); 1 mm allows for rounding.
CONTINUITY_TOL = 1e-3



def pairs(e: np.ndarray) -> set[tuple[int, int]]:
    return set(zip(e[0].tolist(), e[1].tolist()))


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]


@pytest.mark.realdata
@pytest.mark.parametrize("name", NETS)
def test_nodes_are_the_lane_vectors_with_their_lane_attributes(handed_graphs, name):
    g = handed_graphs[name]
    n, vec = lane_nodes(g), lane_vectors(g)
    assert np.array_equal(n.ctrs, vec.start + 0.5 * vec.delta) and np.array_equal(n.feats, vec.delta)
    assert np.array_equal(n.node, np.arange(n.num_nodes)) and np.array_equal(n.lane, vec.lane)
    assert np.array_equal(n.turn[:, 0], vec.turn == TurnDirection.LEFT)
    assert np.array_equal(n.turn[:, 1], vec.turn == TurnDirection.RIGHT)
    assert n.turn[:, 0].any() and n.turn[:, 1].any() and not (n.turn[:, 0] & n.turn[:, 1]).any()
    assert np.array_equal(n.intersect, g.is_intersection[n.lane]) and not n.control.any()
    assert n.meta().shape == (n.num_nodes, 4) and n.num_scales == NUM_SCALES


@pytest.mark.realdata
@pytest.mark.parametrize("name", NETS)
def test_node_directions_agree_with_the_lane_travel_direction(handed_graphs, name):
    g = handed_graphs[name]
    n = lane_nodes(g)
    lines = shapely.linestrings(g.centerline, indices=np.repeat(np.arange(g.num_lanes), np.diff(g.centerline_offsets)))
    length = shapely.length(lines)[n.lane]
    moving = length > 0.1  # zero-length SUMO junction lanes have no direction
    line = lines[n.lane][moving]
    s = shapely.line_locate_point(line, shapely.points(n.ctrs[moving]))
    a = shapely.get_coordinates(shapely.line_interpolate_point(line, np.maximum(s - 0.05, 0)))
    b = shapely.get_coordinates(shapely.line_interpolate_point(line, np.minimum(s + 0.05, length[moving])))
    tangent = b - a
    feat = n.feats[moving]
    cos = (feat * tangent).sum(axis=1) / (np.hypot(*feat.T) * np.hypot(*tangent.T))
    assert moving.sum() > 1000
    assert (cos > 0).all(), (name, cos.min())  # never against the lane
    assert np.median(cos) > 0.9999 and np.mean(cos > 0.98) > 0.99  # and along it, but at corners
    # Centres lie on the centerline (chords of a straight piece) to within a few centimetres.
    assert np.median(shapely.distance(line, shapely.points(n.ctrs[moving]))) < 1e-6


def reference_successors(g, n) -> set[tuple[int, int]]:
    """1-hop successor node pairs from a plain loop over lanes and `LaneGraph.successors`."""
    first, last = {}, {}
    for k, lane in enumerate(n.lane.tolist()):
        first.setdefault(lane, k)
        last[lane] = k
    out = set()
    for lane in first:
        out |= {(k, k + 1) for k in range(first[lane], last[lane])}
        out |= {(last[lane], first[int(j)]) for j in g.lane_successors(lane) if int(j) in first}
    return out


def compose(a: set[tuple[int, int]], b: set[tuple[int, int]]) -> set[tuple[int, int]]:
    nxt = defaultdict(list)
    for u, v in b:
        nxt[u].append(v)
    return {(u, w) for u, v in a for w in nxt[v]}


@pytest.mark.realdata
@pytest.mark.parametrize("name", NETS)
def test_every_adjacency_resolves_and_successors_start_where_nodes_end(handed_graphs, name):
    g = handed_graphs[name]
    n = lane_nodes(g)
    N = n.num_nodes
    for e in (*n.pre, *n.suc, n.left, n.right):
        assert e.dtype == np.int64 and e.shape[0] == 2 and e.shape[1] > 0
        assert (e >= 0).all() and (e < N).all()
        assert np.array_equal(np.lexsort((e[1], e[0])), np.arange(e.shape[1]))  # sorted by (u, v)
    u, v = n.suc[0]
    end, start = n.ctrs[u] + 0.5 * n.feats[u], n.ctrs[v] - 0.5 * n.feats[v]
    assert np.hypot(*(end - start).T).max() < CONTINUITY_TOL
    same = n.lane[u] == n.lane[v]
    assert (v[same] == u[same] + 1).all()
    for a, b in zip(u[~same].tolist(), v[~same].tolist()):  # across lanes: last node -> a successor's first
        assert n.lane[b] in g.lane_successors(n.lane[a])
    assert (~same).sum() == len(g.successors) > 40  # one edge per lane link
    assert pairs(n.suc[0]) == reference_successors(g, n)
    assert pairs(n.pre[0]) == {(b, a) for a, b in reference_successors(g, n)}
    # ... which is what LaneGCN builds from the lanes' predecessor lists (first node -> a predecessor's last).
    first = {int(lane): int(k) for k, lane in reversed(list(enumerate(n.lane)))}
    last = {int(lane): int(k) for k, lane in enumerate(n.lane)}
    across = {(first[i], last[int(j)]) for i in first for j in g.lane_predecessors(i)}
    assert across == {(a, b) for a, b in pairs(n.pre[0]) if n.lane[a] != n.lane[b]}


@pytest.mark.realdata
@pytest.mark.parametrize("name", NETS)
def test_dilated_adjacency_is_the_power_of_the_one_hop_adjacency(handed_graphs, name):
    n = lane_nodes(handed_graphs[name])
    for k in range(1, n.num_scales):
        prev = pairs(n.suc[k - 1])
        assert pairs(n.suc[k]) == compose(prev, prev), k
        assert pairs(n.pre[k]) == {(b, a) for a, b in pairs(n.suc[k])}, k
    # Scale 2**k steps 2**k nodes down a lane where the lane is long enough.
    lane = n.lane
    for k in range(n.num_scales):
        step = 2**k
        inner = np.flatnonzero(lane[step:] == lane[:-step])
        assert pairs(np.stack([inner, inner + step])) <= pairs(n.suc[k])


def reference_neighbours(g, n, side: np.ndarray) -> set[tuple[int, int]]:
    """LaneGCN's left/right rule with a dense search per lane: the nearest node of the side lane or
    its predecessors/successors, within CROSS_DIST and CROSS_ANGLE."""
    moving = (n.feats != 0).any(axis=1)
    heading = np.arctan2(n.feats[:, 1], n.feats[:, 0])
    out = set()
    for i in range(g.num_lanes):
        j = side[i]
        if j == NO_LANE:
            continue
        beside = {int(j), *map(int, g.lane_predecessors(j)), *map(int, g.lane_successors(j))}
        cand = np.flatnonzero(np.isin(n.lane, list(beside)) & moving)
        own = np.flatnonzero((n.lane == i) & moving)
        if not len(cand) or not len(own):
            continue
        d = np.linalg.norm(n.ctrs[own][:, None] - n.ctrs[cand][None], axis=2)
        best = d.argmin(axis=1)
        for u, c, dist in zip(own, cand[best], d[np.arange(len(own)), best]):
            dt = abs((heading[u] - heading[c] + np.pi) % (2 * np.pi) - np.pi)
            if dist < CROSS_DIST and dt < CROSS_ANGLE:
                out.add((int(u), int(c)))
    return out


@pytest.mark.realdata
@pytest.mark.parametrize("name", NETS)
def test_left_and_right_neighbours_agree_with_geometry(handed_graphs, name):
    g = handed_graphs[name]
    n = lane_nodes(g)
    for e, side, sign in ((n.left, g.left, 1.0), (n.right, g.right, -1.0)):
        u, v = e
        assert len(u) > 500 and len(np.unique(u)) == len(u)  # one neighbour node per node and side
        # The neighbour lies on that side of the node's direction, on either handedness.
        c = cross(n.feats[u], n.ctrs[v] - n.ctrs[u])
        assert (np.sign(c) == sign).all(), (name, sign, np.abs(c).min())
        assert np.hypot(*(n.ctrs[v] - n.ctrs[u]).T).max() < CROSS_DIST
        assert pairs(e) == reference_neighbours(g, n, side)


def test_neighbours_on_a_straight_two_lane_road():
    # Lane 1 (y = 3.5) is lane 0's left; both 100 m, 50 nodes each; lane 0 repeats a point at x = 40.
    for lefthand in (False, True):
        g = straight_road() if not lefthand else make_graph(
            [[(0, 0), (40, 0), (40, 0), (100, 0)], [(0, 3.5), (30, 3.5), (100, 3.5)]], [[], []],
            left=[1, NO_LANE], right=[NO_LANE, 0], lefthand=True)
        n = lane_nodes(g)
        assert n.num_nodes == 100
        assert pairs(n.left) == {(k, 50 + k) for k in range(50)}
        assert pairs(n.right) == {(50 + k, k) for k in range(50)}


def test_dilations_through_a_hand_built_junction():
    # Approach 25 nodes -> left (64.14 m: 33), straight (60 m: 30), right (33); a 25-node bike lane.
    g = junction()
    n = lane_nodes(g)
    assert np.bincount(n.lane).tolist() == [25, 33, 30, 33, 25]
    inside = 24 + 32 + 29 + 32 + 24
    assert n.suc[0].shape[1] == inside + 3
    assert n.suc[1].shape[1] == (inside - 5) + 6  # two nodes of the approach reach into each branch
    assert pairs(n.suc[0]) >= {(24, 25), (24, 58), (24, 88)}
    assert n.left.shape[1] == 0 and n.right.shape[1] == 0  # no left/right lanes in this graph
    driving = lane_nodes(g, kinds=[LaneKind.DRIVING])
    assert driving.num_nodes == 121 and 4 not in driving.lane
    assert driving.suc[0].shape[1] == inside - 24 + 3


@pytest.mark.realdata
@pytest.mark.parametrize("name", NETS)
def test_crop_remaps_every_adjacency_consistently(handed_graphs, name):
    n = lane_nodes(handed_graphs[name])
    rng = np.random.default_rng(11)
    scene = n.ctrs[rng.integers(n.num_nodes, size=5)] + rng.normal(0, 30, (5, 2))
    for points in (n.ctrs[rng.integers(n.num_nodes)], scene):
        radius = 100.0
        c = crop_lane_nodes(n, np.vstack([np.atleast_2d(points), [np.nan, np.nan]]), radius)
        d = np.linalg.norm(n.ctrs[:, None] - np.atleast_2d(points)[None], axis=2).min(axis=1)
        assert np.array_equal(c.node, np.flatnonzero(d <= radius)) and 100 < c.num_nodes < n.num_nodes
        assert np.array_equal(c.ctrs, n.ctrs[c.node]) and np.array_equal(c.turn, n.turn[c.node])
        kept = set(c.node.tolist())
        for full, crop in zip((*n.pre, *n.suc, n.left, n.right), (*c.pre, *c.suc, c.left, c.right)):
            assert (crop >= 0).all() and (crop < c.num_nodes).all()
            want = {(a, b) for a, b in pairs(full) if a in kept and b in kept}
            assert {(int(c.node[a]), int(c.node[b])) for a, b in crop.T} == want and want
    again = crop_lane_nodes(c, c.ctrs[0], 30.0)  # a crop of a crop still maps to the full graph
    assert np.array_equal(again.ctrs, n.ctrs[again.node])


@pytest.mark.realdata
def test_collate_offsets_every_adjacency_across_the_batch(handed_graphs):
    b0, c0 = lane_nodes(handed_graphs["beijing"]), lane_nodes(handed_graphs["chandni_chowk"])
    scenes = [crop_lane_nodes(b0, b0.ctrs[100], 100.0), crop_lane_nodes(c0, c0.ctrs[7], 80.0),
              crop_lane_nodes(b0, b0.ctrs[5000], 60.0)]
    batch = collate_lane_nodes(scenes)
    counts = [s.num_nodes for s in scenes]
    assert batch.num_nodes.tolist() == counts and batch.batch.tolist() == np.repeat(np.arange(3), counts).tolist()
    assert np.array_equal(batch.ctrs.numpy(), np.concatenate([s.ctrs for s in scenes]))
    which = batch.batch.numpy()
    for k, name in [(k, "pre") for k in range(NUM_SCALES)] + [(k, "suc") for k in range(NUM_SCALES)] + [
            (None, "left"), (None, "right")]:
        got = getattr(batch, name)[k] if k is not None else getattr(batch, name)
        per = [getattr(s, name)[k] if k is not None else getattr(s, name) for s in scenes]
        got = got.numpy()
        assert got.shape[1] == sum(e.shape[1] for e in per) > 0
        assert (which[got[0]] == which[got[1]]).all()  # no edge crosses scenes
        # Gathering node centres through the batch's edges gives each scene's own.
        for row in (0, 1):
            want = np.concatenate([s.ctrs[e[row]] for s, e in zip(scenes, per)])
            assert np.array_equal(batch.ctrs.numpy()[got[row]], want), (name, k, row)
    moved = batch.to("cpu")
    assert moved.suc[3].shape == batch.suc[3].shape and moved.left.dtype == batch.left.dtype
    with pytest.raises(ValueError):
        collate_lane_nodes([scenes[0], lane_nodes(handed_graphs["beijing"], num_scales=2)])


def test_cache_builds_once_per_graph_and_parameters():
    g = junction()
    n = lane_nodes(g)
    assert lane_nodes(g) is n and lane_nodes(g, num_scales=3) is not n and lane_nodes(g, num_scales=3).num_scales == 3
    ref = weakref.ref(n)
    del g, n
    import gc

    gc.collect()
    assert ref() is None
