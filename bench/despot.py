"""DESPOT benchmark: belief nodes per second of search, one core, K = 5, depth 12, the release's rollouts.

The world: the GAMMA crowd of the default simulator on builtin_4way (the ego among ~20 observed
agents), driven for 6 s at a 5 m/s command to fill the history. At each of `--states` planning
states 1.5 s apart, one search (`DespotPlanner.make_search(ctx).run()`, no budget) runs to its node
cap; the figure is nodes created / search seconds, summed over the states. Modes: CV through the
Predictor protocol (`kernel=off`), CV with its numba rollout kernel in the Python search (`kernel=on
fused=off`) and in the fused search (`kernel=on`, `fused.run_kernel`), and LSTM through the protocol
and through its top-mode rows (the newest checkpoint under outputs/train/lstm; skipped with a message
when there is none).
Numba compilation and model loading are paid before timing (a warm-up search).

Targets (issue 6): >= 3,000 nodes/s through the protocol and >= 10,000 with the rollout kernel.
The release built ~65 nodes per planning step with CV (36-217 nodes/s, by its time presets).

Usage: ``python bench/despot.py [--states 5] [--node-cap 3000] [--runs-root outputs/train]
[--out bench/results/despot.json]``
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

import numpy as np  # noqa: E402

from _machine import machine  # noqa: E402  (bench/ is on sys.path when run as a script)

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
TARGETS = {"cv_protocol": 3000.0, "cv_kernel": 10000.0}


def run_mode(predictor, kernel: str, states: list, node_cap: int, fused: str = "auto") -> dict:
    from wm_bench.closedloop.planning.despot import DespotPlanner

    planner = DespotPlanner(predictor, node_cap=node_cap, kernel=kernel, fused=fused)
    import dataclasses

    # Fresh generators: every mode searches with the same scenario streams (CV: the same trees).
    states = [dataclasses.replace(ctx, rng=np.random.default_rng(ctx.step)) for ctx in states]
    planner.make_search(dataclasses.replace(states[0], rng=np.random.default_rng(0)))[0].run()  # warm-up
    nodes, expanded, calls, seconds, trials, depth, agents = 0, 0, 0, 0.0, 0, [], []
    for ctx in states:
        search, rows = planner.make_search(ctx)
        t0 = time.perf_counter()
        search.run()
        seconds += time.perf_counter() - t0
        st = search.stats()
        nodes += int(st["nodes"])
        expanded += int(st["expanded"])
        trials += int(st["trials"])
        calls += int(st["tree_calls"] + st["rollout_calls"])
        depth.append(st["depth"])
        agents.append(rows.size - 1)
    return {"kernel": planner.use_kernel, "fused": bool(search.fused), "nodes_per_s": nodes / seconds, "expanded_per_s": expanded / seconds,
            "calls_per_s": calls / seconds, "nodes_per_search": nodes / len(states),
            "trials_per_search": trials / len(states), "mean_depth": float(np.mean(depth)),
            "mean_agents": float(np.mean(agents)), "search_s": seconds, "node_cap": node_cap, "states": len(states)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--states", type=int, default=5)
    ap.add_argument("--node-cap", type=int, default=3000)
    ap.add_argument("--lstm-node-cap", type=int, default=600)
    ap.add_argument("--runs-root", default=str(REPO / "outputs" / "train"), help="where train.py put the LSTM")
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "despot.json"))
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    import numba
    import torch

    torch.set_num_threads(1)
    from wm_bench.models.cv import ConstantVelocity

    from wm_bench.closedloop.planning.profile import planning_contexts

    states = planning_contexts(args.states)
    cv = ConstantVelocity(frame_dt=0.3, obs_len=20, fut_len=30, num_modes=1, windows=[20])
    results = {"cv_protocol": run_mode(cv, "off", states, args.node_cap),
               "cv_kernel_python": run_mode(cv, "on", states, args.node_cap, fused="off"),
               "cv_kernel": run_mode(cv, "on", states, args.node_cap)}
    try:
        from wm_bench.models.checkpoint import find_checkpoint, load_predictor

        lstm = load_predictor(find_checkpoint("lstm", Path(args.runs_root)))
        results["lstm_protocol"] = run_mode(lstm, "off", states, args.lstm_node_cap)
        results["lstm_top_rows"] = run_mode(lstm, "on", states, args.lstm_node_cap)
    except Exception as exc:  # no checkpoint (or an unloadable one): say so, keep the CV figures
        print(f"LSTM skipped: {type(exc).__name__}: {exc}")
        results["lstm_protocol"] = {"skipped": f"{type(exc).__name__}: {exc}"}
    for name, r in results.items():
        if "skipped" in r:
            continue
        target = TARGETS.get(name)
        met = target is not None and r["nodes_per_s"] >= target
        mark = "" if target is None else f"  (target {target:,.0f}: {'met' if met else 'MISSED'})"
        print(f"{name:14s} {r['nodes_per_s']:9,.0f} nodes/s  {r['calls_per_s']:9,.0f} calls/s  "
              f"{r['nodes_per_search']:7.0f} nodes/search  depth {r['mean_depth']:.1f}  "
              f"agents {r['mean_agents']:.1f}{mark}")
    doc = {"benchmark": "despot", "config": {"num_scenarios": 5, "search_depth": 12, "rollout_exo": "predictor",
                                             "exo_step": "first_point", "map": "builtin_4way"},
           "results": results, "targets_nodes_per_s": TARGETS,
           "machine": machine(numba=numba.__version__, torch=torch.__version__)}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    tmp.write_text(json.dumps(doc, indent=2))
    tmp.replace(out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
