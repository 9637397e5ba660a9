"""A simulator world from a scenario's observed tracks, for imported data without a stored state.

An approximation, and the run's summary says so: each road user alive at the last observed frame
gets a path from the nearest lane that agrees with its heading (vehicles, cyclists) or the nearest
walk-line point (pedestrians) and keeps its observed position, heading and speed (the type's
default size when the data has none); the ego likewise. Agents that cannot be placed, and any
whose box overlaps the ego's (a parked car beside it, say), are left out. The crowd then lives and
respawns around the ego as usual. Track ids become the simulator's agent ids, so the scenario is
returned renamed (placed tracks: their new ids; the rest: negative ids no agent has).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from wm_bench.data.maps.lane_graph import NO_LANE, LaneGraph
from wm_bench.data.maps.queries import nearest_lanes
from wm_bench.data.scenario import Scenario, SimState
from wm_bench.data.types import LaneKind, ObjectType
from wm_bench.sim.scene import ego_overlaps, place_agent, place_ego
from wm_bench.sim.spawn import clear_slot
from wm_bench.sim.world import F_HEADING, F_SPEED, F_VX, F_VY, F_X, F_Y, I_ID

_KIND = {int(ObjectType.VEHICLE): "car", int(ObjectType.BUS): "car", int(ObjectType.TRUCK): "car",
         int(ObjectType.CYCLIST): "bicycle", int(ObjectType.MOTORCYCLIST): "bicycle",
         int(ObjectType.PEDESTRIAN): "pedestrian"}


def _walk_point(graph: LaneGraph, x: float, y: float, heading: float) -> tuple[int, int, int]:
    """(walk line, point index, direction +-1) of the walk-line point nearest (x, y)."""
    pts = graph.walk_lines
    q = int(np.argmin((pts[:, 0] - x) ** 2 + (pts[:, 1] - y) ** 2))
    w = int(np.searchsorted(graph.walk_line_offsets, q, side="right") - 1)
    i = q - int(graph.walk_line_offsets[w])
    line = graph.walk_line(w)
    j = min(i + 1, len(line) - 1)
    d = line[j] - line[max(j - 1, 0)]
    ahead = np.cos(heading) * d[0] + np.sin(heading) * d[1] if np.isfinite(heading) else 1.0
    return w, i, 1 if ahead >= 0 else -1


def _set_pose(sim: Any, agent_id: int, x: float, y: float, heading: float, speed: float) -> None:
    """Put an agent placed on its path back at its observed pose (its path still starts on the lane)."""
    w = sim.world
    a = int(np.flatnonzero((w.ii[I_ID] == agent_id) & (w.ii[0] != 0))[0])
    h = heading if np.isfinite(heading) else w.f[F_HEADING, a]
    w.f[F_X, a], w.f[F_Y, a], w.f[F_HEADING, a], w.f[F_SPEED, a] = x, y, h, speed
    w.f[F_VX, a], w.f[F_VY, a] = speed * np.cos(h), speed * np.sin(h)


def _drop_overlapping_ego(sim: Any) -> int:
    """Remove the agents whose boxes overlap the ego's; returns how many."""
    hit = ego_overlaps(sim.frame(), 0.0)
    for a in sim.frame_slots[hit]:
        clear_slot(sim.world, int(a))
    return int(hit.sum())


def state_from_tracks(scenario: Scenario, graph: LaneGraph, params: Any, simulator: Any, *, seed: int = 0,
                      ego_policy: str = "gamma") -> tuple[SimState, Scenario, dict[str, int]]:
    """(the world's state at the last observed frame, the scenario with simulator ids, placement counts)."""
    if scenario.ego_index is None:
        raise ValueError(f"scenario {scenario.scenario_id!r} has no ego track to drive")
    f = scenario.obs_len - 1
    sim = simulator.empty(graph, params, seed, ego_policy=ego_policy)
    alive = np.flatnonzero(scenario.valid[:, f])
    xy = np.stack([scenario.x[alive, f], scenario.y[alive, f]], -1)
    speed = np.hypot(scenario.vx[alive, f], scenario.vy[alive, f])
    speed = np.where(np.isfinite(speed), speed, 0.0)
    lane, s, _ = nearest_lanes(graph, xy, scenario.heading[alive, f], kinds=(LaneKind.DRIVING, LaneKind.BIKE))
    new_ids = np.array([-(i + 1) for i in range(scenario.num_tracks)], np.int64)
    e = int(np.flatnonzero(alive == scenario.ego_index)[0])
    if lane[e] == NO_LANE:
        raise ValueError(f"scenario {scenario.scenario_id!r}: no lane agrees with the ego's heading")
    try:
        new_ids[scenario.ego_index] = place_ego(sim, int(lane[e]), float(s[e]), float(speed[e]))
        _set_pose(sim, int(new_ids[scenario.ego_index]), *xy[e], float(scenario.heading[scenario.ego_index, f]),
                  float(speed[e]))
    except ValueError as exc:
        raise ValueError(f"scenario {scenario.scenario_id!r}: cannot place the ego: {exc}") from exc
    placed = skipped = 0
    for k, a in enumerate(alive):
        kind = _KIND.get(int(scenario.object_type[a]))
        if a == scenario.ego_index or kind is None:
            continue
        size = {}
        if np.isfinite(scenario.length[a, f]) and np.isfinite(scenario.width[a, f]):
            size = {"length": float(scenario.length[a, f]), "width": float(scenario.width[a, f])}
        try:
            if kind == "pedestrian":
                w, i, d = _walk_point(graph, float(xy[k, 0]), float(xy[k, 1]), float(scenario.heading[a, f]))
                new_ids[a] = place_agent(sim, kind, w, i, speed=float(speed[k]), direction=d)
            elif lane[k] != NO_LANE:
                new_ids[a] = place_agent(sim, kind, int(lane[k]), float(s[k]), speed=float(speed[k]), **size)
            else:
                skipped += 1
                continue
            _set_pose(sim, int(new_ids[a]), *xy[k], float(scenario.heading[a, f]), float(speed[k]))
            placed += 1
        except ValueError:  # no path from there, or the world is full
            skipped += 1
    overlap = _drop_overlapping_ego(sim)
    skipped += overlap
    placed -= overlap
    renamed = dataclasses.replace(scenario, track_ids=np.array([str(i) for i in new_ids], dtype=object))
    state = sim.snapshot(scenario.scenario_id, f)
    return state, renamed, {"placed": placed + 1, "skipped": skipped}
