"""SUMO networks that model sidewalks as lanes: their own sidewalks and crossings, rings to walk on."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import shapely

from tests._sumo_nets import build_crossroads
from wm_bench.data.maps.pedestrian import WALK_INSET
from wm_bench.data.maps.sumo import read_sumo_net
from wm_bench.data.types import LaneKind
from wm_bench.sim.mapdata import _crossing_entries

@pytest.fixture(scope="module")
def crossroads(tmp_path_factory) -> Path:
    return build_crossroads(tmp_path_factory.mktemp("net"))


def rings_and_lines(graph):
    off = np.asarray(graph.walk_line_offsets)
    pts = np.asarray(graph.walk_lines).reshape(-1, 2)
    n = np.diff(off)
    closed = (n >= 4) & (np.abs(pts[off[:-1]] - pts[off[1:] - 1]).max(axis=1) <= 1e-6)
    return off, pts, closed


def test_the_networks_own_crossings_and_walking_areas_are_used(crossroads):
    graph = read_sumo_net(crossroads)
    crossing_lanes = np.flatnonzero(graph.kind == LaneKind.CROSSING)
    assert len(crossing_lanes) == 4
    own = read_sumo_net(crossroads, derive_pedestrian=False)
    assert graph.crossing.equals(own.crossing) and graph.sidewalk.equals(own.sidewalk)  # nothing derived
    off, pts, closed = rings_and_lines(graph)
    assert closed.sum() >= 1 and (~closed).sum() == 4
    # the open walk lines are the crossing lanes' centerlines, and every one lands on a ring at both ends
    for w in np.flatnonzero(~closed):
        line = pts[off[w]:off[w + 1]]
        assert any(np.allclose(line[[0, -1]], graph.lane_points(i)[[0, -1]], atol=1e-6) for i in crossing_lanes)
    _, _, land_w, _ = _crossing_entries(off, pts, closed, 1.5)
    assert (land_w[~closed] >= 0).all()
    # rings run inside the network's sidewalk area (walking areas included), WALK_INSET from its edges
    ring_pts = shapely.points(np.concatenate([pts[off[w]:off[w + 1]] for w in np.flatnonzero(closed)]))
    assert shapely.contains(graph.sidewalk.buffer(1e-6), ring_pts).all()
    assert np.allclose(shapely.distance(graph.sidewalk.boundary, ring_pts), WALK_INSET, atol=0.05)


@pytest.mark.realdata
def test_ingolstadt_keeps_its_sidewalks_and_gets_junction_crossings(realdata):
    graph = read_sumo_net(realdata / "sumo_nets" / "ingolstadt1.net.xml")
    assert (graph.kind == LaneKind.SIDEWALK).sum() >= 11 and not (graph.kind == LaneKind.CROSSING).any()
    own = read_sumo_net(realdata / "sumo_nets" / "ingolstadt1.net.xml", derive_pedestrian=False)
    assert graph.sidewalk.equals(own.sidewalk) and own.crossing.is_empty and not graph.crossing.is_empty
    off, pts, closed = rings_and_lines(graph)
    assert closed.sum() >= 5
    _, _, land_w, _ = _crossing_entries(off, pts, closed, 1.5)
    assert (land_w[~closed] >= 0).all(axis=1).any()  # some derived crossings join two sidewalks
