"""The two core records of the schema: a `Scenario` (tracks on a map) and a `SimState`.

Every stage speaks these types: generated data, imported data and closed-loop episode logs are all
scenarios, so any tool that reads one reads all. Arrays are numpy; A = tracks, T = frames,
M = simulator agents.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wm_bench.data.types import Category
from wm_bench.errors import ValidationError

# Per-frame float64 track fields; NaN where a source lacks the field or the frame is invalid.
TRACK_FLOAT_FIELDS = ("x", "y", "heading", "vx", "vy", "length", "width")


@dataclass(frozen=True, eq=False)
class Scenario:
    """One scenario: A tracks over T frames on one map.

    Attributes:
        scenario_id: unique id within a store.
        map_id: id of the `LaneGraph` the positions live on (world frame of that map).
        frame_dt: seconds between frames.
        obs_len: number of observed (history) frames; frames ``obs_len..T-1`` are the future.
        timestamps_ns: [T] int64, absolute time of each frame in ns (source clock or sim time).
        track_ids: [A] str (object array), unique within the scenario.
        object_type: [A] int8, `ObjectType`.
        source_type: [A] str (object array), the source's own type string ("vehicle", "OTHERS").
        category: [A] int8, `Category`.
        x, y: [A, T] float64, metres in the map frame; NaN where not valid.
        heading: [A, T] float64, rad CCW from +x; NaN where unknown.
        vx, vy: [A, T] float64, m/s; NaN where unknown.
        length, width: [A, T] float64, metres; NaN where unknown.
        valid: [A, T] bool, the track has a state at that frame.
        observed: [A, T] bool, the track was in the ego's observed set at that frame.
        routes: [A] tuple of lane-id tuples: the lanes covering the track's logged future and 50 m
            beyond (empty where unknown).
        split: "train" | "val" | "test" (or any name a store uses).
        source: where it came from ("sim", "av2", "argoverse1_csv", ...).
        seed: seed of the generating episode (None for imported data).
        logging_policy: the ego's policy during collection (None when unknown).
        source_id: the id in the source dataset (file stem, av2 scenario id).
        crossing: [A, T, 4] float64 (x0, y0, x1, y1), the departure and landing points (on the two
            sidewalks) of the mid-block road crossing a pedestrian is on, from its decision to
            cross until it has passed the landing point; NaN at every other frame. None where the
            source has no such annotation (imported data). The off-road statistic counts a
            walker inside its crossing's corridor as on a crossing (`metrics.offroad`).
    """

    scenario_id: str
    map_id: str
    frame_dt: float
    obs_len: int
    timestamps_ns: np.ndarray
    track_ids: np.ndarray
    object_type: np.ndarray
    source_type: np.ndarray
    category: np.ndarray
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    length: np.ndarray
    width: np.ndarray
    valid: np.ndarray
    observed: np.ndarray
    routes: tuple[tuple[str, ...], ...]
    split: str = "train"
    source: str = "unknown"
    seed: int | None = None
    logging_policy: str | None = None
    source_id: str | None = None
    crossing: np.ndarray | None = None

    def __post_init__(self) -> None:
        validate_scenario(self)

    @property
    def num_tracks(self) -> int:
        return int(self.track_ids.shape[0])

    @property
    def num_frames(self) -> int:
        return int(self.timestamps_ns.shape[0])

    @property
    def fut_len(self) -> int:
        return self.num_frames - self.obs_len

    @property
    def ego_index(self) -> int | None:
        """Row of the ego track, or None when the scenario has no ego."""
        idx = np.flatnonzero(self.category == Category.EGO)
        return int(idx[0]) if idx.size else None

    @property
    def focal_index(self) -> int | None:
        """Row of the interested (focal) track, or None."""
        idx = np.flatnonzero(self.category == Category.FOCAL)
        return int(idx[0]) if idx.size else None

    def positions(self) -> np.ndarray:
        """[A, T, 2] float64 positions (NaN where invalid)."""
        return np.stack([self.x, self.y], axis=-1)

    def equals(self, other: "Scenario") -> bool:
        """Exact equality of every value (NaN equal to NaN)."""
        return scenario_diff(self, other) is None


def scenario_diff(a: Scenario, b: Scenario) -> str | None:
    """Name of the first field where two scenarios differ, or None when equal to the bit."""
    for name in Scenario.__dataclass_fields__:
        va, vb = getattr(a, name), getattr(b, name)
        if (va is None) != (vb is None):
            return name
        if isinstance(va, np.ndarray):
            if va.shape != vb.shape or va.dtype != vb.dtype:
                return name
            if va.dtype.kind == "f":
                if not np.array_equal(va, vb, equal_nan=True):
                    return name
            elif not np.array_equal(va, vb):
                return name
        elif va != vb:
            return name
    return None


def validate_scenario(s: Scenario) -> None:
    """Check shapes, dtypes and the required values of a scenario; raise `ValidationError`."""
    where = f"scenario {s.scenario_id!r}"
    T = s.timestamps_ns.shape[0] if s.timestamps_ns.ndim == 1 else -1
    A = s.track_ids.shape[0] if s.track_ids.ndim == 1 else -1
    if T < 1 or s.timestamps_ns.dtype != np.int64:
        raise ValidationError("timestamps must be a non-empty 1-D array", file=where,
                              field="timestamps_ns", expected="[T] int64")
    if A < 0:
        raise ValidationError("track_ids must be 1-D", file=where, field="track_ids", expected="[A] str")
    if not 0 <= s.obs_len <= T:
        raise ValidationError(f"obs_len {s.obs_len} out of range", file=where, field="obs_len",
                              expected=f"0..{T}")
    if not (s.frame_dt > 0 and np.isfinite(s.frame_dt)):
        raise ValidationError(f"frame_dt {s.frame_dt}", file=where, field="frame_dt", expected="> 0")
    for name, dtype in (("object_type", np.int8), ("category", np.int8)):
        arr = getattr(s, name)
        if arr.shape != (A,) or arr.dtype != dtype:
            raise ValidationError(f"shape {arr.shape} dtype {arr.dtype}", file=where, field=name,
                                  expected=f"[{A}] {np.dtype(dtype).name}")
    if s.source_type.shape != (A,):
        raise ValidationError(f"shape {s.source_type.shape}", file=where, field="source_type",
                              expected=f"[{A}] str")
    for name in TRACK_FLOAT_FIELDS:
        arr = getattr(s, name)
        if arr.shape != (A, T) or arr.dtype != np.float64:
            raise ValidationError(f"shape {arr.shape} dtype {arr.dtype}", file=where, field=name,
                                  expected=f"[{A}, {T}] float64")
    for name in ("valid", "observed"):
        arr = getattr(s, name)
        if arr.shape != (A, T) or arr.dtype != np.bool_:
            raise ValidationError(f"shape {arr.shape} dtype {arr.dtype}", file=where, field=name,
                                  expected=f"[{A}, {T}] bool")
    bad = s.valid & ~(np.isfinite(s.x) & np.isfinite(s.y))
    if bad.any():
        a, t = np.argwhere(bad)[0]
        raise ValidationError(f"non-finite position at a valid frame (track {s.track_ids[a]!r}, frame {t})",
                              file=where, field="x/y", expected="finite metres where valid")
    if (s.observed & ~s.valid).any():
        a, t = np.argwhere(s.observed & ~s.valid)[0]
        raise ValidationError(f"observed but not valid (track {s.track_ids[a]!r}, frame {t})",
                              file=where, field="observed", expected="observed implies valid")
    if s.crossing is not None:
        _validate_crossing(s.crossing, s.valid, s.track_ids, where)
    if len(s.routes) != A:
        raise ValidationError(f"{len(s.routes)} routes for {A} tracks", file=where, field="routes",
                              expected="one route (possibly empty) per track")
    if len(set(s.track_ids.tolist())) != A:
        raise ValidationError("duplicate track ids", file=where, field="track_ids", expected="unique ids")
    if int((s.category == Category.EGO).sum()) > 1:
        raise ValidationError("more than one ego track", file=where, field="category", expected="at most one EGO")


def _validate_crossing(crossing: np.ndarray, valid: np.ndarray, track_ids: np.ndarray, where: str) -> None:
    A, T = valid.shape
    if crossing.shape != (A, T, 4) or crossing.dtype != np.float64:
        raise ValidationError(f"shape {crossing.shape} dtype {crossing.dtype}", file=where, field="crossing",
                              expected=f"[{A}, {T}, 4] float64 or None")
    finite = np.isfinite(crossing)
    on = finite.all(-1)
    bad = (finite.any(-1) & ~on) | (on & ~valid)
    if bad.any():
        a, t = np.argwhere(bad)[0]
        raise ValidationError(f"partial or invalid-frame crossing (track {track_ids[a]!r}, frame {t})",
                              file=where, field="crossing",
                              expected="all four coordinates finite at a valid frame, or all NaN")


@dataclass(frozen=True, eq=False)
class SimState:
    """The complete simulator state at a scenario's last observed frame (generated data only).

    Holds every agent of the world, not only the ones the ego observed, so the closed loop can resume
    exactly where the scenario's history ends. M = agents in the world.

    Attributes:
        scenario_id: the scenario this state belongs to.
        frame: frame index of the scenario this is the state at (its ``obs_len - 1``).
        sim_time: simulated seconds since the episode started.
        agent_id: [M] int64 simulator ids (track ids of the scenario are their decimal strings).
        object_type: [M] int8 `ObjectType`.
        x, y, heading, vx, vy, length, width: [M] float64 kinematic state and extent.
        pref_speed: [M] float64 preferred speed, m/s.
        routes: [M] tuple of lane-id tuples, the agent's current route.
        route_progress: [M] float64 arc length travelled along the first route lane, metres.
        controller: [M, C] float64 controller state (speed/steer integrators, ...), C fixed per store.
        rng_state: JSON text of the simulator's `numpy.random.Generator` bit-generator state.
        extra: JSON text with anything else the simulator needs to resume (versioned by the simulator).
    """

    scenario_id: str
    frame: int
    sim_time: float
    agent_id: np.ndarray
    object_type: np.ndarray
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    length: np.ndarray
    width: np.ndarray
    pref_speed: np.ndarray
    routes: tuple[tuple[str, ...], ...]
    route_progress: np.ndarray
    controller: np.ndarray
    rng_state: str
    extra: str = "{}"

    FLOAT_FIELDS = ("x", "y", "heading", "vx", "vy", "length", "width", "pref_speed", "route_progress")

    def __post_init__(self) -> None:
        where = f"sim state of {self.scenario_id!r}"
        M = self.agent_id.shape[0]
        if self.agent_id.dtype != np.int64 or self.object_type.shape != (M,):
            raise ValidationError("agent_id / object_type shapes", file=where, field="agent_id",
                                  expected="[M] int64 and [M] int8")
        for name in self.FLOAT_FIELDS:
            arr = getattr(self, name)
            if arr.shape != (M,) or arr.dtype != np.float64:
                raise ValidationError(f"shape {arr.shape} dtype {arr.dtype}", file=where, field=name,
                                      expected=f"[{M}] float64")
        if self.controller.ndim != 2 or self.controller.shape[0] != M:
            raise ValidationError(f"shape {self.controller.shape}", file=where, field="controller",
                                  expected=f"[{M}, C] float64")
        if len(self.routes) != M:
            raise ValidationError(f"{len(self.routes)} routes", file=where, field="routes",
                                  expected=f"{M} routes")

    def equals(self, other: "SimState") -> bool:
        for name in SimState.__dataclass_fields__:
            va, vb = getattr(self, name), getattr(other, name)
            if isinstance(va, np.ndarray):
                if va.shape != vb.shape or va.dtype != vb.dtype or not np.array_equal(
                    va, vb, equal_nan=va.dtype.kind == "f"
                ):
                    return False
            elif va != vb:
                return False
        return True
