"""The Parquet scenario store: sharded tables, a checksummed manifest, maps beside the data.

Layout of a store folder::

    manifest.json                       format, schema version, shards and maps with checksums
    shards/<name>/scenarios.parquet     one row per scenario
    shards/<name>/tracks.parquet        long format, one row per track per frame
    shards/<name>/routes.parquet        one row per track
    shards/<name>/sim_states.parquet    (generated data only) one row per simulator agent
    maps/<map_id>/<table>.parquet       lane graph tables (lanes, areas, walk lines)
    index/<kind>-<key>.npz              saved indexes (scenario ids, dataset samples), not in the
                                        manifest; keyed by the shards' checksums (`sample_index`)

A shard is written completely (every file atomically, verified against its hash) before the
manifest names it, and the manifest itself is replaced atomically under a lock, so a store is
never seen half-written and several processes may add shards to one store at once. Files that the
manifest does not list (left by a killed writer) are ignored and overwritten by a retry.
"""

from __future__ import annotations

import fcntl
import json
from collections import OrderedDict
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from wm_bench.data.maps.lane_graph import LaneGraph
from wm_bench.data.parquet_io import (SCHEMA_VERSION, FileInfo, read_table_checked, sha256_file,
                                      write_bytes_atomic, write_table_atomic)
from wm_bench.data.sample_index import index_key, index_path, load_index, save_index
from wm_bench.data.scenario import Scenario, SimState
from wm_bench.data.schema import (CROSSING_COLUMNS, ROUTE_COLUMNS, SCENARIO_COLUMNS, SIM_STATE_COLUMNS,
                                  TRACK_COLUMNS, TRACK_DICT_COLUMNS, ShardArrays, scenarios_to_tables, sim_states_from_table)
from wm_bench.errors import ChecksumError, DataError, SchemaError, ValidationError

MANIFEST = "manifest.json"
FORMAT = "wm_bench.store"
SHARD_TABLES = {"scenarios": SCENARIO_COLUMNS, "tracks": TRACK_COLUMNS, "routes": ROUTE_COLUMNS,
                "sim_states": SIM_STATE_COLUMNS}


def _empty_manifest() -> dict:
    return {"format": FORMAT, "schema_version": SCHEMA_VERSION, "shards": {}, "maps": {}}


def read_manifest(root: Path) -> dict:
    """Read and check a store's manifest; raise `DataError`/`SchemaError` naming what is wrong."""
    path = root / MANIFEST
    try:
        man = json.loads(path.read_text())
    except FileNotFoundError:
        raise DataError("no manifest: not a wm_bench store", file=path, expected="a store folder") from None
    except json.JSONDecodeError as exc:
        raise DataError(f"manifest is not valid JSON ({exc})", file=path) from None
    if man.get("format") != FORMAT:
        raise SchemaError(f"format {man.get('format')!r}", file=path, field="format", expected=FORMAT)
    if man.get("schema_version") != SCHEMA_VERSION:
        raise SchemaError(f"schema version {man.get('schema_version')!r}", file=path, field="schema_version",
                          expected=str(SCHEMA_VERSION))
    return man


class StoreWriter:
    """Adds shards and maps to a store (creating it if needed)."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        self.root.mkdir(parents=True, exist_ok=True)
        if not (self.root / MANIFEST).exists():
            with self._locked():
                if not (self.root / MANIFEST).exists():
                    self._write_manifest(_empty_manifest())

    @contextmanager
    def _locked(self) -> Iterator[None]:
        with open(self.root / ".manifest.lock", "a") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(lock, fcntl.LOCK_UN)

    def _write_manifest(self, man: dict) -> None:
        write_bytes_atomic(self.root / MANIFEST, (json.dumps(man, indent=1, sort_keys=True) + "\n").encode())

    def _update(self, section: str, name: str, entry: dict) -> None:
        with self._locked():
            man = read_manifest(self.root)
            man[section][name] = entry
            self._write_manifest(man)

    def has_shard(self, name: str) -> bool:
        return name in read_manifest(self.root)["shards"]

    def write_shard(self, name: str, scenarios: Sequence[Scenario], sim_states: Sequence[SimState] = ()) -> dict:
        """Write one shard and register it; returns its manifest entry.

        The tables are validated in memory with the reader's checks before anything is written, so
        bad input raises and leaves the store as it was.
        """
        if not name or "/" in name or name.startswith("."):
            raise ValidationError(f"shard name {name!r}", field="name", expected="a plain file name")
        tables = scenarios_to_tables(scenarios, sim_states)
        folder = self.root / "shards" / name
        # Reader's checks on the in-memory tables (cheap next to the write).
        ShardArrays({k: folder / f"{k}.parquet" for k in tables}, tables["scenarios"], tables["tracks"],
                    tables["routes"])
        files = {k: write_table_atomic(t, folder / f"{k}.parquet", self.root, k).to_json() for k, t in tables.items()}
        splits: dict[str, int] = {}
        for s in scenarios:
            splits[s.split] = splits.get(s.split, 0) + 1
        entry = {"files": files, "num_scenarios": len(scenarios), "splits": splits}
        self._update("shards", name, entry)
        return entry

    def drop_shard(self, name: str) -> None:
        """Unlist a shard (its files stay until a shard of that name is written again); for a
        generation that grows and must rewrite its last, partial shard."""
        with self._locked():
            man = read_manifest(self.root)
            if man["shards"].pop(name, None) is not None:
                self._write_manifest(man)

    def write_map(self, graph: LaneGraph) -> dict:
        """Write a lane graph's tables under maps/<map_id>/ and register them."""
        from wm_bench.data.maps.tables import lane_graph_to_tables

        graph.validate()
        folder = self.root / "maps" / graph.map_id
        files = {k: write_table_atomic(t, folder / f"{k}.parquet", self.root, f"map.{k}").to_json()
                 for k, t in lane_graph_to_tables(graph).items()}
        entry = {"files": files, "num_lanes": graph.num_lanes, "source": graph.source}
        self._update("maps", graph.map_id, entry)
        return entry


