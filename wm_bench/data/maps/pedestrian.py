"""Pedestrian space for networks that have none: sidewalks, walk lines and junction crossings.

SUMMIT walks pedestrians on the road outline offset outward by 1.5 m (protocol.md 2.2). From the
road union R = `LaneGraph.drivable` we derive, with B(r) = R.buffer(r):

* **walk lines**: the rings (exterior and interior) of B(1.5), resampled to ~1 m spacing. Rings
  shorter than `MIN_WALK_RING` m (slivers) are dropped.
* **sidewalk**: the band 0.5 m to 2.5 m outside the road, so the walk line runs down its middle.
* **narrow medians**: a gap between road parts narrower than 2 x 1.5 = 3 m closes under B(1.5), so
  B(1.5) has no ring there and no walk line is made. The band is built from the morphological
  closing C = B(1.5).buffer(-1.5) instead of R: C fills exactly those gaps (and rounds concave road
  corners with a 1.5 m radius), so no sidewalk piece is left inside a median narrower than 3 m,
  while a wider median keeps a band along each edge and (when it is a hole of the road) a walk-line
  ring 1.5 m inside its edges. Formally
  sidewalk = C.buffer(2.5) - C.buffer(0.5) - R, where C.buffer(2.5) = B(1.5).buffer(1.0) (the
  opening of B(1.5) is B(1.5) itself); pieces under `MIN_SIDEWALK_AREA` m^2 are dropped.
* **crossings** (only when the graph has none): at every junction with three or more arms, a strip
  `CROSSING_WIDTH` m deep just outside the junction boundary spans each arm. Per road lane that
  enters (or leaves) a junction lane a rectangle is laid across the lane end, reaching
  `CROSSING_OVERHANG` m beyond the lane's sides so that the outer ones reach the walk line; the
  rectangles of one arm (touching, same outward direction, same junction) are merged and clipped to
  the sidewalk's outer edge. Each crossing also gets an open walk line across it, between the walk
  lines on either side.

Junctions are found in the graph alone: connected groups of `is_intersection` lanes together with
the road-lane ends that link into or out of them.

Networks that model sidewalks as lanes (most SUMO networks converted from OpenStreetMap) keep
their own pedestrian space instead (`with_network_sidewalks`): the sidewalk polygon is the
network's (its sidewalk lanes and walking areas), the walk lines are closed rings traced
`WALK_INSET` m inside that area (a sidewalk band gives a loop up one side and back the other, so
walkers go both ways along it; the simulator walks pedestrians on rings), and the crossings are
the network's crossing lanes, or, when it has none, derived at junctions by the rule above.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from wm_bench.data.maps.csr import ROAD_KINDS, lane_polygons, pack_csr, polygonal
from wm_bench.data.maps.lane_graph import LaneGraph
from wm_bench.data.types import LaneKind

WALK_OFFSET = 1.5  # m, walk line outside the road edge (SUMMIT)
SIDEWALK_INNER = 0.5  # m, sidewalk band starts this far outside the road
SIDEWALK_OUTER = 2.5  # m, and ends here
CROSSING_WIDTH = 3.0  # m, depth of a crossing strip along the road
CROSSING_OVERHANG = WALK_OFFSET + 0.5  # m, beyond a lane's side, so the outer lanes reach the walk line
WALK_SPACING = 1.0  # m, resampling of walk lines
MIN_WALK_RING = 2.0  # m, shorter rings are slivers
MIN_SIDEWALK_AREA = 1.0  # m^2, smaller sidewalk pieces are slivers
_QUAD_SEGS = 4  # arc resolution of buffers: 22.5 deg steps, ample at 1.5-2.5 m radii
WALK_INSET = 0.5  # m, walk rings inside a network's own sidewalk area run this far from its edges


def resample_polyline(points: np.ndarray, spacing: float = WALK_SPACING) -> np.ndarray:
    """[n, 2] -> [k, 2] at equal arc-length steps of at most `spacing`; a closed ring stays closed."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(1, int(np.ceil(s[-1] / spacing)))
    t = np.linspace(0.0, s[-1], n + 1)
    return np.stack([np.interp(t, s, points[:, 0]), np.interp(t, s, points[:, 1])], axis=1)


