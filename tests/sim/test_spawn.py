"""Spawning and removal of the crowd (protocol 2.1): where agents appear, and why they go."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from wm_bench.sim.params import load_sim_params
from wm_bench.sim.scene import place_agent, place_ego
from wm_bench.sim.simulator import Simulator
from wm_bench.sim.spawn import aabb_half, remove_agents
from wm_bench.sim.world import (F_PREF_SPEED, F_SPEED, F_STUCK, F_X, F_Y, GI_REM_BOUNDS, GI_REM_OFFROAD,
                                       GI_REM_STUCK, I_ACTIVE, I_ID)
from wm_bench.data.maps.lane_graph import ALLOW_BICYCLE, ALLOW_VEHICLE
from wm_bench.data.types import ObjectType

pytestmark = pytest.mark.usefixtures("warm_sim")
CLEARANCE = {ObjectType.VEHICLE: 7.0, ObjectType.CYCLIST: 7.0, ObjectType.PEDESTRIAN: 1.0}


def _check_new_agents(graph, p, fr, prev_ids: set[int], ego_xy: np.ndarray) -> int:
    """Rules of protocol 2.1 for the agents of frame `fr` not in `prev_ids` (they have not moved yet)."""
    new = [r for r in range(1, len(fr.agent_id)) if int(fr.agent_id[r]) not in prev_ids]
    for r in new:
        d = np.array([fr.x[r], fr.y[r]]) - ego_xy
        assert np.all(np.abs(d) <= p.spawn_radius)
        assert np.any(np.abs(d) >= p.keepout_half)
        assert fr.vx[r] == 0.0 and fr.vy[r] == 0.0
        # Clear of every actor that existed before it (agent ids grow with spawn order).
        others = [o for o in range(len(fr.agent_id)) if fr.agent_id[o] < fr.agent_id[r]]
        cl = CLEARANCE[ObjectType(fr.object_type[r])]
        for o in others:
            hx, hy = aabb_half(fr.length[o], fr.width[o], fr.heading[o])
            assert abs(fr.x[r] - fr.x[o]) >= hx + cl or abs(fr.y[r] - fr.y[o]) >= hy + cl
        if fr.object_type[r] == ObjectType.PEDESTRIAN:
            # on a sidewalk ring point
            assert np.min(np.hypot(graph.walk_lines[:, 0] - fr.x[r], graph.walk_lines[:, 1] - fr.y[r])) < 1e-9
        else:
            lane = fr.lane[r]
            bits = ALLOW_VEHICLE if fr.object_type[r] == ObjectType.VEHICLE else ALLOW_VEHICLE | ALLOW_BICYCLE
            assert graph.allowed[lane] & bits
            assert shapely.distance(shapely.LineString(graph.lane_points(lane)), shapely.Point(fr.x[r], fr.y[r])) < 1e-6
    return len(new)


def test_initial_and_later_spawns_follow_the_rules(four_way, sim_params):
    sim = Simulator(four_way, sim_params, seed=4)
    fr = sim.frame()
    assert _check_new_agents(four_way, sim_params, fr, {int(fr.agent_id[0])}, np.array([fr.x[0], fr.y[0]])) > 10
    kinds = np.bincount(fr.object_type, minlength=4)
    assert kinds[ObjectType.PEDESTRIAN] == sim_params.num_peds
    pref_all = sim.world.f[F_PREF_SPEED, sim.world.slots()]
    for t, p in ((ObjectType.VEHICLE, sim_params.car), (ObjectType.CYCLIST, sim_params.bicycle),
                 (ObjectType.PEDESTRIAN, sim_params.pedestrian)):
        rows = np.flatnonzero(fr.object_type[1:] == t) + 1
        assert np.all((fr.length[rows] >= p.length[0]) & (fr.length[rows] <= p.length[1]))
        assert np.all(np.abs(pref_all[rows] - p.mean_speed) <= p.speed_jitter)
    seen = set(fr.agent_id.tolist())
    spawned = 0
    for _ in range(100):  # 10 s, a spawn tick every 3 steps
        ego = np.array([sim.frame().x[0], sim.frame().y[0]])
        sim.step(3)
        fr = sim.frame()
        counts = sim.world.counts()
        assert counts["cars"] <= sim_params.num_cars and counts["bikes"] <= sim_params.num_bikes
        # New agents are checked against the ego as it was when they spawned (end of the step).
        ego_now = np.array([fr.x[0], fr.y[0]])
        assert np.linalg.norm(ego_now - ego) < 1.0
        spawned += _check_new_agents(four_way, sim_params, fr, seen, ego_now)
        seen |= set(fr.agent_id.tolist())
    assert spawned > 10
    assert sum(v for k, v in sim.stats.items() if k.startswith("removed")) > 0


def test_removal_causes(straight):
    p = load_sim_params({"num_cars": 3, "num_bikes": 0, "num_peds": 0})
    sim = Simulator.empty(straight, p, seed=0, ego_policy="constant_velocity")
    place_ego(sim, "east_1", 100.0)
    ids = [place_agent(sim, "car", "east_0", s) for s in (80.0, 120.0, 130.0)]
    w = sim.world
    slot = {i: int(np.flatnonzero(w.ii[I_ID] == i)[0]) for i in ids}
    # stuck: at rest for (almost) the full duration; the removal step adds dt
    w.f[F_STUCK, slot[ids[0]]] = p.stuck_duration - 0.5 * p.dt
    w.f[F_SPEED, slot[ids[0]]] = 0.1
    # off the road by more than the margin (the sidewalk is 0.5 m beyond the road edge at y = -10.5)
    w.f[F_Y, slot[ids[1]]] = -11.5
    w.f[F_SPEED, slot[ids[1]]] = 1.0
    # outside the +-spawn_radius box around the ego
    w.f[F_X, slot[ids[2]]] = 100.0 + p.spawn_radius + 0.5
    w.f[F_SPEED, slot[ids[2]]] = 1.0
    remove_agents(w, sim._m, sim._c)
    assert w.ii[I_ACTIVE, list(slot.values())].tolist() == [0, 0, 0]
    assert (w.gi[GI_REM_STUCK], w.gi[GI_REM_OFFROAD], w.gi[GI_REM_BOUNDS]) == (1, 1, 1)


def test_slow_agents_are_kept_until_stuck_long_enough(straight):
    p = load_sim_params({"num_cars": 1, "num_bikes": 0, "num_peds": 0})
    sim = Simulator.empty(straight, p, seed=0, ego_policy="constant_velocity")
    place_ego(sim, "east_1", 100.0)
    a = int(np.flatnonzero(sim.world.ii[I_ID] == place_agent(sim, "car", "east_0", 80.0))[0])
    w = sim.world
    w.f[F_SPEED, a] = 0.1
    for _ in range(int(round(p.stuck_duration / p.dt)) - 1):
        remove_agents(w, sim._m, sim._c)
    assert w.ii[I_ACTIVE, a] == 1
    w.f[F_SPEED, a] = 0.3  # moving again resets the timer
    remove_agents(w, sim._m, sim._c)
    assert w.f[F_STUCK, a] == 0.0 and w.ii[I_ACTIVE, a] == 1
