"""Static evaluation of any `Predictor` on a split of a store: what ``python evaluate.py`` reports.

Every scenario of the split becomes one `Observation` (S = 1, all tracks, the history up to the
last observed frame, as the closed loop asks) and one timed `predict` call. Two agent groups are
scored with `wm_bench.metrics.prediction`: ``focal`` (the interested agent, as the paper) and
``all`` (every non-ego agent present at the last observed frame with a complete future). Beside
the metrics: the latency of a call, p50 / p95 / mean over the split, after untimed warm-up calls.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from wm_bench.data.samples import sample_rows
from wm_bench.data.store import ScenarioStore
from wm_bench.errors import DataError
from wm_bench.metrics.prediction import MISS_THRESHOLD_M, prediction_metrics_per_agent
from wm_bench.models.protocol import check_compatible, observation_from_scenarios

GROUPS = {"focal": "eval_focal", "all": "train"}  # "train" rows: present at t0 with a complete future


def _columns(ks: Sequence[int]) -> list[tuple[str, str]]:
    """(metric key, column title) of the Markdown table."""
    cols = []
    for k in ks:
        if k == 1:
            cols += [("ADE@1", "ADE@1"), ("FDE@1", "FDE@1"), ("MR@1", "MR@1")]
        else:
            cols += [(f"minADE_fde_selected@{k}", f"minADE@{k}*"), (f"minFDE@{k}", f"minFDE@{k}"),
                     (f"MR@{k}", f"MR@{k}"), (f"brier-minFDE@{k}", f"brier-minFDE@{k}")]
    return cols


def evaluate_predictor(predictor: Any, store: ScenarioStore, split: str, *, seed: int = 0,
                       fut_len: int | None = None, observed_only: bool = False, ks: Sequence[int] = (1, 6),
                       miss_threshold: float = MISS_THRESHOLD_M, max_scenarios: int | None = None,
                       warmup: int = 3, progress: bool = True) -> dict[str, Any]:
    """Metrics per agent group and latency of `predictor` over `split`.

    Args:
        fut_len: future frames asked of the model (None: the split's); a model built for another
            horizon or frame rate is refused before any call.
        observed_only: histories hold only what the ego observed (the closed loop's view).
        seed: scenario i draws from ``default_rng([seed, i])`` (stochastic models repeat exactly).
    Returns:
        {"scenarios", "frame_dt", "fut_len", "metrics": {group: {name: mean, "count", "excluded"}},
         "latency_ms": {"p50", "p95", "mean", "calls", "rows_mean"}}
    """
    from tqdm import tqdm

    ids = store.scenario_ids(split)
    if not ids:
        raise DataError(f"split {split!r} is empty or missing (splits: {store.splits()})", file=str(store.root),
                        field="split", expected="a split of the store")
    ids = ids[:max_scenarios] if max_scenarios else ids
    per: dict[str, dict[str, list[np.ndarray]]] = {g: {} for g in GROUPS}
    scored: dict[str, list[np.ndarray]] = {g: [] for g in GROUPS}
    times, rows = [], []
    F = frame_dt = None
    for i, sid in enumerate(tqdm(ids, desc=f"evaluate {getattr(predictor, 'name', '')}", unit="scenario",
                                 disable=not progress, dynamic_ncols=True)):
        s = store.load(sid)
        F = int(fut_len or s.fut_len) if F is None else F
        frame_dt = s.frame_dt if frame_dt is None else frame_dt
        if s.fut_len < F:
            raise DataError(f"{s.fut_len} future frames, {F} asked", file=f"scenario {sid!r}", field="fut_len",
                            expected=f">= {F} future frames (or fut_len={s.fut_len})")
        obs = observation_from_scenarios([s], store.map(s.map_id), np.random.default_rng([seed, i]), fut_len=F,
                                         observed_only=observed_only)
        if i == 0:
            check_compatible(predictor, obs)
            for _ in range(warmup):  # numba compilation, torch lazy init, lane caches
                predictor.predict(observation_from_scenarios([s], obs.graph, np.random.default_rng([seed, i]),
                                                             fut_len=F, observed_only=observed_only))
        t0 = time.perf_counter()
        pred = predictor.predict(obs)
        times.append(time.perf_counter() - t0)
        rows.append(int(obs.agent_mask.sum()))
        fut = slice(s.obs_len, s.obs_len + F)
        for group, mode in GROUPS.items():
            r = sample_rows(s, mode, fut_len=F)
            if not r.size:
                continue
            gt = np.stack([s.x[r, fut], s.y[r, fut]], axis=-1)
            mask = s.valid[r, fut]
            m = prediction_metrics_per_agent(pred.trajectories[0, r], pred.probabilities[0, r], gt, mask, ks,
                                             miss_threshold)
            for name, v in m.items():
                per[group].setdefault(name, []).append(v)
            scored[group].append(mask.any(axis=1))
    metrics = {}
    for group in GROUPS:
        ok = np.concatenate(scored[group]) if scored[group] else np.zeros(0, bool)
        n = int(ok.sum())
        metrics[group] = {name: float(np.concatenate(v)[ok].mean()) if n else math.nan
                          for name, v in per[group].items()}
        metrics[group].update(count=n, excluded=int(ok.size - n))
    t = np.asarray(times) * 1e3
    latency = {"p50": float(np.percentile(t, 50)), "p95": float(np.percentile(t, 95)), "mean": float(t.mean()),
               "calls": int(t.size), "rows_mean": float(np.mean(rows))}
    return {"split": split, "scenarios": len(ids), "frame_dt": float(frame_dt), "fut_len": F, "ks": list(ks),
            "observed_only": observed_only, "metrics": metrics, "latency_ms": latency}


def json_safe(value: Any) -> Any:
    """NaN -> None and +-inf -> "inf" / "-inf", recursively (JSON has neither): an infinite value
    (e.g. an episode's efficiency_time when the ego never moved) stays infinite for `summarize`,
    which reads the strings back and counts such values apart instead of averaging them."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None if math.isnan(value) else ("inf" if value > 0 else "-inf")
    return value


def markdown_table(results: dict[str, Any], model: str) -> str:
    """The metrics of `evaluate_predictor` as a Markdown table, one row per agent group."""
    cols = _columns(results["ks"])
    head = ["model", "agents", "n", *[c for _, c in cols], "p50 ms", "p95 ms"]
    lat = results["latency_ms"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join(["---"] * 2 + ["---:"] * (len(head) - 2)) + "|"]
    for group, m in results["metrics"].items():
        vals = [f"{m.get(key, math.nan):.3f}" for key, _ in cols]
        lines.append("| " + " | ".join([model, group, str(m["count"]), *vals, f"{lat['p50']:.3f}",
                                        f"{lat['p95']:.3f}"]) + " |")
    star = [k for k in results["ks"] if k > 1]
    if star:
        lines.append("")
        lines.append(f"*minADE@{star[0]}: ADE of the min-FDE mode (Argoverse 1, the paper's minADE); the independent "
                     f"minimum is minADE@{star[0]} in the JSON. Latency: one predict call per scenario "
                     f"({lat['rows_mean']:.1f} agent rows on average, {lat['calls']} calls).")
    return "\n".join(lines)


def predictor_for(model_cfg: dict[str, Any], ckpt: Any, store: ScenarioStore, split: str,
                  runs_root: str = "outputs/train", obs_len: int | None = None,
                  fut_len: int | None = None) -> tuple[Any, str]:
    """The predictor to evaluate and where it came from.

    ckpt: "auto" -> the newest train.py checkpoint of the model (an analytic model without one is
    built from its config); a path -> that checkpoint; None -> built from the config, for analytic
    models only (time base from the split's first scenario, `obs_len` / `fut_len` crop it).
    """
    from wm_bench.models.checkpoint import CheckpointNotFound, load_predictor, resolve_checkpoint
    from wm_bench.models.module import PredictorModule
    from wm_bench.models.registry import model_name

    name = model_name(model_cfg)
    try:
        path = resolve_checkpoint(ckpt, name, runs_root)
    except CheckpointNotFound:
        path, missing = None, True
    else:
        missing = False
    if path is not None:
        return load_predictor(path), str(path)
    ids = store.scenario_ids(split)
    if not ids:
        raise DataError(f"split {split!r} is empty or missing (splits: {store.splits()})", file=str(store.root),
                        field="split", expected="a split of the store")
    s = store.load(ids[0])
    module = PredictorModule(model_cfg, float(s.frame_dt), int(obs_len or s.obs_len), int(fut_len or s.fut_len),
                             sample_overrides=model_cfg.get("sample"))
    if module.kind != "analytic":
        if missing:  # the error that names the command to run
            resolve_checkpoint(ckpt, name, runs_root)
        raise DataError(f"model {name!r} is {module.kind}: it needs a checkpoint", field="ckpt",
                        expected=f"ckpt=auto after python train.py model={name}, or ckpt=<path>")
    return module.model, "config (analytic, no checkpoint)"
