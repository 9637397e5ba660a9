"""Off-road tests: is a road user where its kind may be, by the map's polygon layers?

A *driver* (vehicle, bus, truck, motorcyclist, cyclist: cyclists ride on lanes in SUMMIT and in
our simulator, so they are held to the road) is off-road when its centre is more than `margin`
outside `LaneGraph.drivable`. A *pedestrian* is off-road when its centre is more than `margin`
outside sidewalk ∪ crossing (the issue's definition). Static and unknown objects have no rule and
are never off-road.

Pedestrians of the simulator may cross mid-block (SUMMIT's `cross_probability` jumps a walker to
the opposite sidewalk straight over the road). Such a crossing is a crossing: where the scenario
says a walker is on one (`Scenario.crossing`, departure and landing point), its corridor, the
segment between them widened to `crossing_width` (SUMO's default crossing width, 4 m), counts like
a marked crossing, so the walker is off-road only more than `margin` outside sidewalk, marked
crossings and that corridor (`Place.MIDBLOCK` counts such frames apart: they are jaywalking, not
lost agents). A walker that strays along the road, or data with no annotation, gets no corridor.
What remains off-road is split: within `margin` of the other kind's area (a pedestrian on the road,
a car on the walkway) versus nowhere at all.

Points are tested with `shapely.intersects_xy` (boundary counts as inside, so a centre exactly
`margin` out is not off-road) against the layer buffered by `margin` once and prepared; the buffered
regions are cached per graph object and margin, so scoring millions of points costs one indexed
point-in-polygon test each.
"""

from __future__ import annotations

import weakref
from enum import IntEnum

import numpy as np
import shapely

from wm_bench.data.maps.lane_graph import LaneGraph
from wm_bench.data.types import ObjectType

DRIVER_TYPES = (ObjectType.VEHICLE, ObjectType.BUS, ObjectType.TRUCK, ObjectType.MOTORCYCLIST,
                ObjectType.CYCLIST)
WALKER_TYPES = (ObjectType.PEDESTRIAN,)
DEFAULT_MARGIN = 0.5  # m
DEFAULT_CROSSING_WIDTH = 4.0  # m: SUMO netconvert's default crossing width (--default.crossing-width)
_QUAD_SEGS = 16  # arc resolution of the buffer: chord error 0.5 m x (1 - cos(pi/64)) ~ 0.6 mm


class Place(IntEnum):
    """Where a point lies for a road user of a given type."""

    OWN = 0  # inside its own area (+ margin): not off-road
    OTHER = 1  # off-road, but within margin of the other kind's area (pedestrian on the road)
    NOWHERE = 2  # off-road and outside both areas (+ margin)
    NO_RULE = 3  # static / unknown objects: no area is theirs
    MIDBLOCK = 4  # a pedestrian off its walkable area but in its mid-block crossing's corridor: not off-road


# graph -> {(layer, margin): prepared buffered geometry}; weak so a dropped graph frees its cache.
_REGIONS: "weakref.WeakKeyDictionary[LaneGraph, dict[tuple[str, float], shapely.Geometry]]" = (
    weakref.WeakKeyDictionary())


def _layer(graph: LaneGraph, layer: str) -> shapely.Geometry:
    if layer == "drivable":
        geom = graph.drivable
    elif layer == "walkable":
        parts = [g for g in (graph.sidewalk, graph.crossing) if g is not None and not g.is_empty]
        geom = shapely.union_all(parts) if parts else shapely.Polygon()
    else:
        raise ValueError(f"unknown layer {layer!r}; expected 'drivable' or 'walkable'")
    return shapely.Polygon() if geom is None else geom


def region(graph: LaneGraph, layer: str, margin: float = DEFAULT_MARGIN) -> shapely.Geometry:
    """The `layer` ("drivable" or "walkable" = sidewalk ∪ crossing) of `graph` buffered by `margin`
    metres, prepared for fast point tests; built once per graph object and margin."""
    cache = _REGIONS.setdefault(graph, {})
    key = (layer, float(margin))
    if key not in cache:
        geom = _layer(graph, layer)
        if margin > 0 and not geom.is_empty:
            geom = shapely.buffer(geom, margin, quad_segs=_QUAD_SEGS)
        shapely.prepare(geom)
        cache[key] = geom
    return cache[key]


