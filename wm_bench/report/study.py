"""`python report.py INPUT... [--out DIR] [--band mean|release]`: the study report.

INPUTs are closed-loop run folders (or folders holding them) and the static evaluations of their
predictors (evaluate.py's metrics.json, or folders holding them), checked to form one study
(`study_inputs`). Writes report.md with its figures as PNGs, report.html (one self-contained page)
and report.json (every number) into `--out` (default outputs/report/study), each atomically.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from wm_bench.data.parquet_io import write_bytes_atomic
from wm_bench.errors import DataError
from wm_bench.report.regression import BANDS
from wm_bench.report.study_figures import figures
from wm_bench.report.study_inputs import load_inputs
from wm_bench.report.study_render import markdown, page, tables
from wm_bench.report.study_tables import DYNAMIC_HEADLINE, compute, unknown_metrics

TITLE = "wm_bench study: static against dynamic evaluation and driving performance"


def _plain(o: Any) -> Any:
    if isinstance(o, dict):
        return {(" / ".join(k) if isinstance(k, tuple) else str(k)): _plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_plain(v) for v in o]
    if hasattr(o, "__dataclass_fields__"):
        return {k: _plain(getattr(o, k)) for k in o.__dataclass_fields__ if k != "rows"}
    if isinstance(o, (np.floating, float)):
        return None if not np.isfinite(o) else float(o)
    if isinstance(o, np.ndarray):
        return _plain(o.tolist())
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, Path):
        return str(o)
    return o


def write_report(inputs_paths: Sequence[str | Path], out: str | Path, band_kind: str = "mean",
                 metrics: Sequence[str] = DYNAMIC_HEADLINE, seed: int = 0) -> dict[str, Path]:
    """Build the report of `inputs_paths` into `out`; returns the written files by kind."""
    inputs = load_inputs(inputs_paths)
    missing = unknown_metrics(inputs, tuple(metrics))
    if missing:
        raise DataError(f"no episode of any run reports {missing}", file=str(inputs.runs[0].folder),
                        field="metrics", expected="dynamic metric keys of closedloop.py (e.g. ade_predlen30)")
    data = compute(inputs, seed=seed)
    tabs, figs = tables(data, inputs), figures(data, inputs, band_kind)
    notes = [f"{len(inputs.runs)} runs on {len(inputs.episodes)} scenarios every run attempted, store "
             f"{inputs.runs[0].store}", *inputs.notes]
    if band_kind == "release":
        notes.append("bands: the release's fitted ± 1.96·std of the fitted values (a constant width, not a "
                     "confidence band)")
    out = Path(out)
    written = {}
    for f in figs:
        write_bytes_atomic(out / f"{f.name}.png", f.png)
        written[f.name] = out / f"{f.name}.png"
    write_bytes_atomic(out / "report.md", markdown(TITLE, tabs, figs, notes).encode())
    write_bytes_atomic(out / "report.html", page(TITLE, tabs, figs, notes).encode())
    record = {"inputs": [str(p) for p in inputs_paths], "episodes": inputs.episodes, "notes": notes,
              "runs": {lab: {"folder": r.folder, "planner": r.planner, "model": r.model, "regime": r.regime,
                             "setting": r.setting} for lab, r in data["runs"].items()},
              "static": {m: {"path": ev.path, "metrics": ev.metrics, "latency_ms": ev.latency_ms}
                         for m, ev in inputs.static.items()},
              "bounds": data["bounds"], "per_run": data["per_run"], "failures": data["failures"],
              "diffs": data["diffs"], "table3": data["table3"], "table4": data["table4"]}
    write_bytes_atomic(out / "report.json", (json.dumps(_plain(record), indent=1) + "\n").encode())
    written.update(markdown=out / "report.md", html=out / "report.html", json=out / "report.json")
    return written


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python report.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("inputs", nargs="+", type=Path, help="run folders, folders holding runs, evaluate.py outputs")
    ap.add_argument("--out", type=Path, default=Path("outputs/report/study"))
    ap.add_argument("--band", choices=BANDS, default="mean",
                    help="mean: the 95%% confidence band of the fitted mean; release: fitted ± 1.96·std(fitted)")
    ap.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    args = ap.parse_args(argv)
    try:
        written = write_report(args.inputs, args.out, args.band, seed=args.seed)
    except DataError as exc:
        print(f"report: {exc}", file=sys.stderr)
        return 2
    print((args.out / "report.md").read_text())
    print(f"written: {written['html'].resolve()} and {written['markdown'].resolve()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
