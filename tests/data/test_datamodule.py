"""The Lightning DataModule over a store, and the import boundary that keeps torch out of data/."""

from __future__ import annotations

import subprocess
import sys

import pytest
import torch

from wm_bench.data.batch import AgentBatch, SceneBatch
from wm_bench.data.datamodule import ScenarioDataModule
from wm_bench.data.worker_batches import HELD_BATCHES, PREFETCH_BATCHES
from wm_bench.data.store import StoreWriter
from wm_bench.data.synthetic import synthetic_scenarios, toy_lane_graph


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    graph = toy_lane_graph()
    root = tmp_path_factory.mktemp("dm_store")
    w = StoreWriter(root)
    w.write_map(graph)
    w.write_shard("train", synthetic_scenarios(graph, 6, 1, split="train"))
    w.write_shard("val", synthetic_scenarios(graph, 3, 2, split="val"))
    return root


def test_train_loader_yields_seeded_agent_batches(root):
    dm = ScenarioDataModule(root, batch_size=8, test_split=None, seed=4, shuffle_window=2)
    dm.setup("fit")
    loader = dm.train_dataloader()
    batches = list(loader)
    assert all(isinstance(b, AgentBatch) for b in batches) and batches[0].batch_size == 8
    assert sum(b.batch_size for b in batches) == len(dm.datasets["train"])
    assert not loader.persistent_workers
    again = ScenarioDataModule(root, batch_size=8, test_split=None, seed=4, shuffle_window=2)
    again.setup("fit")
    assert [b.track_ids for b in again.train_dataloader()] == [b.track_ids for b in batches]
    loader.sampler.set_epoch(1)  # what Lightning does before each epoch
    assert [b.scenario_ids for b in loader] != [b.scenario_ids for b in batches]
    val = next(iter(dm.val_dataloader()))
    assert val.batch_size == 3 and torch.all(val.future_mask.any(dim=1))  # one focal agent per scenario


def test_workers_are_persistent_and_scene_centric_loader(root):
    dm = ScenarioDataModule(root, batch_size=4, num_workers=1, centric="scene", test_split=None)
    dm.setup("fit")
    loader = dm.train_dataloader()
    assert loader.persistent_workers and loader.num_workers == 1  # not iterated: workers stay unstarted
    assert loader.prefetch_factor == PREFETCH_BATCHES == dm.prefetch_batches
    # each worker's ring holds what it may have ahead plus the batch in hand and the one being copied
    assert loader.collate_fn.ring_size == PREFETCH_BATCHES + HELD_BATCHES
    few = ScenarioDataModule(root, batch_size=4, num_workers=1, test_split=None, prefetch_batches=3)
    few.setup("fit")
    assert few.train_dataloader().prefetch_factor == 3
    assert [b.track_ids for b in few.train_dataloader()] == [b.track_ids for b in dm_plain(root)]
    with pytest.raises(ValueError, match="prefetch_batches"):
        ScenarioDataModule(root, num_workers=1, prefetch_batches=0)
    b = next(iter(ScenarioDataModule(root, batch_size=4, centric="scene", test_split=None).train_dataloader()))
    assert isinstance(b, SceneBatch) and b.history.dim() == 4 and b.batch_size == 4
    with pytest.raises(ValueError, match="no test split"):
        dm.test_dataloader()


def dm_plain(root):
    """The same training loader without workers (its batches are the reference order)."""
    dm = ScenarioDataModule(root, batch_size=4, test_split=None)
    dm.setup("fit")
    return dm.train_dataloader()


def test_data_package_does_not_import_torch_or_lightning():
    code = ("import sys, wm_bench.data, wm_bench.data.store, wm_bench.data.samples, wm_bench.data.synthetic;"
            "bad = [m for m in ('torch', 'pytorch_lightning', 'lightning') if m in sys.modules];"
            "assert not bad, bad")
    subprocess.run([sys.executable, "-c", code], check=True)