def sidewalk_space(
    road: shapely.Geometry,
) -> tuple[shapely.Geometry, list[np.ndarray], shapely.Geometry, shapely.Geometry]:
    """Sidewalk polygon, walk-line rings ([n, 2] each), B(1.5) and B(2.5) of a road union."""
    walk_region = shapely.buffer(road, WALK_OFFSET, quad_segs=_QUAD_SEGS)
    closed = shapely.buffer(walk_region, -WALK_OFFSET, quad_segs=_QUAD_SEGS)
    outer = shapely.buffer(walk_region, SIDEWALK_OUTER - WALK_OFFSET, quad_segs=_QUAD_SEGS)
    inner = shapely.buffer(closed, SIDEWALK_INNER, quad_segs=_QUAD_SEGS)
    band = shapely.difference(shapely.difference(outer, inner), road)
    parts = shapely.get_parts(polygonal(band))
    sidewalk = polygonal(shapely.union_all(parts[shapely.area(parts) >= MIN_SIDEWALK_AREA]))
    rings = shapely.get_rings(shapely.get_parts(polygonal(walk_region)))
    rings = rings[shapely.length(rings) >= MIN_WALK_RING]
    walk = [resample_polyline(shapely.get_coordinates(r), WALK_SPACING) for r in rings]
    return sidewalk, walk, walk_region, outer


