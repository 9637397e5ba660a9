"""Read a SUMO road network (``.net.xml``) into a `LaneGraph` with sumolib.

Every lane of a normal or internal edge becomes a lane (internal lanes are junction lanes,
``is_intersection=True``); crossing-edge lanes become CROSSING lanes. Walking areas are not lanes:
their polygons join the sidewalk layer and the pedestrian links through them are collapsed
(sidewalk -> walkingarea -> crossing becomes sidewalk -> crossing). Successors follow connections
from-lane -> via internal lane -> ... -> to-lane, so turning geometry survives.

Pedestrian space, element by element: a network with sidewalk lanes keeps its own sidewalk
polygon (sidewalk lanes and walking areas) and its own crossings (crossing lanes); its walk lines
are rings traced inside that sidewalk area, and crossings are derived at its junctions only when
it has none (`pedestrian.with_network_sidewalks`). A network without sidewalk lanes (the SUMMIT
networks) gets everything derived from its road outline (`pedestrian.with_pedestrian_space`).

sumolib does not report handedness; it is the ``lefthand`` attribute of the root ``<net>`` element,
read here with a one-element ElementTree scan.
"""

from __future__ import annotations

import gzip
import xml.etree.ElementTree as ET
import xml.sax
from typing import IO
from pathlib import Path

import numpy as np
import shapely
import sumolib
from sumolib.net.lane import SUMO_ROAD_MOTOR_CLASSES

from wm_bench.data.maps.csr import (
    ROAD_KINDS,
    build_lane_graph,
    dedupe_points,
    fill_slivers,
    geometric_neighbours,
    lane_polygons,
    pack_csr,
    polygonal,
)
from wm_bench.data.maps.lane_graph import (
    ALLOW_BICYCLE,
    ALLOW_BUS,
    ALLOW_PEDESTRIAN,
    ALLOW_VEHICLE,
    LaneGraph,
)
from wm_bench.data.maps.pedestrian import (WALK_SPACING, resample_polyline, with_network_sidewalks,
                                           with_pedestrian_space)
from wm_bench.data.types import LaneKind
from wm_bench.errors import MapError

_PEDESTRIAN_CLASSES = {"pedestrian", "wheelchair"}
_BUS_CLASSES = {"bus", "coach"}
_XML_ERRORS = (xml.sax.SAXException, ET.ParseError, ValueError, KeyError, IndexError, AttributeError, TypeError)


