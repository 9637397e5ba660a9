"""`python -m wm_bench.report.stats <store> [--out DIR]`: describe a scenario store.

Prints a table per map and per type (agents, speed, acceleration, exo-exo collisions, off-road) and
writes to `--out` (default `<store>/stats/`):

* ``stats.json``: everything `wm_bench.metrics.dataset_stats.dataset_stats` returns;
* ``speed_hist.png``, ``accel_hist.png``: per-type histograms over all maps (share of frames);
* ``agents_per_scenario.png``: mean / median / p95 tracks per scenario by type;
* ``collisions_offroad.png``: exo-exo collision rate and off-road rates by type and map.

Every file is written atomically (temporary name, then rename).
"""

from __future__ import annotations

import argparse
import io
import json
import sys
from pathlib import Path

import numpy as np

from wm_bench.data.parquet_io import write_bytes_atomic
from wm_bench.metrics.dataset_stats import dataset_stats
from wm_bench.metrics.offroad import DEFAULT_MARGIN

PLOTS = ("speed_hist.png", "accel_hist.png", "agents_per_scenario.png", "collisions_offroad.png")


def _fmt(v: float | None, spec: str = ".2f") -> str:
    return "-" if v is None else format(v, spec)


def _pct(v: float | None) -> str:
    return "-" if v is None else f"{100 * v:.1f}%"


def format_table(stats: dict) -> str:
    """A fixed-width text table: one block per map plus one over all maps, one row per type."""
    head = (f"{'type':<13}{'agents':>7}{'/scen':>7}{'v mean':>8}{'v p50':>7}{'v p95':>7}{'a p50':>7}"
            f"{'a p95':>7}{'coll':>8}{'off fr':>8}{'off ag':>8}{'other':>8}{'nowhere':>8}{'midblk':>8}")
    lines = [f"store {stats['store']}  split {stats['split'] or 'all'}  {stats['num_scenarios']} scenarios  "
             f"margin {stats['margin_m']} m",
             "v = speed m/s, a = acceleration m/s^2, coll = agents in an exo-exo collision, off fr / off ag = "
             "off-road agent-frames / agents ever, other / nowhere = off-road frames on the other kind's "
             "area (pedestrian on the road, driver on the walkway) / on neither, midblk = pedestrian frames "
             "on the road inside the corridor of their mid-block crossing (not off-road)"]
    annotated = stats["overall"].get("crossing_annotated_scenarios", 0)
    if annotated < stats["num_scenarios"]:
        lines.append(f"{stats['num_scenarios'] - annotated} scenarios carry no crossing annotation (imported "
                     "data): their pedestrians on the road count as off-road")
    if stats["maps_missing"]:
        lines.append(f"maps not in the store (off-road skipped): {', '.join(stats['maps_missing'])}")
    scopes = [(f"map {m}", s) for m, s in stats["per_map"].items()]
    if len(scopes) != 1:
        scopes.append(("all maps", stats["overall"]))
    for title, scope in scopes:
        lines += ["", f"{title}: {scope['num_scenarios']} scenarios, "
                      f"{_pct(scope['scenario_exo_collision_rate'])} with an exo-exo collision", head]
        for name, e in scope["types"].items():
            off = e["offroad"] or {}
            sp, ac = e["speed_mps"], e["accel_mps2"]
            lines.append(
                f"{name:<13}{e['agents']:>7}{e['agents_per_scenario']['mean']:>7.1f}{_fmt(sp['mean']):>8}"
                f"{_fmt(sp['p50']):>7}{_fmt(sp['p95']):>7}{_fmt(ac['p50']):>7}{_fmt(ac['p95']):>7}"
                f"{_pct(e['exo_collision_agent_rate']):>8}{_pct(off.get('offroad_frame_rate')):>8}"
                f"{_pct(off.get('offroad_agent_rate')):>8}{_pct(off.get('offroad_other_area_frame_rate')):>8}"
                f"{_pct(off.get('offroad_nowhere_frame_rate')):>8}{_pct(off.get('midblock_frame_rate')):>8}")
    return "\n".join(lines)


