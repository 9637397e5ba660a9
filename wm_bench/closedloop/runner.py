"""A closed-loop run: the episodes of one planner and predictor over a store's split.

Each episode is a task (`run_task`, a pure function of its arguments) on the executor, so local
processes and Ray give the same logs. A worker builds the store, the simulator parameters, the
predictor and the planner once (`_worker`) and, per episode: runs it, computes its metrics,
writes its Rerun recording and then its log (the log folder last: a finished episode is one whose
folder exists and whose meta.json carries the run's id, so ``resume=true`` skips exactly those).
The run's summary is made from the run's episode folders on disk, so a resumed run reports every
episode, old and new, and nothing another run left in the folder. ``ckpt=auto`` is resolved once,
before dispatch, and run.json records the config, the store and the checkpoint (`run_identity`).

The simulator parameters are the store's (its generation.json); when conf/sim has changed since
the store was generated, the logging policy no longer replays the data exactly and the summary
says so.
"""

from __future__ import annotations

import hashlib
import json
import math
import time
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable, NamedTuple

from wm_bench.closedloop.collection.store_config import sim_params_of, store_driver
from wm_bench.closedloop.episode import EpisodeConfig, run_episode
from wm_bench.closedloop.planning.budget import budget_config, setting_label
from wm_bench.closedloop.planning.registry import build_planner
from wm_bench.closedloop.summary import RESULT_KEYS, episodes_of_run, write_summary


@dataclass(frozen=True)
class EpisodeTask:
    root: str          # the store
    scenario_id: str
    out: str           # the run folder
    cfg_json: str      # the run config (JSON: cheap to pickle, the worker's cache key)


class _Worker(NamedTuple):
    """What a worker process builds once per run (`_worker`)."""

    store: Any
    params: Any
    simulator: Any
    planner: Any
    source: str      # where the predictor came from
    budget: Any      # a `budget.StepBudget` (restarted before every plan), or None
    timeout_cost: Any  # rows -> charged seconds (the virtual predictor timeout), or None


@lru_cache(maxsize=2)
def _worker(root: str, cfg_json: str) -> _Worker:
    """Per process: the store, the simulator, the planner with its predictor, the step budget."""
    from wm_bench.data.store import ScenarioStore
    from wm_bench.evaluation import predictor_for

    from wm_bench.heap import retain_freed_memory

    cfg = json.loads(cfg_json)
    retain_freed_memory()  # the simulator's and the predictor's per-step tensors reuse freed heap
    store = ScenarioStore(root)
    params, simulator, _ = sim_params_of(store)
    predictor, source = None, "none"
    if cfg.get("model"):
        if cfg.get("threads"):
            import torch

            torch.set_num_threads(int(cfg["threads"]))
        check_checkpoint(cfg.get("checkpoint"))  # the file resolved before dispatch, unchanged since
        predictor, source = predictor_for(cfg["model"], cfg.get("ckpt", "auto"), store, cfg["split"],
                                          cfg.get("runs_root", "outputs/train"))
    return _Worker(store, params, simulator, build_planner(cfg["planner"], predictor, store_driver(store)), source,
                   make_budget(cfg), make_timeout_cost(cfg))


def run_task(task: EpisodeTask) -> dict[str, Any]:
    """Run, score, record and write one episode; returns its result row."""
    from wm_bench.evaluation import json_safe
    from wm_bench.metrics.driving import driving_metrics, p_drive_fixed
    from wm_bench.metrics.dynamic import dynamic_metrics

    t_task = time.perf_counter()
    cfg = json.loads(task.cfg_json)
    store, params, simulator, planner, source, budget, timeout_cost = _worker(task.root, task.cfg_json)
    scenario = store.load(task.scenario_id)
    state = store.sim_state(task.scenario_id)
    if state is None:
        from wm_bench.sim.from_tracks import state_from_tracks

        state, scenario, placed = state_from_tracks(scenario, store.map(scenario.map_id), params, simulator,
                                                    seed=int(cfg["seed"]))
        init = f"tracks ({placed['placed']} placed, {placed['skipped']} left out)"
    else:
        init = "sim_state"
    ep = EpisodeConfig(**cfg["episode"])
    log = run_episode(scenario, state, store.map(scenario.map_id), params, planner, ep, seed=int(cfg["seed"]),
                      simulator=simulator, budget=budget, timeout_cost=timeout_cost)
    metrics = {**driving_metrics(log, **cfg["metrics"].get("driving", {})),
               **dynamic_metrics(log, pair_with=cfg["metrics"].get("pair_with", "world"),
                                  horizon=int(ep.fut_len or scenario.fut_len))}
    bounds = {k: tuple(v) for k, v in cfg["metrics"]["p_drive_bounds"].items()}
    metrics["p_drive_fixed"] = float(p_drive_fixed(metrics, bounds))
    calls = int(log.steps["predictor_calls"].sum())
    metrics["predictor_ms"] = 1e3 * float(log.steps["predictor_s"].sum()) / calls if calls else math.nan
    metrics["planner_ms"] = 1e3 * float(log.steps["planner_s"].mean()) if len(log.steps) else math.nan
    metrics["realtime_factor"] = log.meta["sim_time_s"] / log.meta["wall_s"] if log.meta["wall_s"] > 0 else math.nan
    log.meta.update(init=init, model=cfg.get("model_name"), predictor_source=source, run_id=cfg.get("run_id"),
                    checkpoint=cfg.get("checkpoint"), metrics=json_safe(metrics))
    out = Path(task.out)
    if cfg["rerun"]["enabled"]:
        from wm_bench.metrics.timeline import step_metrics
        from wm_bench.viz.rerun_episode import record_episode

        rrd = record_episode(log, store.map(scenario.map_id), out / "recordings" / f"{log.episode_id}.rrd",
                             summary=log.meta["metrics"], step_metrics=step_metrics(log))
        log.meta["recording"] = str(rrd.relative_to(out))
    # What the episode cost its worker, the process's setup included where it came first: a study's
    # cost per episode (idle workers at a run's tail not counted), which wall_s (the loop) understates.
    log.meta["task_s"] = time.perf_counter() - t_task
    log.write(out / "episodes")
    return {"episode_id": log.episode_id, **{k: log.meta[k] for k in RESULT_KEYS}, **log.meta["metrics"]}


