"""What the logging ego does, and how the other road users react to it, over a scenario store.

Every quantity is read from a `Scenario` over its valid frames (observed + future); T = frames,
A = tracks, O = other road users, K = events. Thresholds are fields of `EgoParams` (our choices,
not the release's: the release reports none of these figures).

Ego (the `Category.EGO` track; scenarios without one are counted and skipped):

* speed (m/s) and signed acceleration (m/s^2): `dataset_stats.track_speed` / `track_accel`.
* stops: a frame is *stopped* when speed < `stop_speed` (0.5 m/s). A *stop event* is a switch from
  moving to stopped with hysteresis: the ego is *moving* once a frame reaches `resume_speed`
  (1.0 m/s) and it *stops* at the next frame below `stop_speed`; a window that starts stopped does
  not count its first stop (it is not "after moving"), and speeds between the two thresholds
  keep the state (so noise around 0.5 m/s is not a train of stops). `stop_events`.
* lane changes: at each frame the ego's lane is the nearest driving lane whose direction agrees
  with its heading within `max_heading_diff` (45 deg) and whose centerline is at most
  ``width / 2 + lane_slack`` away (`maps.queries.nearest_lanes`); other frames have no lane. Over
  the runs of equal lanes, a run shorter than `min_lane_frames` that returns to the lane before it
  is a flicker and is merged away. A *lane change* is a switch between consecutive runs from lane
  a to lane b where b is a's left/right neighbour (`LaneGraph.left` / `right`), or the
  neighbour of a successor of a, or a successor of a's neighbour (a change made across an edge
  boundary between two frames). Successor transitions (following the road) and jumps between
  overlapping junction lanes are not lane changes. `ego_lanes`, `lane_change_events`.
* distance kept: the corridor is the band within `corridor_half_width` (2 m) of the ego's heading
  line, straight ahead (it does not follow the lane on a curve). For every other road user with a
  box (track extents, `collisions.DEFAULT_EXTENT` where missing) the nearest point of its box
  inside the band is found exactly (corners in the band and edge crossings of the band's sides);
  it is *ahead* when that point lies at or beyond the ego's front (``length / 2`` ahead of its
  centre), and its gap is that point's distance from the ego's front. A box whose part in the band
  starts beside the ego (a road user alongside, half in the band, or one overlapping the ego's
  front, which the collision figures count) is not ahead. The lead is the nearest one ahead within
  `max_range` (50 m). The time headway is gap / ego speed at frames with a lead where the ego
  moves (speed >= `stop_speed`). The same figures with vehicles only (`DRIVING_TYPES`: vehicle, bus, truck, motorcyclist) as leads are the
  car-following gap (``vehicle_gap``), since in the SUMMIT crowds the nearest road user ahead is
  often a pedestrian or cyclist passing close by. `corridor_gaps`, `time_headway`.

Others:

* exo-exo collisions: `metrics.collisions` pairs, as `exo_collisions` (and `dataset_stats`) count them;
  `exo_collision_agent_rate` = non-ego road users whose box overlaps another non-ego one at least
  once / non-ego road users. `ego_collision_scenario_rate`: scenarios where the ego's box
  overlaps any road user's box.
* reactions near the ego: for non-ego vehicles (vehicle, bus, truck, motorcyclist), cyclists and
  pedestrians, the centre distance to the ego at each frame where both are valid. Frames within
  `near` (10 m) are *near*, frames beyond `far` (30 m) are *far*. Per group: mean signed speed
  change (the acceleration, m/s^2), mean deceleration (max(-acceleration, 0): braking only, 0 at
  frames that speed up) and mean speed at near and at far frames, their difference near - far,
  and the share of the group's frames that are near. Agents that have just entered accelerate
  (in 81 GAMMA-ego windows on the four SUMMIT maps, far vehicles averaged +0.9 m/s^2 in their
  first 3 s in the window and +0.006 m/s^2 later), and most of them enter far from the ego, so the raw near - far
  difference mixes the entry transient into the ego's effect; the ``settled_`` figures are the same
  with each exo track's first `settle_frames` (10 = 3 s) valid frames left out.

Aggregation over a store, with bootstrap intervals: `wm_bench.metrics.ego_behaviour_summary`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wm_bench.data.maps.csr import csr_rows
from wm_bench.data.maps.lane_graph import NO_LANE, LaneGraph
from wm_bench.data.maps.queries import nearest_lanes
from wm_bench.data.scenario import Scenario
from wm_bench.data.types import DRIVING_TYPES, Category, LaneKind, ObjectType
from wm_bench.geometry import box_corners
from wm_bench.metrics.collisions import ROAD_USER_TYPES, collision_pairs, track_extents
from wm_bench.metrics.dataset_stats import track_accel, track_speed

# Groups of the other road users whose reactions are measured.
REACTION_GROUPS: dict[str, tuple[int, ...]] = {
    "vehicle": (ObjectType.VEHICLE, ObjectType.BUS, ObjectType.TRUCK, ObjectType.MOTORCYCLIST),
    "cyclist": (ObjectType.CYCLIST,),
    "pedestrian": (ObjectType.PEDESTRIAN,),
}
_GROUP_NAMES = tuple(REACTION_GROUPS)
# Reaction figures: every group and all groups together, raw ("") and without the entry transient.
_VARIANTS = ("", "settled_")
_REACTION_KEYS = tuple(f"{v}{g}" for v in _VARIANTS for g in ("all", *_GROUP_NAMES))
REACTION_COLUMNS = ("frames", "speed_frames", "speed_sum", "accel_frames", "accel_sum", "decel_sum")


@dataclass(frozen=True)
class EgoParams:
    """Thresholds of the ego-behaviour statistics (see the module doc for each rule)."""

    stop_speed: float = 0.5  # m/s: below it a frame is stopped
    resume_speed: float = 1.0  # m/s: at or above it the ego is moving again (stop-event hysteresis)
    max_heading_diff: float = np.pi / 4  # rad: lane direction vs ego heading
    lane_slack: float = 1.0  # m beyond half the lane width still on that lane
    min_lane_frames: int = 2  # shorter runs that return to the previous lane are flickers
    corridor_half_width: float = 2.0  # m either side of the ego's heading line
    max_range: float = 50.0  # m ahead of the ego's front
    near: float = 10.0  # m, centre distance to the ego
    far: float = 30.0  # m
    settle_frames: int = 10  # first frames of each exo track left out of the settled_ reaction figures


# --- per-frame quantities ---------------------------------------------------------------------


def stop_events(speed: np.ndarray, stop_speed: float = 0.5, resume_speed: float = 1.0) -> np.ndarray:
    """[...] int64 number of stop events in each row of `speed` [..., T] (m/s; NaN frames are
    skipped and keep the state): switches from moving (a frame >= `resume_speed`) to stopped (a frame
    < `stop_speed`). A row that starts stopped does not count that stop."""
    if resume_speed < stop_speed:
        raise ValueError(f"resume_speed {resume_speed} < stop_speed {stop_speed}")
    s = np.asarray(speed, dtype=np.float64)
    label = np.where(s < stop_speed, -1, np.where(s >= resume_speed, 1, 0)).astype(np.int8)  # NaN -> 0
    T = s.shape[-1]
    last = np.where(label != 0, np.arange(T), 0)
    np.maximum.accumulate(last, axis=-1, out=last)  # index of the latest decisive frame
    state = np.take_along_axis(label, last, axis=-1)  # -1 stopped, 1 moving, 0 not yet known
    return ((state[..., 1:] == -1) & (state[..., :-1] == 1)).sum(axis=-1).astype(np.int64)


def ego_lanes(graph: LaneGraph, xy: np.ndarray, heading: np.ndarray, max_heading_diff: float = np.pi / 4,
              lane_slack: float = 1.0) -> np.ndarray:
    """[T] int32 lane of the ego at each frame (`NO_LANE` where none): the nearest driving lane of
    `graph` agreeing with `heading` [T] (rad; NaN: no lane) within `max_heading_diff`, whose
    centerline is at most ``width / 2 + lane_slack`` metres from `xy` [T, 2]."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    heading = np.asarray(heading, dtype=np.float64).reshape(-1)
    lane = np.full(len(xy), NO_LANE, dtype=np.int32)
    ok = np.isfinite(xy).all(axis=1) & np.isfinite(heading)
    if not ok.any():
        return lane
    found, _, lat = nearest_lanes(graph, xy[ok], heading[ok], max_heading_diff, kinds=(LaneKind.DRIVING,))
    has = found != NO_LANE
    within = np.zeros(len(found), bool)
    within[has] = np.abs(lat[has]) <= graph.width[found[has]] / 2 + lane_slack
    lane[np.flatnonzero(ok)[within]] = found[within]
    return lane


