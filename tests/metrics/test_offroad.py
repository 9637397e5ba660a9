"""Off-road tests on the built-in straight road (drivable y in [-10.5, 10.5] for x in [0, 400];
sidewalk band 0.5 m to 2.5 m outside it) and the 4-way map (crossings on the road)."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from wm_bench.data.maps.builtin import builtin_map
from wm_bench.data.types import ObjectType as OT
from wm_bench.metrics.offroad import Place, offroad_mask, place_codes, region


@pytest.fixture(scope="module")
def straight():
    return builtin_map("builtin_straight")


def _codes(graph, types, pts, margin=0.5):
    return place_codes(graph, np.array(types, np.int8), np.array(pts, np.float64), margin).tolist()


def test_vehicle_within_margin_is_on_road(straight):
    pts = [(200, 10.4), (200, 10.9), (200, 11.1), (200, -11.1), (400.4, 0.0), (400.6, 0.0)]
    mask = offroad_mask(straight, np.full(len(pts), OT.VEHICLE, np.int8), np.array(pts, float))
    # 0.4 m outside the edge is inside the 0.5 m margin, 0.6 m outside is off-road (side and end).
    assert mask.tolist() == [False, False, True, True, False, True]
    one = np.array([OT.VEHICLE], np.int8)
    assert offroad_mask(straight, one, np.array([[200, 10.9]]), margin=0.0).tolist() == [True]


def test_off_road_splits_into_other_area_and_nowhere(straight):
    # 11.1 is on the sidewalk band (11..13); 30 is on nothing.
    assert _codes(straight, [OT.VEHICLE, OT.VEHICLE, OT.VEHICLE], [(200, 5), (200, 11.1), (200, 30)]) == [
        Place.OWN, Place.OTHER, Place.NOWHERE]


def test_pedestrian_on_sidewalk_vs_road_vs_nowhere(straight):
    pts = [(200, 12.0), (200, 13.4), (200, 0.0), (200, 10.8), (200, 14.0), (200, 30.0)]
    # sidewalk; 0.4 m beyond its outer edge; mid-road (a mid-block crossing); 0.2 m from the sidewalk
    # (margin); 1 m beyond the outer edge; far away.
    assert _codes(straight, [OT.PEDESTRIAN] * 6, pts) == [
        Place.OWN, Place.OWN, Place.OTHER, Place.OWN, Place.NOWHERE, Place.NOWHERE]
    assert offroad_mask(straight, np.full(6, OT.PEDESTRIAN, np.int8), np.array(pts, float)).tolist() == [
        False, False, True, False, True, True]


def test_crossing_is_walkable():
    g = builtin_map("builtin_4way")
    p = (0.0, -13.5)  # inside a crossing strip across the south arm, on the road, not on a sidewalk
    assert g.drivable.contains(shapely.Point(p)) and not g.sidewalk.contains(shapely.Point(p))
    assert _codes(g, [OT.PEDESTRIAN, OT.VEHICLE], [p, p]) == [Place.OWN, Place.OWN]


def test_types(straight):
    types = [OT.CYCLIST, OT.MOTORCYCLIST, OT.BUS, OT.TRUCK, OT.STATIC, OT.UNKNOWN]
    pts = [(200, 12.0)] * len(types)  # on the sidewalk: wrong for every driver, no rule for the others
    assert _codes(straight, types, pts) == [Place.OTHER] * 4 + [Place.NO_RULE] * 2
    assert offroad_mask(straight, np.array(types, np.int8), np.array(pts, float)).tolist() == [True] * 4 + [False] * 2
    assert offroad_mask(straight, np.zeros(0, np.int8), np.zeros((0, 2))).shape == (0,)
    with pytest.raises(ValueError):
        offroad_mask(straight, np.zeros(2, np.int8), np.zeros((3, 2)))


def test_regions_are_cached_per_graph_and_margin(straight):
    a = region(straight, "drivable", 0.5)
    assert region(straight, "drivable", 0.5) is a
    assert region(straight, "drivable", 1.0) is not a
    assert region(builtin_map("builtin_4way"), "drivable", 0.5) is not a
    assert a.area == pytest.approx(straight.drivable.area + 2 * (400 + 21) * 0.5 + np.pi * 0.25, rel=1e-4)


def test_agrees_with_exact_distance_on_random_points():
    g = builtin_map("builtin_roundabout")
    rng = np.random.default_rng(0)
    # Points scattered around the road edge, where the margin decides.
    edge = shapely.line_interpolate_point(g.drivable.boundary, rng.random(20000), normalized=True)
    xy = shapely.get_coordinates(edge) + rng.normal(0.0, 1.0, (20000, 2))
    dist = shapely.distance(g.drivable, shapely.points(xy))
    keep = np.abs(dist - 0.5) > 2e-3  # the buffer's arcs are polygons (chord error < 1 mm)
    mask = offroad_mask(g, np.full(len(xy), OT.VEHICLE, np.int8), xy)
    assert keep.sum() > 19000 and 0.2 < mask.mean() < 0.5
    np.testing.assert_array_equal(mask[keep], dist[keep] > 0.5)


def test_a_mid_block_crossing_is_a_crossing_only_in_its_corridor(straight):
    # A walker crossing from the south sidewalk (200, -12) to the north one (200, 12): its corridor is
    # the segment widened to 4 m (2 m either side) plus the 0.5 m margin.
    seg = [200.0, -12.0, 200.0, 12.0]
    pts = [(200.0, 0.0), (202.4, 3.0), (202.6, 3.0), (230.0, 0.0), (200.0, 12.0)]
    types = np.full(len(pts), OT.PEDESTRIAN, np.int8)
    xy = np.array(pts, float)
    on = np.tile(seg, (len(pts), 1))
    codes = place_codes(straight, types, xy, crossing=on)
    assert codes.tolist() == [Place.MIDBLOCK, Place.MIDBLOCK, Place.OTHER, Place.OTHER, Place.OWN]
    assert offroad_mask(straight, types, xy, crossing=on).tolist() == [False, False, True, True, False]
    # Without the annotation (NaN, or none at all) every one on the road is off it.
    none = np.full((len(pts), 4), np.nan)
    assert place_codes(straight, types, xy, crossing=none).tolist() == _codes(straight, types, pts)
    assert place_codes(straight, types, xy, crossing_width=0.0, crossing=on)[1] == Place.OTHER
    # Drivers get no corridor.
    car = np.array([OT.VEHICLE], np.int8)
    assert place_codes(straight, car, np.array([[200.0, 12.0]]), crossing=on[:1])[0] == Place.OTHER
    with pytest.raises(ValueError):
        place_codes(straight, types, xy, crossing=on[:2])


def test_segment_distance():
    from wm_bench.metrics.offroad import segment_distance

    seg = np.array([[0.0, 0.0, 10.0, 0.0]] * 4 + [[1.0, 1.0, 1.0, 1.0]])
    xy = np.array([[5.0, 3.0], [-4.0, 3.0], [13.0, -4.0], [7.0, 0.0], [4.0, 5.0]])
    np.testing.assert_allclose(segment_distance(xy, seg), [3.0, 5.0, 5.0, 0.0, 5.0])
