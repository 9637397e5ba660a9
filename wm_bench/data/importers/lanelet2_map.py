"""Lanelet2 maps (OSM XML, the dialect INTERACTION maps use too) as `LaneGraph`s, through the
`lanelet2` package.

Nodes are WGS84 lat/lon; `lanelet2`'s `UtmProjector` projects them about an `origin` (lat, lon)
that the caller gives (generation: ``data.map_origins``), so x/y are metres. What this reader
keeps, and where each element comes from:

* **Lanes**: lanelets of subtype road / highway (DRIVING) and bicycle_lane (BIKE); their
  centerline and their mean width (the distance between the two bounds). Rail, walkway and
  crosswalk lanelets are not lanes.
* **Successors, left / right neighbours**: the routing graph of `lanelet2.routing` under German
  traffic rules, for vehicles over the road lanelets and for bicycles over the bicycle lanes
  (`following`, and the lane-changeable `left` / `right`).
* **Speed limits**: the traffic rules' limit of each lanelet (km/h to m/s).
* **Junction lanes**: Lanelet2 marks none; a lanelet that the vehicle routing graph says conflicts
  with another (their paths cross or merge) is counted as a junction lane.
* **Drivable area**: the union of the lane polygons (and of the crosswalk lanelets, which lie on
  the road).
* **Pedestrian space**: crosswalk lanelets are the crossings (polygon, and a walk line down the
  middle reaching `WALK_OFFSET` beyond each end); sidewalks and their walk rings are derived from
  the road outline as for networks without sidewalks (`with_pedestrian_space`, no junction
  crossings derived), and walkway lanelets and walkway / traffic-island areas join the sidewalk
  polygon as walkable space.

Counts of what was skipped come back in `Lanelet2MapStats` and in the graph's ``source``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import shapely

from wm_bench.data.maps.csr import build_lane_graph, polygonal
from wm_bench.data.maps.lane_graph import ALLOW_BICYCLE, ALLOW_BUS, ALLOW_VEHICLE, LaneGraph
from wm_bench.data.maps.pedestrian import (WALK_OFFSET, WALK_SPACING, resample_polyline, with_pedestrian_space,
                                           with_walk_lines)
from wm_bench.data.types import LaneKind
from wm_bench.errors import MapError

ROAD_SUBTYPES = {"road": LaneKind.DRIVING, "highway": LaneKind.DRIVING, "bicycle_lane": LaneKind.BIKE}
WALKABLE_AREAS = ("walkway", "traffic_island")
_ALLOWED = {LaneKind.DRIVING: ALLOW_VEHICLE | ALLOW_BUS | ALLOW_BICYCLE, LaneKind.BIKE: ALLOW_BICYCLE}


@dataclass(frozen=True)
class Lanelet2MapStats:
    lanelets: int
    lanes: int
    crosswalks: int
    walkways: int
    skipped: dict[str, int]  # lanelets of other subtypes, by subtype


def _xy(line: Any) -> np.ndarray:
    return np.array([(p.x, p.y) for p in line], dtype=np.float64).reshape(-1, 2)


def _mean_width(ll: Any) -> float:
    from wm_bench.data.importers.av2_map import resample_to

    left, right = _xy(ll.leftBound), _xy(ll.rightBound)
    n = max(len(left), len(right), 2)
    return float(np.linalg.norm(resample_to(left, n) - resample_to(right, n), axis=1).mean())


def _ring(points: np.ndarray) -> shapely.Geometry:
    """A valid polygon of a ring's points; empty when it has fewer than three."""
    if len(points) < 3:
        return shapely.Polygon()
    return polygonal(shapely.make_valid(shapely.Polygon(points)))


def _polygon(ll: Any) -> shapely.Geometry:
    return _ring(_xy(ll.polygon2d()))


def load_lanelet2(path: Path, origin: tuple[float, float]) -> Any:
    """The `lanelet2` map of an OSM file projected about origin (lat, lon); MapError on failure."""
    import lanelet2
    from lanelet2.io import Origin
    from lanelet2.projection import UtmProjector

    if not path.is_file():
        raise MapError("no such file", file=path, expected="a Lanelet2 OSM map")
    lat, lon = (float(v) for v in origin)
    if not (-90 <= lat <= 90 and -180 <= lon <= 180):
        raise MapError(f"origin ({lat}, {lon})", file=path, field="origin", expected="(lat, lon) in degrees")
    lanelet_map, errors = lanelet2.io.loadRobust(str(path), UtmProjector(Origin(lat, lon)))
    if not len(lanelet_map.laneletLayer):
        raise MapError(f"no lanelets ({len(errors)} load errors, first: {errors[:1]})", file=path,
                       expected="relations with type=lanelet")
    return lanelet_map


def read_lanelet2_map(path: str | Path, origin: tuple[float, float], map_id: str | None = None) -> LaneGraph:
    """A Lanelet2 OSM map as a `LaneGraph` (module doc); `map_id` defaults to the file stem."""
    return read_lanelet2_map_with_stats(path, origin, map_id)[0]