class ScenarioStore:
    """Reads a store: lists splits and scenarios, loads scenarios, sim states and maps.

    Shards are decoded to numpy columns once and kept in an LRU cache, so loading many scenarios
    of one shard costs one Parquet read; per-scenario work is array slicing only. A generated
    shard (20-50 episodes, a few MB decoded) is small, and a shuffled epoch visits shards in
    random order: with too few cached shards nearly every load decodes a whole shard (the demo
    store's 34 shards behind a 4-shard cache made training 20x slower), so the default keeps 64.
    """

    def __init__(self, root: str | Path, cache_shards: int = 64) -> None:
        self.root = Path(root)
        self.manifest = read_manifest(self.root)
        self._cache: OrderedDict[str, ShardArrays] = OrderedDict()
        self._cache_size = cache_shards
        self._maps: dict[str, LaneGraph] = {}
        self._index: dict[str, tuple[str, int]] = {}
        self._split_of: dict[str, str] = {}
        ids = self._id_table()
        shard_names = ids["shards"].tolist()
        for sid, code, row, split in zip(ids["ids"].tolist(), ids["shard"].tolist(), ids["row"].tolist(),
                                         ids["split"].tolist()):
            if sid in self._index:
                raise ValidationError(f"scenario id {sid!r} also in shard {self._index[sid][0]!r}",
                                      file=self._path(shard_names[code], "scenarios"), field="scenario_id", row=row,
                                      expected="ids unique across the store")
            self._index[sid] = (shard_names[code], row)
            self._split_of[sid] = split

    def _id_table(self) -> dict[str, np.ndarray]:
        """Every scenario's id, shard, row and split: read from each shard's scenarios table, once per
        set of shards (kept beside the manifest like the datasets' sample index)."""
        path = index_path(self.root, "ids", index_key(self.manifest, "ids", {}))
        saved = load_index(path)
        if saved is not None:
            return saved
        shards = sorted(self.manifest["shards"])
        ids, code, row, split = [], [], [], []
        for k, shard in enumerate(shards):
            table = self._read(shard, "scenarios", columns={"scenario_id": pa.string(), "split": pa.string()})
            got = table.column("scenario_id").to_pylist()
            ids += got
            split += table.column("split").to_pylist()
            code += [k] * len(got)
            row += range(len(got))
        arrays = {"ids": np.asarray(ids, dtype=str), "shards": np.asarray(shards, dtype=str),
                  "shard": np.asarray(code, np.int32), "row": np.asarray(row, np.int32),
                  "split": np.asarray(split, dtype=str)}
        if len(set(ids)) == len(ids):  # a store with duplicate ids raises below, and keeps no index
            save_index(path, arrays)
        return arrays

    def __len__(self) -> int:
        return len(self._index)

    def _path(self, shard: str, table: str) -> Path:
        return self.root / self.manifest["shards"][shard]["files"][table]["path"]

    def _read(self, shard: str, table: str, columns: dict | None = None) -> pa.Table:
        cols = columns or SHARD_TABLES[table]
        dict_cols = [c for c in TRACK_DICT_COLUMNS if c in cols] if table == "tracks" else None
        optional = CROSSING_COLUMNS if table == "tracks" and columns is None else None
        return read_table_checked(self._path(shard, table), table, cols, read_dictionary=dict_cols,
                                  optional=optional)

    def _shard(self, shard: str) -> ShardArrays:
        if shard in self._cache:
            self._cache.move_to_end(shard)
            return self._cache[shard]
        arrays = ShardArrays({t: self._path(shard, t) for t in ("scenarios", "tracks", "routes")},
                             self._read(shard, "scenarios"), self._read(shard, "tracks"), self._read(shard, "routes"))
        self._cache[shard] = arrays
        while len(self._cache) > self._cache_size:
            self._cache.popitem(last=False)
        return arrays

    def shard_names(self) -> list[str]:
        return sorted(self.manifest["shards"])

    def splits(self) -> list[str]:
        return sorted(set(self._split_of.values()))

    def scenario_ids(self, split: str | None = None) -> list[str]:
        """Ids in store order (shard name, then row), optionally of one split."""
        return [sid for sid in self._index if split is None or self._split_of[sid] == split]

    def split_of(self, scenario_id: str) -> str:
        return self._split_of[scenario_id]

    def shard_of(self, scenario_id: str) -> str:
        """The shard a scenario is stored in (what a shard-aware sampler groups by)."""
        return self._index[scenario_id][0]

    def load(self, scenario_id: str) -> Scenario:
        try:
            shard, row = self._index[scenario_id]
        except KeyError:
            raise DataError(f"no scenario {scenario_id!r}", file=self.root / MANIFEST, field="scenario_id",
                            expected="an id listed by scenario_ids()") from None
        return self._shard(shard).scenario(row)

    def load_many(self, scenario_ids: Sequence[str]) -> list[Scenario]:
        return [self.load(sid) for sid in scenario_ids]

    def iter_scenarios(self, split: str | None = None) -> Iterator[Scenario]:
        for sid in self.scenario_ids(split):
            yield self.load(sid)

    def sim_state(self, scenario_id: str) -> SimState | None:
        """The stored simulator state of a scenario, or None when it has none (imported data)."""
        shard, _ = self._index[scenario_id]
        if "sim_states" not in self.manifest["shards"][shard]["files"]:
            return None
        scen = self._read(shard, "scenarios")
        heads = {r["scenario_id"]: r for r in scen.to_pylist()}
        if heads[scenario_id]["sim_rng_state"] is None:
            return None
        table = self._read(shard, "sim_states")
        mask = pc.equal(table.column("scenario_id"), scenario_id)
        return sim_states_from_table(table.filter(mask), heads)[scenario_id]

    def map_ids(self) -> list[str]:
        return sorted(self.manifest["maps"])

    def map(self, map_id: str) -> LaneGraph:
        if map_id not in self._maps:
            from wm_bench.data.maps.tables import lane_graph_from_tables

            entry = self.manifest["maps"].get(map_id)
            if entry is None:
                raise DataError(f"no map {map_id!r} (store has {self.map_ids()})", file=self.root / MANIFEST,
                                field="map_id", expected="a map written with StoreWriter.write_map")
            tables, paths = {}, {}
            for name, info in entry["files"].items():
                paths[name] = path = self.root / info["path"]
                try:
                    tables[name] = pq.read_table(path)
                except (pa.ArrowException, OSError) as exc:
                    raise DataError(f"not a readable Parquet file ({exc})", file=path,
                                    expected="a complete Parquet file") from None
            self._maps[map_id] = lane_graph_from_tables(tables, file={k: str(v) for k, v in paths.items()})
        return self._maps[map_id]

    def verify(self) -> list[str]:
        """Check every file against the manifest (existence, size, sha256, row count) and decode
        every shard with the reader's checks. Returns the problems found (empty when sound)."""
        problems = []
        for section in ("shards", "maps"):
            for name, entry in sorted(self.manifest[section].items()):
                for table, info in entry["files"].items():
                    fi = FileInfo(**info)
                    path = self.root / fi.path
                    if not path.exists():
                        problems.append(f"{path}: missing")
                        continue
                    if path.stat().st_size != fi.bytes or sha256_file(path) != fi.sha256:
                        problems.append(str(ChecksumError("checksum mismatch", file=path,
                                                          expected=f"sha256 {fi.sha256}, {fi.bytes} bytes")))
                        continue
                    try:
                        rows = pq.ParquetFile(path).metadata.num_rows
                    except Exception as exc:  # noqa: BLE001 - any read failure is a problem to report
                        problems.append(f"{path}: unreadable ({exc})")
                        continue
                    if rows != fi.rows:
                        problems.append(f"{path}: {rows} rows, manifest says {fi.rows}")
                if section == "shards" and not any(p.startswith(str(self.root / "shards" / name)) for p in problems):
                    try:
                        arrays = self._shard(name)
                        for i in range(len(arrays.ids)):
                            arrays.scenario(i)
                    except DataError as exc:
                        problems.append(str(exc))
                if section == "maps" and not any(p.startswith(str(self.root / "maps" / name)) for p in problems):
                    try:
                        self.map(name)
                    except DataError as exc:
                        problems.append(str(exc))
        return problems
