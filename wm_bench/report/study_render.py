"""The study report as Markdown (figures as PNG files beside it) and as one self-contained HTML page
(figures embedded as data URIs): the same tables, built once as `Table`s."""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from wm_bench.report.study_tables import DRIVING, FACTORS, STATIC, variant_name


@dataclass(frozen=True)
class Table:
    title: str
    header: list[str]
    rows: list[list[str]]
    notes: list[str] = field(default_factory=list)


def _f(v: float, spec: str = ".3g") -> str:
    return "–" if v is None or not np.isfinite(v) else format(v, spec)


def _ci(c, missing: str = "no value (n=0)") -> str:
    """`mean [lo, hi] n=`; `missing` where the run has no finite value (or, with c None, no run)."""
    if c is None or c.n == 0:
        return missing
    return f"{_f(c.mean)} [{_f(c.lo)}, {_f(c.hi)}] n={c.n}"


def tables(data: dict[str, Any], inputs) -> list[Table]:
    per, runs = data["per_run"], data["runs"]
    models = sorted({r.model for r in runs.values() if r.model is not None})
    out = [Table("Static accuracy (evaluate.py, focal agent of each scenario)",
                 ["predictor", *STATIC, "scenarios", "split", "latency p50 ms"],
                 [[m, *(_f(inputs.static[m].metrics.get(k, np.nan)) for k in STATIC), str(inputs.static[m].scenarios),
                   inputs.static[m].split, _f(inputs.static[m].latency_ms)] for m in models],
                 ["Static metrics are single values of one evaluation (no interval: evaluate.py keeps no "
                  "per-scenario values)."])]
    head = [v for v in data["variants"] if v.startswith(("ade", "fde"))]
    out.append(Table("Dynamic accuracy per run (every variant; mean [95% bootstrap interval] n)",
                     ["variant (the release's key)", "ours", *data["labels"]],
                     [[k, variant_name(k), *(_ci(per[lab].get(k)) for lab in data["labels"])] for k in head],
                     ["Our metric keys are the release's (prediction_performance.py): obs20 = observed at all 20 "
                      "steps before, closest = the 3 agents nearest the ego, 20meters_closest = within 20 m, "
                      "predlen30 = all 30 future steps paired."]))
    b = data["bounds"]
    out.append(Table("Driving performance (P_drive normalised over this declared set of runs)",
                     ["run", *DRIVING, "failed"],
                     [[lab, *(_ci(per[lab].get(k)) for k in DRIVING),
                       f"{data['failures'][lab]['failed']} of {data['failures'][lab]['episodes']}"
                       + (f" ({', '.join(data['failures'][lab]['reasons'])})" if data['failures'][lab]['failed'] else "")]
                      for lab in data["labels"]],
                     [f"P_drive = (safety + efficiency + comfort) / 3 with safety = 1 - n(near_miss_rate), "
                      f"efficiency = n(avg_speed), comfort = 1 - n(mean_jerk), n over the pooled bounds "
                      + ", ".join(f"{k} [{_f(lo)}, {_f(hi)}]" for k, (lo, hi) in b.items())
                      + "; p_drive_fixed uses fixed bounds (comparable across studies). A failed episode scores the "
                        "worst bound on every term and counts as a collision."]))
    diff_rows = []
    for (planner, regime), d in sorted(data["diffs"].items()):
        for lab, (m, lo, hi, n) in d["rows"].items():
            diff_rows.append([f"{planner}, {regime}", lab, d["best"], f"{_f(m)} [{_f(lo)}, {_f(hi)}] n={n}"])
    if not diff_rows:
        diff_rows = [["–", "no planner and regime with two or more predictors", "–", "–"]]
    out.append(Table("P_drive differences to the best run of each planner and regime (paired bootstrap)",
                     ["group", "run", "best", "difference [95%]"], diff_rows,
                     ["An interval that excludes 0 separates the two methods on these episodes."]))
    t4 = data["table4"]
    out.append(Table("Table 4: inference time against driving performance",
                     ["predictor", "latency p50 ms (evaluate.py)", "closed loop ms / call",
                      *(f"{p} {r}" for p, r in t4["columns"])],
                     [[m, _f(row["latency_ms"]), _f(row["loop_ms"]), *(_ci(row["p_drive"].get(c), "not run") for c in t4["columns"])]
                      for m, row in t4["rows"].items()],
                     ["Sorted by latency. Under fixed planning a step has 0.3 s x 30 / rate of (virtual or wall) "
                      "clock; fixed prediction gives every predictor the same number of calls."]))
    for (planner, regime), rows in sorted(data["table3"].items()):
        out.append(Table(f"Table 3: impact on the correlation with P_drive, {planner}, {regime}",
                         ["factor", "base metric", "r (base)", "metric with the factor", "r (with)", "Δ|r|", "n"],
                         [[r["factor"], r["base"], _f(r["r_base"], ".2f"), r["with"], _f(r["r_with"], ".2f"),
                           _f(r["impact"], "+.2f"), str(r["n"])] for r in rows],
                         ["r: Pearson over the method means (scipy.stats.pearsonr). Definitions: "
                          + "; ".join(f"{name}: {d}" for name, _, _, d in FACTORS)
                          + ". Δ|r| > 0: accounting for the factor makes prediction accuracy track driving "
                            "performance more closely."]))
    if not data["table3"]:
        out.append(Table("Table 3: impact on the correlation with P_drive", ["note"],
                         [["no planner and regime with 3 or more predictors: no correlation to compute"]]))
    return out


