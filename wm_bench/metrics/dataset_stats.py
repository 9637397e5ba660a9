"""Dataset statistics over a scenario store: counts, speed/acceleration, collisions, off-road.

Tracks are grouped by role and type: the ego is its own group ("ego"), every other track by its
`ObjectType` ("vehicle", "pedestrian", ...). Per group and per map (and over all maps):

* agents per scenario: tracks valid at least once; mean, median, p95 over scenarios (zeros count).
* speed (m/s): |(vx, vy)| where the source has velocities, else finite differences of positions
  (central where both neighbour frames are valid, one-sided at gaps and ends) over `frame_dt`.
* acceleration (m/s^2): finite differences of that speed (signed, along the motion).
  Both are histogrammed with fixed fine bins (0.01 units) so that the store streams in constant
  memory; p50/p95 come from those bins (exact to 0.01), the mean from exact sums, and the report
  gets coarse bins (0.5 m/s, 0.25 m/s^2) plus under/overflow counts.
* exo-exo collisions: `exo_collision_agent_rate` = fraction of the group's non-ego road users
  whose actual box overlaps another non-ego road user's box at least once in the window
  (`metrics.collisions`); not defined for the ego.
* off-road (`metrics.offroad`, margin 0.5 m): `offroad_frame_rate` = off-road valid agent-frames /
  valid agent-frames, `offroad_agent_rate` = agents off-road at least once / agents. Each splits
  into `..._other_area_...` (pedestrian on the road; driver on the walkway) and `..._nowhere_...`
  (outside both). A pedestrian inside the corridor of the mid-block crossing it is on
  (`Scenario.crossing`, 4 m wide) is on a crossing, not off-road; `midblock_frame_rate` /
  `midblock_agent_rate` count those frames and walkers (the jaywalking the release's crossings
  produce), and `crossing_annotated_scenarios` says how many scenarios carry the annotation
  (imported data does not: there every pedestrian on the road is off-road). Not defined for
  static/unknown objects, nor for scenarios whose map is not in the store (listed in
  `maps_missing`).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from wm_bench.data.maps.lane_graph import LaneGraph
from wm_bench.data.scenario import Scenario
from wm_bench.data.types import Category, ObjectType
from wm_bench.metrics.collisions import DEFAULT_EXTENT, ROAD_USER_TYPES, exo_collisions
from wm_bench.metrics.offroad import DEFAULT_MARGIN, DRIVER_TYPES, Place, place_codes

GROUPS: tuple[str, ...] = ("ego",) + tuple(t.name.lower() for t in ObjectType)
EGO_GROUP = 0
# Fine bins: [lo, hi) at `res`; coarse report bins are `coarse` fine bins wide.
HIST_SPEC = {
    "speed_mps": {"lo": 0.0, "hi": 60.0, "res": 0.01, "coarse": 50},
    "accel_mps2": {"lo": -30.0, "hi": 30.0, "res": 0.01, "coarse": 25},
}


def _nbins(spec: dict) -> int:
    return int(round((spec["hi"] - spec["lo"]) / spec["res"]))


def coarse_edges(quantity: str) -> np.ndarray:
    """[B+1] float64 edges of the report histogram of `quantity` ("speed_mps" or "accel_mps2")."""
    spec = HIST_SPEC[quantity]
    n = _nbins(spec) // spec["coarse"]
    return spec["lo"] + np.arange(n + 1) * spec["res"] * spec["coarse"]


def finite_difference(values: np.ndarray, ok: np.ndarray, dt: float) -> np.ndarray:
    """[A, T] time derivative of `values` [A, T] using only frames where `ok` [A, T] bool:
    central where t-1 and t+1 are ok, one-sided where only one is, NaN elsewhere (and at frames
    that are not ok themselves)."""
    v = np.where(ok, values, np.nan)
    prev = np.full_like(v, np.nan)
    nxt = np.full_like(v, np.nan)
    prev[:, 1:], nxt[:, :-1] = v[:, :-1], v[:, 1:]
    central = (nxt - prev) / (2 * dt)
    forward = (nxt - v) / dt
    backward = (v - prev) / dt
    out = np.where(np.isfinite(central), central, np.where(np.isfinite(forward), forward, backward))
    return np.where(ok, out, np.nan)


def track_speed(scenario: Scenario) -> np.ndarray:
    """[A, T] speed in m/s at valid frames (NaN elsewhere): from vx, vy where both are finite, else
    from finite differences of the positions."""
    dt = scenario.frame_dt
    fd = np.hypot(finite_difference(scenario.x, scenario.valid, dt),
                  finite_difference(scenario.y, scenario.valid, dt))
    given = np.hypot(scenario.vx, scenario.vy)
    speed = np.where(np.isfinite(given), given, fd)
    return np.where(scenario.valid, speed, np.nan)


def track_accel(scenario: Scenario, speed: np.ndarray | None = None) -> np.ndarray:
    """[A, T] signed acceleration in m/s^2 (finite differences of `track_speed`)."""
    speed = track_speed(scenario) if speed is None else speed
    return finite_difference(speed, np.isfinite(speed), scenario.frame_dt)


@dataclass(frozen=True)
class TrackStats:
    """Per-track quantities of one scenario that the dataset statistics aggregate.

    Attributes:
        group: [A] int64 index into `GROUPS`.
        present: [A] bool, valid at least once.
        valid: [A, T] bool.
        speed, accel: [A, T] float64 (NaN where unknown).
        collision_eligible: [A] bool, a non-ego road user that is present.
        exo_collision: [A] bool.
        place: [A, T] int8 `Place` at valid frames (`Place.NO_RULE` elsewhere), or None (no map).
        crossing_annotated: the scenario carries `crossing` (mid-block crossings are known).
    """

    group: np.ndarray
    present: np.ndarray
    valid: np.ndarray
    speed: np.ndarray
    accel: np.ndarray
    collision_eligible: np.ndarray
    exo_collision: np.ndarray
    place: np.ndarray | None
    crossing_annotated: bool = False


def track_stats(scenario: Scenario, graph: LaneGraph | None, margin: float = DEFAULT_MARGIN) -> TrackStats:
    """The per-track quantities of `scenario`; off-road needs its map `graph` (None: skipped)."""
    group = scenario.object_type.astype(np.int64) + 1
    group[scenario.category == Category.EGO] = EGO_GROUP
    present = scenario.valid.any(axis=1)
    speed = track_speed(scenario)
    eligible = present & np.isin(scenario.object_type, ROAD_USER_TYPES) & (group != EGO_GROUP)
    place = None
    if graph is not None:
        a, t = np.nonzero(scenario.valid)
        place = np.full(scenario.valid.shape, Place.NO_RULE, np.int8)
        xy = np.stack([scenario.x[a, t], scenario.y[a, t]], -1)
        crossing = None if scenario.crossing is None else scenario.crossing[a, t]
        place[a, t] = place_codes(graph, scenario.object_type[a], xy, margin, crossing)
    return TrackStats(group=group, present=present, valid=scenario.valid, speed=speed,
                      accel=track_accel(scenario, speed), collision_eligible=eligible,
                      exo_collision=exo_collisions(scenario), place=place,
                      crossing_annotated=scenario.crossing is not None)


def _bin_index(values: np.ndarray, spec: dict) -> np.ndarray:
    """Fine bin of each value: 0 = underflow, 1..n = bins, n+1 = overflow."""
    n = _nbins(spec)
    k = np.floor((values - spec["lo"]) / spec["res"]).astype(np.int64)
    return np.clip(k, -1, n) + 1


def _hist_summary(counts: np.ndarray, total: float, spec: dict) -> dict:
    """Summary of one fine histogram (with under/overflow cells at both ends)."""
    n = int(counts.sum())
    out = {"count": n, "mean": None, "p50": None, "p95": None,
           "underflow": int(counts[0]), "overflow": int(counts[-1])}
    if n:
        cum = np.cumsum(counts)
        out["mean"] = float(total / n)
        for name, q in (("p50", 0.5), ("p95", 0.95)):
            k = int(np.searchsorted(cum, q * n))  # first cell reaching the rank (counts[k] > 0)
            if k == 0 or k == counts.size - 1:  # in the under/overflow: the range's end is all we know
                out[name] = float(spec["lo"] if k == 0 else spec["hi"])
                continue
            frac = (q * n - cum[k - 1]) / counts[k]  # linear inside the bin
            out[name] = float(spec["lo"] + (k - 1 + frac) * spec["res"])
    out["counts"] = counts[1:-1].reshape(-1, spec["coarse"]).sum(axis=1).astype(int).tolist()
    return out


def _rate(num: int, den: int) -> float | None:
    return float(num / den) if den else None


@dataclass
class _Acc:
    """Running sums of one scope (all maps, or one map) over [G] groups."""

    num_scenarios: int = 0
    scenarios_with_collision: int = 0
    agents: np.ndarray = field(default_factory=lambda: np.zeros(len(GROUPS), np.int64))
    per_scenario: list[dict[int, int]] = field(default_factory=lambda: [{} for _ in GROUPS])
    hist: dict[str, np.ndarray] = field(default_factory=lambda: {
        q: np.zeros((len(GROUPS), _nbins(s) + 2), np.int64) for q, s in HIST_SPEC.items()})
    sums: dict[str, np.ndarray] = field(default_factory=lambda: {q: np.zeros(len(GROUPS)) for q in HIST_SPEC})
    coll: np.ndarray = field(default_factory=lambda: np.zeros((len(GROUPS), 2), np.int64))  # eligible, hit
    # off-road: frames, off, other, nowhere, midblock; agents, ever off, ever other, ever nowhere,
    # ever midblock
    off: np.ndarray = field(default_factory=lambda: np.zeros((len(GROUPS), 10), np.int64))
    crossing_annotated: int = 0

    def add(self, ts: TrackStats) -> None:
        G = len(GROUPS)
        self.num_scenarios += 1
        self.crossing_annotated += ts.crossing_annotated
        counts = np.bincount(ts.group[ts.present], minlength=G)
        self.agents += counts
        for g in np.flatnonzero(counts):
            self.per_scenario[g][int(counts[g])] = self.per_scenario[g].get(int(counts[g]), 0) + 1
        for q, values in (("speed_mps", ts.speed), ("accel_mps2", ts.accel)):
            a, t = np.nonzero(np.isfinite(values))
            v = values[a, t]
            nb = self.hist[q].shape[1]
            cell = ts.group[a] * nb + _bin_index(v, HIST_SPEC[q])
            self.hist[q] += np.bincount(cell, minlength=G * nb).reshape(G, nb)
            self.sums[q] += np.bincount(ts.group[a], weights=v, minlength=G)
        self.coll[:, 0] += np.bincount(ts.group[ts.collision_eligible], minlength=G)
        self.coll[:, 1] += np.bincount(ts.group[ts.exo_collision], minlength=G)
        self.scenarios_with_collision += bool(ts.exo_collision.any())
        if ts.place is not None:
            ruled = ts.valid & (ts.place != Place.NO_RULE)
            other = ts.place == Place.OTHER
            nowhere = ts.place == Place.NOWHERE
            off = other | nowhere  # `offroad.offroad_mask`'s rule: MIDBLOCK is on a crossing
            midblock = ts.place == Place.MIDBLOCK
            agent_ruled = ruled.any(axis=1)
            cols = (ruled.sum(1), off.sum(1), other.sum(1), nowhere.sum(1), midblock.sum(1),
                    agent_ruled, off.any(1), other.any(1), nowhere.any(1), midblock.any(1))
            for c, per_track in enumerate(cols):
                self.off[:, c] += np.bincount(ts.group, weights=per_track, minlength=G).astype(np.int64)

    def summary(self) -> dict:
        types = {}
        for g, name in enumerate(GROUPS):
            if not self.agents[g]:
                continue
            dist = self.per_scenario[g]
            zeros = self.num_scenarios - sum(dist.values())
            values = np.repeat(np.array([0, *dist.keys()]), [zeros, *dist.values()])
            entry: dict = {
                "agents": int(self.agents[g]),
                "agents_per_scenario": {"mean": float(values.mean()), "median": float(np.median(values)),
                                        "p95": float(np.percentile(values, 95))},
            }
            for q, spec in HIST_SPEC.items():
                entry[q] = _hist_summary(self.hist[q][g], float(self.sums[q][g]), spec)
            eligible, hit = (int(v) for v in self.coll[g])
            entry["exo_collision_agents"] = hit if g != EGO_GROUP else None
            entry["exo_collision_agent_rate"] = _rate(hit, eligible) if g != EGO_GROUP else None
            entry["offroad"] = self._offroad(g)
            types[name] = entry
        return {"num_scenarios": self.num_scenarios, "crossing_annotated_scenarios": self.crossing_annotated,
                "scenario_exo_collision_rate": _rate(self.scenarios_with_collision, self.num_scenarios),
                "types": types}

    def _offroad(self, g: int) -> dict | None:
        frames, off, other, nowhere, midblock, agents, a_off, a_other, a_nowhere, a_midblock = (
            int(v) for v in self.off[g])
        if not frames:
            return None
        driver = g == EGO_GROUP or ObjectType(g - 1) in DRIVER_TYPES
        return {
            "agent_frames": frames, "agents": agents, "other_area": "walkway" if driver else "road",
            "offroad_frame_rate": _rate(off, frames), "offroad_agent_rate": _rate(a_off, agents),
            "offroad_other_area_frame_rate": _rate(other, frames),
            "offroad_nowhere_frame_rate": _rate(nowhere, frames),
            "offroad_other_area_agent_rate": _rate(a_other, agents),
            "offroad_nowhere_agent_rate": _rate(a_nowhere, agents),
            "midblock_frame_rate": None if driver else _rate(midblock, frames),
            "midblock_agent_rate": None if driver else _rate(a_midblock, agents),
        }


DEFINITIONS = {
    "agents_per_scenario": "tracks valid at least once in the window, per scenario (zeros count)",
    "speed_mps": "|(vx, vy)| where given, else finite differences of positions / frame_dt; valid frames",
    "accel_mps2": "finite differences of that speed / frame_dt (signed)",
    "exo_collision_agent_rate": "non-ego road users whose box overlaps another non-ego road user's box at "
                                "least once in the window (both valid) / non-ego road users",
    "scenario_exo_collision_rate": "scenarios with at least one exo-exo overlap / scenarios",
    "offroad_frame_rate": "valid agent-frames more than margin outside the own area (drivers: drivable; "
                          "pedestrians: sidewalk + marked crossings + the 4 m corridor of the mid-block "
                          "crossing they are on) / valid agent-frames",
    "offroad_agent_rate": "agents off-road at least once / agents",
    "offroad_other_area_*": "off-road but within margin of the other kind's area (pedestrian on the road "
                            "outside its crossing; driver on the walkway)",
    "midblock_*": "pedestrian frames (walkers) off sidewalk and marked crossings but inside the corridor of "
                  "their mid-block crossing: jaywalking as the release does it, not off-road",
    "offroad_nowhere_*": "off-road and outside both areas (+ margin)",
    "p50/p95": "from 0.01-wide fine bins, linear inside a bin; mean from exact sums",
}


def _scenarios(store, ids: list[str], progress: bool | None) -> Iterable[Scenario]:
    try:
        from tqdm import tqdm
    except ImportError:  # the progress bar is a nicety
        return (store.load(sid) for sid in ids)
    return (store.load(sid) for sid in tqdm(ids, desc="dataset stats", unit="scenario",
                                             disable=(None if progress is None else not progress)))


def dataset_stats(store, split: str | None = None, margin: float = DEFAULT_MARGIN,
                  progress: bool | None = None) -> dict:
    """Statistics of the scenarios of `store` (a `ScenarioStore`; all splits when `split` is None),
    as a JSON-able dict (undefined rates are None). Streams the store one scenario at a time;
    `progress` None shows a bar only on a terminal. See the module doc for every definition."""
    ids = store.scenario_ids(split)
    have_maps = set(store.map_ids())
    overall, per_map = _Acc(), {}
    per_split: dict[str, int] = {}
    missing: set[str] = set()
    for sc in _scenarios(store, ids, progress):
        graph = store.map(sc.map_id) if sc.map_id in have_maps else None
        if graph is None:
            missing.add(sc.map_id)
        ts = track_stats(sc, graph, margin)
        overall.add(ts)
        per_map.setdefault(sc.map_id, _Acc()).add(ts)
        per_split[sc.split] = per_split.get(sc.split, 0) + 1
    return {
        "store": str(getattr(store, "root", "")), "split": split, "num_scenarios": len(ids),
        "margin_m": float(margin),
        "scenarios_per_map": {m: acc.num_scenarios for m, acc in sorted(per_map.items())},
        "scenarios_per_split": dict(sorted(per_split.items())),
        "maps_missing": sorted(missing),
        "default_extent_m": {ObjectType(t).name.lower(): list(v) for t, v in DEFAULT_EXTENT.items()},
        "histograms": {q: {"bin_edges": coarse_edges(q).round(6).tolist(), "fine_resolution": s["res"]}
                       for q, s in HIST_SPEC.items()},
        "definitions": DEFINITIONS,
        "overall": overall.summary(),
        "per_map": {m: acc.summary() for m, acc in sorted(per_map.items())},
    }
