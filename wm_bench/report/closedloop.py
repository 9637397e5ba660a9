"""`python -m wm_bench.report.closedloop RUN [RUN ...] [--out DIR]`: compare closed-loop runs.

A declared set of runs (folders written by ``closedloop.py``) is scored together: the paper's
driving-performance score P_drive normalises near-miss rate, average speed and mean jerk by their
min and max over **all episodes of all runs compared** (spec/protocol.md 6.7), so it only exists for
such a set, never for one run alone (each run's own summary has `p_drive_fixed` instead).

Episodes are compared on the scenarios every run **attempted** (finished or failed): a predictor
that fails on the hard scenarios keeps them in the comparison, scored by the failure rule
(docs/metrics.md): a failed episode is a failed drive, so each P_drive term takes the worst value
of the pooled bounds (it scores 0) and it counts as a collision; the metrics it never produced
(its prediction errors, speed, jerk) are missing, and each mean shows its n. Scenarios that some
run did not attempt are left out and listed. Writes ``comparison.json`` and ``comparison.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from wm_bench.data.parquet_io import write_bytes_atomic
from wm_bench.metrics.driving import P_DRIVE_METRICS, p_drive_of, p_drive_parts, pooled_bounds
from wm_bench.metrics.summary import bootstrap_ci

COLUMNS = ("p_drive", "near_miss_rate", "collision_rate", "avg_speed", "mean_jerk", "ade", "fde", "ade_predlen30",
           "ade_obs20_closest_predlen30", "fde_obs20_closest_predlen30", "temporal_consistency_30")


def load_run(folder: Path) -> tuple[str, dict[str, dict[str, Any]]]:
    """(run label, {episode id: result row}) of every episode of a run folder, failed ones included."""
    from wm_bench.closedloop.summary import read_results

    summary = json.loads((folder / "summary.json").read_text())
    label = f"{summary['planner']}/{summary['model'] or 'none'}"
    rows = {r["episode_id"]: {k: (np.nan if v is None else v) for k, v in r.items()} for r in read_results(folder)}
    return label, rows


def _failure_counts(rows: dict[str, dict[str, Any]], ids: list[str]) -> dict[str, Any]:
    failed = [e for e in ids if rows[e].get("failed")]
    return {"episodes": len(ids), "failed": len(failed), "failure_rate": len(failed) / len(ids) if ids else np.nan,
            "reasons": dict(Counter(str(rows[e].get("end_reason")) for e in failed))}


def pooled_driving(runs: dict[str, dict[str, dict[str, Any]]], common: list[str]
                   ) -> tuple[dict[str, tuple[float, float]], dict[str, dict[str, np.ndarray]], dict[str, np.ndarray]]:
    """(bounds, scores, failed) of a declared set of runs ({label: {episode id: row}}) on their
    `common` episodes: the P_drive bounds pooled over the episodes that drove to their end (the
    release's min / max over all episodes of all methods), each run's [E] safety, efficiency,
    comfort and p_drive, a failed episode scoring the worst bound on each term, and [E] failed flags."""
    failed = {lab: np.array([bool(rows[e].get("failed")) for e in common]) for lab, rows in runs.items()}
    values = {lab: {m: np.array([np.nan if rows[e].get("failed") else rows[e].get(m, np.nan) for e in common],
                                np.float64) for m in P_DRIVE_METRICS} for lab, rows in runs.items()}
    bounds = pooled_bounds(values)
    scores = {}
    for lab in runs:
        for m, better in P_DRIVE_METRICS.items():
            values[lab][m][failed[lab]] = bounds[m][0] if better == "higher" else bounds[m][1]
        parts = p_drive_parts(values[lab], bounds)
        scores[lab] = {**parts, "p_drive": p_drive_of(parts)}
    return bounds, scores, failed


def compare(folders: Sequence[Path], seed: int = 0) -> dict[str, Any]:
    from wm_bench.closedloop.summary import FAILED_SCORES  # the failure rule, one statement of it

    runs = {}
    for f in folders:
        label, rows = load_run(Path(f))
        while label in runs:  # two runs of one planner/model (other settings): keep both
            label += "'"
        runs[label] = rows
    attempted = [set(r) for r in runs.values()]
    common = sorted(set.intersection(*attempted)) if runs else []
    if not common:
        raise ValueError("the runs share no episode: compare runs over the same scenarios")
    dropped = {lab: sorted(set(rows) - set(common)) for lab, rows in runs.items()}
    bounds, scores, failed = pooled_driving(runs, common)
    table: dict[str, dict[str, Any]] = {}
    for lab, rows in runs.items():
        col = {"p_drive": scores[lab]["p_drive"]}
        for m in COLUMNS[1:]:
            v = np.array([rows[e].get(m, np.nan) if not rows[e].get("failed") else np.nan for e in common], np.float64)
            if m in FAILED_SCORES:
                v[failed[lab]] = FAILED_SCORES[m]  # the failure rule: a failed drive counts as a collision
            col[m] = v
        table[lab] = {m: {**dict(zip(("mean", "ci_lo", "ci_hi"), bootstrap_ci(v[~np.isnan(v)], seed=seed))),
                          "n": int((~np.isnan(v)).sum())} for m, v in col.items()}
    return {"runs": {lab: str(f) for lab, f in zip(runs, folders)}, "episodes": len(common), "bounds": bounds,
            "failures": {lab: _failure_counts(rows, common) for lab, rows in runs.items()},
            "dropped": {lab: ids for lab, ids in dropped.items() if ids},
            "failure_rule": "a failed episode scores the worst bound on each P_drive term and counts as a "
                            "collision; its other metrics are missing (n shown)",
            "metrics": table}


def markdown(result: dict[str, Any]) -> str:
    head = "| run | failed | " + " | ".join(COLUMNS) + " |"
    lines = [f"### Closed-loop comparison over {result['episodes']} scenarios every run attempted", "", head,
             "|---|---:|" + "---:|" * len(COLUMNS)]
    for lab, m in result["metrics"].items():
        f = result["failures"][lab]
        cells = [f"{m[c]['mean']:.3g} [{m[c]['ci_lo']:.3g}, {m[c]['ci_hi']:.3g}]"
                 + (f" (n={m[c]['n']})" if m[c]["n"] != result["episodes"] else "") for c in COLUMNS]
        lines.append(f"| {lab} | {f['failed']} ({100 * f['failure_rate']:.0f}%) | " + " | ".join(cells) + " |")
    lines += ["", "Failures: " + "; ".join(f"{lab}: {f['reasons'] or 'none'}" for lab, f in result["failures"].items()),
              f"Failure rule: {result['failure_rule']}."]
    for lab, ids in result.get("dropped", {}).items():
        lines.append(f"Left out: {len(ids)} episodes of {lab} on scenarios another run did not attempt "
                     f"({', '.join(ids[:5])}{', ...' if len(ids) > 5 else ''})")
    lines += ["", "P_drive bounds (pooled over every run's episodes that drove to their end): "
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
