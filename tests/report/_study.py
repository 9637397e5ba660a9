"""A hand-made study on disk: run folders and static evaluations as closedloop.py and evaluate.py
write them, with metrics chosen so that every correlation can be worked out by hand.

Three RVO runs A (cv), B (ca), C (lstm), two episodes each with the same values, so that the
pooled P_drive bounds are near-miss [0, 1], speed [0, 6], jerk [0, 10] and P_drive is 1, 0.5, 0
(up to the release's 1e-6 in the normaliser).
"""

from __future__ import annotations

import json
from pathlib import Path

STORE_SHA = "ab" * 32
EPISODES = ("demo-e000001-w0", "demo-e000002-w0")

# model: (near_miss_rate, avg_speed, mean_jerk), dynamic metrics, static metrics
RUNS = {
    "cv": ((0.0, 6.0, 0.0), {"ade": 1.5, "ade_predlen30": 2.0, "ade_obs20_predlen30": 3.0,
                             "ade_closest_predlen30": 1.0, "ade_20meters_closest_predlen30": 1.0,
                             "ade_obs20_closest_predlen30": 1.0, "fde_obs20_closest_predlen30": 2.0,
                             "temporal_consistency_30": 0.1, "std_predlen30": 0.5},
           {"ADE@1": 1.0, "minADE@6": 1.0}),
    "ca": ((0.5, 3.0, 5.0), {"ade": 1.7, "ade_predlen30": 2.5, "ade_obs20_predlen30": 1.0,
                             "ade_closest_predlen30": 2.0, "ade_20meters_closest_predlen30": 2.0,
                             "ade_obs20_closest_predlen30": 2.0, "fde_obs20_closest_predlen30": 3.0,
                             "temporal_consistency_30": 0.2, "std_predlen30": 0.6},
           {"ADE@1": 2.0, "minADE@6": 3.0}),
    "lstm": ((1.0, 0.0, 10.0), {"ade": 2.0, "ade_predlen30": 3.0, "ade_obs20_predlen30": 2.0,
                                "ade_closest_predlen30": 4.0, "ade_20meters_closest_predlen30": 3.0,
                                "ade_obs20_closest_predlen30": 3.0, "fde_obs20_closest_predlen30": 4.0,
                                "temporal_consistency_30": 0.3, "std_predlen30": 0.7},
             {"ADE@1": 3.0, "minADE@6": 2.0}),
}


def _json(path: Path, obj) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj, indent=1))


def write_run(root: Path, model: str, store: Path, episodes=EPISODES, planner: str = "rvo",
              store_sha: str = STORE_SHA, failed: tuple[str, ...] = (), budget: dict | None = None,
              tick_rate: float = 30, profile: str = "paper") -> Path:
    (nm, speed, jerk), dyn, _ = RUNS[model]
    name = f"{planner}_{model}" + ("" if budget is None else f"_{budget['kind']}_{tick_rate:g}_{profile}")
    folder = root / name
    run_id = f"run-{name}"
    _json(folder / "run.json", {"planner": {"name": planner}, "model_name": model, "budget": budget or {"kind": "none"},
                                "tick_rate": tick_rate, "profile": profile, "split": "val", "store": str(store),
                                "store_manifest_sha256": store_sha, "run_id": run_id})
    _json(folder / "summary.json", {"planner": planner, "model": model})
    for e in episodes:
        bad = e in failed
        metrics = {} if bad else {"near_miss_rate": nm, "avg_speed": speed, "mean_jerk": jerk, "collision_rate": 0.0,
                                  "p_drive_fixed": 0.5, "predictor_ms": 1.0, **dyn}
        _json(folder / "episodes" / e / "meta.json", {"episode_id": e, "run_id": run_id, "failed": bad,
                                                      "end_reason": "predictor_error" if bad else "time_limit",
                                                      "init": "sim_state", "metrics": metrics})
    return folder


def write_eval(root: Path, model: str, store: Path) -> Path:
    static = RUNS[model][2]
    path = root / "evaluate" / model / "metrics.json"
    _json(path, {"model": model, "store": str(store), "split": "val", "scenarios": 100,
                 "metrics": {"focal": {**static, "FDE@1": 2 * static["ADE@1"], "minFDE@6": 2 * static["minADE@6"],
                                       "MR@6": 0.1, "count": 100}},
                 "latency_ms": {"p50": {"cv": 0.1, "ca": 0.2, "lstm": 10.0}[model]}})
    return path


def write_study(root: Path, models=("cv", "ca", "lstm")) -> list[Path]:
    store = root / "store"
    store.mkdir(parents=True, exist_ok=True)
    return [write_run(root / "runs", m, store) for m in models] + [write_eval(root, m, store) for m in models]
