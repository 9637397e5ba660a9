"""The Parquet store: lossless round trips, manifest checks, validation on read, corruption."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from wm_bench.data.scenario import scenario_diff
from wm_bench.data.store import ScenarioStore, StoreWriter
from wm_bench.errors import DataError, SchemaError, ValidationError

from tests.data._make import make_scenario, make_sim_state


def _store(tmp_path, n_shards=2, per=3, states=False):
    w = StoreWriter(tmp_path / "store")
    made = []
    for k in range(n_shards):
        scen = [make_scenario(f"s{k}_{i}", A=3 + i, seed=k * 10 + i, split=("train", "val")[i % 2])
                for i in range(per)]
        st = [make_sim_state(s.scenario_id, seed=i) for i, s in enumerate(scen)] if states else ()
        w.write_shard(f"shard-{k:05d}", scen, st)
        made += scen
    return tmp_path / "store", made


def test_round_trip_every_value(tmp_path):
    root, made = _store(tmp_path)
    store = ScenarioStore(root)
    assert len(store) == len(made)
    for s in made:
        back = store.load(s.scenario_id)
        assert scenario_diff(s, back) is None, scenario_diff(s, back)
    assert store.splits() == ["train", "val"]
    assert store.scenario_ids("val") == [s.scenario_id for s in made if s.split == "val"]


def test_sim_state_round_trip(tmp_path):
    root, made = _store(tmp_path, n_shards=1, states=True)
    store = ScenarioStore(root)
    for i, s in enumerate(made):
        assert store.sim_state(s.scenario_id).equals(make_sim_state(s.scenario_id, seed=i))


def test_imported_scenarios_have_no_sim_state(tmp_path):
    root, made = _store(tmp_path, n_shards=1)
    assert ScenarioStore(root).sim_state(made[0].scenario_id) is None


def test_manifest_checksums_and_verify(tmp_path):
    root, _ = _store(tmp_path)
    man = json.loads((root / "manifest.json").read_text())
    assert man["schema_version"] == 1
    files = man["shards"]["shard-00000"]["files"]
    assert set(files) == {"scenarios", "tracks", "routes"}
    assert all(len(f["sha256"]) == 64 and f["rows"] > 0 for f in files.values())
    assert pq.read_schema(root / files["tracks"]["path"]).metadata[b"wm_bench.schema_version"] == b"1"
    assert ScenarioStore(root).verify() == []
    out = subprocess.run([sys.executable, "-m", "wm_bench.data", "verify", str(root)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert "ok" in out.stdout


def test_truncated_shard_is_reported_and_others_still_load(tmp_path):
    root, made = _store(tmp_path)
    path = root / "shards" / "shard-00001" / "tracks.parquet"
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    store = ScenarioStore(root)
    with pytest.raises(DataError, match="tracks.parquet"):
        store.load("s1_0")
    assert scenario_diff(store.load("s0_0"), made[0]) is None
    problems = store.verify()
    assert len(problems) == 1 and "shard-00001" in problems[0] and "checksum" in problems[0]
    out = subprocess.run([sys.executable, "-m", "wm_bench.data", "verify", str(root)], capture_output=True, text=True)
    assert out.returncode == 1 and "shard-00001" in out.stdout + out.stderr


def _rewrite(path, fn):
    t = pq.read_table(path)
    pq.write_table(fn(t), path)


def test_missing_column_names_file_and_column(tmp_path):
    root, _ = _store(tmp_path, n_shards=1)
    path = root / "shards" / "shard-00000" / "tracks.parquet"
    _rewrite(path, lambda t: t.drop_columns(["heading"]))
    with pytest.raises(SchemaError, match=r"tracks\.parquet: column 'heading'.*missing"):
        ScenarioStore(root).load("s0_0")


def test_wrong_type_names_expected(tmp_path):
    root, _ = _store(tmp_path, n_shards=1)
    path = root / "shards" / "shard-00000" / "tracks.parquet"
    _rewrite(path, lambda t: t.set_column(t.schema.get_field_index("x"), "x", t.column("x").cast(pa.float32())))
    with pytest.raises(SchemaError, match=r"column 'x'.*float.*expected double"):
        ScenarioStore(root).load("s0_0")


def test_nan_position_names_row(tmp_path):
    root, _ = _store(tmp_path, n_shards=1)
    path = root / "shards" / "shard-00000" / "tracks.parquet"

    def poison(t):
        x = t.column("x").to_numpy(zero_copy_only=False).copy()
        valid = t.column("valid").to_numpy(zero_copy_only=False)
        row = int(np.flatnonzero(valid)[7])
        x[row] = np.nan
        meta = t.schema.metadata
        return t.set_column(t.schema.get_field_index("x"), "x", pa.array(x)).replace_schema_metadata(meta)

    _rewrite(path, poison)
    with pytest.raises(ValidationError, match=r"column 'x', row \d+: .*nan"):
        ScenarioStore(root).load("s0_0")


def test_frame_out_of_range_names_row(tmp_path):
    root, _ = _store(tmp_path, n_shards=1)
    path = root / "shards" / "shard-00000" / "tracks.parquet"

    def shift(t):
        f = t.column("frame").to_numpy().copy()
        f[3] = 50
        return t.set_column(t.schema.get_field_index("frame"), "frame", pa.array(f, pa.int32()))

    _rewrite(path, shift)
    with pytest.raises(ValidationError, match=r"column 'frame', row 3: value 50 out of range"):
        ScenarioStore(root).load("s0_0")


def test_wrong_schema_version(tmp_path):
    root, _ = _store(tmp_path, n_shards=1)
    path = root / "shards" / "shard-00000" / "tracks.parquet"
    _rewrite(path, lambda t: t.replace_schema_metadata({b"wm_bench.schema_version": b"99"}))
    with pytest.raises(SchemaError, match="schema version"):
        ScenarioStore(root).load("s0_0")


def test_bad_shard_leaves_earlier_shards_untouched(tmp_path):
    root, made = _store(tmp_path, n_shards=1)
    before = {p: p.read_bytes() for p in root.rglob("*") if p.is_file()}
    w = StoreWriter(root)
    dup = make_scenario("s0_0")  # valid by itself, but a second shard may not reuse an id ...
    w.write_shard("shard-00001", [dup])
    with pytest.raises(ValidationError, match="also in shard"):
        ScenarioStore(root)
    # ... and a sim state for a scenario not in the shard is refused before anything is written.
    with pytest.raises(ValidationError, match="sim states"):
        w.write_shard("shard-00002", [make_scenario("x")], [make_sim_state("y")])
    assert not (root / "shards" / "shard-00002").exists()
    for p, data in before.items():
        if p.name != "manifest.json":
            assert p.read_bytes() == data


def test_interrupted_write_leaves_no_listed_shard(tmp_path, monkeypatch):
    root, _ = _store(tmp_path, n_shards=1)
    import wm_bench.data.store as store_mod

    calls = {"n": 0}
    real = store_mod.write_table_atomic

    def dying(*a, **k):
        calls["n"] += 1
        if calls["n"] == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(store_mod, "write_table_atomic", dying)
    with pytest.raises(KeyboardInterrupt):
        StoreWriter(root).write_shard("shard-00001", [make_scenario("z")])
    monkeypatch.undo()
    store = ScenarioStore(root)
    assert "shard-00001" not in store.shard_names() and store.verify() == []
    StoreWriter(root).write_shard("shard-00001", [make_scenario("z")])  # a retry overwrites the leftovers
    assert ScenarioStore(root).load("z").num_tracks == 4


def test_not_a_store(tmp_path):
    with pytest.raises(DataError, match="manifest"):
        ScenarioStore(tmp_path)
    shutil.rmtree(tmp_path)


def test_empty_shard_is_a_shard(tmp_path):
    w = StoreWriter(tmp_path / "s")
    w.write_shard("empty", [])
    w.write_shard("full", [make_scenario("a")])
    store = ScenarioStore(tmp_path / "s")
    assert store.shard_names() == ["empty", "full"] and store.scenario_ids() == ["a"]
    assert store.verify() == []


def _with_crossing(s, seed: int = 0):
    """`s` with a mid-block crossing on its pedestrian (track 1) over part of its valid frames."""
    import dataclasses

    crossing = np.full(s.valid.shape + (4,), np.nan)
    frames = np.flatnonzero(s.valid[1])[:12]
    crossing[1, frames] = np.random.default_rng(seed).normal(size=4) * 100.0
    return dataclasses.replace(s, crossing=crossing)


def test_crossing_annotation_round_trips_and_old_shards_read_without_it(tmp_path):
    w = StoreWriter(tmp_path / "store")
    annotated = [_with_crossing(make_scenario(f"c{i}", seed=i), i) for i in range(2)]
    plain = [make_scenario(f"p{i}", seed=i) for i in range(2)]
    w.write_shard("annotated", annotated)
    w.write_shard("plain", plain)
    assert "cross_x0" not in pq.read_schema(tmp_path / "store/shards/plain/tracks.parquet").names
    store = ScenarioStore(tmp_path / "store")
    for s in annotated + plain:
        back = store.load(s.scenario_id)
        assert scenario_diff(s, back) is None, scenario_diff(s, back)
    assert store.load("p0").crossing is None
    assert np.isfinite(store.load("c0").crossing).all(-1).sum() == 12


def test_crossing_annotation_is_checked(tmp_path):
    s = make_scenario("c", seed=0)
    with pytest.raises(ValidationError, match="crossing"):
        _with_crossing(s).__class__(**{**_with_crossing(s).__dict__, "crossing": np.zeros((1, 1, 4))})
    bad = _with_crossing(s).crossing.copy()
    bad[1, np.flatnonzero(~s.valid[1])[0]] = 1.0  # a crossing at a frame where the track is absent
    with pytest.raises(ValidationError, match="invalid-frame"):
        s.__class__(**{**s.__dict__, "crossing": bad})
    with pytest.raises(ValidationError, match="all scenarios of a shard annotated"):
        StoreWriter(tmp_path / "store").write_shard("mixed", [_with_crossing(s), make_scenario("d", seed=1)])
    assert not (tmp_path / "store" / "shards" / "mixed").exists()
