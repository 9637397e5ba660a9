"""The log of one closed-loop episode, in the wm_bench schema: what the metrics and Rerun read.

Everything is recorded at the planner's period (``meta["frame_dt"]``, the dataset's frame spacing
by default): planner step k is at sim time ``meta["t0"] + k * frame_dt``. Tables (pandas, written
as Parquet) and their columns:

``frames`` (one row per agent alive in the world per step, the ego included):
    step int32, time float64, agent_id int64, object_type int8 (`ObjectType`), x, y, heading, vx, vy,
    length, width float64 (actual extents), is_ego bool, observed bool (in the ego's observed set at
    that step; False for the ego), obs_rank int16 (0 = nearest observed agent; -1 when not observed).
``predictions`` (one row per predicted point):
    step int32 (when it was made), agent_id int64, mode int8 (0 = most likely), prob float64,
    t int16 (0-based future index: point t is for step ``step + t + 1``), x, y float64.
``steps`` (one row per planner step):
    step int32, time float64, ego_x, ego_y, ego_heading, ego_speed float64, cmd_speed float64 (the
    planner's speed command; NaN for the logging policy), n_observed int32, n_predicted int32,
    predictor_calls int32, predictor_s float64 (wall seconds in the predictor), planner_s float64
    (wall seconds of the whole planning step, prediction included), ref_x, ref_y (list<float64>: the
    ego's reference path at that step), plus planner-specific columns (their names start ``plan_``).

``meta`` (JSON): episode_id, scenario_id, map_id, split, planner, model, seed, frame_dt, sim_dt, t0,
n_steps, end_reason (one of `END_REASONS`), failed (bool), error (text or null), init
("sim_state" | "tracks"), wall_s, ego_id, plus what the runner adds (task_s: the episode's whole
cost to its worker, loading and scoring included).

An episode is a folder ``<root>/<episode_id>/`` with frames/predictions/steps .parquet and
meta.json; it is written into a temporary sibling and renamed, so a folder that exists is complete
(`resume` relies on that).
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from wm_bench.errors import SchemaError

END_REASONS = ("time_limit", "collision", "route_end", "predictor_error", "predictor_nan", "predictor_timeout")
FRAME_COLUMNS = {"step": "int32", "time": "float64", "agent_id": "int64", "object_type": "int8", "x": "float64",
                 "y": "float64", "heading": "float64", "vx": "float64", "vy": "float64", "length": "float64",
                 "width": "float64", "is_ego": "bool", "observed": "bool", "obs_rank": "int16"}
PREDICTION_COLUMNS = {"step": "int32", "agent_id": "int64", "mode": "int8", "prob": "float64", "t": "int16",
                      "x": "float64", "y": "float64"}
STEP_COLUMNS = {"step": "int32", "time": "float64", "ego_x": "float64", "ego_y": "float64",
                "ego_heading": "float64", "ego_speed": "float64", "cmd_speed": "float64", "n_observed": "int32",
                "n_predicted": "int32", "predictor_calls": "int32", "predictor_s": "float64", "planner_s": "float64"}
TABLES = {"frames": FRAME_COLUMNS, "predictions": PREDICTION_COLUMNS, "steps": STEP_COLUMNS}


@dataclass(frozen=True, eq=False)
class EpisodeLog:
    """One episode (see the module docstring for the columns)."""

    meta: dict[str, Any]
    frames: pd.DataFrame
    predictions: pd.DataFrame
    steps: pd.DataFrame

    @property
    def episode_id(self) -> str:
        return str(self.meta["episode_id"])

    @property
    def ego_id(self) -> int:
        return int(self.meta["ego_id"])

    def validate(self, where: str = "EpisodeLog") -> None:
        for name, columns in TABLES.items():
            df = getattr(self, name)
            for col, dtype in columns.items():
                if col not in df.columns:
                    raise SchemaError(f"column {col!r} missing", file=f"{where}/{name}", field=col,
                                      expected=f"{dtype} column")
                if str(df[col].dtype) != dtype:
                    raise SchemaError(f"dtype {df[col].dtype}", file=f"{where}/{name}", field=col, expected=dtype)
        if self.meta.get("end_reason") not in END_REASONS:
            raise SchemaError(f"end_reason {self.meta.get('end_reason')!r}", file=f"{where}/meta.json",
                              field="end_reason", expected=f"one of {END_REASONS}")

    def write(self, root: str | Path) -> Path:
        """Write into ``root/<episode_id>`` atomically (replacing an older copy); returns the folder."""
        self.validate()
        root = Path(root)
        root.mkdir(parents=True, exist_ok=True)
        final = root / self.episode_id
        tmp = root / f".{self.episode_id}.tmp-{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        for name in TABLES:
            getattr(self, name).to_parquet(tmp / f"{name}.parquet", index=False)
        (tmp / "meta.json").write_text(json.dumps(self.meta, indent=1, sort_keys=True))
        if final.exists():
            old = root / f".{self.episode_id}.old-{os.getpid()}"
            final.rename(old)
            tmp.rename(final)
            shutil.rmtree(old, ignore_errors=True)
        else:
            tmp.rename(final)
        return final

    @classmethod
    def read(cls, folder: str | Path) -> EpisodeLog:
        folder = Path(folder)
        try:
            meta = json.loads((folder / "meta.json").read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise SchemaError(f"cannot read: {exc}", file=str(folder / "meta.json"), field="meta",
                              expected="the JSON written by EpisodeLog.write")
        tables = {name: pd.read_parquet(folder / f"{name}.parquet") for name in TABLES}
        log = cls(meta=meta, **tables)
        log.validate(str(folder))
        return log


def empty_table(name: str) -> pd.DataFrame:
    """A table with the right columns and no rows."""
    return pd.DataFrame({c: pd.Series([], dtype=d) for c, d in TABLES[name].items()})


def typed(name: str, columns: dict[str, Any]) -> pd.DataFrame:
    """A table from column arrays, cast to the schema's dtypes (extra columns kept as given)."""
    df = pd.DataFrame(columns)
    for col, dtype in TABLES[name].items():
        if col in df.columns:
            df[col] = df[col].astype(dtype)
    return df


