"""Compute budgets of a planning step, and the clocks that measure them (protocol 4; issue: closed loop II).

Two experiments of the paper:

* ``fixed_prediction``: a fixed number of predictor calls per planning step (default 1,000),
  whatever each costs: the planners' prediction *ability* is held equal.
* ``fixed_planning``: a fixed time per planning step, 0.3 s x 30 / tick_rate (the release's time per
  move: 0.3 s at 30 Hz, 3 s at 3 Hz, 9 s at 1 Hz): a slow predictor buys fewer calls.

Two clocks. ``wall`` measures real time with a monotonic timer (faithful; depends on the machine).
``virtual`` never reads a timer: each predictor call is charged its cost from a latency profile
(``a + b x rows`` seconds for the model) and each simulated scenario step of a search a fixed cost,
so the same run gives the same bytes on any machine. ``profile=paper`` ships the paper's per-call
latencies (Table 4); ``profile=measured`` reads ``outputs/profile/<model>.json`` (written by
``python -m wm_bench.models.profile model=<name>``) and ``outputs/profile/closedloop.json`` (by
``python -m wm_bench.closedloop.planning.profile``).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from wm_bench.conf import CONF_DIR
from wm_bench.errors import DataError

LATENCY_DIR = CONF_DIR / "latency"
# Measured profiles: relative, so under the directory the command runs in (as outputs/ of every entry point).
PROFILE_DIR = Path("outputs") / "profile"
KINDS = ("none", "calls", "time")
CLOCKS = ("wall", "virtual")


@dataclass(frozen=True)
class LatencyProfile:
    """What the virtual clock charges: a predictor call on R agent rows costs ``a + b * R`` s; one
    simulated scenario step of a search (the ego and its agents, one step) costs `sim_step_s`."""

    model: str
    a: float
    b: float
    sim_step_s: float
    source: str

    def predictor_cost(self, rows: int, calls: int = 1) -> float:
        return calls * (self.a + self.b * rows)


def load_profile(kind: str, model: str | None, profile_dir: str | Path = PROFILE_DIR
                 ) -> LatencyProfile:
    """The latency profile of `model` (``kind`` = paper | measured)."""
    name = model or "none"
    if kind == "paper":
        path = LATENCY_DIR / "paper.yaml"
        import yaml

        cfg = yaml.safe_load(path.read_text())
        per_call = cfg["predictor_s"]
        if model is not None and name not in per_call:
            raise DataError(f"no paper latency for model {name!r}", file=str(path), field="predictor_s",
                            expected=f"one of {sorted(per_call)} (or profile=measured)")
        return LatencyProfile(name, float(per_call.get(name, 0.0)), 0.0, float(cfg["sim_step_s"]), str(path))
    if kind != "measured":
        raise ValueError(f"profile={kind!r}: expected paper | measured")
    profile_dir = Path(profile_dir)
    sim_path = profile_dir / "closedloop.json"
    try:
        sim_step = float(json.loads(sim_path.read_text())["sim_step_s"])
    except (OSError, KeyError, json.JSONDecodeError) as exc:
        raise DataError(f"cannot read the simulated-step cost: {exc}", file=str(sim_path), field="sim_step_s",
                        expected="the JSON of `python -m wm_bench.closedloop.planning.profile`") from exc
    if model is None:
        return LatencyProfile(name, 0.0, 0.0, sim_step, str(sim_path))
    path = profile_dir / f"{name}.json"
    try:
        fit = json.loads(path.read_text())["fit"]
        a, b = float(fit["a_ms"]) / 1e3, float(fit["b_ms_per_row"]) / 1e3
    except (OSError, KeyError, json.JSONDecodeError) as exc:
        raise DataError(f"cannot read the latency profile: {exc}", file=str(path), field="fit",
                        expected=f"the JSON of `python -m wm_bench.models.profile model={name}`") from exc
    return LatencyProfile(name, a, b, sim_step, str(path))


@dataclass(frozen=True)
class BudgetConfig:
    """kind: none (no limit: the planner's own), calls (fixed prediction) or time (fixed planning)."""

    kind: str = "none"
    calls: int = 1000
    tick_rate: float = 30.0
    base_seconds: float = 0.3    # time per move at tick rate 30
    clock: str = "virtual"

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"budget kind {self.kind!r}: expected one of {KINDS}")
        if self.clock not in CLOCKS:
            raise ValueError(f"clock {self.clock!r}: expected one of {CLOCKS}")
        if self.calls < 1 or self.tick_rate <= 0:
            raise ValueError(f"budget calls {self.calls} / tick_rate {self.tick_rate} must be positive")

    @property
    def seconds(self) -> float:
        """Time per planning step of fixed_planning: 0.3 s x 30 / tick_rate."""
        return self.base_seconds * 30.0 / self.tick_rate

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None) -> BudgetConfig:
        return cls(**dict(d or {}))


