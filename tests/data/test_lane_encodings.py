"""Flat lane vectors (`LaneVectors`), derived turn directions and the HiVT scene query, on the real
SUMMIT networks beijing (right-hand) and chandni_chowk (left-hand) and on hand-built graphs.

References are recomputed another way (plain loops over lanes, brute-force distances, SUMO's own
connection labels read from the XML), never by calling the code under test twice.
"""

from __future__ import annotations

import gc
import math
import re
import weakref
from pathlib import Path

import numpy as np
import pytest

from tests.data._nets import NETS
from tests.data.maps._graphs import junction, make_graph
from wm_bench.data.lane_vectors import (HIVT_RADIUS, TURN_THRESHOLD_DEG, TurnDirection, build_lane_pieces,
                                        collate_scene_lanes, lane_turn_angles, lane_vectors, scene_lane_vectors,
                                        turn_directions)
from wm_bench.data.types import LaneKind




@pytest.mark.realdata
def test_handedness_of_the_two_nets(handed_graphs):
    right, left = handed_graphs["beijing"], handed_graphs["chandni_chowk"]
    assert not right.lefthand and left.lefthand
    assert lane_vectors(left).lefthand and not lane_vectors(right).lefthand


@pytest.mark.realdata
@pytest.mark.parametrize("name", NETS)
def test_vectors_are_the_lane_pieces_vectors(handed_graphs, name):
    g = handed_graphs[name]
    vec, pieces = lane_vectors(g), build_lane_pieces(g)
    assert np.array_equal(vec.start, pieces.start[pieces.mask])  # to the bit: same resampling
    assert np.array_equal(vec.delta, pieces.delta[pieces.mask])
    assert np.array_equal(vec.lane, np.repeat(pieces.lane, pieces.mask.sum(axis=1)))
    assert np.array_equal(np.diff(vec.lane_offsets), np.bincount(vec.lane, minlength=g.num_lanes))


@pytest.mark.realdata
@pytest.mark.parametrize("name", NETS)
def test_vectors_chain_along_each_lane_from_its_first_to_its_last_point(handed_graphs, name):
    g = handed_graphs[name]
    vec = lane_vectors(g)
    off = vec.lane_offsets
    ends = vec.start + vec.delta
    inner = vec.lane[1:] == vec.lane[:-1]
    assert np.abs(ends[:-1][inner] - vec.start[1:][inner]).max() < 1e-9
    first = np.array([g.lane_points(i)[0] for i in range(g.num_lanes)])
    last = np.array([g.lane_points(i)[-1] for i in range(g.num_lanes)])
    assert np.abs(vec.start[off[:-1]] - first).max() < 1e-9
    assert np.abs(ends[off[1:] - 1] - last).max() < 1e-6
    assert np.hypot(*vec.delta.T).max() <= vec.spacing + 1e-9
    assert (np.diff(off) >= 1).all()


@pytest.mark.realdata
@pytest.mark.parametrize("name", NETS)
def test_vector_attributes_are_those_of_their_lane(handed_graphs, name):
    g = handed_graphs[name]
    vec = lane_vectors(g)
    turn = turn_directions(g)
    for i in range(g.num_lanes):
        rows = slice(vec.lane_offsets[i], vec.lane_offsets[i + 1])
        assert (vec.lane[rows] == i).all()
        assert (vec.is_intersection[rows] == g.is_intersection[i]).all()
        assert (vec.kind[rows] == g.kind[i]).all() and (vec.turn[rows] == turn[i]).all()
    assert not vec.traffic_control.any()  # no source in LaneGraph: a constant, not an invention
    assert vec.is_intersection.any() and (~vec.is_intersection).any()


def reference_turn_angle(g, i: int) -> float:
    """Heading change through lane i, in a plain loop: kink from the predecessors' exit heading, the
    lane's corners, kink to the successors' entry heading (NaN for a zero-length lane)."""

    def headings(lane: int) -> list[float]:
        p = g.lane_points(lane)
        return [math.atan2(b[1] - a[1], b[0] - a[0]) for a, b in zip(p[:-1], p[1:]) if (b != a).any()]

    def wrap(a: float) -> float:
        return math.atan2(math.sin(a), math.cos(a))

    def mean(angles: list[float], fallback: float) -> float:
        if not angles:
            return fallback
        return math.atan2(sum(map(math.sin, angles)), sum(map(math.cos, angles)))

    h = headings(i)
    if not h:
        return math.nan
    h_in = mean([hs[-1] for p in g.lane_predecessors(i) if (hs := headings(p))], h[0])
    h_out = mean([hs[0] for s in g.lane_successors(i) if (hs := headings(s))], h[-1])
    return wrap(h[0] - h_in) + sum(wrap(b - a) for a, b in zip(h[:-1], h[1:])) + wrap(h_out - h[-1])


