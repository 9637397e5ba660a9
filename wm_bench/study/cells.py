"""A study's steps: the predictors to train and evaluate, and its closed-loop cells, as the commands
a user would type (train.py, evaluate.py, closedloop.py with overrides) and the folders they write.

A cell is (planner, model, regime, profile). RVO has no compute budget, so it has one cell per
model whatever the regimes; DESPOT has one per regime and profile (a regime may name the `models`
it runs, where the others would cost too much, and the `profiles`). Fixed prediction runs under the
study's first profile only, unless its regime names more: a calls budget stops on the count of
calls, so the profile changes no decision of the search, only the charged-time column and what the
virtual predictor timeout (10 s a call) sees, and a second cell would drive the same episodes again
(checked for CV, KNN and LSTM: equal episodes but for the measured-seconds columns). Every cell
runs the split's first `episodes` scenarios, so every cell of a study is on the same scenarios (the
report checks).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping


@dataclass(frozen=True)
class StudyConfig:
    name: str
    store: str
    split: str
    episodes: int
    models: tuple[str, ...]
    train: dict[str, tuple[str, ...]]
    planners: tuple[str, ...]
    regimes: tuple[dict[str, Any], ...]
    profiles: tuple[str, ...]
    closedloop: tuple[str, ...]
    out: Path

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> StudyConfig:
        for p in d["planners"]:
            if p not in ("rvo", "despot"):
                raise ValueError(f"study.planners: {p!r} is not a planner of the study (expected rvo | despot)")
        for r in d["regimes"]:
            if r.get("experiment") not in ("fixed_planning", "fixed_prediction"):
                raise ValueError(f"study.regimes: {dict(r)} (expected experiment fixed_planning | fixed_prediction)")
            bad = [p for p in (r.get("profiles") or ()) if p not in ("paper", "measured")]
            if bad or (r.get("profiles") is not None and not r["profiles"]):
                raise ValueError(f"study.regimes: {dict(r)} profiles {bad or '[]'} (expected paper | measured)")
        if int(d["episodes"]) < 1:
            raise ValueError("study.episodes must be >= 1")
        return cls(name=str(d["name"]), store=str(d["store"]), split=str(d["split"]), episodes=int(d["episodes"]),
                   models=tuple(d["models"]), train={k: tuple(v) for k, v in (d.get("train") or {}).items() if k in d["models"]},
                   planners=tuple(d["planners"]), regimes=tuple(dict(r) for r in d["regimes"]),
                   profiles=tuple(d["profiles"]), closedloop=tuple(d.get("closedloop") or ()), out=Path(d["out"]))


@dataclass(frozen=True)
class Cell:
    planner: str
    model: str
    experiment: str      # none (RVO) | fixed_planning | fixed_prediction
    tick_rate: float
    profile: str
    calls: int | None = None  # fixed prediction's calls per step (None: the experiment's default)

    @property
    def key(self) -> str:
        """The cell's folder name and its key in costs.json."""
        if self.experiment == "none":
            return f"{self.planner}-{self.model}"
        what = f"{self.tick_rate:g}hz" if self.experiment == "fixed_planning" else \
            f"fixed_prediction{'' if self.calls is None else f'-{self.calls}calls'}"
        return f"{self.planner}-{self.model}-{what}-{self.profile}"


def cells(cfg: StudyConfig) -> list[Cell]:
    out = []
    for planner in cfg.planners:
        for model in cfg.models:
            if planner == "rvo":
                out.append(Cell(planner, model, "none", 30.0, cfg.profiles[0]))
                continue
            for regime in cfg.regimes:
                if model not in regime.get("models", cfg.models):
                    continue
                for profile in regime_profiles(cfg, regime):
                    out.append(Cell(planner, model, regime["experiment"], float(regime.get("tick_rate", 30)), profile,
                                    None if regime.get("calls") is None else int(regime["calls"])))
    return out


def regime_profiles(cfg: StudyConfig, regime: dict[str, Any]) -> tuple[str, ...]:
    """The latency profiles a regime runs under: its own `profiles`, else every profile of the
    study for fixed planning and the first for fixed prediction (see the module docstring)."""
    if regime.get("profiles") is not None:
        return tuple(regime["profiles"])
    return cfg.profiles[:1] if regime["experiment"] == "fixed_prediction" else cfg.profiles


def folders(cfg: StudyConfig) -> dict[str, Path]:
    return {"train": cfg.out / "train", "evaluate": cfg.out / "evaluate", "runs": cfg.out / "runs",
            "report": cfg.out / "report"}


def common(cfg: StudyConfig, data_root: str) -> list[str]:
    return [f"store={cfg.store}", f"data_root={data_root}", f"runs_root={folders(cfg)['train']}"]


def train_command(cfg: StudyConfig, model: str, data_root: str) -> list[str]:
    return ["train.py", f"model={model}", *common(cfg, data_root), *cfg.train.get(model, ())]


def evaluate_command(cfg: StudyConfig, model: str, data_root: str) -> list[str]:
    return ["evaluate.py", f"model={model}", "ckpt=auto", f"split={cfg.split}", *common(cfg, data_root),
            f"hydra.run.dir={folders(cfg)['evaluate'] / model}", "progress=false"]


def cell_command(cfg: StudyConfig, cell: Cell, data_root: str, exec_overrides: list[str],
                 episodes: int | None = None) -> list[str]:
    cmd = ["closedloop.py", f"planner={cell.planner}", f"model={cell.model}", "ckpt=auto", f"split={cfg.split}",
           *common(cfg, data_root), f"max_episodes={episodes or cfg.episodes}", "resume=true", "progress=false",
           f"out={folders(cfg)['runs'] / cell.key}", *exec_overrides, *cfg.closedloop]
    if cell.experiment != "none":
        cmd += [f"experiment={cell.experiment}", f"tick_rate={cell.tick_rate:g}", f"profile={cell.profile}"]
        if cell.calls is not None:
            cmd.append(f"budget.calls={cell.calls}")
    return cmd
