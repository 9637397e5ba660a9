"""Lanelet2 maps through the `lanelet2` package: lanes, topology, pedestrian space, errors."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from wm_bench.closedloop.collection.generate import load_map, locate_map
from wm_bench.data.types import LaneKind
from wm_bench.errors import MapError

pytest.importorskip("lanelet2")
from wm_bench.data.importers.lanelet2_map import read_lanelet2_map_with_stats  # noqa: E402

ORIGIN = (49.0, 8.4)  # the origin Lanelet2's own examples project this map about


@pytest.fixture(scope="module")
def example(realdata: Path) -> Path:
    return realdata / "lanelet2_mapping_example" / "mapping_example.osm"


def test_the_karlsruhe_example(example: Path) -> None:
    graph, stats = read_lanelet2_map_with_stats(example, ORIGIN)
    graph.validate()
    # the README's counts: 337 road + 8 highway + 14 bicycle lanelets are lanes; rail skipped
    assert (stats.lanelets, stats.lanes, stats.crosswalks, stats.walkways) == (371, 359, 8, 2)
    assert stats.skipped == {"rail": 2}
    assert (graph.kind == LaneKind.DRIVING).sum() == 345 and (graph.kind == LaneKind.BIKE).sum() == 14
    assert len(graph.successors) > 300 and (graph.left >= 0).sum() > 20
    left = np.flatnonzero(graph.left >= 0)  # a left neighbour lies to the left
    c = graph.centerline
    for i in left[:20]:
        a, b = graph.lane_points(i), graph.lane_points(graph.left[i])
        d, r = a[-1] - a[0], b.mean(axis=0) - a.mean(axis=0)
        assert d[0] * r[1] - d[1] * r[0] > 0
    assert np.isfinite(c).all() and np.ptp(c[:, 0]) > 1000  # metres, a few km of Karlsruhe
    assert np.nanmin(graph.speed_limit) > 0 and np.nanmax(graph.speed_limit) < 40
    assert not graph.crossing.is_empty and graph.sidewalk.area > graph.crossing.area
    assert graph.is_intersection.any() and not graph.lefthand


def test_origin_is_required_and_checked(example: Path, tmp_path: Path) -> None:
    assert locate_map(str(example), ())[0] == "mapping_example"
    with pytest.raises(ValueError, match=r"data.map_origins=\{mapping_example: \[lat, lon\]\}"):
        load_map(str(example), ())
    assert load_map(str(example), (), {"mapping_example": ORIGIN}).num_lanes == 359
    with pytest.raises(MapError, match="origin"):
        read_lanelet2_map_with_stats(example, (123.0, 8.4))
    with pytest.raises(MapError, match="no such file"):
        read_lanelet2_map_with_stats(tmp_path / "none.osm", ORIGIN)