def _lane_runs(lanes: np.ndarray, min_frames: int) -> tuple[np.ndarray, np.ndarray]:
    """Runs of equal lanes over the frames that have one, flickers merged: lane [R] int32 and first
    frame [R] int64 of each run."""
    f = np.flatnonzero(lanes != NO_LANE)
    if not f.size:
        return np.zeros(0, np.int32), np.zeros(0, np.int64)
    seq = lanes[f]
    starts = np.flatnonzero(np.concatenate([[True], seq[1:] != seq[:-1]]))
    length = np.diff(np.append(starts, seq.size))
    # A stack pass over the runs (a handful per window): a short run between two runs of the same
    # lane is a flicker; dropping it merges its neighbours.
    run_lane: list[int] = []
    run_len: list[int] = []
    run_start: list[int] = []
    for ln, n, st in zip(seq[starts].tolist(), length.tolist(), f[starts].tolist()):
        if len(run_lane) >= 2 and run_lane[-2] == ln and run_len[-1] < min_frames:
            run_lane.pop()
            run_start.pop()
            short = run_len.pop()
            run_len[-1] += short + n
            continue
        if run_lane and run_lane[-1] == ln:
            run_len[-1] += n
            continue
        run_lane.append(ln)
        run_len.append(n)
        run_start.append(st)
    return np.asarray(run_lane, np.int32), np.asarray(run_start, np.int64)