class StepBudget:
    """The budget of one planning step: call `start()`, charge what is spent, ask `exhausted()`.

    Predictor calls are always counted; the virtual clock also charges their profiled cost and
    that of simulated steps; the wall clock measures elapsed time from `start()`.
    """

    def __init__(self, cfg: BudgetConfig, profile: LatencyProfile) -> None:
        self.cfg, self.profile = cfg, profile
        self.start()

    def start(self) -> None:
        self.calls = 0
        self.rows = 0
        self.sim_steps = 0
        self.charged = 0.0
        self._t0 = time.perf_counter()

    def charge_predictor(self, rows: int, calls: int = 1) -> None:
        """`calls` predictor calls of `rows` agent rows each (a batched call over S scenes of N rows: rows = S*N)."""
        self.calls += calls
        self.rows += rows * calls
        self.charged += self.profile.predictor_cost(rows, calls)

    def charge_sim(self, steps: int) -> None:
        """`steps` simulated scenario steps (one scenario advanced one step = 1)."""
        self.sim_steps += steps
        self.charged += steps * self.profile.sim_step_s

    @property
    def elapsed(self) -> float:
        """Seconds spent by the step's clock."""
        return self.charged if self.cfg.clock == "virtual" else time.perf_counter() - self._t0

    def exhausted(self) -> bool:
        if self.cfg.kind == "calls":
            return self.calls >= self.cfg.calls
        if self.cfg.kind == "time":
            return self.elapsed >= self.cfg.seconds
        return False

    def clock_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """This step's virtual clock as arrays a numba search charges in place (`despot/fused.py`):
        [kind (its index in KINDS), calls cap, seconds, a, b, sim_step_s, charged] float64 and
        [calls, rows, sim_steps] int64; `absorb_clock` takes them back."""
        if self.cfg.clock != "virtual":
            raise ValueError("only the virtual clock can be charged outside Python")
        p = self.profile
        return (np.array([KINDS.index(self.cfg.kind), self.cfg.calls, self.cfg.seconds, p.a, p.b, p.sim_step_s,
                          self.charged], np.float64), np.array([self.calls, self.rows, self.sim_steps], np.int64))

    def absorb_clock(self, clock: np.ndarray, used: np.ndarray) -> None:
        """The state of `clock_arrays` after a numba search charged them."""
        self.calls, self.rows, self.sim_steps, self.charged = int(used[0]), int(used[1]), int(used[2]), float(clock[6])

    def stats(self) -> dict[str, float]:
        return {"budget_calls": float(self.calls), "budget_rows": float(self.rows),
                "budget_sim_steps": float(self.sim_steps), "time_charged": self.elapsed}


def budget_config(cfg: dict[str, Any]) -> Any:
    """The run's `budget.BudgetConfig`: the experiment's, or for DESPOT without one the release's time
    per move at the run's tick rate (an anytime search needs a stopping rule)."""
    bcfg = BudgetConfig.from_dict(cfg.get("budget"))
    if bcfg.kind == "none" and cfg["planner"]["name"] == "despot":
        bcfg = BudgetConfig(kind="time", tick_rate=float(cfg.get("tick_rate") or 30.0), clock=bcfg.clock)
    return bcfg


def setting_label(planner: str, budget: Mapping[str, Any] | None, tick_rate: float | None, profile: str | None) -> str:
    """The compute setting of a run as a folder name a person can read: ``nobudget``,
    ``fixed_planning-30hz-virtual-paper`` or ``fixed_prediction-1000calls-wall`` (the planner's
    effective budget: DESPOT without one gets the release's time per move, `budget_config`).
    The profile is named only where the virtual clock charges it."""
    b = budget_config({"budget": dict(budget) if budget else None, "planner": {"name": planner},
                       "tick_rate": tick_rate})
    if b.kind == "none":
        return "nobudget"
    what = f"fixed_planning-{b.tick_rate:g}hz" if b.kind == "time" else f"fixed_prediction-{b.calls}calls"
    return f"{what}-{b.clock}" + (f"-{profile or 'paper'}" if b.clock == "virtual" else "")

