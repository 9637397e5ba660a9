"""The dataset card's tables, from a store and the figures measured on it.

    python bench/dataset_card.py --store DIR [--stats DIR/stats/stats.json] [--ego bench/results/ego_compare.json]
                                 [--time-log generate.log] [--out bench/results/dataset_card.md]

Reads `python -m wm_bench.report.stats` output (`stats.json`), optionally the JSON of
`bench/ego_compare.py` and the output of ``/usr/bin/time -v python -m wm_bench.cli.generate ...``
(wall time, peak memory), and the store itself (manifest, generation.json, disk size). Prints
Markdown: scenarios per split and per map, then per road-user type agents per scenario, speed,
acceleration, exo-exo collisions, off-road and mid-block shares, then the run's facts. Nothing is
typed in by hand: every number comes from those files.
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

TYPES = ("ego", "vehicle", "cyclist", "pedestrian")


def disk_bytes(root: Path) -> int:
    return sum(p.stat().st_size for p in root.rglob("*") if p.is_file() and "index" not in p.relative_to(root).parts)


def time_log(path: Path) -> dict:
    """Wall seconds and peak resident memory from GNU time -v output."""
    text = path.read_text(errors="replace")
    out = {}
    m = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): ([\d:.]+)", text)
    if m:
        parts = [float(x) for x in m.group(1).split(":")]
        out["wall_s"] = sum(v * 60 ** i for i, v in enumerate(reversed(parts)))
    m = re.search(r"Maximum resident set size \(kbytes\): (\d+)", text)
    if m:
        out["peak_rss_mb"] = int(m.group(1)) / 1024
    return out


def pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.2f} %"


def card(store: Path, stats: dict, ego: dict | None, timing: dict | None) -> str:
    man = json.loads((store / "manifest.json").read_text())
    gen = json.loads((store / "generation.json").read_text()) if (store / "generation.json").exists() else {}
    lines = [f"Store `{store.name}`: {stats['num_scenarios']:,} scenarios in {len(man['shards'])} shards, "
             f"{disk_bytes(store) / 1e9:.2f} GB on disk.", ""]
    lines += ["| split | scenarios |", "|---|---:|"]
    lines += [f"| {k} | {v:,} |" for k, v in stats["scenarios_per_split"].items()]
    lines += ["", "| map | scenarios | with an exo-exo collision |", "|---|---:|---:|"]
    for m, n in stats["scenarios_per_map"].items():
        lines.append(f"| {m} | {n:,} | {pct(stats['per_map'][m].get('scenario_exo_collision_rate'))} |")
    lines += ["", "| type | agents | per scenario mean / p50 / p95 | speed mean / p50 / p95 (m/s) | "
              "accel. p50 / p95 (m/s², signed) | in an exo-exo collision | off-road frames / agents | mid-block frames |",
              "|---|---:|---|---|---|---:|---|---:|"]
    for t in TYPES:
        s = stats["overall"]["types"].get(t)
        if not s:
            continue
        a, v, acc, off = s["agents_per_scenario"], s["speed_mps"], s["accel_mps2"], s.get("offroad") or {}
        lines.append(f"| {t} | {s['agents']:,} | {a['mean']:.1f} / {a['median']:.0f} / {a['p95']:.0f} | "
                     f"{v['mean']:.2f} / {v['p50']:.2f} / {v['p95']:.2f} | {acc['p50']:.2f} / {acc['p95']:.2f} | "
                     f"{pct(s.get('exo_collision_agent_rate')) if t != 'ego' else '-'} | "
                     f"{pct(off.get('offroad_frame_rate'))} / {pct(off.get('offroad_agent_rate'))} | "
                     f"{pct(off.get('midblock_frame_rate')) if t == 'pedestrian' else '-'} |")
    facts = [("logging policy (ego)", gen.get("collect", {}).get("ego_policy") or gen.get("collect", {}).get("ego_planner")),
             ("window rule", json.dumps(gen.get("collect", {}).get("window"))),
             ("episodes", f"{gen.get('num_episodes', '?'):,}" if gen else "?"),
             ("episode length (s)", gen.get("collect", {}).get("episode_s")),
             ("frame spacing (s)", gen.get("collect", {}).get("frame_dt"))]
    if timing:
        facts += [("generation wall time", f"{timing.get('wall_s', 0) / 60:.1f} min"),
                  ("peak memory (main process)", f"{timing.get('peak_rss_mb', 0):,.0f} MB")]
    lines += ["", "| run | |", "|---|---|"] + [f"| {k} | {v} |" for k, v in facts]
    if ego:
        md = ego.get("markdown") or {}
        lines += ["", md.get("overall", ""), "", md.get("note", "")]
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--store", type=Path, required=True)
    ap.add_argument("--stats", type=Path, default=None, help="stats.json (default: <store>/stats/stats.json)")
    ap.add_argument("--ego", type=Path, default=None)
    ap.add_argument("--time-log", type=Path, default=None)
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "results" / "dataset_card.md")
    args = ap.parse_args()
    stats = json.loads((args.stats or args.store / "stats" / "stats.json").read_text())
    ego = json.loads(args.ego.read_text()) if args.ego else None
    text = card(args.store, stats, ego, time_log(args.time_log) if args.time_log else None)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    print(text)
    print(f"written: {args.out}")


if __name__ == "__main__":
    main()
