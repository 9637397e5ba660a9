"""`read_sumo_net` on the four SUMMIT networks, a hand-written pedestrian net and broken files."""

from __future__ import annotations

import gzip
import re
from pathlib import Path

import numpy as np
import pytest
import shapely
from _lane_checks import (
    check_continuity,
    check_index_handedness,
    check_neighbours_geometry,
    check_pedestrian_layers,
)

from wm_bench.data.maps.pedestrian import with_pedestrian_space
from wm_bench.data.maps.sumo import read_sumo_net
from wm_bench.data.types import LaneKind
from wm_bench.errors import MapError

NETS = ("beijing", "chandni_chowk", "highway", "meskel_square")
# SUMO writes connection end points exactly onto the successor's first point: 0.000 m on all four
# SUMMIT nets. 1 mm allows for shape rounding in other netconvert versions.
CONTINUITY_TOL = 1e-3

pytestmark = pytest.mark.realdata


@pytest.fixture(scope="module")
def graphs(summit_maps):
    return {name: read_sumo_net(summit_maps[name]) for name in NETS}


def _text(summit_maps, name: str) -> str:
    return Path(summit_maps[name]).read_text()


@pytest.mark.parametrize("name", NETS)
def test_lane_counts_match_the_file(graphs, summit_maps, name):
    text = _text(summit_maps, name)
    graph = graphs[name]
    assert graph.num_lanes == len(re.findall(r"<lane id=", text))
    assert graph.is_intersection.sum() == len(re.findall(r'<lane id=":', text))
    assert (graph.kind == LaneKind.DRIVING).all()  # SUMMIT nets: vehicle lanes only
    assert graph.map_id == name and graph.source == f"sumo:{name}.net.xml"
    if name == "beijing":
        assert graph.num_lanes == 258  # spec/data.md section 5


def test_gzipped_net_and_map_id(summit_maps, tmp_path):
    path = tmp_path / "chandni_chowk.net.xml.gz"
    path.write_bytes(gzip.compress(Path(summit_maps["chandni_chowk"]).read_bytes()))
    graph = read_sumo_net(path)
    assert graph.map_id == "chandni_chowk" and graph.lefthand and graph.num_lanes == 47
    assert read_sumo_net(summit_maps["highway"], map_id="hw").map_id == "hw"


def test_handedness_from_file(graphs):
    assert {n: g.lefthand for n, g in graphs.items()} == {
        "beijing": False, "chandni_chowk": True, "highway": True, "meskel_square": False}


@pytest.mark.parametrize("name", NETS)
def test_structure(graphs, name):
    graph = graphs[name]
    graph.validate()
    assert check_neighbours_geometry(graph) > 0
    assert check_index_handedness(graph) > 0  # index 0 rightmost (right-hand) / leftmost (left-hand)
    check_continuity(graph, CONTINUITY_TOL)
    check_pedestrian_layers(graph)


@pytest.mark.parametrize("name", ["beijing", "chandni_chowk", "meskel_square"])
def test_connections_chain_through_internal_lanes(graphs, summit_maps, name):
    """Every <connection from=normal via=internal> gives from -> via, and via leads on to `to`."""
    graph = graphs[name]
    index = {lid: i for i, lid in enumerate(graph.lane_ids)}
    conns = re.findall(r'<connection from="([^":][^"]*)" to="([^"]+)" fromLane="(\d+)" toLane="(\d+)" via="([^"]+)"',
                       _text(summit_maps, name))
    assert conns
    for src, dst, fl, tl, via in conns:
        a, v, b = index[f"{src}_{fl}"], index[via], index[f"{dst}_{tl}"]
        assert v in graph.lane_successors(a)
        frontier, seen = [v], set()
        while frontier:  # through junction lanes only
            lane = frontier.pop()
            seen.add(lane)
            frontier += [s for s in graph.lane_successors(lane) if graph.is_intersection[s] and s not in seen]
        assert any(b in graph.lane_successors(s) for s in seen), (src, via, dst)


def test_highway_has_no_links_but_neighbours(graphs):
    graph = graphs["highway"]
    assert len(graph.successors) == 0 and graph.crossing.is_empty
    assert (graph.left >= 0).sum() == 6 and (graph.right >= 0).sum() == 6  # 2 edges x 4 lanes


