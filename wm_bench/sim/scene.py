"""Scripted scenes: agents put by hand into an empty simulator (tests, hand-made closed-loop cases).

`Simulator.empty` gives a world with no agent; `place_ego` puts the ego (slot 0) and `place_agent`
a crowd agent on a lane (cars, bicycles) or a walk line (pedestrians), moving along its path.
Placement draws from the simulator's generator only where a path branches, like spawning does.
With a population target of zero for a type (``num_cars=0``, ...) nothing of it is ever spawned,
so a scene keeps exactly the agents placed.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from wm_bench.geometry import ego_box_hits
from wm_bench.sim.consts import K_LEN_HI, K_LEN_LO, K_MEAN_SPEED, K_WHEELBASE_RATIO, K_WID_HI, K_WID_LO
from wm_bench.sim.simulator import Simulator
from wm_bench.sim.spawn import free_slot, place_agent as _place
from wm_bench.sim.world import EGO, F_HEADING, F_SPEED, F_VX, F_VY, I_ACTIVE, I_ID, KIND_BIKE, KIND_CAR, KIND_PED

KINDS = {"car": KIND_CAR, "bicycle": KIND_BIKE, "pedestrian": KIND_PED}


def _lane(sim: Simulator, lane: int | str) -> int:
    if isinstance(lane, str):
        hits = np.flatnonzero(sim.graph.lane_ids == lane)
        if not len(hits):
            raise KeyError(f"no lane {lane!r} in map {sim.graph.map_id!r}")
        return int(hits[0])
    return int(lane)


def place_ego(sim: Simulator, lane: int | str, s: float, speed: float = 0.0) -> int:
    """Put the ego at arc length s of a lane, heading along it at `speed`; returns its agent id."""
    c = sim._c
    ok = _place(sim.world, sim._m, c, EGO, KIND_CAR, _lane(sim, lane), float(s), 1, float(speed), c.ego_length,
                c.ego_width, c.ego_wheelbase, c.ego_max_speed, c.ego_route_points,
                sim._rng.random(sim.params.uniforms_per_step), np.zeros(1, np.int64))
    if not ok:
        raise ValueError(f"lane {lane!r} has no {c.ego_route_points} m of route from s={s}")
    return int(sim.world.ii[I_ID, EGO])


def place_agent(sim: Simulator, kind: str, ref: int | str, s: float, *, speed: float = 0.0,
                pref_speed: float | None = None, direction: int = 1, length: float | None = None,
                width: float | None = None) -> int:
    """Put a crowd agent on a lane (car, bicycle: ref = lane, s = arc length) or a walk line
    (pedestrian: ref = walk line, s = point index, `direction` +-1); returns its agent id.

    Sizes default to the middle of the type's ranges, the preferred speed to the type's mean.
    """
    if sim.world.ii[I_ACTIVE, EGO] == 0:
        raise ValueError("place the ego first (the crowd spawns and lives around it)")
    k = KINDS[kind]
    kt = sim._c.kt
    slot = free_slot(sim.world)
    if slot < 0:
        raise ValueError(f"no free slot (capacity {sim.world.capacity}: raise num_cars/num_bikes/num_peds)")
    L = 0.5 * (kt[K_LEN_LO, k] + kt[K_LEN_HI, k]) if length is None else float(length)
    W = 0.5 * (kt[K_WID_LO, k] + kt[K_WID_HI, k]) if width is None else float(width)
    pref = kt[K_MEAN_SPEED, k] if pref_speed is None else float(pref_speed)
    ref_i = int(ref) if k == KIND_PED else _lane(sim, ref)
    ok = _place(sim.world, sim._m, sim._c, slot, k, ref_i, float(s), int(direction), float(speed), L, W,
                kt[K_WHEELBASE_RATIO, k] * L, pref, sim.params.path_min_points,
                sim._rng.random(sim.params.uniforms_per_step), np.zeros(1, np.int64))
    if not ok:
        raise ValueError(f"no path of {sim.params.path_min_points} points from {ref!r} at {s}")
    return int(sim.world.ii[I_ID, slot])


def set_ego_velocity(sim: Simulator, vx: float, vy: float) -> None:
    """Set the ego's velocity (and heading along it): with ego_policy="constant_velocity" it keeps it."""
    w = sim.world
    w.f[F_VX, EGO], w.f[F_VY, EGO] = vx, vy
    w.f[F_SPEED, EGO] = float(np.hypot(vx, vy))
    if vx or vy:
        w.f[F_HEADING, EGO] = float(np.arctan2(vy, vx))


def ego_overlaps(wf: Any, grow: float) -> np.ndarray:
    """[M] bool over the rows of a `WorldFrame`: the ego's box grown by `grow` m overlaps the
    agent's (the ego's own row is False)."""
    e = wf.ego_row
    others = np.flatnonzero(np.arange(wf.agent_id.size) != e)
    out = np.zeros(wf.agent_id.size, bool)
    out[others] = ego_box_hits(np.array([wf.x[e], wf.y[e]]), float(wf.heading[e]), float(wf.length[e]),
                               float(wf.width[e]), np.stack([wf.x[others], wf.y[others]], -1), wf.heading[others],
                               wf.length[others], wf.width[others], grow)
    return out
