"""The study's figures (matplotlib, Agg), each returned as PNG bytes with a title and a caption.

Fig. 3: static ADE@1 and minADE@6 against P_drive per planner; Fig. 4: dynamic ADE against P_drive;
Fig. 5: P_drive against the tick rate per predictor; then temporal consistency and error spread
against P_drive. Every scatter has the least-squares line, its 95 % band (`regression.band`: the
fitted mean's confidence band, or the release's constant band, named in the legend) and Pearson r,
R² and the slope's p-value. A panel with fewer than 3 methods says so instead of fitting.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from typing import Any

import numpy as np

from wm_bench.report.regression import band, fit_line
from wm_bench.report.study_tables import method_value, variant_name


@dataclass(frozen=True)
class Figure:
    name: str
    title: str
    caption: str
    png: bytes


def _png(fig) -> bytes:
    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, bbox_inches="tight")
    plt.close(fig)
    return buf.getvalue()


def _scatter(ax, x: np.ndarray, y: np.ndarray, names: list[str], xlabel: str, title: str, band_kind: str) -> None:
    ok = np.isfinite(x) & np.isfinite(y)
    ax.scatter(x[ok], y[ok], color="C0", zorder=3)
    for xi, yi, n in zip(x[ok], y[ok], np.array(names)[ok]):
        ax.annotate(n, (xi, yi), textcoords="offset points", xytext=(4, 3), fontsize=7)
    f = fit_line(x, y)
    if f is None:
        ax.text(0.5, 0.5, f"{int(ok.sum())} methods: no fit (needs 3)", transform=ax.transAxes, ha="center",
                fontsize=8)
    else:
        grid = np.linspace(f.x.min(), f.x.max(), 50)
        lo, hi = band(f, grid, band_kind)
        ax.plot(grid, f.predict(grid), color="C1", label="least squares")
        ax.fill_between(grid, lo, hi, color="C1", alpha=0.2,
                        label="95% band of the fitted mean" if band_kind == "mean" else "release band: ±1.96·std(fitted)")
        ax.text(0.02, 0.02, f.label(), transform=ax.transAxes, fontsize=7, va="bottom")
        ax.legend(fontsize=6, loc="upper right")
    ax.set_xlabel(xlabel, fontsize=8)
    ax.set_ylabel("P_drive", fontsize=8)
    ax.set_title(title, fontsize=9)


def _panels(data: dict[str, Any], inputs, metrics: list[tuple[str, str]], band_kind: str, name: str, title: str,
            caption: str) -> Figure:
    import matplotlib.pyplot as plt

    groups = data["groups"]
    rows, cols = max(1, len(groups)), len(metrics)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.4 * rows), squeeze=False)
    for i, ((planner, regime), labs) in enumerate(sorted(groups.items())):
        y = np.array([data["per_run"][lab]["p_drive"].mean for lab in labs])
        names = [data["runs"][lab].model for lab in labs]
        for j, (key, xlabel) in enumerate(metrics):
            x = np.array([method_value(key, lab, data["runs"], data["per_run"], inputs) for lab in labs])
            _scatter(axes[i, j], x, y, names, xlabel, f"{planner}, {regime}", band_kind)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return Figure(name, title, caption, _png(fig))


def _tick_rate(data: dict[str, Any]) -> Figure | None:
    import matplotlib.pyplot as plt

    lines: dict[tuple[str, str, str], dict[float, Any]] = {}  # one line per profile: it sets the calls a rate buys
    for lab, r in data["runs"].items():
        if r.model is not None and r.budget_kind == "time":
            line = lines.setdefault((r.planner, r.model, r.profile or ""), {})
            line[float(r.tick_rate)] = data["per_run"][lab]["p_drive"]
    if not lines:
        return None
    fig, ax = plt.subplots(figsize=(5.5, 3.6))
    methods = sorted({k[:2] for k in lines})
    styles = {p: ("-", "--", ":", "-.")[i % 4] for i, p in enumerate(sorted({k[2] for k in lines}))}
    for (planner, model, profile), pts in sorted(lines.items()):
        rates = sorted(pts)
        ax.errorbar(rates, [pts[t].mean for t in rates],
                    yerr=[[pts[t].mean - pts[t].lo for t in rates], [pts[t].hi - pts[t].mean for t in rates]],
                    marker="o", capsize=3, color=f"C{methods.index((planner, model)) % 10}", ls=styles[profile],
                    label=f"{planner}/{model}" + (f" ({profile})" if profile else ""))
    ax.set_xscale("log")
    ax.set_xlabel("tick rate [Hz] (fixed planning: 0.3 s x 30 / rate per step)", fontsize=8)
    ax.set_ylabel("P_drive (mean, 95% bootstrap interval)", fontsize=8)
    ax.legend(fontsize=6)
    ax.set_title("Fig. 5: the compute trade-off: driving performance against the planner's tick rate", fontsize=9)
    fig.tight_layout()
    return Figure("fig5_tick_rate", "Fig. 5: driving performance against the tick rate",
                  "P_drive per predictor at each fixed-planning tick rate (one line per latency profile of the "
                  "virtual clock, told apart by line style); a slow predictor buys fewer calls per step at 30 Hz and "
                  "may overtake a fast one at 1 Hz.", _png(fig))


def figures(data: dict[str, Any], inputs, band_kind: str = "mean") -> list[Figure]:
    import matplotlib

    matplotlib.use("Agg")
    out = [
        _panels(data, inputs, [("static:ADE@1", "static ADE@1 [m]"), ("static:minADE@6", "static minADE@6 [m]")],
                band_kind, "fig3_static", "Fig. 3: static accuracy against driving performance",
                "Each point is a predictor (its static ADE / minADE on the dataset, its P_drive in the closed loop "
                "of one planner and compute regime). A weak or insignificant fit is the paper's finding: static "
                "accuracy hardly predicts driving performance."),
        _panels(data, inputs, [("ade_predlen30", variant_name("ade_predlen30")),
                               ("ade_obs20_closest_predlen30", variant_name("ade_obs20_closest_predlen30"))],
                band_kind, "fig4_dynamic", "Fig. 4: dynamic accuracy against driving performance",
                "Dynamic ADE is measured on the trajectories the agents drove in the closed loop, with the ego's "
                "planner in the loop; the paper finds it tracks driving performance better than static ADE."),
    ]
    tick = _tick_rate(data)
    if tick is not None:
        out.append(tick)
    out.append(_panels(data, inputs, [("temporal_consistency_30", "temporal consistency (30 steps)"),
                                      ("std_predlen30", variant_name("std_predlen30"))], band_kind,
                       "fig6_consistency_spread", "Temporal consistency and error spread against driving performance",
                       "Temporal consistency: smooth-L1 between consecutive predictions of the same future times "
                       "(lower is steadier); spread: the standard deviation of per-pair ADE within an episode."))
    return out
