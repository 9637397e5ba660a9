"""What the logging ego changes in a scenario store: ego speed, stops, lane changes, distance kept,
exo-exo collisions and the other road users' reactions near the ego, store against store.

    python bench/ego_compare.py --stores DIR [DIR ...] [--names NAME ...] [--split all|val|...]
                                [--boot 2000] [--seed 0] [--out bench/results/ego_compare.json]

Each store is read in one streaming pass (`wm_bench.metrics.ego_behaviour`, which defines every
figure); a store is readable once its manifest exists, and only the shards its manifest lists are
read (a store still being written is read as far as it is complete; the JSON records how many
scenarios were read). Prints a Markdown table with the stores as columns: each mean with its
95% percentile bootstrap interval over episodes (the windows of one generated episode share its
seed and are resampled together; fixed seed); with two stores, a last column gives the second
minus the first with its own interval (the stores resampled independently).
Then a per-map table of the main figures. Writes the full statistics, the tables and the machine
to `--out`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
sys.path.insert(0, str(Path(__file__).resolve().parent))  # _machine

# (label, where, key, format): where "fig" is a bootstrapped ratio ("figures"), "diff" likewise for
# the two-store column; "hist" a histogram summary (key "name.stat"); "count" a plain count.
ROWS: list[tuple[str, str, str, str]] = [
    ("scenarios", "count", "num_scenarios", "d"),
    ("ego frames", "count", "ego_frames", "d"),
    ("ego distance (km)", "count", "ego_distance_km", ".1f"),
    ("ego speed mean (m/s)", "fig", "ego_speed_mean_mps", ".2f"),
    ("ego speed p50 (m/s)", "hist", "ego_speed_mps.p50", ".2f"),
    ("ego speed p95 (m/s)", "hist", "ego_speed_mps.p95", ".2f"),
    ("ego abs. acceleration mean (m/s²)", "fig", "ego_abs_accel_mean_mps2", ".3f"),
    ("ego acceleration p5 (m/s²)", "hist", "ego_accel_mps2.p5", ".2f"),
    ("ego acceleration p95 (m/s²)", "hist", "ego_accel_mps2.p95", ".2f"),
    ("stopped frames (share)", "fig", "stop_frame_rate", ".3f"),
    ("stop events / scenario", "fig", "stop_events_per_scenario", ".3f"),
    ("stop events / min", "fig", "stop_events_per_min", ".3f"),
    ("lane changes / scenario", "fig", "lane_changes_per_scenario", ".3f"),
    ("lane changes / km", "fig", "lane_changes_per_km", ".2f"),
    ("lane changes left / right", "lr", "lane_changes", ""),
    ("ego frames on a lane (share)", "count", "ego_lane_frame_rate", ".3f"),
    ("frames with a road user ahead (share)", "fig", "lead_frame_rate", ".3f"),
    ("gap to it, mean (m)", "fig", "gap_mean_m", ".2f"),
    ("gap to it, p5 (m)", "hist", "gap_m.p5", ".2f"),
    ("time headway mean (s)", "fig", "headway_mean_s", ".2f"),
    ("time headway p50 (s)", "hist", "headway_s.p50", ".2f"),
    ("frames with a vehicle ahead (share)", "fig", "vehicle_lead_frame_rate", ".3f"),
    ("gap to the vehicle, mean (m)", "fig", "vehicle_gap_mean_m", ".2f"),
    ("gap to the vehicle, p5 (m)", "hist", "vehicle_gap_m.p5", ".2f"),
    ("vehicle time headway mean (s)", "fig", "vehicle_headway_mean_s", ".2f"),
    ("exo-exo collision agent rate", "fig", "exo_collision_agent_rate", ".4f"),
    ("scenarios with an ego collision (share)", "fig", "ego_collision_scenario_rate", ".3f"),
    ("exo frames within 10 m of the ego (share)", "fig", "all_near_frame_share", ".3f"),
]
for _g, _name in (("all", "exo"), ("vehicle", "exo vehicles"), ("cyclist", "cyclists"), ("pedestrian", "pedestrians")):
    ROWS += [
        (f"{_name}: acceleration near / far (m/s²)", "pair", f"{_g}_accel_mean_mps2", ".3f"),
        (f"{_name}: acceleration near − far (m/s²)", "fig", f"{_g}_accel_mean_mps2_near_minus_far", ".3f"),
        (f"{_name}: deceleration near / far (m/s²)", "pair", f"{_g}_decel_mean_mps2", ".3f"),
        (f"{_name}: deceleration near − far (m/s²)", "fig", f"{_g}_decel_mean_mps2_near_minus_far", ".3f"),
        (f"{_name}, settled: acceleration near / far (m/s²)", "pair", f"settled_{_g}_accel_mean_mps2", ".3f"),
        (f"{_name}, settled: acceleration near − far (m/s²)", "fig",
         f"settled_{_g}_accel_mean_mps2_near_minus_far", ".3f"),
        (f"{_name}, settled: deceleration near − far (m/s²)", "fig",
         f"settled_{_g}_decel_mean_mps2_near_minus_far", ".3f"),
        (f"{_name}, settled: speed near − far (m/s)", "fig", f"settled_{_g}_speed_mean_mps_near_minus_far", ".3f"),
    ]
PER_MAP_FIGURES = [("scenarios", None), ("speed (m/s)", "ego_speed_mean_mps"), ("stopped", "stop_frame_rate"),
                   ("stops/scen.", "stop_events_per_scenario"), ("lane ch./scen.", "lane_changes_per_scenario"),
                   ("gap (m)", "gap_mean_m"), ("veh. gap (m)", "vehicle_gap_mean_m"),
                   ("exo-exo coll.", "exo_collision_agent_rate"),
                   ("exo accel near-far", "all_accel_mean_mps2_near_minus_far"),
                   ("settled exo accel near-far", "settled_all_accel_mean_mps2_near_minus_far")]


def _fmt(v, spec: str) -> str:
    return "–" if v is None else format(v, spec)


def _ci(fig: dict, spec: str) -> str:
    lo, hi = fig["ci"]
    text = _fmt(fig["value"], spec)
    return text if lo is None else f"{text} [{format(lo, spec)}, {format(hi, spec)}]"


def _cell(summary: dict, where: str, key: str, spec: str) -> str:
    if where == "count":
        return _fmt(summary[key], spec)
    if where == "fig":
        return _ci(summary["figures"][key], spec)
    if where == "pair":
        f = summary["figures"]
        return f"{_fmt(f[key + '_near']['value'], spec)} / {_fmt(f[key + '_far']['value'], spec)}"
    if where == "lr":
        return f"{summary[key]['left']} / {summary[key]['right']}"
    name, stat = key.split(".")
    return _fmt(summary[name][stat], spec)


def main_table(names: list[str], summaries: list[dict], diff: dict | None) -> str:
    head = ["figure", *names] + ([f"{names[1]} − {names[0]}"] if diff else [])
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for label, where, key, spec in ROWS:
        cells = [_cell(s, where, key, spec) for s in summaries]
        if diff:
            cells.append(_ci(diff[key], spec) if where == "fig" else "")
        lines.append("| " + " | ".join([label, *cells]) + " |")
    return "\n".join(lines)


def per_map_table(names: list[str], stats: list[dict]) -> str:
    head = ["store", "map", *(label for label, _ in PER_MAP_FIGURES)]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for name, st in zip(names, stats):
        for m, s in st["per_map"].items():
            cells = [str(s["num_scenarios"]) if key is None else _fmt(s["figures"][key]["value"], ".3f")
                     for _, key in PER_MAP_FIGURES]
            lines.append("| " + " | ".join([name, m, *cells]) + " |")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--stores", nargs="+", type=Path, required=True)
    ap.add_argument("--names", nargs="+", help="column names (default: the stores' folder names)")
    ap.add_argument("--split", default="all", help="a split name, or 'all' (default)")
    ap.add_argument("--boot", type=int, default=2000, help="bootstrap resamples (0: none)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results" / "ego_compare.json")
    args = ap.parse_args()
    names = args.names or [p.name for p in args.stores]
    if len(names) != len(args.stores):
        ap.error(f"{len(names)} names for {len(args.stores)} stores")
    split = None if args.split == "all" else args.split

    import numpy as np
    from _machine import machine

    import wm_bench
    from wm_bench.data.parquet_io import write_bytes_atomic
    from wm_bench.data.store import ScenarioStore
    from wm_bench.metrics.ego_behaviour_summary import bootstrap_differences, ego_behaviour_accumulate

    runs, stats, seconds = [], [], []
    for name, root in zip(names, args.stores):
        t0 = time.perf_counter()
        # one pass in store order: two decoded shards are enough (the default cache keeps 64)
        store = ScenarioStore(root, cache_shards=2)  # raises, naming the file, without a manifest
        run = ego_behaviour_accumulate(store, split)
        stats.append(run.summary(args.boot, args.seed))
        seconds.append(round(time.perf_counter() - t0, 2))
        runs.append(run)
        print(f"{name}: {stats[-1]['num_scenarios']} scenarios ({split or 'all splits'}) of {root} "
              f"in {seconds[-1]:.1f} s; logging policies {stats[-1]['logging_policies']}", flush=True)
        if not stats[-1]["num_scenarios"]:
            print(f"warning: {root} has no scenario in split {split!r} (its splits: {store.splits()})", flush=True)
    diff = None
    if len(runs) == 2:
        diff = bootstrap_differences(runs[0].episode_rows(), runs[1].episode_rows(), args.boot, seed=args.seed)
    summaries = [s["overall"] for s in stats]
    table = main_table(names, summaries, diff)
    maps = per_map_table(names, stats)
    episodes = ", ".join(f"{n} {s['overall']['bootstrap_episodes']}" for n, s in zip(names, stats))
    note = (f"Values with [95% percentile bootstrap interval over episodes ({episodes}; an episode's windows "
            f"are resampled together), {args.boot} resamples, seed {args.seed}]; near = within 10 m of the "
            f"ego, far = beyond 30 m (centre distance); settled = each exo track's first 3 s in the window left "
            f"out (agents that just entered accelerate, and most enter far from the ego).")
    print()
    print(table)
    print()
    print(note)
    print()
    print(maps)
    result = {"bench": "ego_compare", "split": args.split, "bootstrap_resamples": args.boot, "seed": args.seed,
              "stores": {n: {"path": str(p), "seconds": s, "stats": st}
                         for n, p, s, st in zip(names, args.stores, seconds, stats)},
              "difference": None if diff is None else {"of": f"{names[1]} - {names[0]}", "figures": diff},
              "markdown": {"overall": table, "per_map": maps, "note": note},
              "wm_bench": str(Path(wm_bench.__file__).parent), "machine": machine(numpy=np.__version__)}
    out = args.out
    write_bytes_atomic(out, (json.dumps(result, indent=1, allow_nan=False) + "\n").encode())
    print(f"\nwritten: {out}")


if __name__ == "__main__":
    main()
