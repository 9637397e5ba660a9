"""Closed-loop benchmark: episodes per minute and simulated / wall time, RVO planner, one core.

What `python closedloop.py planner=rvo model=<m>` does per episode, timed end to end in one process
pinned to one CPU (one thread): resume the world from the stored state, plan every 0.3 s (one
predictor call for the observed set, one GAMMA solve), 9 simulator steps per plan, the episode log,
its metrics, its Rerun recording (on by default) and the atomic write. Predictor load and numba
compilation are paid before timing (a warm-up episode).

The store: by default a small one simulated on the SUMMIT networks of ../shared/realdata (60 agents
around the ego, 60 s episodes; the demo store's small built-in maps end most episodes within ~15 s
when the ego's route leaves the map), generated on first use into data/bench_closedloop.

Usage: ``python bench/closedloop.py [--models cv lstm] [--episodes 10] [--store DIR] [--no-rerun]
[--out bench/results/closedloop.json]``
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from wm_bench.conf import CONF_DIR  # noqa: E402
from pathlib import Path  # noqa: E402

from _machine import machine  # noqa: E402  (bench/ is on sys.path when run as a script)

REPO = Path(__file__).resolve().parents[1]
SUMMIT = REPO / ".." / "shared" / "realdata" / "summit_maps"
TARGET = 50.0  # simulated seconds per wall second with CV (the target)


def bench_store(root: Path, episodes: int) -> Path:
    """A store simulated on the SUMMIT networks (generated once)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from wm_bench.closedloop.collection.generate import GenerateConfig, generate

    maps = sorted(p.name.removesuffix(".net.xml") for p in SUMMIT.glob("*.net.xml"))
    if not maps:
        sys.exit(f"no SUMMIT networks in {SUMMIT}: pass --store")
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        cfg = compose("generate", overrides=["data=demo", "data.name=bench_closedloop", f"data.maps=[{','.join(maps)}]",
                                              f"data.num_episodes={episodes}", "data.episodes_per_shard=4",
                                              f"data.map_dirs=[{SUMMIT}]"])
    generate(GenerateConfig.from_dict(OmegaConf.to_container(cfg.data, resolve=True)), root, progress=True)
    return root


def run_model(model: str, store: Path, split: str, episodes: int, rerun: bool) -> dict:
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from wm_bench.closedloop.runner import run_closed_loop, run_config
    from wm_bench.closedloop.runner import register_resolvers

    register_resolvers()
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        cfg = compose("closedloop", overrides=["planner=rvo", f"model={model}", f"split={split}",
                                               f"rerun.enabled={str(rerun).lower()}"])
    cfg = run_config(OmegaConf.to_container(cfg, resolve=True))
    with tempfile.TemporaryDirectory() as tmp:
        run_closed_loop({**cfg, "max_episodes": 1}, store, Path(tmp) / "warm", progress=False)  # load + compile
        t0 = time.perf_counter()
        summary = run_closed_loop({**cfg, "max_episodes": episodes}, store, Path(tmp) / "run", progress=False)
        wall = time.perf_counter() - t0
        from wm_bench.closedloop.runner import episode_ids
        from wm_bench.closedloop.summary import read_results
        from wm_bench.data.store import ScenarioStore

        rows = read_results(Path(tmp) / "run", episode_ids(ScenarioStore(store), split, episodes))
    sim_s = sum(r["sim_time_s"] for r in rows)
    steps = sum(r["n_steps"] for r in rows)
    m = summary["metrics"]
    return {"model": model, "episodes": len(rows), "end_reasons": summary["end_reasons"], "wall_s": wall,
            "sim_s": sim_s, "sim_per_wall": sim_s / wall, "episodes_per_min": 60.0 * len(rows) / wall,
            "planner_steps": steps, "ms_per_planner_step": 1e3 * wall / max(steps, 1),
            "predictor_ms_per_call": m.get("predictor_ms", {}).get("mean"),
            "planner_ms_per_step": m.get("planner_ms", {}).get("mean"), "rerun": rerun}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", nargs="+", default=["cv", "lstm"])
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--store", type=Path, default=None)
    ap.add_argument("--split", default="train")
    ap.add_argument("--no-rerun", action="store_true")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "closedloop.json")
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    os.chdir(REPO)  # checkpoints are found under outputs/train
    store = args.store or bench_store(REPO / "data" / "bench_closedloop", max(args.episodes, 12))
    import numpy as np
    import torch

    torch.set_num_threads(1)
    runs = []
    for model in args.models:
        try:
            runs.append(run_model(model, store, args.split, args.episodes, not args.no_rerun))
        except Exception as exc:  # a model without a checkpoint: say so, bench the others
            runs.append({"model": model, "error": f"{type(exc).__name__}: {exc}"})
        print(json.dumps(runs[-1]))
    cv = next((r for r in runs if r["model"] == "cv" and "error" not in r), None)
    result = {"benchmark": "closedloop", "store": str(store), "split": args.split, "runs": runs,
              "target_sim_per_wall_cv": TARGET, "meets_target": None if cv is None else cv["sim_per_wall"] >= TARGET,
              "machine": machine(numpy=np.__version__, torch=torch.__version__)}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))
    print(f"results: {args.out}")


if __name__ == "__main__":
    main()