@pytest.mark.parametrize("name", NETS)
def test_drivable_covers_lanes_without_slivers(graphs, name):
    graph = graphs[name]
    road = shapely.buffer(graph.drivable, 1e-6)
    assert shapely.contains_xy(road, graph.centerline[:, 0], graph.centerline[:, 1]).all()
    holes = [shapely.Polygon(r) for p in shapely.get_parts(graph.drivable) for r in p.interiors]
    assert all(not shapely.buffer(h, -0.1).is_empty for h in holes)


def test_derived_crossings_span_junction_arms(graphs, summit_maps):
    graph = graphs["beijing"]
    pieces = shapely.get_parts(graph.crossing)
    assert len(pieces) >= 20
    assert all(p.intersects(graph.sidewalk) and p.intersection(graph.drivable).area > 5.0 for p in pieces)
    bare = read_sumo_net(summit_maps["beijing"], derive_pedestrian=False)
    assert bare.sidewalk.is_empty and bare.crossing.is_empty and len(bare.walk_lines) == 0
    assert bare.drivable.equals(graph.drivable)


# ---------------------------------------------------------------------------------------------
# A hand-written net with SUMO pedestrian infrastructure: sidewalk lanes, a crossing, a walking area.

PED_NET = """<?xml version="1.0" encoding="UTF-8"?>
<net version="1.20" junctionCornerDetail="5" walkingareas="true" limitTurnSpeed="5.50">
    <location netOffset="0.00,0.00" convBoundary="0.00,-6.20,200.00,0.00" origBoundary="0,0,200,0" projParameter="!"/>
    <edge id=":C_0" function="internal">
        <lane id=":C_0_0" index="0" disallow="pedestrian" speed="13.89" length="14.00" shape="93.00,-1.60 107.00,-1.60"/>
    </edge>
    <edge id=":C_c0" function="crossing" crossingEdges="CE">
        <lane id=":C_c0_0" index="0" allow="pedestrian" speed="1.00" length="6.20" width="4.00" shape="109.00,-6.20 109.00,0.00"/>
    </edge>
    <edge id=":C_w0" function="walkingarea">
        <lane id=":C_w0_0" index="0" allow="pedestrian" speed="1.00" length="1.00" width="2.00" shape="93.00,-3.20 111.00,-3.20 111.00,-6.20 93.00,-6.20"/>
    </edge>
    <edge id="WC" from="W" to="C" priority="1">
        <lane id="WC_0" index="0" allow="pedestrian" speed="1.39" length="93.00" width="2.00" shape="0.00,-4.20 93.00,-4.20"/>
        <lane id="WC_1" index="1" disallow="pedestrian" speed="13.89" length="93.00" shape="0.00,-1.60 93.00,-1.60"/>
    </edge>
    <edge id="CE" from="C" to="E" priority="1">
        <lane id="CE_0" index="0" allow="pedestrian" speed="1.39" length="93.00" width="2.00" shape="107.00,-4.20 200.00,-4.20"/>
        <lane id="CE_1" index="1" allow="bicycle" speed="13.89" length="93.00" shape="107.00,-1.60 200.00,-1.60"/>
    </edge>
    <junction id="W" type="dead_end" x="0.00" y="0.00" incLanes="" intLanes="" shape="0.00,0.00 0.00,-5.20"/>
    <junction id="C" type="priority" x="100.00" y="0.00" incLanes="WC_0 WC_1" intLanes=":C_0_0" shape="93.00,0.00 107.00,0.00 107.00,-5.20 93.00,-5.20">
        <request index="0" response="0" foes="0" cont="0"/>
    </junction>
    <junction id="E" type="dead_end" x="200.00" y="0.00" incLanes="CE_0 CE_1" intLanes="" shape="200.00,-5.20 200.00,0.00"/>
    <connection from="WC" to="CE" fromLane="1" toLane="1" via=":C_0_0" dir="s" state="M"/>
    <connection from=":C_0" to="CE" fromLane="0" toLane="1" dir="s" state="M"/>
    <connection from="WC" to=":C_w0" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":C_w0" to=":C_c0" fromLane="0" toLane="0" dir="s" state="M"/>
    <connection from=":C_w0" to="CE" fromLane="0" toLane="0" dir="s" state="M"/>
</net>
"""