def list_episodes(root: str | Path) -> list[Path]:
    """Finished episode folders under root (temporary ones are skipped), by name."""
    root = Path(root)
    if not root.is_dir():
        return []
    return sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith(".")
                  and (p / "meta.json").is_file())


@dataclass(frozen=True, eq=False)
class DenseTracks:
    """`frames` as dense arrays. N = agents ever alive (sorted ids), T = planner steps.

    Attributes:
        agent_id: [N] int64; object_type: [N] int8; ego: row of the ego.
        x, y, heading, vx, vy, length, width: [N, T] float64 (NaN where absent).
        present: [N, T] bool; observed: [N, T] bool; obs_rank: [N, T] int16 (-1 when not observed).
    """

    agent_id: np.ndarray
    object_type: np.ndarray
    ego: int
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    length: np.ndarray
    width: np.ndarray
    present: np.ndarray
    observed: np.ndarray
    obs_rank: np.ndarray

    def row_of(self, agent_id: np.ndarray) -> np.ndarray:
        """[M] int64 rows of the given ids (-1 for an id not in the episode)."""
        agent_id = np.asarray(agent_id, np.int64)
        r = np.searchsorted(self.agent_id, agent_id)
        r = np.minimum(r, max(self.agent_id.size - 1, 0))
        ok = self.agent_id.size > 0
        return np.where(ok & (self.agent_id[r] == agent_id), r, -1) if ok else np.full(agent_id.shape, -1)


def dense_tracks(frames: pd.DataFrame, n_steps: int | None = None) -> DenseTracks:
    """Pivot a `frames` table into `DenseTracks` (T = n_steps, default max step + 1)."""
    ids, row = np.unique(frames["agent_id"].to_numpy(np.int64), return_inverse=True)
    step = frames["step"].to_numpy(np.int64)
    T = int(n_steps if n_steps is not None else (step.max() + 1 if step.size else 0))
    N = ids.size
    out: dict[str, np.ndarray] = {}
    for name in ("x", "y", "heading", "vx", "vy", "length", "width"):
        a = np.full((N, T), np.nan)
        a[row, step] = frames[name].to_numpy(np.float64)
        out[name] = a
    present = np.zeros((N, T), bool)
    present[row, step] = True
    observed = np.zeros((N, T), bool)
    observed[row, step] = frames["observed"].to_numpy(bool)
    rank = np.full((N, T), -1, np.int16)
    rank[row, step] = frames["obs_rank"].to_numpy(np.int16)
    otype = np.zeros(N, np.int8)
    otype[row] = frames["object_type"].to_numpy(np.int8)
    ego_rows = np.unique(row[frames["is_ego"].to_numpy(bool)])
    return DenseTracks(agent_id=ids, object_type=otype, ego=int(ego_rows[0]) if ego_rows.size else -1,
                       present=present, observed=observed, obs_rank=rank, **out)
