"""Schema v1: the columns of the scenario tables, and conversion between tables and records.

A shard holds three tables (four with simulator states):
- ``scenarios``: one row per scenario (identity, time base, split, provenance, sim-state header).
- ``tracks``: long format, one row per track per frame over the track's span (first to last
  valid frame; gaps inside it are rows with ``valid = false`` and null fields), sorted by
  (scenario, track_index, frame). Optional columns (`CROSSING_COLUMNS`, the scenario's
  `crossing`) are present in a shard exactly when its scenarios carry that annotation; stores
  written before they existed read as before.
- ``routes``: one row per track, the lane ids of its route.
- ``sim_states``: one row per simulator agent of each scenario that has a stored state.

Float fields are null exactly where the in-memory arrays hold NaN, so every value round-trips.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
import pyarrow as pa

from wm_bench.data.parquet_io import column_numpy, require_finite, require_range
from wm_bench.data.scenario import TRACK_FLOAT_FIELDS, Scenario, SimState
from wm_bench.data.types import Category, ObjectType
from wm_bench.errors import ValidationError

STR = pa.string()
SCENARIO_COLUMNS: dict[str, pa.DataType] = {
    "scenario_id": STR, "map_id": STR, "frame_dt": pa.float64(), "obs_len": pa.int32(),
    "num_frames": pa.int32(), "num_tracks": pa.int32(), "num_track_rows": pa.int64(),
    "timestamps_ns": pa.list_(pa.int64()), "split": STR, "source": STR, "seed": pa.int64(),
    "logging_policy": STR, "source_id": STR, "sim_frame": pa.int32(), "sim_time": pa.float64(),
    "sim_rng_state": STR, "sim_extra": STR,
}
TRACK_COLUMNS: dict[str, pa.DataType] = {
    "scenario_id": STR, "track_index": pa.int32(), "track_id": STR, "frame": pa.int32(),
    "timestamp_ns": pa.int64(), **{f: pa.float64() for f in TRACK_FLOAT_FIELDS},
    "valid": pa.bool_(), "observed": pa.bool_(), "object_type": pa.int8(), "source_type": STR,
    "category": pa.int8(),
}
ROUTE_COLUMNS: dict[str, pa.DataType] = {
    "scenario_id": STR, "track_index": pa.int32(), "route": pa.list_(STR),
}
SIM_STATE_COLUMNS: dict[str, pa.DataType] = {
    "scenario_id": STR, "agent_index": pa.int32(), "agent_id": pa.int64(), "object_type": pa.int8(),
    **{f: pa.float64() for f in SimState.FLOAT_FIELDS},
    "route": pa.list_(STR), "controller": pa.list_(pa.float64()),
}
TRACK_DICT_COLUMNS = ["scenario_id", "track_id", "source_type"]
# `Scenario.crossing`: optional track columns, null where a track is on no mid-block crossing.
CROSSING_COLUMNS: dict[str, pa.DataType] = {name: pa.float64() for name in
                                            ("cross_x0", "cross_y0", "cross_x1", "cross_y1")}


def _floats(values: np.ndarray) -> pa.Array:
    """float64 array with NaN stored as null."""
    return pa.array(values, type=pa.float64(), mask=np.isnan(values))


def _track_span(s: Scenario, a: int) -> tuple[int, int]:
    """Frames [f0, f1) written for track a: its valid span, or all frames if anything lies outside."""
    T = s.num_frames
    idx = np.flatnonzero(s.valid[a])
    if idx.size == 0:
        return 0, T
    f0, f1 = int(idx[0]), int(idx[-1]) + 1
    outside = np.ones(T, bool)
    outside[f0:f1] = False
    if any(np.isfinite(getattr(s, f)[a, outside]).any() for f in TRACK_FLOAT_FIELDS) or s.observed[a, outside].any():
        return 0, T
    return f0, f1


def scenarios_to_tables(scenarios: Sequence[Scenario], sim_states: Sequence[SimState] = ()) -> dict[str, pa.Table]:
    """Build the shard tables for a list of scenarios (and their optional simulator states)."""
    states = {st.scenario_id: st for st in sim_states}
    unknown = set(states) - {s.scenario_id for s in scenarios}
    if unknown:
        raise ValidationError(f"sim states for scenarios not in the shard: {sorted(unknown)[:3]}",
                              field="scenario_id", expected="a state per scenario of the shard at most")
    crossing = _shard_has_crossing(scenarios)
    rows_per: list[int] = []
    cols: dict[str, list] = {k: [] for k in ("scenario_id", "track_index", "track_id", "frame", "timestamp_ns",
                                             *TRACK_FLOAT_FIELDS, "valid", "observed", "object_type",
                                             "source_type", "category",
                                             *(CROSSING_COLUMNS if crossing else ()))}
    routes = {"scenario_id": [], "track_index": [], "route": []}
    for s in scenarios:
        spans = [_track_span(s, a) for a in range(s.num_tracks)]
        a_idx = np.concatenate([np.full(f1 - f0, a, np.int32) for a, (f0, f1) in enumerate(spans)] or [np.zeros(0, np.int32)])
        f_idx = np.concatenate([np.arange(f0, f1, dtype=np.int32) for f0, f1 in spans] or [np.zeros(0, np.int32)])
        n = a_idx.size
        rows_per.append(n)
        cols["scenario_id"].append(np.full(n, s.scenario_id, object))
        cols["track_index"].append(a_idx)
        cols["track_id"].append(s.track_ids[a_idx])
        cols["frame"].append(f_idx)
        cols["timestamp_ns"].append(s.timestamps_ns[f_idx])
        for f in TRACK_FLOAT_FIELDS:
            cols[f].append(getattr(s, f)[a_idx, f_idx])
        cols["valid"].append(s.valid[a_idx, f_idx])
        cols["observed"].append(s.observed[a_idx, f_idx])
        cols["object_type"].append(s.object_type[a_idx])
        cols["source_type"].append(s.source_type[a_idx])
        cols["category"].append(s.category[a_idx])
        if crossing:
            for j, name in enumerate(CROSSING_COLUMNS):
                cols[name].append(s.crossing[a_idx, f_idx, j])
        routes["scenario_id"].extend([s.scenario_id] * s.num_tracks)
        routes["track_index"].extend(range(s.num_tracks))
        routes["route"].extend([list(r) for r in s.routes])
    columns = {**TRACK_COLUMNS, **(CROSSING_COLUMNS if crossing else {})}
    if scenarios:
        cat = {k: np.concatenate(v) for k, v in cols.items()}
        tracks = pa.table({
            name: (_floats(cat[name]) if typ == pa.float64() else pa.array(cat[name], type=typ))
            for name, typ in columns.items()
        })
    else:  # an empty shard (an episode range that yielded no window) is still a shard
        tracks = pa.schema([pa.field(k, v) for k, v in columns.items()]).empty_table()
    st = [states.get(s.scenario_id) for s in scenarios]
    scen = pa.table({
        "scenario_id": pa.array([s.scenario_id for s in scenarios], STR),
        "map_id": pa.array([s.map_id for s in scenarios], STR),
        "frame_dt": pa.array([s.frame_dt for s in scenarios], pa.float64()),
        "obs_len": pa.array([s.obs_len for s in scenarios], pa.int32()),
        "num_frames": pa.array([s.num_frames for s in scenarios], pa.int32()),
        "num_tracks": pa.array([s.num_tracks for s in scenarios], pa.int32()),
        "num_track_rows": pa.array(rows_per, pa.int64()),
        "timestamps_ns": pa.array([s.timestamps_ns for s in scenarios], pa.list_(pa.int64())),
        "split": pa.array([s.split for s in scenarios], STR),
        "source": pa.array([s.source for s in scenarios], STR),
        "seed": pa.array([s.seed for s in scenarios], pa.int64()),
        "logging_policy": pa.array([s.logging_policy for s in scenarios], STR),
        "source_id": pa.array([s.source_id for s in scenarios], STR),
        "sim_frame": pa.array([None if x is None else x.frame for x in st], pa.int32()),
        "sim_time": pa.array([None if x is None else x.sim_time for x in st], pa.float64()),
        "sim_rng_state": pa.array([None if x is None else x.rng_state for x in st], STR),
        "sim_extra": pa.array([None if x is None else x.extra for x in st], STR),
    })
    tables = {"scenarios": scen, "tracks": tracks, "routes": pa.table(routes, schema=pa.schema(
        [pa.field(k, v) for k, v in ROUTE_COLUMNS.items()]))}
    if sim_states:
        tables["sim_states"] = _sim_states_table([x for x in st if x is not None])
    return tables


def _shard_has_crossing(scenarios: Sequence[Scenario]) -> bool:
    """Whether the shard's scenarios carry `crossing`; all of them or none must."""
    has = [s.crossing is not None for s in scenarios]
    if any(has) and not all(has):
        odd = scenarios[has.index(not has[0])]
        raise ValidationError("some scenarios of the shard have a crossing annotation and some do not",
                              file=f"scenario {odd.scenario_id!r}", field="crossing",
                              expected="all scenarios of a shard annotated, or none")
    return bool(has) and has[0]