def _lane_ends(graph: LaneGraph) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Road-lane ends on junction boundaries.

    Returns:
        lane [K] int, point [K, 2] on the boundary, away [K, 2] unit direction out of the junction,
        width [K], junction [K] int label.
    """
    L = graph.num_lanes
    road = np.isin(graph.kind, ROAD_KINDS)
    inter = graph.is_intersection & road
    src = np.repeat(np.arange(L), np.diff(graph.successor_offsets))
    dst = graph.successors.astype(np.int64)
    ok = road[src] & road[dst]
    src, dst = src[ok], dst[ok]
    enter = ~inter[src] & inter[dst]
    leave = inter[src] & ~inter[dst]
    inside = inter[src] & inter[dst]
    # Nodes: lane i itself for junction lanes, L + i for "end of lane i", 2L + i for "start of lane i",
    # so a short lane between two junctions does not join them.
    # Lanes of one junction are not always linked (two parallel straight movements), but they
    # overlap one another geometrically (turns cross straights), so overlap joins them too.
    ids = np.flatnonzero(inter)
    polys = lane_polygons(graph.centerline_offsets, graph.centerline, graph.width)[ids]
    oi, oj = shapely.STRtree(polys).query(polys, predicate="intersects") if len(ids) else ([], [])
    a = np.concatenate([L + src[enter], src[inside], src[leave], ids[oi]])
    b = np.concatenate([dst[enter], dst[inside], 2 * L + dst[leave], ids[oj]])
    adj = coo_matrix((np.ones(len(a)), (a, b)), shape=(3 * L, 3 * L))
    _, label = connected_components(adj, directed=False)

    ends = np.unique(src[enter])
    starts = np.unique(dst[leave])
    off = graph.centerline_offsets
    pts = graph.centerline
    p_end, d_end = pts[off[ends + 1] - 1], pts[off[ends + 1] - 1] - pts[off[ends + 1] - 2]
    p_start, d_start = pts[off[starts]], pts[off[starts] + 1] - pts[off[starts]]
    away = np.concatenate([-d_end, d_start]).reshape(-1, 2)
    norm = np.linalg.norm(away, axis=1)
    ok = norm > 1e-9  # a zero-length lane has no direction to lay a crossing across
    lane = np.concatenate([ends, starts])[ok]
    point = np.concatenate([p_end, p_start]).reshape(-1, 2)[ok]
    label = np.concatenate([label[L + ends], label[2 * L + starts]])[ok]
    return lane, point, away[ok] / norm[ok, None], graph.width[lane], label


def junction_crossings(graph: LaneGraph, outer: shapely.Geometry, walk_region: shapely.Geometry,
                       min_arms: int = 3) -> tuple[shapely.Geometry, list[np.ndarray]]:
    """Crossing polygon and crossing walk lines ([n, 2] each) across the arms of junctions."""
    lane, point, away, width, junction = _lane_ends(graph)
    if len(lane) == 0:
        return shapely.MultiPolygon(), []
    across = np.stack([-away[:, 1], away[:, 0]], axis=1)
    centre = point + away * (CROSSING_WIDTH / 2)
    half_w = (width / 2 + CROSSING_OVERHANG)[:, None]
    h = CROSSING_WIDTH / 2
    corners = np.stack([centre - away * h - across * half_w, centre + away * h - across * half_w,
                        centre + away * h + across * half_w, centre - away * h + across * half_w], axis=1)
    rects = shapely.polygons(corners)
    i, j = shapely.STRtree(rects).query(rects, predicate="intersects")
    same = (junction[i] == junction[j]) & ((away[i] * away[j]).sum(axis=1) > 0.8)
    n_arm, arm = connected_components(coo_matrix((np.ones(same.sum()), (i[same], j[same])),
                                                 shape=(len(lane), len(lane))), directed=False)
    arms_per_junction = {jn: len(np.unique(arm[junction == jn])) for jn in np.unique(junction)}
    polys, lines = [], []
    for k in range(n_arm):
        members = np.flatnonzero(arm == k)
        if arms_per_junction[junction[members[0]]] < min_arms:
            continue
        piece = shapely.union_all(rects[members])
        polys.append(shapely.intersection(piece, outer))
        axis = away[members].mean(axis=0)
        axis /= np.linalg.norm(axis)
        normal = np.array([-axis[1], axis[0]])
        c = centre[members].mean(axis=0)
        ray = shapely.LineString([c - 1e3 * normal, c + 1e3 * normal])
        cut = shapely.intersection(shapely.intersection(ray, shapely.convex_hull(piece)), walk_region)
        segs = [g for g in shapely.get_parts(cut) if g.geom_type == "LineString" and g.length > 0]
        if segs:
            best = min(segs, key=lambda g: g.distance(shapely.Point(c)))
            lines.append(resample_polyline(shapely.get_coordinates(best), WALK_SPACING))
    return polygonal(shapely.union_all(polys)) if polys else shapely.MultiPolygon(), lines


def with_pedestrian_space(graph: LaneGraph, *, crossings: bool | None = None) -> LaneGraph:
    """A copy of `graph` with derived sidewalk, walk lines and junction crossings.

    Crossings are derived when `crossings` is True, or by default when the graph has no CROSSING
    lanes; otherwise the graph's crossing polygon is kept and its crossing lanes become walk lines.
    The sidewalk and walk lines are always rebuilt from `drivable`, so applying it twice is harmless.
    """
    sidewalk, walk, walk_region, outer = sidewalk_space(graph.drivable)
    crossing_lanes = np.flatnonzero(graph.kind == LaneKind.CROSSING)
    if crossings if crossings is not None else len(crossing_lanes) == 0:
        crossing, cross_lines = junction_crossings(graph, outer, walk_region)
    else:
        crossing = graph.crossing
        cross_lines = [resample_polyline(graph.lane_points(i), WALK_SPACING) for i in crossing_lanes]
    w_off, w_pts = pack_csr(walk + cross_lines)
    return dataclasses.replace(graph, sidewalk=sidewalk, crossing=crossing,
                               walk_line_offsets=w_off, walk_lines=w_pts)


def with_walk_lines(graph: LaneGraph, lines: list[np.ndarray]) -> LaneGraph:
    """A copy of `graph` with `lines` ([n, 2] each, e.g. a map's own crossings) after its walk lines."""
    if not lines:
        return graph
    old = [graph.walk_line(w) for w in range(len(graph.walk_line_offsets) - 1)]
    offsets, points = pack_csr(old + list(lines))
    return dataclasses.replace(graph, walk_line_offsets=offsets, walk_lines=points)


def network_walk_rings(sidewalk: shapely.Geometry) -> list[np.ndarray]:
    """Closed walk lines ([n, 2] each, ~1 m spacing) `WALK_INSET` m inside a sidewalk area; parts
    narrower than twice the inset have none."""
    inset = shapely.buffer(sidewalk, -WALK_INSET, quad_segs=_QUAD_SEGS)
    rings = shapely.get_rings(shapely.get_parts(polygonal(inset)))
    rings = rings[shapely.length(rings) >= MIN_WALK_RING]
    return [resample_polyline(shapely.get_coordinates(r), WALK_SPACING) for r in rings]


def with_network_sidewalks(graph: LaneGraph) -> LaneGraph:
    """A copy of `graph` (a network with sidewalk lanes) whose walk lines the simulator can walk:
    rings inside its own sidewalk area, plus its crossing lanes' centerlines; when it has no
    crossing lanes, junction crossings derived as for networks without sidewalks (module doc)."""
    walk = network_walk_rings(graph.sidewalk)
    crossing_lanes = np.flatnonzero(graph.kind == LaneKind.CROSSING)
    if len(crossing_lanes):
        crossing = graph.crossing
        cross_lines = [resample_polyline(graph.lane_points(i), WALK_SPACING) for i in crossing_lanes]
    else:
        _, _, walk_region, outer = sidewalk_space(graph.drivable)
        crossing, cross_lines = junction_crossings(graph, outer, walk_region)
    w_off, w_pts = pack_csr(walk + cross_lines)
    return dataclasses.replace(graph, crossing=crossing, walk_line_offsets=w_off, walk_lines=w_pts)
