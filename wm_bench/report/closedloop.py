"""`python -m wm_bench.report.closedloop RUN [RUN ...] [--out DIR]`: compare closed-loop runs.

A declared set of runs (folders written by ``closedloop.py``) is scored together: the paper's
driving-performance score P_drive normalises near-miss rate, average speed and mean jerk by their
min and max over **all episodes of all runs compared** (spec/protocol.md 6.7), so it only exists for
such a set, never for one run alone (each run's own summary has `p_drive_fixed` instead). Episodes
are compared on the scenarios every run finished, without the failed ones. Writes
``comparison.json`` and ``comparison.md`` (method means with bootstrap 95% intervals).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from wm_bench.data.parquet_io import write_bytes_atomic
from wm_bench.metrics.driving import P_DRIVE_METRICS, p_drive, pooled_bounds
from wm_bench.metrics.summary import bootstrap_ci

COLUMNS = ("p_drive", "near_miss_rate", "collision_rate", "avg_speed", "mean_jerk", "ade", "fde", "ade_predlen30",
           "ade_obs20_closest_predlen30", "fde_obs20_closest_predlen30", "temporal_consistency_30")


def load_run(folder: Path) -> tuple[str, dict[str, dict[str, Any]]]:
    """(run label, {episode id: metrics row}) of the finished, not failed episodes of a run folder."""
    from wm_bench.closedloop.summary import read_results

    summary = json.loads((folder / "summary.json").read_text())
    label = f"{summary['planner']}/{summary['model'] or 'none'}"
    rows = {r["episode_id"]: {k: (np.nan if v is None else v) for k, v in r.items()}
            for r in read_results(folder) if not r["failed"]}
    return label, rows


def compare(folders: Sequence[Path], seed: int = 0) -> dict[str, Any]:
    runs = {}
    for f in folders:
        label, rows = load_run(Path(f))
        while label in runs:  # two runs of one planner/model (other settings): keep both
            label += "'"
        runs[label] = rows
    common = sorted(set.intersection(*(set(r) for r in runs.values()))) if runs else []
    if not common:
        raise ValueError("the runs share no finished episode: compare runs over the same scenarios")
    values = {lab: {m: np.array([rows[e].get(m, np.nan) for e in common], np.float64) for m in P_DRIVE_METRICS}
              for lab, rows in runs.items()}
    bounds = pooled_bounds(values)
    table: dict[str, dict[str, Any]] = {}
    for lab, rows in runs.items():
        col = {"p_drive": p_drive(values[lab], bounds)}
        for m in COLUMNS[1:]:
            col[m] = np.array([rows[e].get(m, np.nan) for e in common], np.float64)
        table[lab] = {m: dict(zip(("mean", "ci_lo", "ci_hi"), bootstrap_ci(v, seed=seed))) for m, v in col.items()}
    return {"runs": {lab: str(f) for lab, f in zip(runs, folders)}, "episodes": len(common), "bounds": bounds,
            "metrics": table}


def markdown(result: dict[str, Any]) -> str:
    head = "| run | " + " | ".join(COLUMNS) + " |"
    lines = [f"### Closed-loop comparison over {result['episodes']} common episodes", "", head,
             "|---|" + "---:|" * len(COLUMNS)]
    for lab, m in result["metrics"].items():
        cells = [f"{m[c]['mean']:.3g} [{m[c]['ci_lo']:.3g}, {m[c]['ci_hi']:.3g}]" for c in COLUMNS]
        lines.append(f"| {lab} | " + " | ".join(cells) + " |")
    lines += ["", "P_drive bounds (pooled over every episode of every run): "
              + ", ".join(f"{k} [{lo:.3g}, {hi:.3g}]" for k, (lo, hi) in result["bounds"].items())]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, default=Path("outputs/report/closedloop"))
    args = ap.parse_args(argv)
    for f in args.runs:
        if not (f / "summary.json").is_file():
            print(f"{f}: no summary.json (not a closedloop.py run folder)", file=sys.stderr)
            return 2
    result = compare(args.runs)
    args.out.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(args.out / "comparison.json", (json.dumps(result, indent=1) + "\n").encode())
    md = markdown(result)
    write_bytes_atomic(args.out / "comparison.md", (md + "\n").encode())
    print(md)
    print(f"written: {(args.out / 'comparison.json').resolve()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
