"""Generation throughput: scenarios per second with the local executor (1 and 2 workers), and the
projected wall time of the 60,000-scenario Alignment run on this machine.

    python bench/generate.py [--data alignment] [--episodes 32] [--workers 1 2] [--executors local ray]
                             [--set KEY=VALUE ...]

Each measurement generates a fresh store in a temporary folder with the preset's config (only the
episode count and shard size changed) and times the whole `generate` call (worker start-up, map
loading and writing included; the numba cache already warm). The start-up is the wall time beyond
the workers' busy time, and the projection is start-up + 60,000 / the steady rate. The machine is
shared: the load average is recorded with the figures. Prints and writes bench/results/generate.json.

With more than one executor (``--executors local ray``: Ray on a loopback cluster it starts) every
run cuts the same shards (episodes / 4 each), and the shards' checksums are compared across all
runs: the store must be the same bytes whatever the executor and the number of workers. The
projection for a cluster of N workers scales the best steady rate per worker linearly (shards
are independent) and adds the start-up measured here.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import sys
import tempfile
import time
from wm_bench.conf import CONF_DIR
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

TARGET_SCENARIOS = 60_000
TARGET_MINUTES = 45.0


def load_preset(name: str, overrides: list[str]):
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from wm_bench.closedloop.collection.generate import GenerateConfig

    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        cfg = compose("generate", overrides=[f"data={name}", *overrides])
    return GenerateConfig.from_dict(OmegaConf.to_container(cfg.data, resolve=True))


def measure(cfg, workers: int, tmp: Path, executor: str = "local") -> dict:
    from wm_bench.closedloop.collection.generate import generate, load_map, warm_simulator
    from wm_bench.sim.registry import params_loader_named, simulator_named
    from wm_bench.data.store import ScenarioStore, StoreWriter
    from wm_bench.exec import make_executor

    root = tmp / f"{executor}{workers}"
    # Maps written and the numba cache warmed outside the timed call (fixed costs of any run).
    writer = StoreWriter(root)
    graphs = [load_map(m, cfg.map_dirs) for m in cfg.maps]
    for g in graphs:
        writer.write_map(g)
    params = params_loader_named(cfg.params_loader)(dict(cfg.sim) or None)
    warm_simulator(graphs[0], params, simulator_named(cfg.simulator), cfg.collect.frame_dt)
    shard_s = []
    t0 = time.perf_counter()
    options = {"temp_dir": tempfile.mkdtemp(prefix="wmb_ray_", dir="/tmp")} if executor == "ray" else {}
    with make_executor(executor, workers, **options) as ex:
        summary = generate(cfg, root, ex, progress=False, on_shard=lambda r: shard_s.append(r.seconds))
    wall = time.perf_counter() - t0
    store = ScenarioStore(root)
    n = len(store)
    checksums = {name: {t: f["sha256"] for t, f in entry["files"].items()}
                 for name, entry in store.manifest["shards"].items()}
    # Shard time is measured in the workers; what the wall time has beyond it per worker is start-up
    # (spawn, imports, numba cache loads, map rasters), paid once per run.
    busy = sum(shard_s) / workers
    startup = max(wall - busy, 0.0)
    return {"executor": executor, "workers": workers, "episodes": cfg.num_episodes, "checksums": checksums, "scenarios": n, "shards": summary.written,
            "wall_s": round(wall, 2), "startup_s": round(startup, 2), "scenarios_per_s": round(n / wall, 3),
            "steady_scenarios_per_s": round(n / busy, 3),
            "sim_s_per_wall_s": round(cfg.num_episodes * cfg.collect.episode_s / busy, 1),
            "scenarios_per_episode": round(n / max(cfg.num_episodes, 1), 3)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--data", default="alignment", help="conf/data preset (default: alignment)")
    ap.add_argument("--episodes", type=int, default=32, help="episodes per measurement")
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--executors", nargs="+", default=["local"], choices=["local", "ray"])
    ap.add_argument("--cluster", type=int, nargs="*", default=[8, 32, 128], help="projected cluster sizes (workers)")
    ap.add_argument("--set", nargs="*", default=[], metavar="KEY=VALUE",
                    help="Hydra overrides of the preset, e.g. data.window.min_separation=25")
    ap.add_argument("--out", default=str(REPO / "bench" / "results" / "generate.json"))
    args = ap.parse_args()

    base = load_preset(args.data, args.set)
    runs = []
    with tempfile.TemporaryDirectory(prefix="bench_generate") as tmp:
        compare = len(args.executors) > 1
        for ex, w in [(ex, w) for ex in args.executors for w in args.workers]:
            per_shard = args.episodes // 4 if compare else args.episodes // (2 * w)
            cfg = dataclasses.replace(base, num_episodes=args.episodes, episodes_per_shard=max(1, per_shard))
            r = measure(cfg, w, Path(tmp), ex)
            runs.append(r)
            print(f"{ex}, {w} worker(s): {r['scenarios']} scenarios from {r['episodes']} episodes in {r['wall_s']:.1f} s "
                  f"= {r['scenarios_per_s']:.2f} scenarios/s; after {r['startup_s']:.1f} s of start-up "
                  f"{r['steady_scenarios_per_s']:.2f} scenarios/s ({r['sim_s_per_wall_s']:.0f} sim-s per s)")
    identical = None
    if len(args.executors) > 1:
        identical = all(r["checksums"] == runs[0]["checksums"] for r in runs)
        print(f"same bytes from every executor and worker count: {identical}")
    best = max(runs, key=lambda r: r["steady_scenarios_per_s"])
    per_worker = max(r["steady_scenarios_per_s"] / r["workers"] for r in runs)
    cluster = {str(n): round((best["startup_s"] + TARGET_SCENARIOS / (per_worker * n)) / 60, 1) for n in args.cluster}
    print(f"projected minutes for {TARGET_SCENARIOS} scenarios on N workers: {cluster} "
          f"({per_worker:.2f} scenarios/s per worker)")
    minutes = (best["startup_s"] + TARGET_SCENARIOS / best["steady_scenarios_per_s"]) / 60
    episodes_needed = TARGET_SCENARIOS / max(best["scenarios_per_episode"], 1e-9)
    print(f"projected for {TARGET_SCENARIOS} scenarios with {best['workers']} worker(s): {minutes:.1f} min "
          f"(~{episodes_needed:.0f} episodes; target < {TARGET_MINUTES:.0f} min: "
          f"{'met' if minutes < TARGET_MINUTES else 'NOT met'})")
    result = {
        "bench": "generate", "data": args.data, "overrides": args.set, "maps": list(base.maps), "window_policy": base.collect.window.kind,
        "episode_s": base.collect.episode_s, "frame_dt": base.collect.frame_dt, "checkpoint_every": base.collect.checkpoint_every,
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform(),
                    "load_average_at_end": [round(x, 2) for x in os.getloadavg()]},
        "identical_bytes": identical, "cluster_minutes": cluster, "scenarios_per_s_per_worker": round(per_worker, 3),
        "runs": runs, "projection": {"scenarios": TARGET_SCENARIOS, "workers": best["workers"],
                                     "minutes": round(minutes, 1), "episodes": round(episodes_needed),
                                     "target_minutes": TARGET_MINUTES, "met": minutes < TARGET_MINUTES},
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"written: {out}")


if __name__ == "__main__":
    main()
