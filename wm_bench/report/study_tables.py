"""The study's numbers: static, dynamic and driving metrics per run, and the paper's Tables 3 and 4.

Every mean carries a percentile-bootstrap 95 % interval over episodes (`metrics.summary`); P_drive
is normalised over the declared set of runs (`report.closedloop.pooled_driving`, the release's rule,
with failed episodes scored by the failure rule), beside each run's fixed-bounds score; differences
between runs are paired bootstraps over their common episodes. Correlations are over the method
means of one planner and one compute regime (`regression`), as the release regresses its 8 methods.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from wm_bench.closedloop.summary import FAILED_SCORES
from wm_bench.metrics.driving import P_DRIVE_PARTS
from wm_bench.metrics.summary import bootstrap_ci, paired_difference_ci
from wm_bench.report.closedloop import pooled_driving
from wm_bench.report.regression import pearson
from wm_bench.report.study_inputs import Run, StudyInputs

STATIC = ("ADE@1", "FDE@1", "minADE@6", "minFDE@6", "MR@6")
# The dynamic variants of the headline tables and figures (the release's keys).
DYNAMIC_HEADLINE = ("ade", "ade_predlen30", "ade_obs20_predlen30", "ade_closest_predlen30",
                    "ade_obs20_closest_predlen30", "fde_obs20_closest_predlen30")
DRIVING = ("p_drive", *P_DRIVE_PARTS, "p_drive_fixed", "collision_rate", "near_miss_rate", "avg_speed", "mean_jerk")
SPREAD = ("temporal_consistency_30", "std_predlen30")

# Table 3 (spec/protocol.md 6.9): each factor as the change in r(metric, P_drive) from a base metric to one
# that accounts for the factor; static metrics are "static:<key>" of evaluate.py's focal metrics.
FACTORS = (
    ("multi-modality", "static:ADE@1", "static:minADE@6",
     "static ADE@1 (the most likely mode) against static minADE@6 (the best of 6 modes)"),
    ("dynamics gap", "static:ADE@1", "ade_predlen30",
     "static ADE@1 on the dataset against dynamic ADE in the closed loop (pairs with all 30 future steps)"),
    ("occlusion", "ade_predlen30", "ade_obs20_predlen30",
     "dynamic ADE over every agent against only agents observed at all 20 steps before (obs20)"),
    ("prediction asymmetry (3 nearest)", "ade_predlen30", "ade_closest_predlen30",
     "dynamic ADE over every agent against only the 3 agents nearest the ego (closest)"),
    ("prediction asymmetry (20 m)", "ade_predlen30", "ade_20meters_closest_predlen30",
     "dynamic ADE over every agent against only agents within 20 m of the ego"),
)


def variant_name(key: str) -> str:
    """A reader's name for a dynamic metric key of the release (``ade_obs20_closest_predlen30``)."""
    head, _, rest = key.partition("_")
    parts = []
    if "obs20" in rest:
        parts.append("observed 20 steps")
    if "20meters_closest" in rest:
        parts.append("within 20 m")
    elif "closest" in rest:
        parts.append("3 nearest")
    for n in ("30", "10", "3"):
        if f"predlen{n}" in rest:
            parts.append("complete 30-step futures" if n == "30" else f"first {n} steps")
            break
    what = {"ade": "dynamic ADE", "fde": "dynamic FDE", "std": "ADE spread (std)"}.get(head, head)
    return what + (f", {', '.join(parts)}" if parts else ", all pairs")


@dataclass(frozen=True)
class Cell:
    mean: float
    lo: float
    hi: float
    n: int


def _cell(v: np.ndarray, seed: int) -> Cell:
    v = np.asarray(v, np.float64)
    v = v[np.isfinite(v)]
    m, lo, hi = bootstrap_ci(v, seed=seed)
    return Cell(m, lo, hi, int(v.size))


def _column(run: Run, episodes: list[str], key: str) -> np.ndarray:
    """[E] a metric of the run's finished episodes (NaN where failed or missing)."""
    out = np.full(len(episodes), np.nan)
    for i, e in enumerate(episodes):
        row = run.rows[e]
        v = row.get(key)
        if not row.get("failed") and isinstance(v, (int, float)) and v is not None:
            out[i] = float(v)
    return out


def unknown_metrics(inputs: StudyInputs, keys: tuple[str, ...]) -> list[str]:
    """The dynamic metric keys no episode of any run reports."""
    have = {k for r in inputs.runs for row in r.rows.values() for k in row}
    return [k for k in keys if k not in have]


