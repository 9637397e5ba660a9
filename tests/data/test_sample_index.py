"""Saved indexes beside a store's manifest: built once, read back, never used for other shards."""

from __future__ import annotations

import numpy as np
import pytest

from tests.data._make import write_sharded_store
from wm_bench.data import sample_index
from wm_bench.data.dataset import AgentDataset, SceneDataset
from wm_bench.data.store import ScenarioStore, StoreWriter
from wm_bench.data.synthetic import synthetic_scenarios, toy_lane_graph


def _store(root, shards: int = 2):
    return write_sharded_store(root, shards=shards, per_shard=3, seed=20, num_agents=6)


def _same(a: AgentDataset, b: AgentDataset) -> None:
    assert a.scenario_ids == b.scenario_ids and a.map_ids == b.map_ids and a.frame_dt == b.frame_dt
    assert (a.obs_len, a.fut_len) == (b.obs_len, b.fut_len)
    for name in ("first_sample", "sample_scenario", "sample_row", "sample_shard"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name


def test_an_index_is_built_once_and_read_back(tmp_path, monkeypatch):
    _store(tmp_path)
    built = AgentDataset(ScenarioStore(tmp_path), "train")
    assert built.index_file is not None and built.index_file.parent == tmp_path / "index"
    store = ScenarioStore(tmp_path)

    def no_reads(sid):
        raise AssertionError("a saved index must not read scenarios")

    monkeypatch.setattr(store, "load", no_reads)
    read = AgentDataset(store, "train")
    _same(built, read)
    assert len(read) > 0 and read.index_file == built.index_file
    # other settings are another index; the scene-centric kind has its own
    assert AgentDataset(ScenarioStore(tmp_path), "train", mode="eval_all").index_file != built.index_file
    assert SceneDataset(ScenarioStore(tmp_path), "train").index_file.name.startswith("scene-")
    assert ScenarioStore(tmp_path).verify() == []  # the manifest does not list index files


def test_a_store_that_gains_a_shard_gets_a_new_index_and_drops_the_old(tmp_path):
    w = _store(tmp_path)
    old = AgentDataset(ScenarioStore(tmp_path), "train")
    graph = toy_lane_graph()
    w.write_shard("s9", synthetic_scenarios(graph, 2, 99, num_agents=6, split="train", id_prefix="s9"))
    new = AgentDataset(ScenarioStore(tmp_path), "train")
    assert new.index_file != old.index_file and not old.index_file.exists()
    assert len(new.scenario_ids) == len(old.scenario_ids) + 2 and len(new) > len(old)
    assert sorted(p.name.split("-")[0] for p in (tmp_path / "index").iterdir()) == ["agent", "ids"]


def test_unwritable_or_damaged_indexes_are_rebuilt(tmp_path, monkeypatch, caplog):
    _store(tmp_path)
    first = AgentDataset(ScenarioStore(tmp_path), "train")
    first.index_file.write_bytes(b"not an npz")
    again = AgentDataset(ScenarioStore(tmp_path), "train")
    _same(first, again)
    assert "unreadable sample index" in caplog.text

    def refuse(path, data):
        raise PermissionError("read-only store")

    for f in (tmp_path / "index").iterdir():
        f.unlink()
    monkeypatch.setattr(sample_index, "write_bytes_atomic", refuse)
    ro = AgentDataset(ScenarioStore(tmp_path), "train")
    assert ro.index_file is None and not any((tmp_path / "index").iterdir())
    _same(first, ro)
    assert "could not save" in caplog.text


def test_duplicate_ids_still_raise_and_leave_no_index(tmp_path):
    graph = toy_lane_graph()
    w = StoreWriter(tmp_path)
    w.write_map(graph)
    twice = synthetic_scenarios(graph, 2, 5, num_agents=6, split="train", id_prefix="dup")
    w.write_shard("a", twice)
    w.write_shard("b", twice)
    with pytest.raises(Exception, match="also in shard"):
        ScenarioStore(tmp_path)
    assert not (tmp_path / "index").exists() or not any((tmp_path / "index").iterdir())
