"""Argoverse 2 local map archives (``log_map_archive_*.json``) as `LaneGraph`s.

The archive holds lane segments (boundaries, optional centerline, topology by integer id),
pedestrian crossings (two edges along the walking direction) and drivable areas. What this reader
does beyond copying, and why:

* Centerline: the archive's ``centerline`` when present (motion-forecasting maps); sensor-log maps
  have none, so both boundaries are resampled to the same number of points by arc length and
  averaged, as av2 itself does (`midpoint_line`).
* Width: the mean distance between the two boundaries resampled to equal point counts.
* Topology: a link is kept when either end states it (sensor maps list some successors whose own
  ``predecessors`` are empty), so successors and predecessors are exact inverses. Ids that are not
  in the archive (the archive is a crop of a city map) are dropped and counted.
* Neighbours: av2's ``left_neighbor_id`` often names the opposite-direction lane across the centre
  line; `LaneGraph` neighbours run the same way, so each stated neighbour is checked against the
  geometry (direction, side, lateral distance) and dropped when it disagrees.
* Crossings: the quad of the two edges; each also gets a walk line down its middle, extended to
  the derived sidewalk walk lines. Sidewalks are derived from the drivable area
  (`with_pedestrian_space`), since av2 maps have none.

Counts of everything dropped come back in `Av2MapStats` and in the graph's ``source`` string.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np
import shapely

from wm_bench.data.maps.csr import build_lane_graph, polygonal, polyline_midpoint, signed_lateral_offset
from wm_bench.data.maps.lane_graph import ALLOW_BICYCLE, ALLOW_BUS, ALLOW_VEHICLE, NO_LANE, LaneGraph
from wm_bench.data.maps.pedestrian import (WALK_OFFSET, WALK_SPACING, resample_polyline, with_pedestrian_space,
                                           with_walk_lines)
from wm_bench.data.types import LaneKind
from wm_bench.errors import MapError

# av2 resamples boundaries to 10 points for a derived centerline; we keep at least that many, and
# more when a boundary has more vertices (long curved lanes).
MIN_CENTERLINE_POINTS: Final[int] = 10
# A stated neighbour must run within 60 degrees of the lane's direction ...
NEIGHBOUR_MIN_COS: Final[float] = 0.5
# ... and lie on the stated side, no farther than half the two widths plus this slack (metres).
NEIGHBOUR_SLACK: Final[float] = 1.5

LANE_KINDS: Final[dict[str, LaneKind]] = {"VEHICLE": LaneKind.DRIVING, "BIKE": LaneKind.BIKE, "BUS": LaneKind.BUS}
_ALLOWED: Final[dict[LaneKind, int]] = {
    LaneKind.DRIVING: ALLOW_VEHICLE | ALLOW_BUS | ALLOW_BICYCLE,
    LaneKind.BIKE: ALLOW_BICYCLE,
    LaneKind.BUS: ALLOW_BUS,
}
_ARCHIVE_NAME = re.compile(r"log_map_archive_([0-9a-fA-F-]+)")


@dataclass(frozen=True)
class Av2MapStats:
    """What `read_av2_map` dropped or repaired.

    Attributes:
        lanes: lane segments read.
        derived_centerlines: lanes whose centerline was derived from the boundaries.
        dangling_links: successor/predecessor statements naming a lane not in the archive.
        one_way_links: links stated by only one of their two lanes (kept).
        dangling_neighbours: left/right ids not in the archive.
        opposite_neighbours: left/right neighbours running the other way (dropped).
        inconsistent_neighbours: same-direction neighbours on the wrong side or too far (dropped).
        crossings: pedestrian crossings read.
    """

    lanes: int
    derived_centerlines: int
    dangling_links: int
    one_way_links: int
    dangling_neighbours: int
    opposite_neighbours: int
    inconsistent_neighbours: int
    crossings: int


def av2_archive_map_id(json_path: str | Path) -> str:
    """``av2_<log or scenario id>`` from an archive file name (``log_map_archive_<id>[____<city>].json``)."""
    name = Path(json_path).name
    m = _ARCHIVE_NAME.match(name)
    return f"av2_{m.group(1) if m else name.removesuffix('.json')}"


def read_av2_map(json_path: str | Path, map_id: str | None = None) -> LaneGraph:
    """Read an av2 map archive; `map_id` defaults to `av2_archive_map_id` of the file name."""
    return read_av2_map_with_stats(json_path, map_id)[0]


def read_av2_map_with_stats(json_path: str | Path, map_id: str | None = None) -> tuple[LaneGraph, Av2MapStats]:
    """Read an av2 map archive and report what was dropped (see the module docstring).

    Raises:
        MapError: the file is missing, is not JSON, or a required field is missing or malformed
            (names the file and the field, e.g. ``lane_segments.<id>.left_lane_boundary``).
    """
    path = Path(json_path)
    map_id = map_id or av2_archive_map_id(path)
    data = _load_json(path)
    segments = _section(data, "lane_segments", path)
    lanes = sorted(segments.values(), key=lambda s: _lane_id(s, path))  # integer id order: deterministic
    ids = [_lane_id(s, path) for s in lanes]
    index = {lane_id: i for i, lane_id in enumerate(ids)}
    L = len(lanes)

    kinds, centerlines, widths, inter = [], [], [], []
    derived = 0
    for seg, lane_id in zip(lanes, ids):
        where = f"lane_segments.{lane_id}"
        lane_type = seg.get("lane_type")
        if lane_type not in LANE_KINDS:
            raise MapError(f"lane_type {lane_type!r}", file=path, field=f"{where}.lane_type",
                           expected=f"one of {sorted(LANE_KINDS)}")
        kinds.append(LANE_KINDS[lane_type])
        left = _polyline(seg, "left_lane_boundary", path, where)
        right = _polyline(seg, "right_lane_boundary", path, where)
        n = max(MIN_CENTERLINE_POINTS, len(left), len(right))
        left_n, right_n = resample_to(left, n), resample_to(right, n)
        widths.append(float(np.linalg.norm(left_n - right_n, axis=1).mean()))
        center = _polyline(seg, "centerline", path, where, required=False)
        if center is None or len(center) < 2:
            center = 0.5 * (left_n + right_n)
            derived += 1
        centerlines.append(center)
        inter.append(bool(seg.get("is_intersection", False)))
    width = np.asarray(widths)

    src, dst, dangling, one_way = _links(lanes, ids, index, path)
    left, right, nb_stats = _neighbours(lanes, ids, index, centerlines, width)
    areas = _section(data, "drivable_areas", path)
    drivable = polygonal(shapely.union_all(
        [_polygon(a, "area_boundary", path, f"drivable_areas.{k}") for k, a in areas.items()]))
    quads, cross_lines = _crossings(_section(data, "pedestrian_crossings", path), path)

    stats = Av2MapStats(lanes=L, derived_centerlines=derived, dangling_links=dangling, one_way_links=one_way,
                        crossings=len(quads), **nb_stats)
    source = (f"av2:{path.name} dangling_links={stats.dangling_links} "
              f"dangling_neighbours={stats.dangling_neighbours} opposite_neighbours={stats.opposite_neighbours} "
              f"inconsistent_neighbours={stats.inconsistent_neighbours}")
    graph = build_lane_graph(
        map_id=map_id,
        lane_ids=[str(i) for i in ids],
        kind=kinds,
        centerlines=centerlines,
        width=width,
        allowed=[_ALLOWED[k] for k in kinds],
        speed_limit=np.full(L, np.nan),  # av2 archives carry no speed limits
        is_intersection=inter,
        links=(src, dst),
        left=left,
        right=right,
        lefthand=False,  # every av2 city drives on the right
        drivable=drivable,
        crossing=polygonal(shapely.union_all(quads)) if quads else None,
        source=source,
    )
    # Keep av2's own crossings (no junction crossings derived); their walk lines are ours.
    graph = with_pedestrian_space(graph, crossings=False)
    graph = with_walk_lines(graph, cross_lines)
    graph.validate()
    return graph, stats


def resample_to(points: np.ndarray, n: int) -> np.ndarray:
    """[m, 2] polyline -> [n, 2] points at equal arc-length steps, ends kept (a point stays a point)."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0.0:
        return np.repeat(points[:1], n, axis=0)
    keep = np.concatenate([[True], seg > 0.0])  # np.interp needs increasing sample positions
    target = np.linspace(0.0, s[-1], n)
    return np.stack([np.interp(target, s[keep], points[keep, 0]), np.interp(target, s[keep], points[keep, 1])], axis=1)