def compute(inputs: StudyInputs, seed: int = 0) -> dict[str, Any]:
    """Every table of the report as plain data (see the module docstring)."""
    runs, eps = inputs.runs, inputs.episodes
    labels: list[str] = []
    for r in runs:  # two runs of one setting (other options): keep both apart
        lab = r.label
        while lab in labels:
            lab += "'"
        labels.append(lab)
    by_label = dict(zip(labels, runs))
    bounds, scores, failed = pooled_driving({lab: r.rows for lab, r in by_label.items()}, eps)
    variants = sorted({k for r in runs for row in r.rows.values() for k in row
                       if k.split("_")[0] in ("ade", "fde") and isinstance(row.get(k), (int, float, type(None)))})
    per_run: dict[str, dict[str, Cell]] = {}
    for lab, r in by_label.items():
        cells = {k: _cell(_column(r, eps, k), seed) for k in (*variants, *SPREAD, "p_drive_fixed", "avg_speed",
                                                               "near_miss_rate", "mean_jerk", "predictor_ms")}
        for part in (*P_DRIVE_PARTS, "p_drive"):
            cells[part] = _cell(scores[lab][part], seed)
        coll = _column(r, eps, "collision_rate")
        coll[failed[lab]] = FAILED_SCORES.get("collision_rate", 1.0)
        cells["collision_rate"] = _cell(coll, seed)
        per_run[lab] = cells
    failures = {lab: {"episodes": len(eps), "failed": int(failed[lab].sum()),
                      "rate": float(failed[lab].mean()) if eps else np.nan,
                      "reasons": sorted({str(by_label[lab].rows[e].get("end_reason")) for e, f in
                                         zip(eps, failed[lab]) if f})} for lab in by_label}
    groups: dict[tuple[str, str], list[str]] = {}
    for lab, r in by_label.items():
        if r.model is not None:
            groups.setdefault((r.planner, r.regime), []).append(lab)
    diffs = {}
    for key, labs in groups.items():
        best = max(labs, key=lambda lab: per_run[lab]["p_drive"].mean)
        diffs[key] = {"best": best, "rows": {lab: paired_difference_ci(scores[lab]["p_drive"], scores[best]["p_drive"],
                                                                       seed=seed) for lab in labs if lab != best}}
    return {"labels": labels, "runs": by_label, "bounds": bounds, "per_run": per_run, "failures": failures,
            "variants": variants, "groups": groups, "diffs": diffs, "scores": scores,
            "table3": table3(inputs, by_label, per_run, groups), "table4": table4(inputs, by_label, per_run)}


def method_value(key: str, lab: str, by_label: dict[str, Run], per_run: dict[str, dict[str, Cell]],
                 inputs: StudyInputs) -> float:
    """A method's mean of `key` in run `lab`: ``static:<metric>`` from its evaluation, else the run's."""
    if key.startswith("static:"):
        ev = inputs.static.get(by_label[lab].model or "")
        return float(ev.metrics.get(key[7:], np.nan)) if ev else np.nan
    c = per_run[lab].get(key)
    return np.nan if c is None else c.mean


def table3(inputs: StudyInputs, by_label, per_run, groups) -> dict[tuple[str, str], list[dict[str, Any]]]:
    """Per (planner, regime) with 3 or more predictors: each factor's r(base, P_drive), r(with, P_drive)
    over the method means, and the change of |r|."""
    out = {}
    for key, labs in groups.items():
        if len(labs) < 3:
            continue
        y = np.array([per_run[lab]["p_drive"].mean for lab in labs])
        rows = []
        for name, base, with_, definition in FACTORS:
            xb = np.array([method_value(base, lab, by_label, per_run, inputs) for lab in labs])
            xw = np.array([method_value(with_, lab, by_label, per_run, inputs) for lab in labs])
            rb, pb, nb = pearson(xb, y)
            rw, pw, nw = pearson(xw, y)
            rows.append({"factor": name, "base": base, "with": with_, "definition": definition, "r_base": rb,
                         "p_base": pb, "r_with": rw, "p_with": pw, "n": min(nb, nw),
                         "impact": abs(rw) - abs(rb) if np.isfinite(rb) and np.isfinite(rw) else np.nan})
        out[key] = rows
    return out


def table4(inputs: StudyInputs, by_label, per_run) -> dict[str, Any]:
    """Inference time against driving performance: per predictor, its static latency (evaluate.py's
    p50 ms of one call) and the closed loop's ms per call, and P_drive per (planner, regime)."""
    columns = sorted({(r.planner, r.regime) for r in by_label.values() if r.model is not None},
                     key=lambda k: (k[0], _regime_order(k[1])))
    rows = {}
    for lab, r in by_label.items():
        if r.model is None:
            continue
        ev = inputs.static.get(r.model)
        row = rows.setdefault(r.model, {"latency_ms": ev.latency_ms if ev else np.nan, "loop_ms": [], "p_drive": {}})
        row["p_drive"][(r.planner, r.regime)] = per_run[lab]["p_drive"]
        if np.isfinite(per_run[lab]["predictor_ms"].mean):
            row["loop_ms"].append(per_run[lab]["predictor_ms"].mean)
    for row in rows.values():
        row["loop_ms"] = float(np.median(row["loop_ms"])) if row["loop_ms"] else np.nan
    return {"columns": columns, "rows": dict(sorted(rows.items(), key=lambda kv: kv[1]["latency_ms"]))}


def _regime_order(regime: str) -> tuple[float, str]:
    """Fast tick rates first, then fixed prediction, then no budget; one rate's profiles by name."""
    rate, hz, profile = regime.partition(" Hz")
    if hz:
        return -float(rate), profile
    return (1e9 if regime == "fixed prediction" else 1e10), ""