def _inside(geom: shapely.Geometry, xy: np.ndarray) -> np.ndarray:
    if geom.is_empty or xy.shape[0] == 0:
        return np.zeros(xy.shape[0], bool)
    return shapely.intersects_xy(geom, xy[:, 0], xy[:, 1])


def segment_distance(xy: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """[N] distance from each point xy [N, 2] to its segment seg [N, 4] (x0, y0, x1, y1); NaN
    where the segment is."""
    a, b = seg[:, 0:2], seg[:, 2:4]
    d = b - a
    dd = np.einsum("ij,ij->i", d, d)
    with np.errstate(invalid="ignore", divide="ignore"):
        u = np.clip(np.where(dd > 0, np.einsum("ij,ij->i", xy - a, d) / dd, 0.0), 0.0, 1.0)
    return np.hypot(*(xy - a - u[:, None] * d).T)


def place_codes(graph: LaneGraph, object_type: np.ndarray, xy: np.ndarray,
                margin: float = DEFAULT_MARGIN, crossing: np.ndarray | None = None,
                crossing_width: float = DEFAULT_CROSSING_WIDTH) -> np.ndarray:
    """Where each point lies for its road user: [N] int8 `Place`.

    Args:
        graph: the map the points live on.
        object_type: [N] int8 `ObjectType` of each point's road user.
        xy: [N, 2] float64 centres in the map frame. Non-finite points are `NOWHERE` for drivers
            and walkers (callers pass valid frames only).
        margin: metres of tolerance outside each area.
        crossing: [N, 4] float64 mid-block crossing of each point's pedestrian (`Scenario.crossing`;
            NaN: none), or None. Ignored for drivers.
        crossing_width: metres, the width of a mid-block crossing's corridor.
    """
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    otype = np.asarray(object_type)
    if otype.shape != (xy.shape[0],):
        raise ValueError(f"object_type shape {otype.shape} does not match xy {xy.shape}")
    driver = np.isin(otype, DRIVER_TYPES)
    walker = np.isin(otype, WALKER_TYPES)
    codes = np.full(xy.shape[0], Place.NO_RULE, np.int8)
    ruled = driver | walker
    if not ruled.any():
        return codes
    p = xy[ruled]
    on_road = _inside(region(graph, "drivable", margin), p)
    on_walk = _inside(region(graph, "walkable", margin), p)
    is_driver = driver[ruled]
    own = np.where(is_driver, on_road, on_walk)
    other = np.where(is_driver, on_walk, on_road)
    codes[ruled] = np.where(own, Place.OWN, np.where(other, Place.OTHER, Place.NOWHERE))
    if crossing is not None:
        crossing = np.asarray(crossing, np.float64).reshape(-1, 4)
        if crossing.shape[0] != xy.shape[0]:
            raise ValueError(f"crossing shape {crossing.shape} does not match xy {xy.shape}")
        test = np.flatnonzero(walker & (codes != Place.OWN) & np.isfinite(crossing).all(1))
        inside = segment_distance(xy[test], crossing[test]) <= 0.5 * crossing_width + margin
        codes[test[inside]] = Place.MIDBLOCK
    return codes


def offroad_mask(graph: LaneGraph, object_type: np.ndarray, xy: np.ndarray,
                 margin: float = DEFAULT_MARGIN, crossing: np.ndarray | None = None,
                 crossing_width: float = DEFAULT_CROSSING_WIDTH) -> np.ndarray:
    """[N] bool: the road user at `xy` [N, 2] of type `object_type` [N] is more than `margin`
    outside its own area (drivers: drivable; pedestrians: sidewalk ∪ crossing ∪ the corridor of
    its mid-block `crossing` [N, 4], if any)."""
    codes = place_codes(graph, object_type, xy, margin, crossing, crossing_width)
    return (codes == Place.OTHER) | (codes == Place.NOWHERE)