def _sim_states_table(states: Sequence[SimState]) -> pa.Table:
    data: dict[str, pa.Array] = {}
    data["scenario_id"] = pa.array([s.scenario_id for s in states for _ in range(s.agent_id.size)], STR)
    data["agent_index"] = pa.array(np.concatenate([np.arange(s.agent_id.size, dtype=np.int32) for s in states]))
    data["agent_id"] = pa.array(np.concatenate([s.agent_id for s in states]), pa.int64())
    data["object_type"] = pa.array(np.concatenate([s.object_type for s in states]), pa.int8())
    for f in SimState.FLOAT_FIELDS:
        data[f] = _floats(np.concatenate([getattr(s, f) for s in states]))
    data["route"] = pa.array([list(r) for s in states for r in s.routes], pa.list_(STR))
    data["controller"] = pa.array([row for s in states for row in s.controller.tolist()], pa.list_(pa.float64()))
    return pa.table(data)


class ShardArrays:
    """Decoded numpy columns of one shard, validated once, sliced per scenario."""

    def __init__(self, path_of: dict[str, Path], scen: pa.Table, tracks: pa.Table, routes: pa.Table) -> None:
        self.path_of = path_of
        self.ids: list[str] = scen.column("scenario_id").to_pylist()
        self.scen = {name: scen.column(name).to_pylist() for name in SCENARIO_COLUMNS}
        self.row_offsets = np.concatenate([[0], np.cumsum(np.asarray(self.scen["num_track_rows"], np.int64))])
        self.cols = {name: column_numpy(tracks, name) for name in
                     ("track_index", "frame", "timestamp_ns", *TRACK_FLOAT_FIELDS, "valid", "observed",
                      "object_type", "category")}
        self.crossing = all(name in tracks.column_names for name in CROSSING_COLUMNS)
        if self.crossing:
            self.cols.update({name: column_numpy(tracks, name) for name in CROSSING_COLUMNS})
        self.track_id = _dict_decode(tracks, "track_id")
        self.source_type = _dict_decode(tracks, "source_type")
        self.routes = routes.column("route").to_pylist()
        self.route_offsets = np.concatenate([[0], np.cumsum(np.asarray(self.scen["num_tracks"], np.int64))])
        self.index = {sid: i for i, sid in enumerate(self.ids)}
        self._validate(tracks, routes)

    def _validate(self, tracks: pa.Table, routes: pa.Table) -> None:
        tpath, spath = self.path_of["tracks"], self.path_of["scenarios"]
        n = len(self.ids)
        if self.row_offsets[-1] != tracks.num_rows:
            raise ValidationError(f"{tracks.num_rows} rows but the scenarios table counts {self.row_offsets[-1]}",
                                  file=tpath, field="num_track_rows", expected="matching row counts")
        if routes.num_rows != self.route_offsets[-1]:
            raise ValidationError(f"{routes.num_rows} rows", file=self.path_of["routes"], field="track_index",
                                  expected=f"{self.route_offsets[-1]} rows, one per track")
        scen_pos = np.repeat(np.arange(n), np.diff(self.row_offsets))
        sid = tracks.column("scenario_id").combine_chunks()
        if pa.types.is_dictionary(sid.type):
            lut = {v: i for i, v in enumerate(self.ids)}
            dict_pos = np.array([lut.get(v, -1) for v in sid.dictionary.to_pylist()], np.int64)
            pos = dict_pos[sid.indices.to_numpy(zero_copy_only=False)] if len(sid) else np.zeros(0, np.int64)
        else:
            pos = np.array([self.index.get(v, -1) for v in sid.to_pylist()], np.int64)
        bad = pos != scen_pos
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise ValidationError("row belongs to another scenario than its position says", file=tpath,
                                  field="scenario_id", row=row, expected=f"{self.ids[scen_pos[row]]!r}")
        frames = np.repeat(np.asarray(self.scen["num_frames"], np.int64), np.diff(self.row_offsets))
        tracks_n = np.repeat(np.asarray(self.scen["num_tracks"], np.int64), np.diff(self.row_offsets))
        c = self.cols
        require_range(c["frame"], 0, frames, tpath, "frame")
        require_range(c["track_index"], 0, tracks_n, tpath, "track_index")
        valid = c["valid"]
        require_finite(c["x"], tpath, "x", valid)
        require_finite(c["y"], tpath, "y", valid)
        bad = c["observed"] & ~valid
        if bad.any():
            raise ValidationError("observed but not valid", file=tpath, field="observed",
                                  row=int(np.flatnonzero(bad)[0]), expected="observed implies valid")
        require_range(c["object_type"], 0, len(ObjectType), tpath, "object_type")
        require_range(c["category"], 0, len(Category), tpath, "category")
        key = c["track_index"].astype(np.int64) * (int(frames.max(initial=1)) + 1) + c["frame"]
        step = np.diff(key)
        bad = (step <= 0) & (np.diff(scen_pos) == 0)
        if bad.any():
            raise ValidationError("rows not sorted by (track_index, frame) or duplicated", file=tpath,
                                  field="frame", row=int(np.flatnonzero(bad)[0]) + 1,
                                  expected="strictly increasing (track_index, frame) within a scenario")
        for i in range(n):
            require_finite(np.asarray([self.scen["frame_dt"][i]], float), spath, "frame_dt")

    def scenario(self, i: int) -> Scenario:
        r0, r1 = self.row_offsets[i], self.row_offsets[i + 1]
        sc = {k: v[i] for k, v in self.scen.items()}
        A, T = sc["num_tracks"], sc["num_frames"]
        ti, fr = self.cols["track_index"][r0:r1], self.cols["frame"][r0:r1]
        dense = {}
        for f in TRACK_FLOAT_FIELDS:
            arr = np.full((A, T), np.nan)
            arr[ti, fr] = self.cols[f][r0:r1]
            dense[f] = arr
        for f in ("valid", "observed"):
            arr = np.zeros((A, T), bool)
            arr[ti, fr] = self.cols[f][r0:r1]
            dense[f] = arr
        crossing = None
        if self.crossing:
            crossing = np.full((A, T, 4), np.nan)
            for j, name in enumerate(CROSSING_COLUMNS):
                crossing[ti, fr, j] = self.cols[name][r0:r1]
        first = np.full(A, -1, np.int64)
        first[ti[::-1]] = np.arange(r1 - r0)[::-1] + r0  # first row of each track
        if (first < 0).any():
            raise ValidationError(f"track {int(np.flatnonzero(first < 0)[0])} has no rows",
                                  file=self.path_of["tracks"], field="track_index",
                                  expected=f"rows for every track 0..{A - 1} of {sc['scenario_id']!r}")
        q0, q1 = self.route_offsets[i], self.route_offsets[i + 1]
        return Scenario(
            scenario_id=sc["scenario_id"], map_id=sc["map_id"], frame_dt=sc["frame_dt"], obs_len=sc["obs_len"],
            timestamps_ns=np.asarray(sc["timestamps_ns"], np.int64),
            track_ids=self.track_id[first], object_type=self.cols["object_type"][first].astype(np.int8),
            source_type=self.source_type[first], category=self.cols["category"][first].astype(np.int8),
            routes=tuple(tuple(r) for r in self.routes[q0:q1]), split=sc["split"], source=sc["source"],
            seed=sc["seed"], logging_policy=sc["logging_policy"], source_id=sc["source_id"], crossing=crossing,
            **dense,
        )


