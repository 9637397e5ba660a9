"""Simulator benchmark: agent-steps per second of the whole `Simulator.step` on one core.

Fixed configuration: the default world (20 cars, 20 bikes, 20 pedestrians + the ego, full GAMMA:
polygons, kinematics, responsibility, attention), on the SUMMIT map ``beijing`` (its open grid
holds the whole population; the built-in maps are too small for 60 agents with SUMMIT's spawn
clearances), seed 0, after a 10 s warm-up (the population fills, numba compiled). Everything of a
step is timed: path upkeep, lane decision, lane-edge probes, the GAMMA kernel, control and
kinematics, removal, and spawn ticks (amortised: one every 3 steps), plus drawing the uniforms.
Agent-steps are counted exactly (the simulator's ``agent_steps`` counter). One thread, the process
pinned to one CPU; median of repeats. For scale, GAMMA alone (`gamma.gamma_velocities`) is timed
on the same world states.

Usage: ``python bench/sim.py [--map beijing] [--repeats 7] [--steps 900] [--out bench/results/sim.json]``
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402

import json  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numba  # noqa: E402
import numpy as np  # noqa: E402

from wm_bench.sim.gamma import box_corners, gamma_velocities  # noqa: E402
from wm_bench.sim.params import load_sim_params  # noqa: E402
from wm_bench.sim.simulator import Simulator  # noqa: E402
from wm_bench.sim.world import F_HEADING, F_LENGTH, F_VX, F_VY, F_WIDTH, F_X, F_Y, I_KIND  # noqa: E402
from wm_bench.data.maps.builtin import BUILTIN, builtin_map  # noqa: E402
from wm_bench.data.maps.sumo import read_sumo_net  # noqa: E402
from _machine import machine  # noqa: E402  (bench/ is on sys.path when run as a script)

REALDATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "realdata" / "summit_maps"
TARGET = 300_000  # agent-steps per second per core (the target)


def load_map(name: str):
    if name in BUILTIN:
        return builtin_map(name)
    path = REALDATA / f"{name}.net.xml"
    if not path.is_file():
        sys.exit(f"map {name!r}: neither a built-in map nor {path}")
    return read_sumo_net(path)


def time_gamma(sim: Simulator, reps: int = 2000) -> float:
    """Microseconds of one GAMMA call on the simulator's current agents."""
    w, p = sim.world, sim.params
    s = w.slots()
    pos = np.stack([w.f[F_X, s], w.f[F_Y, s]], axis=1)
    vel = np.stack([w.f[F_VX, s], w.f[F_VY, s]], axis=1)
    kind, heading = w.ii[I_KIND, s], w.f[F_HEADING, s]
    corners = box_corners(pos, heading, w.f[F_LENGTH, s], w.f[F_WIDTH, s], kind, p.gamma)
    agents = p.gamma.for_agents(kind)
    gamma_velocities(pos, vel, vel, heading, corners, kind, agents, p.dt, max_sideward_speed=p.gamma.max_sideward_speed)
    t = time.perf_counter()
    for _ in range(reps):
        gamma_velocities(pos, vel, vel, heading, corners, kind, agents, p.dt,
                         max_sideward_speed=p.gamma.max_sideward_speed)
    return (time.perf_counter() - t) / reps * 1e6



def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--map", default="beijing")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--steps", type=int, default=900, help="steps per repeat (900 = 30 s of sim-time)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "sim.json")
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    graph = load_map(args.map)
    params = load_sim_params()
    t = time.perf_counter()
    sim = Simulator(graph, params, seed=args.seed)
    sim.step(300)  # warm-up: compiles (or loads) the kernels, fills the population
    t_warm = time.perf_counter() - t
    rates, us_step, agents = [], [], []
    gamma_us = []
    for _ in range(args.repeats):
        s0, a0 = sim.stats["step"], sim.stats["agent_steps"]
        t = time.perf_counter()
        sim.step(args.steps)
        dt = time.perf_counter() - t
        n_steps, n_agent_steps = sim.stats["step"] - s0, sim.stats["agent_steps"] - a0
        rates.append(n_agent_steps / dt)
        us_step.append(dt / n_steps * 1e6)
        agents.append(n_agent_steps / n_steps)
        gamma_us.append(time_gamma(sim, 500))
    i = int(np.argsort(rates)[len(rates) // 2])
    result = {
        "map": args.map, "seed": args.seed, "population_target": params.capacity, "repeats": args.repeats,
        "steps_per_repeat": args.steps, "mean_agents": agents[i],
        "agent_steps_per_s": rates[i], "step_us": us_step[i], "gamma_call_us": float(np.median(gamma_us)),
        "gamma_share_of_step": float(np.median(gamma_us)) / us_step[i],
        "agent_steps_per_s_all_repeats": rates, "target_agent_steps_per_s": TARGET,
        "meets_target": rates[i] >= TARGET, "warmup_s_incl_compile": t_warm,
        "stats": sim.stats, "machine": machine(numpy=np.__version__, numba=numba.__version__),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))
    print(f"results: {args.out}")


if __name__ == "__main__":
    main()
