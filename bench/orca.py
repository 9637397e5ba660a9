"""Velocity-kernel speed: our ORCA step vs pyrvo's do_step, and GAMMA agent-steps per second.

Scene: 60 mixed agents (36 cars, 14 bicycles, 10 pedestrians) on a 60 x 60 m square with the
per-type parameters of conf/sim/gamma.yaml, each heading to a fixed goal. The ORCA comparison
runs the disc model (GAMMA's flags off) on the same agents in both simulators; pyrvo is timed on
do_step alone (no Python get/set loops); both evolve the scene from the same start. GAMMA (all
flags on) is timed from the start state, through the Python wrapper and as the bare kernel.
Numba is warmed first, so compile time is excluded. Each figure is the best of several repeats,
the candidates taking turns (the machine is shared).

    python bench/orca.py [--steps 1000] [--repeats 7] [--out bench/results/orca.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numba
import numpy as np

from wm_bench.sim.gamma import (
    GammaFlags,
    box_corners,
    gamma_kernel,
    gamma_velocities,
    load_gamma_params,
)
from wm_bench.sim.orca import orca_step

DT = 1.0 / 40.0  # GAMMA loop rate in sim time (protocol 2.6)
ROOT = Path(__file__).resolve().parents[1]


def scene(params, n_car: int = 36, n_bike: int = 14, n_ped: int = 10, seed: int = 0):
    rng = np.random.default_rng(seed)
    kind = np.repeat(np.arange(3), [n_car, n_bike, n_ped])
    n = kind.size
    pos = rng.uniform(0.0, 60.0, (n, 2))
    goal = rng.uniform(0.0, 60.0, (n, 2))
    heading = np.arctan2(goal[:, 1] - pos[:, 1], goal[:, 0] - pos[:, 0])
    speed = params.table["untracked_max_speed"][kind]
    unit = np.stack([np.cos(heading), np.sin(heading)], axis=1)
    length = np.choose(kind, [4.5, 1.8, 0.5])
    width = np.choose(kind, [1.9, 0.7, 0.5])
    return dict(kind=kind, pos=pos, vel=unit * speed[:, None], pref=unit * speed[:, None],
                heading=heading, corners=box_corners(pos, heading, length, width, kind, params))


def best_times(fns: dict, steps: int, repeats: int) -> dict[str, float]:
    """Best seconds per call of each fn; the fns take turns so load changes hit all alike."""
    best = {name: np.inf for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            for _ in range(steps):
                fn()
            best[name] = min(best[name], (time.perf_counter() - t0) / steps)
    return best


def orca_fn(s, ap):
    """Our ORCA doStep on the evolving scene."""
    state = {"p": s["pos"].copy(), "v": s["vel"].copy()}
    args = (ap.radius, ap.max_speed, ap.neighbor_dist, ap.max_neighbors, ap.time_horizon, DT)

    def one() -> None:
        state["p"], state["v"] = orca_step(state["p"], state["v"], s["pref"], *args)

    return one


def pyrvo_fn(s, ap):
    """pyrvo's do_step on the same evolving scene, or None without pyrvo."""
    try:
        import pyrvo
    except ImportError:
        return None
    sim = pyrvo.RVOSimulator()
    sim.set_time_step(DT)
    sim.set_agent_defaults(10.0, 10, 2.0, 2.0, 0.5, 1.0)
    for i in range(len(s["kind"])):
        sim.add_agent(tuple(s["pos"][i]), float(ap.neighbor_dist[i]), int(ap.max_neighbors[i]),
                      float(ap.time_horizon[i]), 0.5, float(ap.radius[i]),
                      float(ap.max_speed[i]), tuple(s["vel"][i]))
        sim.set_agent_pref_velocity(i, tuple(s["pref"][i]))
    return sim.do_step


def gamma_fns(s, ap, params):
    """The full GAMMA step (all flags on) from the scene's state: Python wrapper and kernel."""
    n = len(s["kind"])
    no = np.zeros(n, dtype=bool)
    kernel_args = (s["pos"], s["vel"], s["pref"], s["heading"], s["corners"],
                   s["kind"].astype(np.int64), no, no, no, np.zeros((n, 2)), ap.radius,
                   ap.max_speed, ap.neighbor_dist, ap.max_neighbors, ap.time_horizon,
                   ap.r_front, ap.r_rear, ap.res_dec_rate, ap.tracking_angle, ap.cone,
                   params.max_sideward_speed, DT, True, True, True, True, True, True)

    def wrapper() -> None:
        gamma_velocities(s["pos"], s["vel"], s["pref"], s["heading"], s["corners"], s["kind"],
                         ap, DT, max_sideward_speed=params.max_sideward_speed, flags=GammaFlags())

    return wrapper, lambda: gamma_kernel(*kernel_args)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "results" / "orca.json")
    a = parser.parse_args()

    params = load_gamma_params()
    s = scene(params)
    n = len(s["kind"])
    ap = params.for_agents(s["kind"])
    gamma_wrapper, gamma_raw = gamma_fns(s, ap, params)
    fns = {"orca": orca_fn(s, ap), "pyrvo": pyrvo_fn(s, ap), "gamma": gamma_wrapper,
           "gamma_kernel": gamma_raw}
    fns = {k: f for k, f in fns.items() if f is not None}
    for fn in fns.values():
        fn()  # warm: loads (or compiles) the cached kernels
    t = best_times(fns, a.steps, a.repeats)
    theirs = t.get("pyrvo")
    result = {
        "n_agents": n,
        "steps_per_repeat": a.steps,
        "repeats": a.repeats,
        "ours_orca_step_us": t["orca"] * 1e6,
        "pyrvo_do_step_us": None if theirs is None else theirs * 1e6,
        "pyrvo_over_ours": None if theirs is None else theirs / t["orca"],
        "orca_agent_steps_per_s": n / t["orca"],
        "gamma_step_us": t["gamma"] * 1e6,
        "gamma_kernel_us": t["gamma_kernel"] * 1e6,
        "gamma_agent_steps_per_s": n / t["gamma"],
        "gamma_kernel_agent_steps_per_s": n / t["gamma_kernel"],
        "gamma_target_whole_sim_agent_steps_per_s": 300_000,
        "machine": {"python": platform.python_version(), "numba": numba.__version__,
                    "cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(),
                    "load_avg_1min": os.getloadavg()[0]},
    }
    a.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = a.out.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(result, indent=2) + "\n")
    tmp.replace(a.out)
    for key, value in result.items():
        if key != "machine":
            print(f"{key:42s} {value:.4g}" if isinstance(value, float) else f"{key:42s} {value}")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
