"""The cost of one simulated scenario step inside a planner's search: ``python -m wm_bench.closedloop.planning.profile``.

What the virtual clock charges per simulated step (`budget.LatencyProfile.sim_step_s`; the
predictor's calls are charged from their own profiles). Measured on DESPOT searches, the planner
that simulates: a crowded world (the default GAMMA crowd on builtin_4way, 6 s of driving to fill
the ego's history), `--states` planning states 1.5 s apart, one search each with CV through its
rollout kernel under a calls budget; per search, (search seconds - predictor seconds) / simulated
steps charged, and the median over states. One thread. Writes JSON (default
``outputs/profile/closedloop.json``, where ``profile=measured`` reads it).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from wm_bench.data.parquet_io import write_bytes_atomic



def planning_contexts(n: int, seed: int = 0) -> list:
    """`n` PlanContexts of one crowded 4-way world, 1.5 s apart after 6 s of driving."""
    from wm_bench.sim.observe import observed_ranked
    from wm_bench.closedloop.planning.history import History
    from wm_bench.sim.params import load_sim_params
    from wm_bench.closedloop.planning.base import PlanContext
    from wm_bench.sim.simulator import Simulator
    from wm_bench.data.maps.builtin import builtin_map

    graph = builtin_map("builtin_4way")
    sim = Simulator(graph, load_sim_params(), seed=seed, ego_policy="gamma")
    history, out = History(20), []
    for step in range(20 + 5 * n):
        wf = sim.frame()
        seen, rank = observed_ranked(wf.x, wf.y, wf.ego_row, 50.0, 20)
        history.push_frame(wf, seen)
        if step >= 20 and (step - 20) % 5 == 0:
            out.append(PlanContext(sim=copy.deepcopy(sim), frame=wf, step=step, observed=seen, rank=rank,
                                   history=copy.deepcopy(history), graph=graph, frame_dt=0.3, fut_len=30,
                                   rng=np.random.default_rng(step)))
        sim.step(9)
        if sim.ego_done:
            break
    return out


def measure(states: int = 7, calls: int = 400, seed: int = 0) -> dict:
    from wm_bench.closedloop.planning.budget import BudgetConfig, LatencyProfile, StepBudget
    from wm_bench.closedloop.planning.despot import DespotPlanner
    from wm_bench.models.cv import ConstantVelocity

    planner = DespotPlanner(ConstantVelocity(frame_dt=0.3, num_modes=1, windows=[20]), kernel="on", node_cap=100000)
    free = LatencyProfile("cv", 0.0, 0.0, 0.0, "uncharged")
    ctxs = planning_contexts(states + 1, seed)
    per_step = []
    for i, ctx in enumerate(ctxs):
        budget = StepBudget(BudgetConfig(kind="calls", calls=calls), free)
        search, _ = planner.make_search(dataclasses.replace(ctx, budget=budget))
        t0 = time.perf_counter()
        search.run()
        seconds = time.perf_counter() - t0
        if i == 0 or budget.sim_steps == 0:  # the first one compiles
            continue
        per_step.append((seconds - search.exo.seconds) / budget.sim_steps)
    return {"sim_step_s": float(np.median(per_step)), "samples_s": per_step, "states": len(per_step),
            "calls_per_search": calls, "planner": "despot (CV rollout kernel)", "map": "builtin_4way"}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--states", type=int, default=7)
    ap.add_argument("--calls", type=int, default=400)
    ap.add_argument("--out", type=Path, default=Path("outputs") / "profile" / "closedloop.json")
    args = ap.parse_args(argv)
    import os

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    res = measure(args.states, args.calls)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(args.out, (json.dumps(res, indent=1) + "\n").encode())
    print(f"one simulated scenario step: {res['sim_step_s'] * 1e6:.2f} us (median of {res['states']} searches)")
    print(f"written: {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