@pytest.mark.realdata
@pytest.mark.parametrize("name", NETS)
def test_turn_labels_agree_with_the_sign_of_the_heading_change(handed_graphs, name):
    g = handed_graphs[name]
    ref = np.array([reference_turn_angle(g, i) for i in range(g.num_lanes)])
    got = lane_turn_angles(g)
    assert np.array_equal(np.isnan(got), np.isnan(ref))
    assert np.nanmax(np.abs(got - ref)) < 1e-9
    th = math.radians(TURN_THRESHOLD_DEG)
    want = np.where(ref > th, TurnDirection.LEFT, np.where(ref < -th, TurnDirection.RIGHT, TurnDirection.NONE))
    everywhere = turn_directions(g, intersection_only=False)
    assert np.array_equal(everywhere, want)
    labels = turn_directions(g)
    assert np.array_equal(labels, np.where(g.is_intersection, want, TurnDirection.NONE))
    for t in (TurnDirection.LEFT, TurnDirection.RIGHT):  # both appear, so the sign test can fail
        assert (labels == t).sum() >= 5, (name, t)


@pytest.mark.realdata
@pytest.mark.parametrize("name", NETS)
def test_turns_agree_with_sumo_connection_directions(handed_graphs, summit_maps, name):
    """SUMO labels each junction lane's connection l/r/s/...; its full left and right turns must come
    out LEFT and RIGHT (never the opposite), on the left-hand net as on the right-hand one."""
    g = handed_graphs[name]
    text = Path(summit_maps[name]).read_text()
    via = dict(re.findall(r'<connection [^>]*via="([^"]+)"[^>]*dir="(\w)"', text))
    row = {lane_id: i for i, lane_id in enumerate(g.lane_ids)}
    labels = turn_directions(g)
    hits = total = 0
    for lane_id, d in via.items():
        if d in "lr":
            want, wrong = (TurnDirection.LEFT, TurnDirection.RIGHT) if d == "l" else (TurnDirection.RIGHT,
                                                                                     TurnDirection.LEFT)
            assert labels[row[lane_id]] != wrong, (name, lane_id, d)
            hits += labels[row[lane_id]] == want
            total += 1
    assert total >= 10 and hits >= 0.9 * total, (name, hits, total)


def test_turn_angles_on_a_hand_built_junction():
    # Approach (0,0)->(50,0); branches: left via (60,10) to (60,60), straight, right via (60,-10).
    g = junction()
    assert np.allclose(lane_turn_angles(g), [0, np.pi / 2, 0, -np.pi / 2, 0], atol=1e-12)
    # Intersection lanes of this graph are 1 and 4 (index % 3 == 1): only lane 1 is labelled.
    assert turn_directions(g).tolist() == [0, TurnDirection.LEFT, 0, 0, 0]
    assert turn_directions(g, intersection_only=False).tolist() == [0, TurnDirection.LEFT, 0, TurnDirection.RIGHT, 0]
    assert turn_directions(g, threshold_deg=95.0, intersection_only=False).tolist() == [0, 0, 0, 0, 0]


def test_a_u_turn_sums_its_corners_instead_of_folding():
    g = make_graph([[(0, 0), (10, 0), (12, 2), (10, 4), (0, 4)]], [[]])  # counter-clockwise U
    assert lane_turn_angles(g)[0] == pytest.approx(np.pi)
    g = make_graph([[(0, 0), (10, 0), (12, -2), (10, -4), (0, -4)]], [[]])
    assert lane_turn_angles(g)[0] == pytest.approx(-np.pi)


def test_kinds_leave_lanes_out():
    g = junction()  # lane 4 is a bike lane
    vec = lane_vectors(g, kinds=[LaneKind.DRIVING])
    assert 4 not in vec.lane and vec.lane_offsets[5] == vec.lane_offsets[4]
    assert vec.num_vectors == lane_vectors(g).num_vectors - 25  # the 50 m bike lane: 25 vectors of 2 m