def _dict_decode(table: pa.Table, name: str) -> np.ndarray:
    """A string column as an object array, decoding each distinct string once."""
    col = table.column(name).combine_chunks()
    if pa.types.is_dictionary(col.type):
        values = np.array(col.dictionary.to_pylist() + [None], dtype=object)
        idx = col.indices.fill_null(len(values) - 1).to_numpy(zero_copy_only=False)
        return values[idx]
    return np.array(col.to_pylist(), dtype=object)


def sim_states_from_table(table: pa.Table, scen_rows: dict[str, dict]) -> dict[str, SimState]:
    """Rebuild `SimState`s from a ``sim_states`` table and the scenario-level header fields."""
    sids = np.array(table.column("scenario_id").to_pylist(), dtype=object)
    out = {}
    cols = {f: column_numpy(table, f) for f in ("agent_id", "object_type", *SimState.FLOAT_FIELDS)}
    route = table.column("route").to_pylist()
    ctrl = table.column("controller").to_pylist()
    for sid in dict.fromkeys(sids.tolist()):
        rows = np.flatnonzero(sids == sid)
        head = scen_rows[sid]
        width = len(ctrl[rows[0]]) if rows.size else 0
        out[sid] = SimState(
            scenario_id=sid, frame=head["sim_frame"], sim_time=head["sim_time"],
            agent_id=cols["agent_id"][rows].astype(np.int64), object_type=cols["object_type"][rows].astype(np.int8),
            **{f: cols[f][rows].astype(np.float64) for f in SimState.FLOAT_FIELDS},
            routes=tuple(tuple(route[r]) for r in rows),
            controller=np.asarray([ctrl[r] for r in rows], np.float64).reshape(rows.size, width),
            rng_state=head["sim_rng_state"], extra=head["sim_extra"],
        )
    return out
