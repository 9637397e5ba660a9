"""Predictor latency profiles: ``python -m wm_bench.models.profile model=<name> [ckpt=auto|PATH|null]``.

Times `predict` on one synthetic scene of R agent rows for several R (median and p95 of repeated
calls, after warm-up calls), fits ``latency = a + b * R`` by least squares on the medians, prints
the table and writes JSON (default ``outputs/profile/<model>.json``). Planners read such profiles
to charge a predictor call against their compute budget.

Where the model comes from: a checkpoint (``ckpt=auto`` finds the newest train.py run); without
one, analytic models are built from their config, fitted ones (KNN) are fitted on ``stored``
synthetic samples (the latency depends on how many samples the index holds, not on what they
are), and learned ones keep their initial weights (the latency does not depend on the values).
Overrides are Hydra's (conf/profile.yaml).
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from wm_bench.conf import CONF_DIR
from wm_bench.data.batch import AgentBatch
from wm_bench.data.samples import HISTORY_FEATURES
from wm_bench.heap import retain_freed_memory
from wm_bench.models.protocol import Observation, observation_from_scenarios



def scene_observation(rows: int, obs_len: int = 20, fut_len: int = 30, frame_dt: float = 0.3, seed: int = 0,
                      map_name: str = "builtin_4way") -> Observation:
    """One synthetic scene with `rows` agents (the ego included) on a built-in map."""
    from wm_bench.data.maps.builtin import builtin_map
    from wm_bench.data.synthetic import synthetic_scenarios

    graph = builtin_map(map_name)
    s = synthetic_scenarios(graph, 1, seed, num_agents=rows, T=obs_len + fut_len, obs_len=obs_len,
                            frame_dt=frame_dt)[0]
    return observation_from_scenarios([s], graph, np.random.default_rng(seed))


def _tracks(rng: np.random.Generator, n: int, T: int, t0: int, frame_dt: float) -> np.ndarray:
    """[n, T, 2] smooth vehicle-like tracks through the origin at frame t0, heading +x there."""
    speed = rng.uniform(0.0, 15.0, n)[:, None] + np.cumsum(rng.normal(0, 0.3, (n, T)), axis=1) * frame_dt
    yaw = np.cumsum(rng.normal(0, 0.02, (n, T)) + rng.normal(0, 0.05, (n, 1)), axis=1)
    yaw -= yaw[:, t0:t0 + 1]
    step = np.stack([np.cos(yaw), np.sin(yaw)], -1) * np.maximum(speed, 0)[..., None] * frame_dt
    xy = np.cumsum(step, axis=1)
    return xy - xy[:, t0:t0 + 1]


def synthetic_agent_batch(n: int, obs_len: int = 20, fut_len: int = 30, frame_dt: float = 0.3, neighbors: int = 8,
                          seed: int = 0) -> AgentBatch:
    """An `AgentBatch` of `n` SYNTHETIC agent-frame samples (complete histories and futures, `neighbors`
    moving neighbours each), to fill a KNN index of a given size quickly. Not data: never report
    prediction metrics on it."""
    rng = np.random.default_rng(seed)
    T, t0, F = obs_len + fut_len, obs_len - 1, len(HISTORY_FEATURES)
    xy = _tracks(rng, n, T, t0, frame_dt)
    nb = _tracks(rng, n * neighbors, T, t0, frame_dt).reshape(n, neighbors, T, 2)
    nb = nb + rng.uniform(-40, 40, (n, neighbors, 1, 2))

    def features(p: np.ndarray) -> np.ndarray:
        v = np.gradient(p, frame_dt, axis=-2)
        h = np.arctan2(v[..., 1], v[..., 0])
        f = np.zeros(p.shape[:-1] + (F,), np.float32)
        f[..., 0:2], f[..., 2:4] = p, v
        f[..., 4], f[..., 5], f[..., 6] = np.sin(h), np.cos(h), 1.0
        return f

    t = torch.from_numpy
    return AgentBatch(
        history=t(features(xy[:, :obs_len])), history_mask=torch.ones(n, obs_len, dtype=torch.bool),
        future=t(xy[:, obs_len:].astype(np.float32)), future_mask=torch.ones(n, fut_len, dtype=torch.bool),
        neighbors=t(features(nb[:, :, :obs_len])), neighbors_mask=torch.ones(n, neighbors, obs_len, dtype=torch.bool),
        neighbor_type=torch.zeros(n, neighbors, dtype=torch.int64),
        lanes=torch.zeros(n, 0, 10, 7), lanes_mask=torch.zeros(n, 0, 10, dtype=torch.bool),
        agent_type=torch.zeros(n, dtype=torch.int64),
        world_from_agent=torch.eye(3, dtype=torch.float64).expand(n, 3, 3),
        scenario_index=torch.arange(n), agent_row=torch.zeros(n, dtype=torch.int64),
        dt=torch.full((n,), float(frame_dt), dtype=torch.float64), scenario_ids=("",) * n, track_ids=("",) * n)


def fit_synthetic(model: Any, stored: int, chunk: int = 20_000, seed: int = 0) -> None:
    """Fill a fitted model with `stored` synthetic samples through fit_batch / fit_end."""
    for i, start in enumerate(range(0, stored, chunk)):
        model.fit_batch(synthetic_agent_batch(min(chunk, stored - start), model.obs_len, model.fut_len,
                                              model.frame_dt, seed=seed + i))
    model.fit_end()


def build_for_timing(model_cfg: dict[str, Any], ckpt: Any = "auto", runs_root: str = "outputs/train",
                     frame_dt: float = 0.3, obs_len: int = 20, fut_len: int = 30,
                     stored: int = 200_000) -> tuple[Any, str]:
    """The predictor to time and a line saying where it came from (see the module doc)."""
    from wm_bench.models.checkpoint import CheckpointNotFound, load_predictor, resolve_checkpoint
    from wm_bench.models.module import PredictorModule
    from wm_bench.models.registry import model_name

    try:
        path = resolve_checkpoint(ckpt, model_name(model_cfg), runs_root)
    except CheckpointNotFound:
        path = None
    if path is not None:
        return load_predictor(path), str(path)
    module = PredictorModule(model_cfg, frame_dt, obs_len, fut_len, sample_overrides=model_cfg.get("sample"))
    model = module.model
    if module.kind == "fitted":
        fit_synthetic(model, stored)
        return model, f"config, fitted on {stored} synthetic samples"
    if hasattr(model, "eval"):
        model.eval()
    return model, "config" + (" (initial weights)" if module.kind == "learned" else "")


def time_calls(predictor: Any, obs: Observation, repeats: int = 50, warmup: int = 5,
               clock: Callable[[], float] = time.perf_counter) -> np.ndarray:
    """[repeats] seconds per `predict(obs)` call, after `warmup` untimed calls."""
    for _ in range(warmup):
        predictor.predict(obs)
    out = np.empty(repeats)
    for i in range(repeats):
        t0 = clock()
        predictor.predict(obs)
        out[i] = clock() - t0
    return out


def latency_profile(predictor: Any, rows: Sequence[int], repeats: int = 50, warmup: int = 5,
                    seed: int = 0) -> dict[str, Any]:
    """p50 / p95 ms per row count and the least-squares fit p50 = a + b * rows."""
    p50, p95 = [], []
    for r in rows:
        obs = scene_observation(int(r), predictor.obs_len, predictor.fut_len, predictor.frame_dt, seed)
        t = time_calls(predictor, obs, repeats, warmup) * 1e3
        p50.append(float(np.percentile(t, 50)))
        p95.append(float(np.percentile(t, 95)))
    A = np.column_stack([np.ones(len(rows)), np.asarray(rows, float)])
    (a, b), *_ = np.linalg.lstsq(A, np.asarray(p50), rcond=None)
    return {"rows": [int(r) for r in rows], "p50_ms": p50, "p95_ms": p95,
            "fit": {"a_ms": float(a), "b_ms_per_row": float(b)}}


def main(argv: Sequence[str] | None = None) -> int:
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from wm_bench.models.registry import model_name, register_resolvers

    register_resolvers()
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        cfg = compose("profile", overrides=list(sys.argv[1:] if argv is None else argv))
    if cfg.threads:
        torch.set_num_threads(int(cfg.threads))
    retain_freed_memory()  # as a closed-loop worker runs (wm_bench.heap)
    model_cfg = OmegaConf.to_container(cfg.model, resolve=True)
    name = model_name(model_cfg)
    predictor, source = build_for_timing(model_cfg, cfg.ckpt, cfg.runs_root, cfg.frame_dt, cfg.obs_len,
                                         cfg.fut_len, cfg.stored)
    prof = latency_profile(predictor, list(cfg.rows), cfg.repeats, cfg.warmup, cfg.seed)
    res = {"model": name, "source": source, "threads": torch.get_num_threads(), "frame_dt": predictor.frame_dt,
           "obs_len": predictor.obs_len, "fut_len": predictor.fut_len, **prof}
    out = Path(cfg.out or f"outputs/profile/{name}.json")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(res, indent=2))
    print(f"{name} ({source}), {res['threads']} torch thread(s)")
    print("| rows | p50 ms | p95 ms |\n|---:|---:|---:|")
    for r, a, b in zip(prof["rows"], prof["p50_ms"], prof["p95_ms"]):
        print(f"| {r} | {a:.3f} | {b:.3f} |")
    print(f"fit: {prof['fit']['a_ms']:.3f} ms + {prof['fit']['b_ms_per_row']:.4f} ms x rows")
    print(f"profile: {out.resolve()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
