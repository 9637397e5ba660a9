"""INTERACTION-format track files (``vehicle_tracks_*.csv``, ``pedestrian_tracks_*.csv``) as a
`Scenario`, and with their Lanelet2 map into a store.

Columns: ``track_id, frame_id, timestamp_ms, agent_type, x, y, vx, vy[, psi_rad, length, width]``
(10 Hz; metres, m/s, rad, in the map frame: INTERACTION maps are projected about lat/lon (0, 0)).
Pedestrian files lack the last three; those are NaN. Choices:

* One scenario per recording: frames are ``frame_id`` minus the smallest one; ``timestamp_ms`` must
  be 100 ms a frame from there (else a ValidationError naming the row).
* Track ids: ``v<id>`` for vehicle files and ``p<id>`` for pedestrian files (the two number
  their tracks independently).
* Types: car -> VEHICLE, truck -> TRUCK, bicycle -> CYCLIST, motorcycle -> MOTORCYCLIST,
  pedestrian and pedestrian/bicycle (what the pedestrian files hold) -> PEDESTRIAN.
* The recordings are from a drone: nobody is the ego. The ego (EGO) is `ego_track`, or by default
  the vehicle present at the last observed frame with the most frames (ties: first id); the focal
  agent (FOCAL) the other vehicle valid over the whole window nearest the ego at that frame;
  others SCORED when valid at every frame, else UNSCORED. observed = valid (the drone saw all).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv

from wm_bench.data.scenario import Scenario
from wm_bench.data.types import Category, ObjectType
from wm_bench.errors import SchemaError, ValidationError

FRAME_MS = 100
FRAME_DT = FRAME_MS / 1000.0
AGENT_TYPES = {"car": ObjectType.VEHICLE, "truck": ObjectType.TRUCK, "bicycle": ObjectType.CYCLIST,
               "motorcycle": ObjectType.MOTORCYCLIST, "pedestrian": ObjectType.PEDESTRIAN,
               "pedestrian/bicycle": ObjectType.PEDESTRIAN}
REQUIRED = ("track_id", "frame_id", "timestamp_ms", "agent_type", "x", "y", "vx", "vy")
OPTIONAL = ("psi_rad", "length", "width")


def _read(path: Path) -> pa.Table:
    try:
        table = pacsv.read_csv(path, convert_options=pacsv.ConvertOptions(
            column_types={"track_id": pa.string(), "agent_type": pa.string()}))
    except (pa.ArrowInvalid, OSError) as exc:
        raise ValidationError(f"not a readable CSV ({exc})", file=path, expected="an INTERACTION track file") from None
    missing = [c for c in REQUIRED if c not in table.column_names]
    if missing:
        raise SchemaError(f"missing columns {missing}", file=path, field=missing[0],
                          expected=f"columns {list(REQUIRED + OPTIONAL)}")
    return table


def _column(table: pa.Table, name: str, path: Path) -> np.ndarray:
    if name not in table.column_names:
        return np.full(table.num_rows, np.nan)
    v = table.column(name).to_numpy(zero_copy_only=False).astype(np.float64)
    bad = np.flatnonzero(~np.isfinite(v)) if name in REQUIRED else np.zeros(0, np.int64)
    if bad.size:
        raise ValidationError(f"non-finite value {v[bad[0]]}", file=path, field=name, row=int(bad[0]),
                              expected="a finite number")
    return v


def read_interaction_tracks(paths: Sequence[str | Path], map_id: str, obs_len: int = 10,
                            ego_track: str | None = None, split: str = "val",
                            scenario_id: str | None = None) -> Scenario:
    """One recording (its vehicle and pedestrian files) as a `Scenario` at 10 Hz (module doc)."""
    paths = [Path(p) for p in paths]
    if not paths:
        raise ValueError("no track files given")
    rows = []
    for path in paths:
        table = _read(path)
        prefix = "p" if path.name.startswith("pedestrian") else "v"
        kinds = table.column("agent_type").to_pylist()
        unknown = sorted({k for k in kinds if k not in AGENT_TYPES})
        if unknown:
            r = kinds.index(unknown[0])
            raise ValidationError(f"agent_type {unknown[0]!r}", file=path, field="agent_type", row=r,
                                  expected=f"one of {sorted(AGENT_TYPES)}")
        frame = _column(table, "frame_id", path).astype(np.int64)
        stamp = _column(table, "timestamp_ms", path).astype(np.int64)
        cols = {n: _column(table, n, path) for n in ("x", "y", "vx", "vy", *OPTIONAL)}
        tid = np.array([prefix + t for t in table.column("track_id").to_pylist()], dtype=object)
        rows.append((path, tid, np.array([AGENT_TYPES[k] for k in kinds], np.int8), frame, stamp, cols))
    f0 = min(int(r[3].min()) for r in rows)
    s0 = min(int(r[4][r[3] == r[3].min()].min()) for r in rows if int(r[3].min()) == f0)
    for path, _, _, frame, stamp, _ in rows:
        bad = np.flatnonzero(stamp - s0 != (frame - f0) * FRAME_MS)
        if bad.size:
            raise ValidationError(f"timestamp_ms {stamp[bad[0]]} at frame_id {frame[bad[0]]}", file=path,
                                  field="timestamp_ms", row=int(bad[0]),
                                  expected=f"{FRAME_MS} ms a frame from frame_id {f0} at {s0} ms")
    tid = np.concatenate([r[1] for r in rows])
    otype = np.concatenate([r[2] for r in rows])
    t = np.concatenate([r[3] for r in rows]) - f0
    cols = {n: np.concatenate([r[5][n] for r in rows]) for n in rows[0][5]}
    uniq, first, inverse = np.unique(tid, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")  # file order of first appearance
    rank = np.empty_like(order)
    rank[order] = np.arange(order.size)
    track = rank[inverse.reshape(-1)]
    A, T = uniq.size, int(t.max()) + 1
    if not 1 <= obs_len < T:
        raise ValueError(f"obs_len {obs_len}: the recording has {T} frames")
    flat = track * T + t
    if np.bincount(flat, minlength=A * T).max() > 1:
        raise ValidationError("two rows for one track and frame", file=paths[0], field="frame_id",
                              expected="one row per (track_id, frame_id)")

    def dense(v: np.ndarray) -> np.ndarray:
        out = np.full(A * T, np.nan)
        out[flat] = v
        return out.reshape(A, T)

    valid = np.zeros(A * T, bool)
    valid[flat] = True
    valid = valid.reshape(A, T)
    track_ids = uniq[order].astype(object)
    object_type = otype[first[order]]
    category = _categories(track_ids, object_type, valid, dense(cols["x"]), dense(cols["y"]), obs_len, ego_track)
    stem = paths[0].name.removesuffix(".csv")
    sid = scenario_id or f"{map_id}-{stem}"
    return Scenario(
        scenario_id=sid, map_id=map_id, frame_dt=FRAME_DT, obs_len=obs_len,
        timestamps_ns=(s0 + np.arange(T, dtype=np.int64) * FRAME_MS) * 1_000_000,
        track_ids=track_ids, object_type=object_type, source_type=np.array(
            [("pedestrian" if o == ObjectType.PEDESTRIAN else "vehicle") for o in object_type], dtype=object),
        category=category, x=dense(cols["x"]), y=dense(cols["y"]), heading=dense(cols["psi_rad"]),
        vx=dense(cols["vx"]), vy=dense(cols["vy"]), length=dense(cols["length"]), width=dense(cols["width"]),
        valid=valid, observed=valid.copy(), routes=((),) * A, split=split, source="interaction",
        source_id=",".join(p.name for p in paths),
    )


def _categories(track_ids: np.ndarray, object_type: np.ndarray, valid: np.ndarray, x: np.ndarray, y: np.ndarray,
                obs_len: int, ego_track: str | None) -> np.ndarray:
    t0 = obs_len - 1
    cat = np.where(valid.all(axis=1), Category.SCORED, Category.UNSCORED).astype(np.int8)
    vehicle = object_type != ObjectType.PEDESTRIAN
    if ego_track is not None:
        hit = np.flatnonzero(track_ids == ego_track)
        if not hit.size:
            raise ValueError(f"ego_track {ego_track!r} is not a track (have {list(track_ids)})")
        ego = int(hit[0])
    else:
        cand = np.flatnonzero(vehicle & valid[:, t0])
        if not cand.size:
            raise ValueError(f"no vehicle is present at the last observed frame {t0}: none can be the ego")
        ego = int(cand[np.argmax(valid[cand].sum(axis=1))])  # argmax: first of the longest
    cat[ego] = Category.EGO
    others = np.flatnonzero(vehicle & valid.all(axis=1) & (np.arange(len(track_ids)) != ego))
    if others.size:
        d = np.hypot(x[others, t0] - x[ego, t0], y[others, t0] - y[ego, t0])
        cat[others[np.argmin(d)]] = Category.FOCAL
    return cat


def import_interaction(track_files: Sequence[str | Path], osm: str | Path, store: str | Path,
                       origin: tuple[float, float] = (0.0, 0.0), obs_len: int = 10, ego_track: str | None = None,
                       split: str = "val", shard: str | None = None) -> Scenario:
    """Read a recording and its Lanelet2 map (projected about `origin`, lat/lon) and write both to
    the store at `store` (the map under the OSM file's stem); returns the scenario."""
    from wm_bench.data.importers.lanelet2_map import read_lanelet2_map
    from wm_bench.data.store import StoreWriter

    graph = read_lanelet2_map(osm, origin)
    scenario = read_interaction_tracks(track_files, graph.map_id, obs_len, ego_track, split)
    writer = StoreWriter(store)
    writer.write_map(graph)
    writer.write_shard(shard or scenario.scenario_id.replace("/", "_"), [scenario])
    return scenario
