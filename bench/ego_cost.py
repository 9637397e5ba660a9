"""The two logging egos' cost: CPU seconds per episode of the DESPOT ego (data=alignment) against the
GAMMA ego (data=alignment_gamma), measured in alternating pairs in one process.

    python bench/ego_cost.py [--episodes 6] [--pairs 3] [--trees] [--out bench/results/ego_cost.json]
    python bench/ego_cost.py --despot demo --despot-set logging=despot_gamma --gamma demo   # the demo maps

Each measurement generates the same first `--episodes` episodes of the preset (seed 0, maps drawn
as the preset draws them) in this process (exec workers=0) into a fresh folder, and takes the
process CPU time of the `generate` call (maps written and numba warmed before). Pairs alternate
GAMMA, DESPOT, GAMMA, DESPOT, ... so that a change in the machine's load reaches both; the figure
is each pair's ratio and their median. Issue 13's target: DESPOT at most 10x the GAMMA ego.

Trees per planning step (`--trees`, untimed, after the pairs): the DESPOT preset's episodes once
more with every search's `stats()` kept (the store keeps the command only), their means and why
the searches ended, beside the release's gamma_1threads trees (protocol 7.3).
The wm_bench imported is whatever Python finds first (PYTHONPATH=<worktree> to time another commit).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

TARGET_RATIO = 10.0
RELEASE_TREES = {"depth": 6.09, "trials": 20.4, "expanded": 43.2, "nodes": 111.3}  # gamma_1threads, protocol 7.3


def measure(cfg, root: Path) -> dict:
    """CPU and wall seconds of generating `cfg` in this process into `root` (its maps parsed and
    written first, untimed: a fixed cost of any run, which `generate` then finds in the store)."""
    from wm_bench.closedloop.collection.generate import generate, load_map
    from wm_bench.data.store import ScenarioStore, StoreWriter
    from wm_bench.exec import make_executor

    writer = StoreWriter(root)
    for name in cfg.maps:
        writer.write_map(load_map(name, cfg.map_dirs))
    c0, w0 = time.process_time(), time.perf_counter()
    with make_executor("local", 0) as ex:
        generate(cfg, root, ex, progress=False)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    return {"cpu_s": round(cpu, 3), "wall_s": round(wall, 3), "scenarios": len(ScenarioStore(root)),
            "cpu_s_per_episode": round(cpu / cfg.num_episodes, 4)}


def warm(cfg, tmp: Path, key: str) -> None:
    """One episode of each preset, untimed: numba's cache loads and map rasters are fixed costs."""
    import dataclasses

    measure(dataclasses.replace(cfg, num_episodes=1, episodes_per_shard=1), tmp / f"warm-{key}")


def trees(cfg, root: Path) -> dict:
    """Mean search statistics per planning step of generating `cfg` (untimed), and the stop reasons."""
    from collections import Counter

    from wm_bench.closedloop.planning.despot import search

    kept, stats = [], search.Search.stats

    def keep(self):
        out = stats(self)
        kept.append(out)
        return out

    search.Search.stats = keep
    try:
        measure(cfg, root)
    finally:
        search.Search.stats = stats
    means = {k: round(statistics.fmean(s[k] for s in kept), 2) for k in ("trials", "expanded", "nodes", "depth",
                                                                       "tree_calls", "rollout_calls")}
    stops = Counter(search.STOP_REASONS[int(s["stop"])] for s in kept)
    return {"steps": len(kept), **means, "stop": dict(stops), "release": RELEASE_TREES}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--episodes", type=int, default=6)
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--despot", default="alignment", help="the DESPOT-ego preset")
    ap.add_argument("--gamma", default="alignment_gamma", help="the GAMMA-ego preset")
    ap.add_argument("--despot-set", nargs="*", default=[], metavar="OVERRIDE",
                    help="Hydra overrides for the DESPOT run, e.g. --despot demo --despot-set logging=despot_gamma")
    ap.add_argument("--trees", action="store_true", help="also the DESPOT trees per planning step (untimed)")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "ego_cost.json"))
    args = ap.parse_args()

    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from _machine import machine
    from generate import load_preset

    import wm_bench

    def load(preset: str, extra: list[str] = ()):
        return load_preset(preset, [f"data.num_episodes={args.episodes}", f"data.episodes_per_shard={args.episodes}",
                                    *extra])

    cfgs = {"gamma": load(args.gamma), "despot": load(args.despot, args.despot_set)}
    pairs = []
    with tempfile.TemporaryDirectory(prefix="bench_ego_cost") as tmp:
        for key, cfg in cfgs.items():
            warm(cfg, Path(tmp), key)
        for i in range(args.pairs):
            pair = {k: measure(cfg, Path(tmp) / f"{k}-{i}") for k, cfg in cfgs.items()}
            pair["ratio"] = round(pair["despot"]["cpu_s_per_episode"] / pair["gamma"]["cpu_s_per_episode"], 2)
            pairs.append(pair)
            print(f"pair {i}: GAMMA ego {pair['gamma']['cpu_s_per_episode']:.3f} CPU-s/episode, DESPOT ego "
                  f"{pair['despot']['cpu_s_per_episode']:.3f} ({pair['despot']['scenarios']} scenarios): "
                  f"{pair['ratio']:.2f}x", flush=True)
        tree = trees(cfgs["despot"], Path(tmp) / "trees") if args.trees else None
    ratio = statistics.median(p["ratio"] for p in pairs)
    print(f"median ratio {ratio:.2f}x (target <= {TARGET_RATIO:.0f}x: {'met' if ratio <= TARGET_RATIO else 'NOT met'})")
    if tree is not None:
        print(f"trees per step over {tree['steps']} steps: " + ", ".join(
            f"{k} {tree[k]} (release {RELEASE_TREES[k]})" if k in RELEASE_TREES else f"{k} {tree[k]}"
            for k in ("trials", "expanded", "nodes", "depth", "tree_calls", "rollout_calls")) + f"; stop {tree['stop']}")
    result = {"bench": "ego_cost", "episodes": args.episodes, "presets": {"despot": [args.despot, *args.despot_set], "gamma": args.gamma},
              "wm_bench": str(Path(wm_bench.__file__).parent), "machine": machine(), "pairs": pairs,
              "median_ratio": ratio, "target_ratio": TARGET_RATIO, "trees": tree}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"written: {out}")


if __name__ == "__main__":
    main()