def brute_force_edges(starts: np.ndarray, agents: np.ndarray, radius: float) -> set[tuple[int, int]]:
    out = set()
    for a, p in enumerate(agents):
        d = np.sqrt(((starts - p) ** 2).sum(axis=1))
        out |= {(a, int(v)) for v in np.flatnonzero(d < radius)}
    return out


def scene_agents(g, rng: np.random.Generator, n: int = 21) -> np.ndarray:
    """n positions scattered 40 m around a lane point, one NaN row and one far off the map."""
    vec = lane_vectors(g)
    center = vec.start[rng.integers(vec.num_vectors)]
    pts = center + rng.normal(0, 40.0, (n, 2))
    return np.vstack([pts, [np.nan, np.nan], center + 1e5])


@pytest.mark.realdata
@pytest.mark.parametrize("name", NETS)
def test_scene_query_matches_brute_force(handed_graphs, name):
    g = handed_graphs[name]
    vec = lane_vectors(g)
    agents = scene_agents(g, np.random.default_rng(3))
    s = scene_lane_vectors(vec, agents, HIVT_RADIUS)
    want = brute_force_edges(vec.start, agents, HIVT_RADIUS)
    got = {(int(a), int(s.vector[u])) for a, u in s.edge_index.T}
    assert len(want) > 100 and got == want
    assert s.num_agents == len(agents) and not (s.edge_index[0] >= len(agents) - 2).any()
    assert np.array_equal(s.vector, np.unique([v for _, v in want]))  # only vectors with an edge, map order
    order = np.lexsort((s.edge_index[1], s.edge_index[0]))
    assert np.array_equal(order, np.arange(s.edge_index.shape[1]))  # sorted by agent, then vector
    assert np.array_equal(s.position, vec.start[s.vector]) and np.array_equal(s.delta, vec.delta[s.vector])
    assert np.array_equal(s.is_intersection, g.is_intersection[s.lane])
    assert np.array_equal(s.turn, turn_directions(g)[s.lane]) and not s.traffic_control.any()


def test_scene_query_with_no_agent_near_a_lane():
    vec = lane_vectors(junction())
    for agents in (np.array([[1e4, 1e4]]), np.full((2, 2), np.nan), np.zeros((0, 2))):
        s = scene_lane_vectors(vec, agents, 50.0)
        assert s.num_vectors == 0 and s.edge_index.shape == (2, 0) and s.num_agents == len(agents)


@pytest.mark.realdata
def test_collate_scene_lanes_offsets_agents_and_vectors(handed_graphs):
    rng = np.random.default_rng(5)
    scenes = [scene_lane_vectors(lane_vectors(handed_graphs[n]), scene_agents(handed_graphs[n], rng, a), HIVT_RADIUS)
              for n, a in (("beijing", 7), ("chandni_chowk", 12), ("beijing", 3))]
    b = collate_scene_lanes(scenes)
    na = np.array([s.num_agents for s in scenes])
    nv = np.array([s.num_vectors for s in scenes])
    assert b.num_agents.tolist() == na.tolist() and b.num_vectors.tolist() == nv.tolist()
    assert b.batch.tolist() == np.repeat(np.arange(3), nv).tolist()
    # Gathering through the batch's edges gives each scene's own (agent, vector position) pairs.
    agent_scene = np.repeat(np.arange(3), na)
    ei = b.edge_index.numpy()
    assert (agent_scene[ei[0]] == b.batch.numpy()[ei[1]]).all()
    want_pos = np.concatenate([s.position[s.edge_index[1]] for s in scenes])
    assert np.array_equal(b.position.numpy()[ei[1]], want_pos)
    want_agent = np.concatenate([s.edge_index[0] + off for s, off in zip(scenes, np.cumsum(na) - na)])
    assert np.array_equal(ei[0], want_agent)
    assert b.turn.dtype == b.edge_index.dtype == b.is_intersection.dtype  # int64, for nn.Embedding


def test_cache_builds_once_per_graph_and_dies_with_it():
    g = junction()
    v = lane_vectors(g)
    assert lane_vectors(g) is v and lane_vectors(g, 2.0, None) is v
    assert lane_vectors(g, spacing=1.0) is not v and lane_vectors(g, spacing=1.0).num_vectors > v.num_vectors
    assert lane_vectors(junction()) is not v  # another graph object, its own entry
    ref = weakref.ref(v)
    del g, v
    gc.collect()
    assert ref() is None
