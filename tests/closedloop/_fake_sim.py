"""A tiny stand-in with the `Simulator` API, for tests of data collection only.

Agents move on straight lines at constant velocity around an ego that drives along +x; an agent
farther than `despawn` m from the ego is removed and a new one (a new id) spawns near the ego. All
draws come from one seeded PCG64 generator whose state is in the snapshot, so `from_state`
resumes exactly.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

import numpy as np

from wm_bench.data.maps.lane_graph import NO_LANE, LaneGraph
from wm_bench.data.scenario import SimState
from wm_bench.data.types import ObjectType


@dataclass(frozen=True)
class FakeParams:
    dt: float = 1.0 / 30.0
    num_agents: int = 30
    spawn_radius: float = 45.0
    despawn: float = 60.0
    ego_speed: float = 4.0
    ego_life_s: float = 1e9


@dataclass
class FakeFrame:
    time: float
    agent_id: np.ndarray
    object_type: np.ndarray
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    length: np.ndarray
    width: np.ndarray
    ego_row: int
    lane: np.ndarray


class FakeSimulator:
    def __init__(self, graph: LaneGraph, params: FakeParams, seed: int, ego_policy: str = "gamma") -> None:
        self.graph, self.params = graph, params
        self.rng = np.random.default_rng(seed)
        self.steps = 0
        self.next_id = 1
        n = params.num_agents + 1
        self.id = np.zeros(n, np.int64)
        self.type = np.full(n, ObjectType.VEHICLE, np.int8)
        self.x, self.y, self.vx, self.vy = (np.zeros(n) for _ in range(4))
        self.lane = np.full(n, NO_LANE, np.int32)
        self.vx[0] = params.ego_speed
        self.lane[0] = 0
        for i in range(1, n):
            self._spawn(i)

    @property
    def time(self) -> float:
        return self.steps * self.params.dt

    @property
    def ego_done(self) -> bool:
        return self.time >= self.params.ego_life_s

    def _spawn(self, i: int) -> None:
        r = self.params.spawn_radius * np.sqrt(self.rng.random())
        a = 2 * np.pi * self.rng.random()
        self.x[i], self.y[i] = self.x[0] + r * np.cos(a), self.y[0] + r * np.sin(a)
        speed, head = 3.0 * self.rng.random(), 2 * np.pi * self.rng.random()
        self.vx[i], self.vy[i] = speed * np.cos(head), speed * np.sin(head)
        self.type[i] = (ObjectType.VEHICLE, ObjectType.CYCLIST, ObjectType.PEDESTRIAN)[self.rng.integers(3)]
        self.lane[i] = NO_LANE if self.type[i] == ObjectType.PEDESTRIAN else self.rng.integers(self.graph.num_lanes)
        self.id[i] = self.next_id
        self.next_id += 1

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.x += self.vx * self.params.dt
            self.y += self.vy * self.params.dt
            far = np.hypot(self.x - self.x[0], self.y - self.y[0]) > self.params.despawn
            for i in np.flatnonzero(far):
                self._spawn(i)
            self.steps += 1

    def frame(self) -> FakeFrame:
        n = self.id.size
        ext = np.where(self.type == ObjectType.PEDESTRIAN, 0.5, np.where(self.type == ObjectType.CYCLIST, 1.8, 4.5))
        return FakeFrame(time=self.time, agent_id=self.id.copy(), object_type=self.type.copy(), x=self.x.copy(),
                         y=self.y.copy(), heading=np.arctan2(self.vy, self.vx), vx=self.vx.copy(), vy=self.vy.copy(),
                         length=ext, width=np.minimum(ext, 1.8), ego_row=0, lane=self.lane.copy())

    def route_lane_ids(self, agent_rows: np.ndarray) -> tuple[tuple[str, ...], ...]:
        g = self.graph
        out = []
        for r in agent_rows:
            lane = int(self.lane[r])
            if lane == NO_LANE:
                out.append(())
                continue
            succ = g.successors[g.successor_offsets[lane]:g.successor_offsets[lane + 1]]
            out.append(tuple(g.lane_ids[[lane, *succ[:1]]].tolist()))
        return tuple(out)

    def route_plans(self) -> "_Routes":
        return _Routes(self.route_lane_ids(np.arange(self.id.size)))

    def snapshot(self, scenario_id: str, frame: int, info: dict | None = None) -> SimState:  # info: unused here
        f = self.frame()
        n = self.id.size
        return SimState(
            scenario_id=scenario_id, frame=frame, sim_time=self.time, agent_id=f.agent_id, object_type=f.object_type,
            x=f.x, y=f.y, heading=f.heading, vx=f.vx, vy=f.vy, length=f.length, width=f.width,
            pref_speed=np.hypot(f.vx, f.vy), routes=self.route_lane_ids(np.arange(n)), route_progress=np.zeros(n),
            controller=np.zeros((n, 1)), rng_state=json.dumps(self.rng.bit_generator.state),
            extra=json.dumps({"steps": self.steps, "next_id": self.next_id, "lane": self.lane.tolist()}),
        )

    @classmethod
    def from_state(cls, graph: LaneGraph, params: FakeParams, state: SimState) -> "FakeSimulator":
        sim = cls.__new__(cls)
        sim.graph, sim.params = graph, params
        sim.rng = np.random.default_rng()
        sim.rng.bit_generator.state = json.loads(state.rng_state)
        extra = json.loads(state.extra)
        sim.steps, sim.next_id = extra["steps"], extra["next_id"]
        sim.lane = np.asarray(extra["lane"], np.int32)
        sim.id, sim.type = state.agent_id.copy(), state.object_type.copy()
        sim.x, sim.y, sim.vx, sim.vy = state.x.copy(), state.y.copy(), state.vx.copy(), state.vy.copy()
        return sim


def load_fake_params(overrides: dict | None = None) -> FakeParams:
    return FakeParams(**(overrides or {}))


class _Routes:
    """`Simulator.route_plans` of the fake: the routes of every agent, already as lane ids."""

    def __init__(self, routes: tuple[tuple[str, ...], ...]) -> None:
        self._routes = routes

    def routes(self, rows: np.ndarray) -> tuple[tuple[str, ...], ...]:
        return tuple(self._routes[int(r)] for r in rows)