def read_sumo_net(path: str | Path, map_id: str | None = None, *, derive_pedestrian: bool = True) -> LaneGraph:
    """Read a ``.net.xml`` file.

    Args:
        path: the network file.
        map_id: defaults to the file name without ``.net.xml``.
        derive_pedestrian: complete the pedestrian space the simulator walks on (module doc); False
            keeps the network's own elements only (walk lines: its sidewalk and crossing lanes).

    Raises:
        MapError: the file is missing or malformed (names the file, and the lane or line where known).
    """
    path = Path(path)
    map_id = map_id or path.name.removesuffix(".gz").removesuffix(".xml").removesuffix(".net")
    net = _load(path)
    lefthand = _read_lefthand(path)

    lane_ids: list[str] = []
    kinds, widths, allowed, speeds, inter, lines = [], [], [], [], [], []
    groups: list[list[int]] = []
    walk_areas: dict[str, np.ndarray] = {}
    sumo_lanes = []
    for edge in net.getEdges(withInternal=True):
        function = edge.getFunction()
        if function == "walkingarea":
            for lane in edge.getLanes():
                walk_areas[lane.getID()] = _shape(lane, path)
            continue
        if function not in ("", "internal", "crossing"):
            continue
        group = []
        for lane in edge.getLanes():
            group.append(len(lane_ids))
            lane_ids.append(lane.getID())
            sumo_lanes.append(lane)
            kinds.append(_lane_kind(lane, function))
            widths.append(lane.getWidth())
            allowed.append(_allowed_bits(lane))
            speeds.append(lane.getSpeed())
            inter.append(function == "internal")
            lines.append(dedupe_points(_shape(lane, path)))
        groups.append(group)
    kind = np.asarray(kinds, dtype=np.int8)
    width = np.asarray(widths, dtype=np.float64)

    # Neighbours only between lanes of the same class: a car never changes onto a sidewalk.
    road = np.isin(kind, ROAD_KINDS)
    groups = [[i for i in g if road[i]] for g in groups] + [[i for i in g if not road[i]] for g in groups]
    left, right = geometric_neighbours(lines, groups, len(lane_ids))

    offsets, points = pack_csr(lines)
    polys = lane_polygons(offsets, points, width)
    walk_polys = [p for p in (_polygon(s) for s in walk_areas.values()) if p is not None]
    junctions = [p for p in (_polygon(np.asarray(n.getShape())) for n in net.getNodes()) if p is not None]
    walk_union = shapely.union_all(walk_polys) if walk_polys else shapely.MultiPolygon()
    drivable = fill_slivers(
        shapely.union_all([*polys[road], shapely.difference(shapely.union_all(junctions), walk_union)])
    )
    side = kind == LaneKind.SIDEWALK
    cross = kind == LaneKind.CROSSING
    sidewalk = polygonal(shapely.difference(shapely.union_all([*polys[side], walk_union]), drivable))
    crossing = polygonal(shapely.union_all(polys[cross]))
    walk_lines = [resample_polyline(lines[i], WALK_SPACING) for i in np.flatnonzero(side | cross)]

    graph = build_lane_graph(
        map_id=map_id,
        lane_ids=lane_ids,
        kind=kind,
        centerlines=lines,
        width=width,
        allowed=allowed,
        speed_limit=speeds,
        is_intersection=inter,
        links=_links(net, lane_ids, sumo_lanes, walk_areas),
        left=left,
        right=right,
        lefthand=lefthand,
        drivable=drivable,
        sidewalk=sidewalk,
        crossing=crossing,
        walk_lines=walk_lines,
        source=f"sumo:{path.name}",
    )
    if derive_pedestrian:
        graph = with_network_sidewalks(graph) if side.any() else with_pedestrian_space(graph)
    graph.validate()
    return graph


def _load(path: Path) -> sumolib.net.Net:
    if not path.is_file():
        raise MapError("road network file not found", file=path, expected="a SUMO .net.xml file")
    try:
        return sumolib.net.readNet(str(path), withInternal=True, withPedestrianConnections=True)
    except xml.sax.SAXParseException as exc:
        raise MapError(f"malformed XML: {exc.getMessage()}", file=path, row=exc.getLineNumber(),
                       expected="a well-formed SUMO .net.xml") from exc
    except _XML_ERRORS as exc:
        where = _find_bad_shape(path)
        if where is not None:
            raise MapError(f"bad shape of {where[0]} {where[1]!r}: {exc}", file=path, field="shape",
                           expected="space-separated 'x,y[,z]' numbers") from exc
        raise MapError(f"cannot read SUMO network: {type(exc).__name__}: {exc}", file=path,
                       expected="a valid SUMO .net.xml") from exc


def _open(path: Path) -> IO[bytes]:
    return gzip.open(path) if path.suffix == ".gz" else open(path, "rb")  # noqa: SIM115


def _read_lefthand(path: Path) -> bool:
    """The root element's ``lefthand`` attribute (absent means right-hand traffic)."""
    try:
        with _open(path) as source:
            for _, elem in ET.iterparse(source, events=("start",)):
                return elem.get("lefthand", "false").lower() == "true"
    except (ET.ParseError, OSError) as exc:
        raise MapError(f"malformed XML: {exc}", file=path, expected="a well-formed SUMO .net.xml") from exc
    return False