def markdown(title: str, tabs: list[Table], figs: list, notes: list[str]) -> str:
    lines = [f"# {title}", ""]
    lines += [f"- {n}" for n in notes] + ([""] if notes else [])
    for t in tabs:
        lines += [f"## {t.title}", "", "| " + " | ".join(t.header) + " |", "|" + "---|" * len(t.header)]
        lines += ["| " + " | ".join(c.replace("|", "/") for c in row) + " |" for row in t.rows]
        lines += [""] + [f"_{n}_" for n in t.notes] + [""]
    for f in figs:
        lines += [f"## {f.title}", "", f"![{f.title}]({f.name}.png)", "", f.caption, ""]
    return "\n".join(lines)


def page(title: str, tabs: list[Table], figs: list, notes: list[str]) -> str:
    e = html.escape
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>{e(title)}</title><style>"
             "body{font-family:sans-serif;max-width:1400px;margin:1em auto;padding:0 1em}"
             "table{border-collapse:collapse;font-size:12px;margin:.5em 0}td,th{border:1px solid #ccc;padding:2px 6px}"
             "th{background:#eee}td{text-align:right}td:first-child{text-align:left}img{max-width:100%}"
             ".note{font-size:12px;color:#444}</style></head><body>", f"<h1>{e(title)}</h1>"]
    parts += [f"<p class='note'>{e(n)}</p>" for n in notes]
    for t in tabs:
        parts.append(f"<h2>{e(t.title)}</h2><table><thead><tr>" + "".join(f"<th>{e(h)}</th>" for h in t.header)
                     + "</tr></thead><tbody>")
        parts += ["<tr>" + "".join(f"<td>{e(c)}</td>" for c in row) + "</tr>" for row in t.rows]
        parts.append("</tbody></table>" + "".join(f"<p class='note'>{e(n)}</p>" for n in t.notes))
    for f in figs:
        data = base64.b64encode(f.png).decode()
        parts.append(f"<h2>{e(f.title)}</h2><figure><img alt='{e(f.title)}' src='data:image/png;base64,{data}'>"
                     f"<figcaption class='note'>{e(f.caption)}</figcaption></figure>")
    parts.append("</body></html>")
    return "\n".join(parts)
