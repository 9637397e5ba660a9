"""What a study report reads: closed-loop run folders and the static evaluations of their predictors.

Inputs are run folders (``closedloop.py`` writes run.json, summary.json and episodes/), folders that
hold them at any depth, and ``evaluate.py``'s metrics.json files or folders holding them. A study is
a declared set: every run must be on the same store and have attempted the same scenarios, and
every run with a predictor needs that predictor's static evaluation on the same store. Anything
else fails here, naming the run or file and what is missing, before any table is computed.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from wm_bench.closedloop.planning.budget import budget_config, setting_label
from wm_bench.closedloop.summary import read_results
from wm_bench.errors import DataError


@dataclass(frozen=True, eq=False)
class Run:
    """One closed-loop run: its setting and its episode rows ({episode id: result row})."""

    folder: Path
    planner: str
    model: str | None
    budget_kind: str          # none | calls | time (the effective budget: DESPOT has one always)
    tick_rate: float | None   # of a time budget
    profile: str | None       # the latency profile a virtual-clock time budget charges (None: it enters no decision)
    setting: str              # `budget.setting_label`
    store: str
    store_sha: str
    rows: dict[str, dict[str, Any]] = field(repr=False)

    @property
    def regime(self) -> str:
        """``30 Hz`` / ``3 Hz`` / ``1 Hz`` (fixed planning; ``1 Hz, paper`` on the virtual clock, whose
        profile sets how many calls a step buys), ``fixed prediction``, or ``own`` (no budget)."""
        if self.budget_kind == "time":
            return f"{self.tick_rate:g} Hz" + (f", {self.profile}" if self.profile else "")
        return "fixed prediction" if self.budget_kind == "calls" else "own"

    @property
    def label(self) -> str:
        return f"{self.planner}/{self.model or 'none'} [{self.regime}]"


@dataclass(frozen=True)
class StaticEval:
    """One `evaluate.py` result: focal-agent metrics (ADE@1, minADE@6, ...) and the latency of a call."""

    path: Path
    model: str
    store: str
    split: str
    scenarios: int
    metrics: dict[str, float]
    latency_ms: float | None


@dataclass(frozen=True)
class StudyInputs:
    runs: list[Run]
    static: dict[str, StaticEval]   # by model name
    episodes: list[str]             # the scenarios every run attempted
    notes: list[str]


def _is_run(p: Path) -> bool:
    return (p / "run.json").is_file() and (p / "summary.json").is_file()


def _is_eval(p: Path) -> bool:
    if p.name != "metrics.json" or not p.is_file():
        return False
    try:
        d = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError):
        return False
    return isinstance(d, dict) and "focal" in d.get("metrics", {}) and "model" in d


def discover(paths: Sequence[str | Path]) -> tuple[list[Path], list[Path]]:
    """(run folders, evaluation files) named by `paths` or found under them."""
    runs, evals = [], []
    for raw in paths:
        p = Path(raw)
        if not p.exists():
            raise DataError("no such file or folder", file=str(p), field="inputs",
                            expected="a closedloop.py run folder, a folder holding runs, or evaluate.py's metrics.json")
        if _is_run(p):
            runs.append(p)
        elif _is_eval(p):
            evals.append(p)
        elif p.is_dir():
            found_runs = sorted(q.parent for q in p.rglob("run.json") if _is_run(q.parent))
            found_evals = sorted(q for q in p.rglob("metrics.json") if _is_eval(q))
            if not found_runs and not found_evals:
                raise DataError("holds no closed-loop run (run.json + summary.json) and no static evaluation "
                                "(evaluate.py's metrics.json)", file=str(p), field="inputs",
                                expected="run folders of closedloop.py or evaluate.py outputs")
            runs += found_runs
            evals += found_evals
        else:
            raise DataError("neither a run folder nor a static evaluation", file=str(p), field="inputs",
                            expected="a closedloop.py run folder or evaluate.py's metrics.json")
    return list(dict.fromkeys(r.resolve() for r in runs)), list(dict.fromkeys(e.resolve() for e in evals))


def load_run(folder: Path) -> Run:
    rec = json.loads((folder / "run.json").read_text())
    for key in ("planner", "store", "store_manifest_sha256"):
        if key not in rec:
            raise DataError(f"run.json has no {key!r}", file=str(folder / "run.json"), field=key,
                            expected="a run.json written by closedloop.py (run identity)")
    planner = rec["planner"]["name"] if isinstance(rec["planner"], dict) else str(rec["planner"])
    b = budget_config({"budget": rec.get("budget"), "planner": {"name": planner}, "tick_rate": rec.get("tick_rate")})
    rows = {r["episode_id"]: r for r in read_results(folder)}
    if not rows:
        raise DataError("no finished episode of this run", file=str(folder / "episodes"), field="episodes",
                        expected="episodes written by the run recorded in run.json")
    # A calls budget stops on the count of calls, so its profile only fills the charged-time column;
    # a time budget on the virtual clock buys as many calls as the profile allows: two runs apart.
    profile = (rec.get("profile") or "paper") if b.kind == "time" and b.clock == "virtual" else None
    return Run(folder=folder, planner=planner, model=rec.get("model_name"), budget_kind=b.kind,
               tick_rate=b.tick_rate if b.kind == "time" else None, profile=profile,
               setting=setting_label(planner, rec.get("budget"), rec.get("tick_rate"), rec.get("profile")),
               store=str(rec["store"]), store_sha=str(rec["store_manifest_sha256"]), rows=rows)


def load_eval(path: Path) -> StaticEval:
    d = json.loads(path.read_text())
    focal = d["metrics"]["focal"]
    lat = (d.get("latency_ms") or {}).get("p50")
    return StaticEval(path=path, model=str(d["model"]), store=str(Path(d.get("store", "")).resolve()),
                      split=str(d.get("split")), scenarios=int(d.get("scenarios", focal.get("count", 0))),
                      metrics={k: float(v) for k, v in focal.items() if isinstance(v, (int, float))},
                      latency_ms=None if lat is None else float(lat))


def load_inputs(paths: Sequence[str | Path]) -> StudyInputs:
    """Every run and static evaluation of `paths`, checked to form one study (see the module docstring)."""
    run_dirs, eval_files = discover(paths)
    if not run_dirs:
        raise DataError("no closed-loop run among the inputs", file=", ".join(map(str, paths)), field="inputs",
                        expected="at least one closedloop.py run folder")
    runs = [load_run(f) for f in run_dirs]
    notes: list[str] = []
    first = runs[0]
    for r in runs[1:]:
        if r.store_sha != first.store_sha:
            raise DataError(f"run on another store ({r.store}, manifest {r.store_sha[:12]}) than {first.folder} "
                            f"({first.store}, {first.store_sha[:12]})", file=str(r.folder / "run.json"),
                            field="store_manifest_sha256", expected="every run of a study on the same store")
        missing, extra = sorted(set(first.rows) - set(r.rows)), sorted(set(r.rows) - set(first.rows))
        if missing or extra:
            raise DataError(f"run attempted other scenarios than {first.folder}: {len(missing)} of its episodes "
                            f"missing ({', '.join(missing[:3])}{', ...' if len(missing) > 3 else ''}), {len(extra)} "
                            f"more ({', '.join(extra[:3])}{', ...' if len(extra) > 3 else ''})",
                            file=str(r.folder / "episodes"), field="episodes",
                            expected="the same scenarios for every run (the same split and max_episodes; "
                                     "resume an unfinished run)")
    store = str(Path(first.store).resolve())
    static: dict[str, StaticEval] = {}
    for path in eval_files:
        ev = load_eval(path)
        if ev.store != store:
            notes.append(f"static evaluation {path} is on another store ({ev.store}): not used")
            continue
        old = static.get(ev.model)
        if old is not None:
            keep, drop = (ev, old) if path.stat().st_mtime >= old.path.stat().st_mtime else (old, ev)
            notes.append(f"two static evaluations of {ev.model}: {keep.path} used (the newer), {drop.path} not")
            ev = keep
        static[ev.model] = ev
    for r in runs:
        if r.model is not None and r.model not in static:
            raise DataError(f"run of predictor {r.model!r} has no static evaluation on its store among the inputs",
                            file=str(r.folder), field="model",
                            expected=f"evaluate.py's metrics.json of model={r.model} on {first.store} (python "
                                     f"evaluate.py model={r.model} store={first.store}), given as an input")
    return StudyInputs(runs=runs, static=static, episodes=sorted(first.rows), notes=notes)
