"""Closed-loop scale-out: the same episodes with the local and the Ray executor, 1 and 2 workers.

    python bench/closedloop_scaleout.py --store DIR [--episodes 8] [--planner rvo] [--model cv]

Each run is ``closedloop.py`` as a user runs it (a subprocess, its own output folder), timed end to
end. The worlds must not depend on how episodes are spread: every episode's frames and predictions
tables are compared byte for byte across runs (the steps table holds wall-clock timings and
differs). Episodes per minute per worker give the projection for a cluster of N workers
(episodes are independent; the start-up, measured as the 1-worker wall time beyond its episodes'
own wall time, is added once). Prints and writes bench/results/closedloop_scaleout.json.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
TABLES = ("frames.parquet", "predictions.parquet")


def digests(out: Path) -> dict[str, str]:
    """sha256 of every episode's frames and predictions tables, by episode/table."""
    found = {}
    for table in TABLES:
        for path in sorted(out.rglob(table)):
            found[str(path.parent.relative_to(out) / table)] = hashlib.sha256(path.read_bytes()).hexdigest()
    return found


def episode_wall(out: Path) -> float:
    return sum(json.loads(p.read_text()).get("wall_s", 0.0) for p in out.rglob("meta.json"))


def run(store: Path, out: Path, executor: str, workers: int, args: argparse.Namespace) -> dict:
    cmd = [sys.executable, str(REPO / "closedloop.py"), f"planner={args.planner}", f"model={args.model}",
           f"ckpt={args.ckpt}", f"store={store}", f"split={args.split}", f"max_episodes={args.episodes}",
           f"exec={executor}", f"exec.workers={workers}", f"out={out}", "rerun.enabled=false"]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    t = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=REPO)
    wall = time.perf_counter() - t
    if done.returncode:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{done.stderr[-3000:]}")
    d = digests(out)
    episodes = len(list(out.rglob("meta.json")))
    return {"executor": executor, "workers": workers, "episodes": episodes, "wall_s": round(wall, 1),
            "episode_wall_s": round(episode_wall(out), 1), "episodes_per_min": round(60 * episodes / wall, 2),
            "digests": d}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--store", type=Path, required=True)
    ap.add_argument("--episodes", type=int, default=8)
    ap.add_argument("--planner", default="rvo")
    ap.add_argument("--model", default="cv")
    ap.add_argument("--split", default="val")
    ap.add_argument("--ckpt", default="null", help="ckpt= of closedloop.py (null: an analytic model)")
    ap.add_argument("--cluster", type=int, nargs="*", default=[8, 32, 128])
    ap.add_argument("--study-episodes", type=int, default=50 * 8, help="episodes of the projection")
    ap.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "closedloop_scaleout.json")
    args = ap.parse_args()
    runs = []
    with tempfile.TemporaryDirectory(prefix="bench_cl_scaleout") as tmp:
        for ex, w in (("local", 1), ("local", 2), ("ray", 1), ("ray", 2)):
            r = run(args.store.resolve(), Path(tmp) / f"{ex}{w}", ex, w, args)
            runs.append(r)
            print(f"{ex}, {w} worker(s): {r['episodes']} episodes in {r['wall_s']} s ({r['episodes_per_min']}/min)",
                  flush=True)
    identical = all(r["digests"] == runs[0]["digests"] and r["digests"] for r in runs)
    one = runs[0]
    startup = max(one["wall_s"] - one["episode_wall_s"], 0.0)
    per_episode = one["episode_wall_s"] / max(one["episodes"], 1)
    cluster = {str(n): round((startup + args.study_episodes * per_episode / n) / 60, 2) for n in args.cluster}
    result = {"bench": "closedloop_scaleout", "store": str(args.store), "planner": args.planner, "model": args.model,
              "identical_frames_and_predictions": identical, "startup_s": round(startup, 1),
              "episode_s": round(per_episode, 2), "speedup_2_over_1": {
                  ex: round(next(r["wall_s"] for r in runs if r["executor"] == ex and r["workers"] == 1)
                            / next(r["wall_s"] for r in runs if r["executor"] == ex and r["workers"] == 2), 2)
                  for ex in ("local", "ray")},
              "cluster_minutes_for_study_episodes": {"episodes": args.study_episodes, **cluster},
              "runs": [{k: v for k, v in r.items() if k != "digests"} for r in runs],
              "load_average_at_end": [round(x, 2) for x in os.getloadavg()]}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps({k: v for k, v in result.items() if k != "runs"}, indent=1))
    print(f"written: {args.out}")


if __name__ == "__main__":
    main()