def make_budget(cfg: dict[str, Any]) -> Any:
    """The run's per-step budget (None without one)."""
    from wm_bench.closedloop.planning.budget import StepBudget, load_profile

    bcfg = budget_config(cfg)
    if bcfg.kind == "none":
        return None
    return StepBudget(bcfg, load_profile(cfg.get("profile") or "paper", cfg.get("model_name")))


def make_timeout_cost(cfg: dict[str, Any]) -> Any:
    """What a predictor call is charged for the virtual timeout (the run's latency profile: a + b x
    rows), or None when the timeout is on the wall clock, off, or there is no predictor."""
    from wm_bench.closedloop.planning.budget import load_profile

    ep = cfg.get("episode") or {}
    if not cfg.get("model") or ep.get("predictor_timeout_s") is None or ep.get("predictor_timeout_clock") != "virtual":
        return None
    profile = load_profile(cfg.get("profile") or "paper", cfg.get("model_name"))
    return profile.predictor_cost


RUN_KEYS = ("planner", "model", "model_name", "ckpt", "runs_root", "split", "seed", "threads", "episode", "metrics",
            "rerun", "budget", "profile", "tick_rate")
# What else makes two runs different runs: the store they ran on and the checkpoint file they used.
IDENTITY_KEYS = ("store", "store_manifest_sha256", "checkpoint")


def register_resolvers() -> None:
    """The resolvers of conf/closedloop.yaml's run folder: the model's run name, the compute setting
    (`budget.setting_label`) and the store's folder name."""
    from omegaconf import DictConfig, OmegaConf

    from wm_bench.models.registry import register_resolvers as register_model_resolvers

    register_model_resolvers()

    def plain(node: Any) -> Any:
        return OmegaConf.to_container(node, resolve=True) if isinstance(node, DictConfig) else node

    if not OmegaConf.has_resolver("wm_setting"):
        OmegaConf.register_new_resolver(
            "wm_setting", lambda planner, budget, tick_rate, profile: setting_label(planner, plain(budget),
                                                                                   tick_rate, profile))
    if not OmegaConf.has_resolver("wm_basename"):
        OmegaConf.register_new_resolver("wm_basename", lambda path: Path(str(path)).name or "store")


def resolve_run_checkpoint(cfg: dict[str, Any]) -> dict[str, Any]:
    """`cfg` with ``ckpt=auto`` resolved, once, to one file, and that file's path and sha256 under
    ``checkpoint`` (None: no predictor, or a model built from its config).

    Resolved here, before any worker starts, so that a run never mixes checkpoints when a training
    run finishes meanwhile; each worker checks the file's digest before loading it.
    """
    from wm_bench.data.parquet_io import sha256_file
    from wm_bench.models.checkpoint import CheckpointNotFound, resolve_checkpoint

    if not cfg.get("model") or cfg.get("checkpoint") is not None:
        return {**cfg, "checkpoint": cfg.get("checkpoint")}
    try:
        path = resolve_checkpoint(cfg.get("ckpt", "auto"), cfg["model_name"], cfg.get("runs_root") or "outputs/train")
    except CheckpointNotFound:
        path = None  # analytic: built from its config; learned: `predictor_for` names the command to run
    if path is None:
        return {**cfg, "ckpt": None, "checkpoint": None}
    path = Path(path).resolve()
    return {**cfg, "ckpt": str(path), "checkpoint": {"path": str(path), "sha256": sha256_file(path)}}


