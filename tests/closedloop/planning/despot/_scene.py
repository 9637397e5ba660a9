"""Scripted scenes and helpers shared by the DESPOT tests."""

from __future__ import annotations

import numpy as np

from wm_bench.closedloop.planning.budget import LatencyProfile
from wm_bench.sim.observe import observed_ranked
from wm_bench.closedloop.planning.history import History
from wm_bench.closedloop.planning.base import PlanContext
from wm_bench.models.cv import ConstantVelocity

CAR_S = 80.0   # arc length of the stopped car on east_1 (the ego starts at 50 m)
CV_PROFILE = LatencyProfile("cv", 0.001, 0.0, 1.0e-5, "test: the paper's CV latency")


def cv() -> ConstantVelocity:
    return ConstantVelocity(frame_dt=0.3, obs_len=20, fut_len=30, num_modes=1, windows=[20])


def stopped_car_scene(graph, car: bool = True, ego_speed: float = 5.0):
    """builtin_straight: the ego on east_1 at s = 50 m, a car standing (speed and preferred speed 0) at
    s = 80 m on the same lane; no lane change for the ego and no stuck removal, so it stays in the way."""
    from wm_bench.sim.params import load_sim_params
    from wm_bench.sim.scene import place_agent, place_ego
    from wm_bench.sim.simulator import Simulator

    params = load_sim_params({"num_cars": 1, "num_bikes": 0, "num_peds": 0, "stuck_duration": 1e6,
                              "ego": {"lane_change": {"enabled": False}}})
    sim = Simulator.empty(graph, params, seed=0, ego_policy="external")
    place_ego(sim, "east_1", 50.0, ego_speed)
    if car:
        place_agent(sim, "car", "east_1", CAR_S, speed=0.0, pref_speed=0.0)
    return sim


def context(sim, graph, planner, budget=None, seed: int = 0, warm_steps: int = 3) -> PlanContext:
    """The ego's view after `warm_steps` planner periods of the scene at a 5 m/s command, as `run_world` builds it."""
    history = History(20)
    for k in range(warm_steps + 1):
        wf = sim.frame()
        seen, rank = observed_ranked(wf.x, wf.y, wf.ego_row, planner.observe_radius, planner.observe_max)
        history.push(wf.agent_id, wf.x, wf.y, wf.heading, wf.vx, wf.vy, seen | (np.arange(wf.agent_id.size) == 0))
        if k < warm_steps:
            sim.set_ego_command(5.0)
            sim.step(9)
    return PlanContext(sim=sim, frame=wf, step=warm_steps, observed=seen, rank=rank, history=history, graph=graph,
                       frame_dt=0.3, fut_len=30, rng=np.random.default_rng(seed), budget=budget)
