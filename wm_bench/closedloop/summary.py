"""The summary of a closed-loop run: per-metric means with bootstrap 95% intervals over episodes.

Written as summary.json (every metric the episodes report) and summary.md (the headline table)
into the run folder, from the episode folders on disk (so a resumed run summarises all of them).
Failed episodes (a predictor that raised, returned NaN or timed out) are counted and listed, and
left out of the metric means; their partial logs stay on disk for inspection.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path
from typing import Any

from wm_bench.closedloop.collection.store_config import sim_params_of
from wm_bench.closedloop.planning.budget import budget_config
from wm_bench.data.episode_log import list_episodes
from wm_bench.data.parquet_io import write_bytes_atomic
from wm_bench.metrics.summary import markdown_table, summarize

HEADLINE = ("collision_rate", "near_miss_rate", "avg_speed", "mean_jerk", "mean_min_ttc", "p_drive_fixed",
            "ade", "fde", "ade_predlen30", "fde_predlen30", "ade_obs20_closest_predlen30",
            "fde_obs20_closest_predlen30", "temporal_consistency_30", "predictor_ms", "realtime_factor")
RESULT_KEYS = ("end_reason", "failed", "n_steps", "sim_time_s", "wall_s")
NOT_METRICS = {"episode_id", "end_reason", "failed", "init", "n_steps"}


def write_summary(cfg: dict[str, Any], store: Any, ids: list[str], out: Path, *, seconds: float,
                  ran: int) -> dict[str, Any]:
    rows = read_results(out, ids)
    ok = [r for r in rows if not r.get("failed")]
    keys = sorted({k for r in ok for k, v in r.items() if k not in NOT_METRICS and not isinstance(v, bool)
                   and (isinstance(v, (int, float)) or v in ("inf", "-inf"))})
    table = summarize([{k: (float("nan") if r.get(k) is None else r[k]) for k in keys} for r in ok], keys,
                      seed=int(cfg.get("seed", 0)))
    inits = Counter(r.get("init") for r in rows)
    same_params = sim_params_of(store)[2]
    notes = []
    if inits.get("tracks"):
        notes.append(f"{inits['tracks']} episodes had no stored simulator state and were initialised from their "
                     "observed tracks (an approximation of the world: not a replay of the data)")
    if not same_params:
        notes.append("conf/sim differs from the parameters the store was generated with: the world does not "
                     "replay the data exactly")
    failed = [r for r in rows if r.get("failed")]
    summary = {
        "failure_rate": len(failed) / len(rows) if rows else None,
        "failures": dict(Counter(r["end_reason"] for r in failed)),
        "with_failures": with_failures(rows, seed=int(cfg.get("seed", 0))),
        "run_id": recorded_run_id(out),
        "planner": cfg["planner"]["name"], "model": cfg.get("model_name"), "store": str(store.root),
        "split": cfg["split"], "seed": cfg.get("seed"), "episodes": len(ids), "finished": len(rows),
        "failed": [{"episode_id": r["episode_id"], "end_reason": r["end_reason"]} for r in rows if r.get("failed")],
        "end_reasons": dict(Counter(r["end_reason"] for r in rows)), "init": dict(inits),
        "sim_params_match_store": same_params, "notes": notes, "ran_now": ran, "seconds": seconds,
        "budget": _budget_line(cfg), "p_drive_bounds": cfg["metrics"]["p_drive_bounds"], "metrics": table,
    }
    out.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(out / "summary.json", (json.dumps(summary, indent=1, default=_plain) + "\n").encode())
    head = {k: table[k] for k in HEADLINE if k in table}
    title = (f"{summary['planner']} / {summary['model'] or 'no predictor'}: {len(ok)} episodes that drove to their "
             f"end")
    rate = summary["failure_rate"]
    md = [markdown_table(head, title), "", f"Budget: {summary['budget']}", f"End reasons: {summary['end_reasons']}",
          f"Failed: {len(failed)} of {len(rows)} episodes" + (f" ({100 * rate:.1f}%): {summary['failures']}" if failed
                                                               else "")]
    if failed:
        wf = summary["with_failures"]
        md.append("With failures scored by the failure rule (docs/metrics.md): "
                  + ", ".join(f"{k} {v['mean']:.4g} [{v['ci_lo']:.4g}, {v['ci_hi']:.4g}]" for k, v in wf.items()))
    md += [f"Note: {n}" for n in notes]
    write_bytes_atomic(out / "summary.md", ("\n".join(md) + "\n").encode())
    return summary


# The failure rule (docs/metrics.md): a failed episode (its predictor raised, returned NaN or timed out)
# is a failed drive. Its own metrics stop where it failed, so the metric means are over the episodes
# that drove to their end; the headline driving scores are also given over every episode, a failed one
# scoring the worst value: P_drive 0 and a collision.
FAILED_SCORES = {"p_drive_fixed": 0.0, "collision_rate": 1.0}


def with_failures(rows: list[dict[str, Any]], seed: int = 0) -> dict[str, dict[str, float]]:
    """`summarize` of the `FAILED_SCORES` metrics over every episode of `rows`, a failed one scored
    by the rule (metrics no finished episode has are left out)."""
    keys = [k for k in FAILED_SCORES if any(k in r for r in rows if not r.get("failed"))]
    scored = [{k: FAILED_SCORES[k] if r.get("failed") else r.get(k) for k in keys} for r in rows]
    return summarize(scored, keys, seed=seed)


def _budget_line(cfg: dict[str, Any]) -> str:
    b = budget_config(cfg)
    clock = f"{b.clock} clock"
    if cfg.get("profile") and b.clock == "virtual":
        clock += f", profile={cfg['profile']}"
    if b.kind == "calls":
        return f"fixed prediction: {b.calls} predictor calls per planning step ({clock})"
    if b.kind == "time":
        return f"fixed planning: {b.seconds:g} s per planning step (tick rate {b.tick_rate:g} Hz; {clock})"
    return "none (the planner's own: RVO makes one synchronous predictor call per step)"


def _plain(o: Any) -> Any:
    return o.item() if hasattr(o, "item") else str(o)


def recorded_run_id(out: str | Path) -> str | None:
    """The run id of out/run.json (None: no run.json, or one written before runs had ids)."""
    path = Path(out) / "run.json"
    return json.loads(path.read_text()).get("run_id") if path.is_file() else None


def episodes_of_run(out: str | Path, run_id: str | None) -> dict[str, dict[str, Any]]:
    """{episode id: meta.json} of the finished episodes under out/episodes that belong to the run
    `run_id` (None: every one, for folders written before runs had ids). An episode left there by a
    run with another config, store or checkpoint belongs to another run and is not read."""
    metas = {p.name: json.loads((p / "meta.json").read_text()) for p in list_episodes(Path(out) / "episodes")}
    return metas if run_id is None else {k: m for k, m in metas.items() if m.get("run_id") == run_id}


def read_results(out: str | Path, ids: list[str] | None = None) -> list[dict[str, Any]]:
    """Result rows (meta + metrics) of the run's finished episodes among `ids`, in `ids` order
    (None: all of the run's, by id); only episodes of the run recorded in out/run.json."""
    metas = episodes_of_run(out, recorded_run_id(out))
    rows = []
    for sid in sorted(metas) if ids is None else ids:
        if sid in metas:
            meta = metas[sid]
            init = str(meta.get("init", ""))
            rows.append({"episode_id": sid, **{k: meta.get(k) for k in RESULT_KEYS},
                         "init": "tracks" if init.startswith("tracks") else init,
                         **meta.get("metrics", {})})
    return rows