def midpoint_line(left: np.ndarray, right: np.ndarray, n: int = MIN_CENTERLINE_POINTS) -> np.ndarray:
    """[n, 2] centerline: both boundaries ([m, 2], [k, 2]) resampled to n points and averaged."""
    return 0.5 * (resample_to(left, n) + resample_to(right, n))


def _load_json(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise MapError("map file not found", file=path, expected="an av2 log_map_archive_*.json")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise MapError(f"not valid JSON ({exc})", file=path, expected="an av2 map archive") from exc
    if not isinstance(data, dict):
        raise MapError("top level is not an object", file=path, expected="an av2 map archive")
    return data


def _section(data: dict[str, Any], name: str, path: Path) -> dict[str, Any]:
    section = data.get(name)
    if not isinstance(section, dict):
        raise MapError("missing or not an object", file=path, field=name, expected="an object keyed by id")
    return section


def _lane_id(seg: Any, path: Path) -> int:
    lane_id = seg.get("id") if isinstance(seg, dict) else None
    if not isinstance(lane_id, int):
        raise MapError(f"lane id {lane_id!r}", file=path, field="lane_segments.id", expected="an integer id")
    return lane_id


def _polyline(obj: dict[str, Any], key: str, path: Path, where: str, required: bool = True) -> np.ndarray | None:
    """[n, 2] float64 from a list of ``{x, y, z}`` (z dropped)."""
    pts = obj.get(key)
    if pts is None and not required:
        return None
    try:
        arr = np.array([(p["x"], p["y"]) for p in pts], dtype=np.float64).reshape(-1, 2)
    except (TypeError, KeyError, ValueError) as exc:
        raise MapError(f"malformed polyline ({exc!r})", file=path, field=f"{where}.{key}",
                       expected="a list of {x, y, z} points") from exc
    if len(arr) < 1 or not np.isfinite(arr).all():
        raise MapError(f"{len(arr)} points, or non-finite values", file=path, field=f"{where}.{key}",
                       expected="at least one finite point")
    return arr


def _polygon(obj: dict[str, Any], key: str, path: Path, where: str) -> shapely.Geometry:
    ring = _polyline(obj, key, path, where)
    if len(ring) < 3:
        raise MapError(f"{len(ring)} points", file=path, field=f"{where}.{key}", expected=">= 3 points")
    return shapely.make_valid(shapely.Polygon(ring))


def _links(lanes: list[dict], ids: list[int], index: dict[int, int],
           path: Path) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Successor pairs (src [E], dst [E]) from both ends' statements; counts of dangling and one-way ones."""
    stated_succ, stated_pred = set(), set()
    dangling = 0
    for i, (seg, lane_id) in enumerate(zip(lanes, ids)):
        for key, out in (("successors", stated_succ), ("predecessors", stated_pred)):
            others = seg.get(key) or []
            if not isinstance(others, list):
                raise MapError(f"{others!r}", file=path, field=f"lane_segments.{lane_id}.{key}",
                               expected="a list of ids")
            for other in others:
                j = index.get(other)
                if j is None:
                    dangling += 1
                elif key == "successors":
                    out.add((i, j))
                else:
                    out.add((j, i))
    pairs = sorted(stated_succ | stated_pred)
    src = np.array([p[0] for p in pairs], dtype=np.int64)
    dst = np.array([p[1] for p in pairs], dtype=np.int64)
    return src, dst, dangling, len(stated_succ ^ stated_pred)


def _neighbours(lanes: list[dict], ids: list[int], index: dict[int, int], centerlines: list[np.ndarray],
                width: np.ndarray) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    """Left/right [L] int32 from the stated ids, kept only where the geometry agrees."""
    L = len(lanes)
    out = {"left": np.full(L, NO_LANE, np.int32), "right": np.full(L, NO_LANE, np.int32)}
    counts = {"dangling_neighbours": 0, "opposite_neighbours": 0, "inconsistent_neighbours": 0}
    for i, seg in enumerate(lanes):
        for side in ("left", "right"):
            other = seg.get(f"{side}_neighbor_id")
            if other is None:
                continue
            j = index.get(other)
            if j is None or j == i:
                counts["dangling_neighbours"] += 1
                continue
            verdict = _neighbour_verdict(centerlines[i], centerlines[j], width[i], width[j], side)
            if verdict is None:
                out[side][i] = j
            else:
                counts[verdict] += 1
    return out["left"], out["right"], counts


def _neighbour_verdict(ci: np.ndarray, cj: np.ndarray, wi: float, wj: float, side: str) -> str | None:
    """None when lane j ([m, 2]) is a same-direction neighbour on `side` of lane i ([n, 2]), else why not."""
    mid = polyline_midpoint(cj)
    cos = float(_direction_near(ci, mid) @ _direction_near(cj, mid))
    if cos < NEIGHBOUR_MIN_COS:
        # Anti-parallel is av2's "neighbour across the centre line"; anything else is just wrong.
        return "opposite_neighbours" if cos < -NEIGHBOUR_MIN_COS else "inconsistent_neighbours"
    lateral = float(signed_lateral_offset(ci, mid[None])[0])
    signed = lateral if side == "left" else -lateral
    if not 0.0 < signed <= 0.5 * (wi + wj) + NEIGHBOUR_SLACK:
        return "inconsistent_neighbours"
    return None


def _direction_near(line: np.ndarray, p: np.ndarray) -> np.ndarray:
    """[2] unit direction of the segment of `line` [n, 2] nearest to point p [2]."""
    a, d = line[:-1], np.diff(line, axis=0)
    dd = np.maximum((d * d).sum(axis=1), 1e-18)
    t = np.clip(((p - a) * d).sum(axis=1) / dd, 0.0, 1.0)
    k = int(np.linalg.norm(a + t[:, None] * d - p, axis=1).argmin())
    return d[k] / np.sqrt(dd[k])


def _crossings(section: dict[str, Any], path: Path) -> tuple[list[shapely.Geometry], list[np.ndarray]]:
    """Crossing quads and their walk lines ([n, 2] each)."""
    quads, lines = [], []
    for key, c in section.items():
        where = f"pedestrian_crossings.{key}"
        e1 = _polyline(c, "edge1", path, where)
        e2 = _polyline(c, "edge2", path, where)
        if len(e1) != 2 or len(e2) != 2:
            raise MapError(f"edges of {len(e1)} and {len(e2)} points", file=path, field=where,
                           expected="two 2-point edges")
        if (e1[1] - e1[0]) @ (e2[1] - e2[0]) < 0:  # edges may be stored in opposite directions
            e2 = e2[::-1]
        quads.append(shapely.make_valid(shapely.Polygon([e1[0], e1[1], e2[1], e2[0]])))
        mid = 0.5 * (e1 + e2)
        axis = mid[1] - mid[0]
        length = float(np.linalg.norm(axis))
        if length > 0:
            u = axis / length  # reach the sidewalk walk lines, WALK_OFFSET outside the road
            ends = np.stack([mid[0] - WALK_OFFSET * u, mid[1] + WALK_OFFSET * u])
            lines.append(resample_polyline(ends, WALK_SPACING))
    return quads, lines
