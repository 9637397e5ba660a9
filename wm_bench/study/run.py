"""Running a study: each step as the command a user would type (train.py, evaluate.py, closedloop.py),
in order, each skipped or resumed when its output is already there, then the report.

The cells run in this process (`run_cell`, the closedloop.py command composed with Hydra's
compose API) on one executor for the whole study: a new interpreter and new workers per cell
would cost seconds each. Resumable at every level: a trained model is not retrained (its checkpoint is found under
<out>/train), an evaluated one not re-evaluated (<out>/evaluate/<model>/metrics.json), and a cell
runs with resume=true, so a killed study started again redoes no finished episode. One parallel
layer at a time: the cells run one after another, each cell's episodes on the study's executor
(local processes or Ray). After each cell what its episodes cost their workers (seconds per episode)
goes to costs.json, from which `plan` projects the time of any study on this machine and on a cluster.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable

from wm_bench.closedloop.summary import episodes_of_run, recorded_run_id
from wm_bench.data.episode_log import list_episodes
from wm_bench.data.parquet_io import write_bytes_atomic
from wm_bench.models.checkpoint import run_checkpoints
from wm_bench.study.cells import (Cell, StudyConfig, cell_command, cells, evaluate_command, folders,
                                  train_command)

REPO_ENTRY = Path(__file__).resolve().parents[2]  # train.py, evaluate.py, closedloop.py live beside the package


def _entry(script: str) -> list[str]:
    """How to run one of the commands: the checkout's script, else the installed module."""
    path = REPO_ENTRY / script
    if path.is_file():
        return [sys.executable, str(path)]
    return [sys.executable, "-m", f"wm_bench.cli.{script[:-3]}"]


def load_costs(path: Path) -> dict[str, Any]:
    try:
        return json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError):
        return {}


def cost_key(cfg: StudyConfig, cell: Cell) -> str:
    return f"{Path(cfg.store).name}/{cfg.split}/{cell.key}"


def record_cost(path: Path, cfg: StudyConfig, cell: Cell, run_dir: Path, workers: int,
                before: set[str]) -> dict[str, Any] | None:
    """Worker-seconds per episode of a cell's episodes that ran now (those not in `before`), into
    costs.json: each episode's own cost to its worker (meta task_s), averaged. The cell's wall time x
    `workers` is kept beside it; it counts workers idle at the cell's tail (two episodes of 4 and
    284 s on two workers: 284 s each, against a true 144), so it is the figure only where an
    episode has no task_s (written before it was recorded)."""
    try:
        s = json.loads((run_dir / "summary.json").read_text())
    except (OSError, json.JSONDecodeError):
        return None
    if not s.get("ran_now"):
        return None
    ran = int(s["ran_now"])
    wall = float(s["seconds"]) / ran * max(workers, 1)
    new = [m for k, m in episodes_of_run(run_dir, recorded_run_id(run_dir)).items() if k not in before]
    task = [float(m["task_s"]) for m in new] if all("task_s" in m for m in new) else []
    entry = {"s_per_episode": sum(task) / len(task) if task else wall, "episodes": ran,
             "wall_x_workers_per_episode": wall, "source": "task_s" if task else "wall x workers",
             "workers": workers, "measured": time.strftime("%Y-%m-%d %H:%M")}
    costs = load_costs(path)
    costs[cost_key(cfg, cell)] = entry
    write_bytes_atomic(Path(path), (json.dumps(costs, indent=1, sort_keys=True) + "\n").encode())
    return entry


def plan(cfg: StudyConfig, costs: dict[str, Any], workers: int, cluster: list[int]) -> dict[str, Any]:
    """The cells with their measured cost (CPU-seconds per episode, one worker) and the projections."""
    rows, total, unmeasured = [], 0.0, []
    for cell in cells(cfg):
        done = _episodes_done(folders(cfg)["runs"] / cell.key)
        left = max(cfg.episodes - done, 0)
        c = costs.get(cost_key(cfg, cell))
        sec = None if c is None else float(c["s_per_episode"])
        if sec is None and left:
            unmeasured.append(cell.key)
        total += (sec or 0.0) * left
        rows.append({"cell": cell.key, "episodes": cfg.episodes, "done": done, "s_per_episode": sec,
                     "measured_on": None if c is None else int(c.get("episodes", 0))})
    return {"cells": rows, "episodes": len(rows) * cfg.episodes, "cpu_s_left": total, "unmeasured": unmeasured,
            "hours_here": total / max(workers, 1) / 3600.0,
            "hours_cluster": {n: total / n / 3600.0 for n in cluster}}


def _episodes_done(run_dir: Path) -> int:
    """Finished episodes of a cell's folder (as closedloop.py's resume counts them: no temporary one)."""
    return len(list_episodes(run_dir / "episodes"))