def check_checkpoint(checkpoint: dict[str, Any] | None) -> None:
    """The recorded checkpoint file still has its recorded digest (else a worker would load another)."""
    from wm_bench.data.parquet_io import sha256_file
    from wm_bench.errors import ChecksumError

    if checkpoint and sha256_file(Path(checkpoint["path"])) != checkpoint["sha256"]:
        raise ChecksumError("the checkpoint changed after the run resolved it", file=checkpoint["path"],
                            expected=f"sha256 {checkpoint['sha256']}")


def run_config(cfg: dict[str, Any]) -> dict[str, Any]:
    """The runner's config from the resolved Hydra config of closedloop.py (model ``none``: no predictor)."""
    from wm_bench.models.registry import model_name

    model = cfg.get("model") or None
    if model is not None and model.get("name") == "none":
        model = None
    run = {k: cfg.get(k) for k in RUN_KEYS if k not in ("model", "model_name")}
    run.update(model=model, model_name=model_name(model) if model else None, max_episodes=cfg.get("max_episodes"),
               resume=bool(cfg.get("resume")))
    return run


def run_identity(cfg: dict[str, Any], store: Any) -> dict[str, Any]:
    """What run.json records: the run's config, its store (folder and manifest digest) and checkpoint,
    and `run_id`, a digest of all of it that every episode of the run carries in its meta.json."""
    from wm_bench.data.parquet_io import sha256_file
    from wm_bench.data.store import MANIFEST

    want = {k: cfg.get(k) for k in RUN_KEYS}
    want.update(store=str(Path(store.root).resolve()), store_manifest_sha256=sha256_file(Path(store.root) / MANIFEST),
                checkpoint=cfg.get("checkpoint"))
    want["run_id"] = hashlib.sha256(json.dumps(want, sort_keys=True).encode()).hexdigest()[:16]
    return want


def check_run_config(out: Path, cfg: dict[str, Any], store: Any) -> dict[str, Any]:
    """Record the run in out/run.json, or, when resuming, check that it is the recorded one (same
    config, same store, same checkpoint); returns the record."""
    from wm_bench.data.parquet_io import write_bytes_atomic

    want = run_identity(cfg, store)
    path = out / "run.json"
    if cfg.get("resume") and path.exists():
        have = json.loads(path.read_text())
        diff = sorted(k for k in set(have) | set(want) if k != "run_id" and have.get(k) != want.get(k))
        if diff:
            what = [k for k in diff if k in IDENTITY_KEYS]
            raise ValueError(f"resume=true in {out}, which holds a run with another config (differs in {diff}"
                             + (f": another {' and '.join(sorted({k.split('_')[0] for k in what}))}" if what else "")
                             + "): use another `out`, or resume=false to run again")
        return have
    write_bytes_atomic(path, (json.dumps(want, indent=1, sort_keys=True) + "\n").encode())
    return want


def episode_ids(store: Any, split: str, max_episodes: int | None) -> list[str]:
    """The same scenarios for every method: the split's ids in store order, the first `max_episodes`."""
    from wm_bench.errors import DataError

    ids = store.scenario_ids(split)
    if not ids:
        raise DataError(f"split {split!r} is empty or missing (splits: {store.splits()})", file=str(store.root),
                        field="split", expected="a split with scenarios")
    return ids[:max_episodes] if max_episodes else ids


def run_closed_loop(cfg: dict[str, Any], root: str | Path, out: str | Path, executor: Any = None, *,
                    progress: bool = True, on_episode: Callable[[dict], None] | None = None) -> dict[str, Any]:
    """Run (or, with cfg["resume"], continue) a closed-loop run; writes and returns its summary."""
    from tqdm import tqdm

    from wm_bench.data.store import ScenarioStore

    root, out = Path(root).resolve(), Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    store = ScenarioStore(root)
    ids = episode_ids(store, cfg["split"], cfg.get("max_episodes"))
    cfg = resolve_run_checkpoint(cfg)
    record = check_run_config(out, cfg, store)
    cfg = {**cfg, "run_id": record["run_id"]}
    done = set(episodes_of_run(out, record["run_id"])) if cfg.get("resume") else set()
    todo = [i for i in ids if i not in done]
    cfg_json = json.dumps(cfg, sort_keys=True)
    tasks = [EpisodeTask(str(root), sid, str(out), cfg_json) for sid in todo]
    t0 = time.perf_counter()
    bar = tqdm(total=len(ids), initial=len(ids) - len(todo), desc=f"closedloop {cfg['planner']['name']}",
               unit="episode", disable=not progress, dynamic_ncols=True)
    if tasks:
        _worker(str(root), cfg_json)  # build here first: a bad model or config fails before any worker starts
        results = executor.map_unordered(run_task, tasks) if executor is not None else enumerate(map(run_task, tasks))
        for _, row in results:
            bar.update(1)
            if on_episode:
                on_episode(row)
    bar.close()
    return write_summary(cfg, store, ids, out, seconds=time.perf_counter() - t0, ran=len(tasks))

