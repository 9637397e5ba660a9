"""The accuracy/compute study in small: DESPOT with CV, CA, KNN, LSTM under fixed prediction and fixed
planning at 30/3/1 Hz, virtual clock with the paper's latency profile (so a KNN call costs 224 ms of
planning time, as on the release's machine, although ours takes ~1 ms).

Per predictor and setting: mean trials, expanded and total nodes per planning step, average speed,
near-miss and collision rates over the episodes, with bootstrap 95% intervals; printed as a
Markdown table and written as JSON. Episodes run through `closedloop.py`'s runner on the local
executor (one thread per worker).

Usage: ``python bench/despot_study.py [--episodes 10] [--models cv ca knn lstm] [--node-cap 400]
[--workers 2] [--store data/demo] [--out bench/results/despot_study.json]``
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
from wm_bench.conf import CONF_DIR  # noqa: E402

from _machine import machine  # noqa: E402  (bench/ is on sys.path when run as a script)

REPO = Path(__file__).resolve().parents[1]
SETTINGS = (("fixed_prediction", None), ("fixed_planning", 30), ("fixed_planning", 3), ("fixed_planning", 1))
STEP_STATS = ("plan_trials", "plan_expanded", "plan_nodes", "plan_budget_calls", "plan_default_policy")
EPISODE_METRICS = ("avg_speed", "near_miss_rate", "collision_rate", "collision")


def _config(model: str, experiment: str, tick: int | None, args: argparse.Namespace) -> dict:
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from wm_bench.closedloop.runner import run_config
    from wm_bench.closedloop.runner import register_resolvers

    register_resolvers()
    over = ["planner=despot", f"model={model}", f"experiment={experiment}", "clock=virtual", "profile=paper",
            f"split={args.split}", "rerun.enabled=false", f"planner.node_cap={args.node_cap}",
            f"episode.time_limit={args.time_limit}"]
    if tick is not None:
        over.append(f"tick_rate={tick}")
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        cfg = compose("closedloop", overrides=over)
    return run_config(OmegaConf.to_container(cfg, resolve=True))


def _step_means(out: Path) -> dict[str, np.ndarray]:
    """Per episode, the mean over its planning steps of each search statistic."""
    import pandas as pd

    res: dict[str, list[float]] = {k: [] for k in STEP_STATS}
    for f in sorted((out / "episodes").glob("*/steps.parquet")):
        st = pd.read_parquet(f)
        st = st[st["predictor_calls"] > 0]
        for k in STEP_STATS:
            res[k].append(float(st[k].mean()) if k in st and len(st) else np.nan)
    return {k: np.array(v) for k, v in res.items()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", nargs="+", default=["cv", "ca", "knn", "lstm"])
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--node-cap", type=int, default=400)
    ap.add_argument("--time-limit", type=float, default=60.0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--store", type=Path, default=REPO / "data" / "demo")
    ap.add_argument("--split", default="val")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "despot_study.json")
    args = ap.parse_args()
    os.chdir(REPO)
    from wm_bench.closedloop.runner import episode_ids, run_closed_loop
    from wm_bench.closedloop.summary import read_results
    from wm_bench.data.store import ScenarioStore
    from wm_bench.exec import make_executor
    from wm_bench.metrics.summary import bootstrap_ci

    rows, t_all = [], time.perf_counter()
    with make_executor("local", args.workers) as ex:
        for model in args.models:
            for experiment, tick in SETTINGS:
                cfg = {**_config(model, experiment, tick, args), "max_episodes": args.episodes}
                label = experiment if tick is None else f"{experiment}@{tick}Hz"
                out = REPO / "outputs" / "despot_study" / model / label
                t0 = time.perf_counter()
                run_closed_loop({**cfg, "resume": True}, args.store, out, ex, progress=False)
                per_ep = read_results(out, episode_ids(ScenarioStore(args.store), args.split, args.episodes))
                vals = {k: np.array([np.nan if r.get(k) is None else r[k] for r in per_ep], float)
                        for k in EPISODE_METRICS}
                vals.update(_step_means(out))
                row = {"model": model, "setting": label, "episodes": len(per_ep), "seconds": time.perf_counter() - t0}
                for k, v in vals.items():
                    row[k] = dict(zip(("mean", "lo", "hi"), bootstrap_ci(v)))
                rows.append(row)
                print(json.dumps({"model": model, "setting": label,
                                  **{k: round(row[k]["mean"], 3) for k in vals}}), flush=True)
    total = time.perf_counter() - t_all
    md = _markdown(rows, total)
    print(md)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"rows": rows, "seconds": total, "node_cap": args.node_cap,
                                    "machine": machine(numpy=np.__version__)}, indent=1) + "\n")
    args.out.with_suffix(".md").write_text(md + "\n")
    print(f"results: {args.out}")


def _markdown(rows: list[dict], seconds: float) -> str:
    cols = ("plan_trials", "plan_expanded", "plan_nodes", "plan_budget_calls", "plan_default_policy", "avg_speed",
            "near_miss_rate", "collision")
    head = "| predictor | setting | n | " + " | ".join(c.removeprefix("plan_") for c in cols) + " |"
    lines = [head, "|---|---|---:|" + "---:|" * len(cols)]
    for r in rows:
        cells = [f"{r[c]['mean']:.3g} [{r[c]['lo']:.3g}, {r[c]['hi']:.3g}]" for c in cols]
        lines.append(f"| {r['model']} | {r['setting']} | {r['episodes']} | " + " | ".join(cells) + " |")
    lines.append(f"\n(collision = fraction of episodes ending in a collision; run time {seconds / 60:.1f} min)")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