def format_plan(cfg: StudyConfig, p: dict[str, Any], workers: int) -> str:
    lines = [f"study {cfg.name}: {len(p['cells'])} cells x {cfg.episodes} scenarios = {p['episodes']} episodes "
             f"on {cfg.store} ({cfg.split})", "", "| cell | done | s / episode (1 worker) | measured on |",
             "|---|---:|---:|---:|"]
    for r in p["cells"]:
        sec = "unmeasured" if r["s_per_episode"] is None else f"{r['s_per_episode']:.1f}"
        on = "" if r["measured_on"] is None else f"{r['measured_on']} episodes"
        lines.append(f"| {r['cell']} | {r['done']} of {r['episodes']} | {sec} | {on} |")
    lines += ["", f"projected, what is left: {p['cpu_s_left'] / 3600:.2f} CPU-hours; {p['hours_here']:.2f} h here on "
                  f"{workers} workers; " + ", ".join(f"{h:.2f} h on {n} workers" for n, h in p["hours_cluster"].items())]
    few = min((r["measured_on"] for r in p["cells"] if r["measured_on"]), default=None)
    if few is not None and few < 10:
        lines.append(f"some costs come from {few} episode(s), the split's first scenarios: a cell's cost per episode "
                     "varies with its scenarios several-fold (docs/study.md), so measure 10 or more before trusting this")
    if p["unmeasured"]:
        lines.append(f"not in the projection, no measured cost yet ({len(p['unmeasured'])} of {len(p['cells'])} "
                     f"cells; probe=true runs one episode of each first): {', '.join(p['unmeasured'][:6])}"
                     + (", ..." if len(p["unmeasured"]) > 6 else ""))
    return "\n".join(lines)


def _analytic(model: str) -> bool:
    """A predictor with nothing to train (CV, CA): closedloop.py and evaluate.py build it from its config."""
    import yaml

    from wm_bench.conf import CONF_DIR
    from wm_bench.models.registry import import_class, target_of

    path = CONF_DIR / "model" / f"{model}.yaml"
    try:
        cls = import_class(target_of(yaml.safe_load(path.read_text())))
    except (OSError, ValueError, ImportError):  # a config composed of others (hivt64): train it, train.py knows
        return False
    return getattr(cls, "kind", None) == "analytic"


def _trained(cfg: StudyConfig, model: str) -> bool:
    """A checkpoint that the cells' ckpt=auto will find under <out>/train."""
    return bool(run_checkpoints(folders(cfg)["train"], model))


def compose(name: str, overrides: list[str]):
    """The resolved config `name` of wm_bench/conf with `overrides`, as the command would see it."""
    from hydra import compose as hydra_compose, initialize_config_dir

    from wm_bench.closedloop.runner import register_resolvers
    from wm_bench.conf import CONF_DIR

    register_resolvers()
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        return hydra_compose(name, overrides=list(overrides))


def run_cell(cmd: list[str], executor: Any) -> None:
    """One closedloop.py command (`cell_command`) in this process, its episodes on `executor` (None:
    here): what closedloop.py does, without a new interpreter and new workers for every cell."""
    from omegaconf import OmegaConf

    from wm_bench.closedloop.runner import run_closed_loop, run_config

    cfg = compose("closedloop", cmd[1:])  # the store exists: evaluate.py, which runs first, builds the demo store
    run_closed_loop(run_config(OmegaConf.to_container(cfg, resolve=True)), Path(cfg.store), Path(cfg.out), executor,
                    progress=False)


def run_study(cfg: StudyConfig, data_root: str, exec_overrides: list[str], workers: int, costs_path: Path, *,
              probe: bool = False, max_cells: int | None = None, log: Callable[[str], None] = print,
              executor: Any = None) -> Path:
    """Every step of the study (see the module docstring); returns the report folder. The cells run
    in this process, their episodes on `executor` (one for the whole study; None: in this process)."""
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}

    def call(cmd: list[str], what: str) -> None:
        t0 = time.perf_counter()
        res = subprocess.run([*_entry(cmd[0]), *cmd[1:]], env=env, capture_output=True, text=True)
        if res.returncode:
            raise RuntimeError(f"{what} failed ({' '.join(cmd)}):\n{res.stdout[-3000:]}\n{res.stderr[-3000:]}")
        log(f"{what}: {time.perf_counter() - t0:.1f} s")

    for model in cfg.models:
        if not _analytic(model) and not _trained(cfg, model):
            call(train_command(cfg, model, data_root) + ["progress=none"], f"train {model}")
        if not (folders(cfg)["evaluate"] / model / "metrics.json").is_file():
            call(evaluate_command(cfg, model, data_root), f"evaluate {model}")
    todo = cells(cfg)
    if probe:
        costs = load_costs(costs_path)
        for cell in todo:
            if cost_key(cfg, cell) not in costs and _episodes_done(folders(cfg)["runs"] / cell.key) == 0:
                t0 = time.perf_counter()
                run_cell(cell_command(cfg, cell, data_root, ["exec.workers=0"], episodes=1), None)
                log(f"probe {cell.key}: {time.perf_counter() - t0:.1f} s")
                record_cost(costs_path, cfg, cell, folders(cfg)["runs"] / cell.key, 1, set())
    for i, cell in enumerate(todo):
        if max_cells is not None and i >= max_cells:
            log(f"stopped after {max_cells} cells (max_cells)")
            return folders(cfg)["report"]
        run_dir = folders(cfg)["runs"] / cell.key
        if _episodes_done(run_dir) >= cfg.episodes and (run_dir / "summary.json").is_file():
            continue
        t0 = time.perf_counter()
        before = {p.name for p in list_episodes(run_dir / "episodes")}
        run_cell(cell_command(cfg, cell, data_root, exec_overrides), executor)
        log(f"cell {i + 1}/{len(todo)} {cell.key}: {time.perf_counter() - t0:.1f} s")
        record_cost(costs_path, cfg, cell, run_dir, workers, before)
    from wm_bench.report.study import write_report

    out = folders(cfg)["report"]
    write_report([folders(cfg)["runs"], folders(cfg)["evaluate"]], out)
    return out