def neighbour_side(graph: LaneGraph, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """[K] int8: +1 when lane b [K] is on the left of lane a [K], -1 on the right, 0 otherwise.

    On the left means b is `left[a]`, or `left[s]` of a successor s of a, or a successor of
    `left[a]` (the same on the right)."""
    a = np.asarray(a, dtype=np.int64)
    b = np.asarray(b, dtype=np.int64)
    out = np.zeros(a.size, np.int8)
    if not a.size:
        return out
    owner, succ = csr_rows(graph.successor_offsets, graph.successors, a)
    for side, nb in ((1, graph.left), (-1, graph.right)):
        hit = nb[a] == b
        # a neighbour of one of a's successors
        hit |= np.bincount(owner, weights=nb[succ] == b[owner], minlength=a.size) > 0
        # a successor of a's neighbour
        has = nb[a] != NO_LANE
        rows = np.flatnonzero(has)
        o2, s2 = csr_rows(graph.successor_offsets, graph.successors, nb[a[rows]])
        hit[rows] |= np.bincount(o2, weights=s2 == b[rows][o2], minlength=rows.size) > 0
        out[(out == 0) & hit] = side
    return out


def lane_change_events(graph: LaneGraph, lanes: np.ndarray, min_frames: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """The ego's lane changes in a lane sequence `lanes` [T] (`ego_lanes`).

    Returns:
        frame [K] int64, the first frame on the new lane; side [K] int8, +1 to the left, -1 to the
        right (see the module doc for the rule).
    """
    run_lane, run_start = _lane_runs(np.asarray(lanes), min_frames)
    if run_lane.size < 2:
        return np.zeros(0, np.int64), np.zeros(0, np.int8)
    side = neighbour_side(graph, run_lane[:-1], run_lane[1:])
    keep = side != 0
    return run_start[1:][keep], side[keep]


def corridor_gaps(scenario: Scenario, half_width: float = 2.0, max_range: float = 50.0,
                  types: tuple[int, ...] = ROAD_USER_TYPES) -> tuple[np.ndarray, np.ndarray]:
    """Distance from the ego's front to the nearest road user ahead in its corridor.

    Returns:
        gap [T] float64 metres (NaN at frames without a lead or without the ego); lead [T] int64
        track row of the lead (-1 where none). See the module doc for the corridor and the gap.
    """
    return nearest_per_frame(*corridor_candidates(scenario, half_width, max_range, types), scenario.num_frames)


def nearest_per_frame(a: np.ndarray, t: np.ndarray, g: np.ndarray, T: int) -> tuple[np.ndarray, np.ndarray]:
    """(gap [T], lead [T]) from `corridor_candidates` (or a subset of them, in their order): each
    frame's first candidate, NaN / -1 at frames without one."""
    gap = np.full(T, np.nan)
    lead = np.full(T, -1, np.int64)
    first = np.concatenate([[True], t[1:] != t[:-1]]) if t.size else np.zeros(0, bool)
    gap[t[first]] = g[first]
    lead[t[first]] = a[first]
    return gap, lead


def corridor_candidates(scenario: Scenario, half_width: float = 2.0, max_range: float = 50.0,
                        types: tuple[int, ...] = ROAD_USER_TYPES) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Every (track row a, frame t, gap g) of a road user of `types` ahead in the ego's corridor
    within `max_range`, [C] each, sorted by frame, then gap, then row (so a frame's first is its
    lead, as `corridor_gaps` reports it)."""
    none = np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    e = scenario.ego_index
    if e is None:
        return none
    length, width = track_extents(scenario)
    heading = np.where(np.isfinite(scenario.heading), scenario.heading, np.arctan2(scenario.vy, scenario.vx))
    others = np.flatnonzero(np.isin(scenario.object_type, types) & (scenario.category != Category.EGO))
    ego_ok = scenario.valid[e] & np.isfinite(heading[e])
    a, t = np.nonzero(scenario.valid[others] & ego_ok[None, :])
    a = others[a]
    h_o = np.where(np.isfinite(heading[a, t]), heading[a, t], 0.0)  # unknown orientation: as collisions do
    box_ok = np.isfinite(length[a, t]) & np.isfinite(width[a, t])
    a, t, h_o = a[box_ok], t[box_ok], h_o[box_ok]
    if not a.size:
        return none
    corners = box_corners(np.stack([scenario.x[a, t], scenario.y[a, t]], -1), h_o, length[a, t], width[a, t])
    c, s = np.cos(heading[e, t]), np.sin(heading[e, t])
    rx = corners[..., 0] - scenario.x[e, t][:, None]
    ry = corners[..., 1] - scenario.y[e, t][:, None]
    lon = rx * c[:, None] + ry * s[:, None]  # [N, 4] ahead of the ego's centre
    lat = -rx * s[:, None] + ry * c[:, None]  # [N, 4] left of its heading line
    cand = [np.where(np.abs(lat) <= half_width, lon, np.inf)]
    lon1, lat1 = np.roll(lon, -1, axis=1), np.roll(lat, -1, axis=1)  # the other end of each edge
    for side in (-half_width, half_width):
        cross = (lat - side) * (lat1 - side) < 0
        frac = np.divide(side - lat, lat1 - lat, out=np.zeros_like(lat), where=cross)
        cand.append(np.where(cross, lon + frac * (lon1 - lon), np.inf))
    nearest = np.min(np.concatenate(cand, axis=1), axis=1)  # [N] inf: the box misses the band
    g = nearest - length[e, t] / 2
    ahead = (g >= 0) & (g <= max_range)  # inf (misses the band) fails the range
    a, t, g = a[ahead], t[ahead], g[ahead]
    order = np.lexsort((a, g, t))  # per frame nearest first, ties by row
    return a[order], t[order], g[order]


def time_headway(gap: np.ndarray, speed: np.ndarray, min_speed: float = 0.5) -> np.ndarray:
    """[T] seconds: gap [T] / speed [T] where both are finite and speed >= `min_speed`; NaN elsewhere."""
    gap, speed = np.asarray(gap, np.float64), np.asarray(speed, np.float64)
    ok = np.isfinite(gap) & np.isfinite(speed) & (speed >= min_speed)
    return np.divide(gap, speed, out=np.full(gap.shape, np.nan), where=ok)


def ego_distance(scenario: Scenario) -> np.ndarray:
    """[A, T] centre distance of every track to the ego (NaN where either is invalid, on the ego's
    row, and everywhere when there is no ego)."""
    e = scenario.ego_index
    d = np.full(scenario.valid.shape, np.nan)
    if e is None:
        return d
    both = scenario.valid & scenario.valid[e][None, :]
    d = np.where(both, np.hypot(scenario.x - scenario.x[e], scenario.y - scenario.y[e]), np.nan)
    d[e] = np.nan
    return d


# --- one scenario ----------------------------------------------------------------------------


@dataclass(frozen=True)
class EgoScenarioStats:
    """What one scenario contributes (ego arrays over the ego's valid frames, F of them).

    Attributes:
        map_id: the scenario's map.
        frame_dt: seconds per frame.
        speed, accel: [F] float64 ego speed (m/s) and acceleration (m/s^2; NaN where unknown).
        stopped: [F] bool, speed < stop_speed.
        stop_events: number of stop events.
        distance_m: ego path length (sum of the displacements between consecutive valid frames).
        lane_frames: frames with a lane (None: the map is not in the store).
        lane_changes_left, lane_changes_right: counts (None without the map).
        gap, headway: [F] float64 distance kept (m) and time headway (s); NaN without a lead.
        vehicle_gap, vehicle_headway: [F] the same with vehicles (`DRIVING_TYPES`) only as leads.
        exo_eligible, exo_hit: non-ego road users present / in an exo-exo collision.
        ego_collision: the ego's box overlaps another road user's box at some frame.
        reaction: [V, G, 2, 6] float64 sums per variant (raw, settled), `REACTION_GROUPS` group,
            near (0) and far (1): frames, frames with a known speed, speed sum, frames with a known
            acceleration, acceleration sum, deceleration sum (`REACTION_COLUMNS`).
        reaction_frames: [V, G] int64 group frames where the distance to the ego is known.
    """

    map_id: str
    frame_dt: float
    speed: np.ndarray
    accel: np.ndarray
    stopped: np.ndarray
    stop_events: int
    distance_m: float
    lane_frames: int | None
    lane_changes_left: int | None
    lane_changes_right: int | None
    gap: np.ndarray
    headway: np.ndarray
    vehicle_gap: np.ndarray
    vehicle_headway: np.ndarray
    exo_eligible: int
    exo_hit: int
    ego_collision: bool
    reaction: np.ndarray
    reaction_frames: np.ndarray

    @property
    def lane_changes(self) -> int | None:
        return None if self.lane_changes_left is None else self.lane_changes_left + self.lane_changes_right


def _reaction_sums(scenario: Scenario, speed: np.ndarray, accel: np.ndarray, near: float,
                   far: float, skip_first: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """[G, 2, 6] near/far sums and [G] frames with a known distance (see `EgoScenarioStats`),
    leaving out each track's first `skip_first` valid frames."""
    d = ego_distance(scenario)
    if skip_first:
        d = np.where(np.cumsum(scenario.valid, axis=1) > skip_first, d, np.nan)
    G = len(_GROUP_NAMES)
    group = np.full(scenario.num_tracks, -1, np.int64)
    for g, types in enumerate(REACTION_GROUPS.values()):
        group[np.isin(scenario.object_type, types) & (scenario.category != Category.EGO)] = g
    known = np.isfinite(d) & (group >= 0)[:, None]
    frames = np.bincount(np.broadcast_to(group[:, None], d.shape)[known], minlength=G).astype(np.int64)
    out = np.zeros((G, 2, len(REACTION_COLUMNS)))
    for k, mask in enumerate((known & (d <= near), known & (d > far))):
        a, t = np.nonzero(mask)
        ga = group[a]
        acc = accel[a, t]
        has_acc = np.isfinite(acc)
        sp = speed[a, t]
        has_sp = np.isfinite(sp)
        out[:, k, 0] = np.bincount(ga, minlength=G)
        out[:, k, 1] = np.bincount(ga[has_sp], minlength=G)
        out[:, k, 2] = np.bincount(ga[has_sp], weights=sp[has_sp], minlength=G)
        out[:, k, 3] = np.bincount(ga[has_acc], minlength=G)
        out[:, k, 4] = np.bincount(ga[has_acc], weights=acc[has_acc], minlength=G)
        out[:, k, 5] = np.bincount(ga[has_acc], weights=np.maximum(-acc[has_acc], 0.0), minlength=G)
    return out, frames


def ego_scenario_stats(scenario: Scenario, graph: LaneGraph | None, params: EgoParams = EgoParams()
                       ) -> EgoScenarioStats | None:
    """The ego-behaviour quantities of `scenario` (None when it has no ego); lane changes need its
    map `graph` (None: not counted)."""
    e = scenario.ego_index
    if e is None:
        return None
    p = params
    speed_all = track_speed(scenario)
    accel_all = track_accel(scenario, speed_all)
    f = np.flatnonzero(scenario.valid[e])
    speed = speed_all[e, f]
    stopped = speed < p.stop_speed
    xy = np.stack([scenario.x[e, f], scenario.y[e, f]], -1)
    distance = float(np.hypot(*np.diff(xy, axis=0).T).sum()) if f.size > 1 else 0.0
    lane_frames = left = right = None
    if graph is not None:
        heading = np.where(np.isfinite(scenario.heading[e, f]), scenario.heading[e, f],
                           np.arctan2(scenario.vy[e, f], scenario.vx[e, f]))
        lanes = ego_lanes(graph, xy, heading, p.max_heading_diff, p.lane_slack)
        _, side = lane_change_events(graph, lanes, p.min_lane_frames)
        lane_frames, left, right = int((lanes != NO_LANE).sum()), int((side > 0).sum()), int((side < 0).sum())
    # One corridor pass for both gaps: the vehicles are a subset of the road users.
    ca, ct, cg = corridor_candidates(scenario, p.corridor_half_width, p.max_range)
    gap = nearest_per_frame(ca, ct, cg, scenario.num_frames)[0][f]
    veh = np.isin(scenario.object_type[ca], DRIVING_TYPES)
    vgap = nearest_per_frame(ca[veh], ct[veh], cg[veh], scenario.num_frames)[0][f]
    eligible = (scenario.valid.any(axis=1) & np.isin(scenario.object_type, ROAD_USER_TYPES)
                & (scenario.category != Category.EGO))
    # One pass over the pairs with the ego in: the pairs without it are exactly `exo_collisions`'.
    ci, cj, _ = collision_pairs(scenario, include_ego=True)
    with_ego = (ci == e) | (cj == e)
    hit = np.zeros(scenario.num_tracks, bool)
    hit[ci[~with_ego]] = True
    hit[cj[~with_ego]] = True
    raw = _reaction_sums(scenario, speed_all, accel_all, p.near, p.far)
    settled = _reaction_sums(scenario, speed_all, accel_all, p.near, p.far, p.settle_frames)
    reaction, reaction_frames = np.stack([raw[0], settled[0]]), np.stack([raw[1], settled[1]])
    return EgoScenarioStats(
        map_id=scenario.map_id, frame_dt=float(scenario.frame_dt), speed=speed, accel=accel_all[e, f],
        stopped=stopped, stop_events=int(stop_events(speed, p.stop_speed, p.resume_speed)),
        distance_m=distance, lane_frames=lane_frames, lane_changes_left=left, lane_changes_right=right,
        gap=gap, headway=time_headway(gap, speed, p.stop_speed), vehicle_gap=vgap,
        vehicle_headway=time_headway(vgap, speed, p.stop_speed), exo_eligible=int(eligible.sum()),
        exo_hit=int(hit.sum()), ego_collision=bool(with_ego.any()),
        reaction=reaction, reaction_frames=reaction_frames)


# --- aggregation ------------------------------------------------------------------------------