def _find_bad_shape(path: Path) -> tuple[str, str] | None:
    """(tag, id) of the first element whose ``shape`` does not parse; only used to explain an error."""
    try:
        with _open(path) as source:
            for _, elem in ET.iterparse(source, events=("start",)):
                shape = elem.get("shape")
                if shape is not None and not _shape_parses(shape):
                    return elem.tag, elem.get("id", "?")
    except (ET.ParseError, OSError):
        return None
    return None


def _shape_parses(shape: str) -> bool:
    try:
        return all(len([float(v) for v in point.split(",")]) in (2, 3) for point in shape.split())
    except ValueError:
        return False


def _shape(lane: sumolib.net.lane.Lane, path: Path) -> np.ndarray:
    """[n, 2] float64 lane shape; MapError when it has fewer than 2 points or is not finite."""
    shape = np.asarray(lane.getShape(), dtype=np.float64).reshape(-1, 2)
    if len(shape) < 2:
        raise MapError(f"lane {lane.getID()!r} has {len(shape)} shape points", file=path, field="shape",
                       expected=">= 2 points")
    if not np.isfinite(shape).all():
        raise MapError(f"lane {lane.getID()!r} has a non-finite shape point", file=path, field="shape",
                       expected="finite coordinates")
    return shape


def _polygon(ring: np.ndarray) -> shapely.Geometry | None:
    """A valid polygon from a SUMO outline (junction or walking-area shape), None when degenerate."""
    if len(ring) < 3:
        return None
    poly = polygonal(shapely.make_valid(shapely.Polygon(ring[:, :2])))
    return None if poly.area < 1e-6 else poly


def _lane_kind(lane: sumolib.net.lane.Lane, function: str) -> LaneKind:
    if function == "crossing":
        return LaneKind.CROSSING
    allowed = lane.getPermissions()
    if "pedestrian" in allowed and allowed <= _PEDESTRIAN_CLASSES:
        return LaneKind.SIDEWALK
    motor = allowed & SUMO_ROAD_MOTOR_CLASSES
    if "bicycle" in allowed and not motor:
        return LaneKind.BIKE
    if motor and motor <= _BUS_CLASSES:
        return LaneKind.BUS
    return LaneKind.DRIVING


def _allowed_bits(lane: sumolib.net.lane.Lane) -> int:
    return (
        ALLOW_VEHICLE * lane.allows("passenger")
        | ALLOW_BICYCLE * lane.allows("bicycle")
        | ALLOW_PEDESTRIAN * lane.allows("pedestrian")
        | ALLOW_BUS * lane.allows("bus")
    )


def _links(net: sumolib.net.Net, lane_ids: list[str], lanes: list, walk_areas: dict) -> tuple[np.ndarray, np.ndarray]:
    """Successor pairs (src [E], dst [E]) as lane indices, walking areas collapsed."""
    pairs: list[tuple[str, str]] = []
    for lane in [*lanes, *(net.getLane(w) for w in walk_areas)]:
        for conn in lane.getOutgoing():
            via = conn.getViaLaneID()
            to = conn.getToLane().getID()
            if via:
                pairs.append((lane.getID(), via))
                # The via lane normally has connections of its own (possibly to a second internal
                # lane); only when the file lacks them does the via lane lead straight to `to`.
                if not net.getLane(via).getOutgoing():
                    pairs.append((via, to))
            else:
                pairs.append((lane.getID(), to))
    into = {w: [a for a, b in pairs if b == w] for w in walk_areas}
    out_of = {w: [b for a, b in pairs if a == w] for w in walk_areas}
    pairs = [(a, b) for a, b in pairs if a not in walk_areas and b not in walk_areas]
    pairs += [(a, b) for w in walk_areas for a in into[w] for b in out_of[w]
              if a != b and a not in walk_areas and b not in walk_areas]
    index = {lid: i for i, lid in enumerate(lane_ids)}
    pairs = [(index[a], index[b]) for a, b in pairs if a in index and b in index]
    arr = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
    return arr[:, 0], arr[:, 1]