def _save(fig, path: Path) -> Path:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    write_bytes_atomic(path, buf.getvalue())
    return path


def _hist_figure(stats: dict, quantity: str, xlabel: str, clip: tuple[float, float]):
    import matplotlib.pyplot as plt

    edges = np.asarray(stats["histograms"][quantity]["bin_edges"])
    types = [(n, e[quantity]) for n, e in stats["overall"]["types"].items() if e[quantity]["count"]]
    cols = min(3, max(1, len(types)))
    rows = max(1, -(-len(types) // cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.0 * rows), squeeze=False)
    for ax, (name, h) in zip(axes.flat, types):
        counts = np.asarray(h["counts"], dtype=np.float64)
        nz = np.flatnonzero(counts)
        lo = max(clip[0], edges[nz[0]] if nz.size else clip[0])
        hi = min(clip[1], edges[nz[-1] + 1] if nz.size else clip[1])
        ax.stairs(counts / max(h["count"], 1), edges, fill=True, alpha=0.8)
        ax.set_xlim(lo, hi if hi > lo else lo + 1)
        ax.set_title(f"{name}: n={h['count']}, mean {_fmt(h['mean'])}, p50 {_fmt(h['p50'])}, "
                     f"p95 {_fmt(h['p95'])}", fontsize=8)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("share of frames")
        out = h["underflow"] + h["overflow"]
        if out:
            ax.text(0.98, 0.95, f"{out} outside the bins", transform=ax.transAxes, ha="right", va="top", fontsize=7)
    for ax in list(axes.flat)[len(types):]:
        ax.set_visible(False)
    fig.suptitle(f"{xlabel}, all maps ({stats['num_scenarios']} scenarios)", fontsize=10)
    fig.tight_layout()
    return fig


def _agents_figure(stats: dict):
    import matplotlib.pyplot as plt

    types = stats["overall"]["types"]
    names = list(types)
    x = np.arange(len(names))
    fig, ax = plt.subplots(figsize=(max(5.0, 1.2 * len(names)), 3.2))
    for k, key in enumerate(("mean", "median", "p95")):
        ax.bar(x + (k - 1) * 0.27, [types[n]["agents_per_scenario"][key] for n in names], 0.27, label=key)
    ax.set_xticks(x, names, rotation=20)
    ax.set_ylabel("tracks per scenario")
    ax.set_title(f"agents per scenario by type, all maps ({stats['num_scenarios']} scenarios)", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def _rate_of(scope: dict, name: str, key: str) -> float:
    """A rate of type `name` in `scope` (NaN when undefined); off-road keys are looked up in "offroad"."""
    e = scope["types"].get(name)
    if e is None:
        return np.nan
    v = (e["offroad"] or {}).get(key) if key.startswith("offroad") else e.get(key)
    return np.nan if v is None else float(v)


def _label(ax, pos: np.ndarray, top: np.ndarray) -> None:
    """Write each bar's value above it ("n/a" where undefined), so that zero bars still read."""
    for p, v in zip(pos, top):
        ax.text(p, 0.0 if np.isnan(v) else v, "n/a" if np.isnan(v) else f"{100 * v:.0f}%",
                ha="center", va="bottom", fontsize=6)


def _rates_figure(stats: dict):
    import matplotlib.pyplot as plt

    scopes = dict(stats["per_map"])
    if len(scopes) != 1:
        scopes["all maps"] = stats["overall"]
    names = list(stats["overall"]["types"])
    x = np.arange(len(names))
    w = 0.8 / max(1, len(scopes))
    fig, (ax_c, ax_f, ax_a) = plt.subplots(3, 1, figsize=(max(6.0, 1.3 * len(names)), 8.5), sharex=True)
    peak = {ax_c: 0.0, ax_f: 0.0, ax_a: 0.0}
    for k, (scope_name, scope) in enumerate(scopes.items()):
        pos = x - 0.4 + (k + 0.5) * w
        coll = np.array([_rate_of(scope, n, "exo_collision_agent_rate") for n in names])
        ax_c.bar(pos, coll, w, color=f"C{k}", label=scope_name)
        _label(ax_c, pos, coll)
        peak[ax_c] = np.nanmax([peak[ax_c], *coll])
        for ax, unit in ((ax_f, "frame"), (ax_a, "agent")):
            other = np.array([_rate_of(scope, n, f"offroad_other_area_{unit}_rate") for n in names])
            total = np.array([_rate_of(scope, n, f"offroad_{unit}_rate") for n in names])
            ax.bar(pos, other, w, color=f"C{k}")
            ax.bar(pos, total - other, w, bottom=other, color=f"C{k}", alpha=0.4)
            _label(ax, pos, total)
            peak[ax] = np.nanmax([peak[ax], *total])
    for ax, top in peak.items():
        ax.set_ylim(0.0, max(0.05, 1.35 * top))
    ax_c.set_ylabel("share of agents")
    ax_c.set_title("exo-exo collisions: agents whose box overlaps another's at least once", fontsize=9)
    ax_f.set_ylabel("share of agent-frames")
    ax_f.set_title(f"off-road frames (> {stats['margin_m']} m outside own area); dark = pedestrian on the road / "
                   "driver on the walkway, light = nowhere", fontsize=9)
    ax_a.set_ylabel("share of agents")
    ax_a.set_title("agents off-road at least once (dark = ever on the other area, light = only ever nowhere)",
                   fontsize=9)
    ax_a.set_xticks(x, names, rotation=20)
    ax_c.legend(fontsize=7, loc="upper left", ncols=min(4, len(scopes)))
    fig.tight_layout()
    return fig


def write_plots(stats: dict, out: Path) -> list[Path]:
    """Write the four PNGs of `PLOTS` for `stats` into `out`; returns their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figs = [_hist_figure(stats, "speed_mps", "speed [m/s]", (0.0, 40.0)),
            _hist_figure(stats, "accel_mps2", "acceleration [m/s^2]", (-10.0, 10.0)),
            _agents_figure(stats), _rates_figure(stats)]
    paths = []
    for fig, name in zip(figs, PLOTS):
        paths.append(_save(fig, out / name))
        plt.close(fig)
    return paths


def write_report(store_root: str | Path, out: str | Path | None = None, split: str | None = None,
                 margin: float = DEFAULT_MARGIN, progress: bool | None = None) -> tuple[dict, list[Path]]:
    """Compute the statistics of a store and write stats.json and the PNGs; returns (stats, paths)."""
    from wm_bench.data.store import ScenarioStore

    store = ScenarioStore(store_root)
    out = Path(out) if out is not None else Path(store_root) / "stats"
    stats = dataset_stats(store, split=split, margin=margin, progress=progress)
    json_path = out / "stats.json"
    write_bytes_atomic(json_path, (json.dumps(stats, indent=1, allow_nan=False) + "\n").encode())
    return stats, [json_path, *write_plots(stats, out)]


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m wm_bench.report.stats", description=__doc__.split("\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("store", type=Path, help="a wm_bench store folder")
    parser.add_argument("--out", type=Path, default=None, help="output folder (default <store>/stats)")
    parser.add_argument("--split", default=None, help="only this split (default: all)")
    parser.add_argument("--margin", type=float, default=DEFAULT_MARGIN, help="off-road margin in metres")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = parser.parse_args(argv)
    stats, paths = write_report(args.store, args.out, args.split, args.margin,
                                progress=False if args.no_progress else None)
    print(format_table(stats))
    print(f"\nwrote {len(paths)} files to {paths[0].parent.resolve()}: {', '.join(p.name for p in paths)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
