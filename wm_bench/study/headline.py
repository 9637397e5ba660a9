"""The few lines a study prints at its end, read from the report's report.json."""

from __future__ import annotations

import json
from pathlib import Path


def _r(rows: list[dict], factor: str, which: str) -> float | None:
    for r in rows:
        if r["factor"] == factor:
            return r[which]
    return None


def headline(report_dir: Path) -> list[str]:
    """Per planner and regime: r of static and of dynamic ADE with P_drive, and the ranking by P_drive
    beside each predictor's latency."""
    rep = json.loads((Path(report_dir) / "report.json").read_text())
    lines = []
    fmt = lambda v: "n/a" if v is None else f"{v:+.2f}"  # noqa: E731
    for group, rows in rep["table3"].items():
        lines.append(f"{group}: r(static ADE, P_drive) {fmt(_r(rows, 'dynamics gap', 'r_base'))}, "
                     f"r(dynamic ADE, P_drive) {fmt(_r(rows, 'dynamics gap', 'r_with'))}")
    t4 = rep["table4"]
    lat = {m: row["latency_ms"] for m, row in t4["rows"].items()}
    for col in t4["columns"]:
        name = " / ".join(col) if isinstance(col, list) else str(col)
        ranked = sorted(((row["p_drive"].get(name) or {}).get("mean"), m) for m, row in t4["rows"].items()
                        if (row["p_drive"].get(name) or {}).get("mean") is not None)
        if ranked:
            lines.append(f"{name}: best P_drive " + ", ".join(
                f"{m} {p:.3f} ({'?' if lat[m] is None else f'{lat[m]:.3g}'} ms)" for p, m in reversed(ranked)))
    return lines