@pytest.fixture()
def ped_net(tmp_path) -> Path:
    path = tmp_path / "ped_demo.net.xml"
    path.write_text(PED_NET)
    return path


def test_pedestrian_infrastructure_is_kept(ped_net):
    graph = read_sumo_net(ped_net)
    graph.validate()
    ids = list(graph.lane_ids)
    assert ids == [":C_0_0", ":C_c0_0", "WC_0", "WC_1", "CE_0", "CE_1"]  # file order, no walking area
    assert graph.kind.tolist() == [LaneKind.DRIVING, LaneKind.CROSSING, LaneKind.SIDEWALK, LaneKind.DRIVING,
                                   LaneKind.SIDEWALK, LaneKind.BIKE]
    assert graph.is_intersection.tolist() == [True, False, False, False, False, False]
    succ = {ids[i]: sorted(ids[j] for j in graph.lane_successors(i)) for i in range(graph.num_lanes)}
    assert succ["WC_1"] == [":C_0_0"] and succ[":C_0_0"] == ["CE_1"]
    assert succ["WC_0"] == [":C_c0_0", "CE_0"]  # through the walking area, collapsed
    # A sidewalk is never a lane-change neighbour of a road lane.
    assert (graph.left == -1).all() and (graph.right == -1).all()
    assert graph.crossing.area == pytest.approx(4.0 * 6.2)
    # Sidewalk = 2 sidewalk lanes (93 x 2 m) + walking area (18 x 3 m) - their overlap (4 x 2 m with CE_0).
    assert graph.sidewalk.area == pytest.approx(2 * 93 * 2.0 + 18 * 3.0 - 4.0 * 2.0, rel=1e-9)
    assert shapely.intersection(graph.sidewalk, graph.drivable).area < 1e-9
    own = read_sumo_net(ped_net, derive_pedestrian=False)
    assert len(own.walk_line_offsets) - 1 == 3  # 2 sidewalk lanes + 1 crossing, nothing derived
    # walked: rings inside the network's sidewalk area, and the crossing lane; no crossing derived
    off, pts = graph.walk_line_offsets, graph.walk_lines
    closed = [np.allclose(pts[off[w]], pts[off[w + 1] - 1]) for w in range(len(off) - 1)]
    assert sum(closed) >= 1 and closed.count(False) == 1
    assert graph.crossing.equals(own.crossing) and graph.sidewalk.equals(own.sidewalk)
    again = with_pedestrian_space(graph)  # explicit derivation keeps the SUMO crossing
    assert again.crossing.equals(graph.crossing)
    assert shapely.intersection(again.sidewalk, again.drivable).area < 1e-9


# ---------------------------------------------------------------------------------------------
# Broken inputs.


def test_missing_file_raises(tmp_path):
    with pytest.raises(MapError, match="nowhere.net.xml"):
        read_sumo_net(tmp_path / "nowhere.net.xml")


def test_truncated_file_raises(summit_maps, tmp_path):
    data = Path(summit_maps["beijing"]).read_bytes()
    path = tmp_path / "beijing_cut.net.xml"
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(MapError, match="beijing_cut.net.xml") as info:
        read_sumo_net(path)
    assert info.value.row is not None and info.value.row > 1  # the line where XML broke


@pytest.mark.parametrize(
    ("shape", "message"),
    [("978.54,303.98 oops,307.70", "-80940712#0_0"), ("978.54,303.98,1,2 977.46,307.70", "-80940712#0_0"),
     ("978.54,303.98", "1 shape points"), ("978.54,303.98 nan,307.70", "-80940712#0_0' has a non-finite")],
)
def test_bad_lane_shape_raises(summit_maps, tmp_path, shape, message):
    text = _text(summit_maps, "chandni_chowk")
    good = 'shape="978.54,303.98 977.46,307.70"'
    assert text.count(good) == 1
    path = tmp_path / "chandni_bad.net.xml"
    path.write_text(text.replace(good, f'shape="{shape}"'))
    with pytest.raises(MapError, match=re.escape(message)) as info:
        read_sumo_net(path)
    assert "chandni_bad.net.xml" in str(info.value) and info.value.field == "shape"