def read_lanelet2_map_with_stats(path: str | Path, origin: tuple[float, float],
                                 map_id: str | None = None) -> tuple[LaneGraph, Lanelet2MapStats]:
    import lanelet2
    from lanelet2.traffic_rules import Locations, Participants

    path = Path(path)
    map_id = map_id or path.name.removesuffix(".osm")
    lmap = load_lanelet2(path, origin)
    lanelets = sorted(lmap.laneletLayer, key=lambda ll: ll.id)  # id order: deterministic
    subtype = [ll.attributes["subtype"] if "subtype" in ll.attributes else "" for ll in lanelets]
    lanes = [ll for ll, s in zip(lanelets, subtype) if s in ROAD_SUBTYPES]
    index = {ll.id: i for i, ll in enumerate(lanes)}
    kinds = [ROAD_SUBTYPES[ll.attributes["subtype"]] for ll in lanes]
    rules = {p: lanelet2.traffic_rules.create(Locations.Germany, p)
             for p in (Participants.Vehicle, Participants.Bicycle)}
    graphs = {p: lanelet2.routing.RoutingGraph(lmap, r) for p, r in rules.items()}

    src, dst = [], []
    left = np.full(len(lanes), -1, np.int64)
    right = np.full(len(lanes), -1, np.int64)
    inter = np.zeros(len(lanes), bool)
    speed = np.full(len(lanes), np.nan)
    for i, (ll, kind) in enumerate(zip(lanes, kinds)):
        who = Participants.Vehicle if kind == LaneKind.DRIVING else Participants.Bicycle
        g = graphs[who]
        for nxt in g.following(ll):
            if nxt.id in index:
                src.append(i)
                dst.append(index[nxt.id])
        for side, out in ((g.left(ll), left), (g.right(ll), right)):
            if side is not None and side.id in index:
                out[i] = index[side.id]
        inter[i] = kind == LaneKind.DRIVING and len(g.conflicting(ll)) > 0
        speed[i] = rules[who].speedLimit(ll).speedLimit / 3.6
    src_a, dst_a = np.asarray(src, np.int64), np.asarray(dst, np.int64)

    crosswalks = [ll for ll, s in zip(lanelets, subtype) if s == "crosswalk"]
    walkways = [ll for ll, s in zip(lanelets, subtype) if s == "walkway"]
    lane_polys = [_polygon(ll) for ll in lanes]
    cross_polys = [_polygon(ll) for ll in crosswalks]
    drivable = polygonal(shapely.union_all(lane_polys + cross_polys))
    cross_lines = []
    for ll in crosswalks:
        mid = _xy(ll.centerline)
        if len(mid) >= 2 and np.linalg.norm(mid[-1] - mid[0]) > 0:
            u0 = (mid[1] - mid[0]) / max(np.linalg.norm(mid[1] - mid[0]), 1e-9)
            u1 = (mid[-1] - mid[-2]) / max(np.linalg.norm(mid[-1] - mid[-2]), 1e-9)
            ends = np.vstack([mid[0] - WALK_OFFSET * u0, mid, mid[-1] + WALK_OFFSET * u1])
            cross_lines.append(resample_polyline(ends, WALK_SPACING))
    areas = [_ring(_xy(a.outerBoundPolygon())) for a in lmap.areaLayer
             if "subtype" in a.attributes and a.attributes["subtype"] in WALKABLE_AREAS]
    skipped: dict[str, int] = {}
    for s in subtype:
        if s not in ROAD_SUBTYPES and s not in ("crosswalk", "walkway"):
            skipped[s] = skipped.get(s, 0) + 1
    stats = Lanelet2MapStats(lanelets=len(lanelets), lanes=len(lanes), crosswalks=len(crosswalks),
                             walkways=len(walkways), skipped=skipped)
    graph = build_lane_graph(
        map_id=map_id, lane_ids=[str(ll.id) for ll in lanes], kind=kinds,
        centerlines=[_xy(ll.centerline) for ll in lanes], width=[_mean_width(ll) for ll in lanes],
        allowed=[_ALLOWED[k] for k in kinds], speed_limit=speed, is_intersection=inter, links=(src_a, dst_a),
        left=left, right=right, lefthand=False, drivable=drivable,
        crossing=polygonal(shapely.union_all(cross_polys)) if cross_polys else None,
        source=f"lanelet2:{path.name} origin={tuple(float(v) for v in origin)} skipped={skipped}",
    )
    graph = with_pedestrian_space(graph, crossings=False)
    walkable = [_polygon(ll) for ll in walkways] + areas
    if walkable:
        extra = shapely.difference(shapely.union_all(walkable), drivable)
        graph = dataclasses.replace(graph, sidewalk=polygonal(shapely.union_all([graph.sidewalk, extra])))
    graph = with_walk_lines(graph, cross_lines)
    graph.validate()
    return graph, stats
