"""The two-level shuffle: every sample once per epoch, a bounded group of shards, seeded, resumable."""

from __future__ import annotations

import numpy as np
import pytest

from tests.data._make import write_sharded_store
from wm_bench.data.batch import collate_agents
from wm_bench.data.dataset import AgentDataset
from wm_bench.data.shuffle import ResumableLoader, TwoLevelBatchSampler, epoch_order, interleave
from wm_bench.data.store import ScenarioStore
from wm_bench.errors import ValidationError


def _shards(sizes: list[int]) -> np.ndarray:
    """[M] shard codes for shards of the given sizes, in store order."""
    return np.repeat(np.arange(len(sizes)), sizes)


def open_shards_at_most(order: np.ndarray, sample_shard: np.ndarray) -> int:
    """The largest number of shards with samples both behind and ahead of any point of `order`,
    counting the one being read: what a reader of `order` must hold at once."""
    shard = sample_shard[order]
    first = {s: i for i, s in reversed(list(enumerate(shard.tolist())))}
    last = {s: i for i, s in enumerate(shard.tolist())}
    events = np.zeros(order.size + 1, np.int64)
    for s in first:
        events[first[s]] += 1
        events[last[s] + 1] -= 1
    return int(np.cumsum(events).max())


@pytest.mark.parametrize("streams", [1, 3])
def test_an_epoch_is_a_permutation_of_every_sample(streams):
    codes = _shards([40, 7, 55, 30, 1, 62, 18, 44, 25, 33])
    parts = epoch_order(codes, seed=3, epoch=0, group_shards=3, streams=streams)
    assert len(parts) == streams
    assert np.array_equal(np.sort(np.concatenate(parts)), np.arange(codes.size))
    batches = interleave(parts, 16)
    assert np.array_equal(np.sort(np.concatenate(batches)), np.arange(codes.size))
    # each stream owns whole shards: a worker never extracts another worker's shard
    owners = [set(codes[p].tolist()) for p in parts]
    assert sum(len(o) for o in owners) == len(set().union(*owners)) == 10


@pytest.mark.parametrize("group", [1, 2, 4])
def test_at_most_group_shards_are_open_at_once(group):
    codes = _shards([50, 80, 20, 65, 50, 35, 90, 10, 45, 60, 70, 25])
    for part in epoch_order(codes, seed=1, epoch=2, group_shards=group, streams=2):
        assert open_shards_at_most(part, codes) <= group
    # and the group does mix: with 4 shards the first batch already draws from more than one
    if group == 4:
        (part,) = epoch_order(codes, seed=1, epoch=2, group_shards=group)
        assert len(set(codes[part[:32]].tolist())) > 1


def test_same_seed_same_order_other_epoch_or_seed_another():
    codes = _shards([30, 30, 30, 30, 30])
    a = TwoLevelBatchSampler(codes, 8, seed=5, group_shards=2)
    b = TwoLevelBatchSampler(codes, 8, seed=5, group_shards=2)
    assert [x for x in a] == [x for x in b] and len(a) == len(list(a)) == 19
    b.set_epoch(1)
    assert list(a) != list(b)
    assert list(a) != list(TwoLevelBatchSampler(codes, 8, seed=6, group_shards=2))
    plain = TwoLevelBatchSampler(codes, 8, shuffle=False)
    assert np.array_equal(np.concatenate(list(plain)), np.arange(codes.size))
    assert len(TwoLevelBatchSampler(codes, 8, drop_last=True, streams=2)) == len(
        list(TwoLevelBatchSampler(codes, 8, drop_last=True, streams=2)))
    with pytest.raises(ValidationError, match="at least 1"):
        TwoLevelBatchSampler(codes, 0)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    root = tmp_path_factory.mktemp("shuffle_store")
    write_sharded_store(root, shards=6, per_shard=3, seed=10, num_agents=6)
    return root


def test_resumes_mid_epoch_to_the_same_order(store):
    ds = AgentDataset(ScenarioStore(store), "train", cache_shards=3)

    def loader() -> ResumableLoader:
        sampler = TwoLevelBatchSampler(ds.sample_shard, 5, seed=2, group_shards=2)
        sampler.set_epoch(1)
        return ResumableLoader(ds, batch_sampler=sampler, collate_fn=collate_agents)

    whole = [b.track_ids for b in loader()]
    first = loader()
    it = iter(first)
    head = [next(it).track_ids for _ in range(4)]
    state = first.state_dict()
    assert state["epoch"] == 1 and state["batches"] == 4
    again = loader()
    again.batch_sampler.set_epoch(0)  # Lightning sets the epoch; the saved state must win
    again.load_state_dict(state)
    assert head + [b.track_ids for b in again] == whole
    assert again.state_dict()["batches"] == 0  # a finished epoch leaves nothing to skip
    assert [b.track_ids for b in again] == whole  # the skip applies once
    later = loader()
    later.load_state_dict(state)
    later.batch_sampler.set_epoch(2)  # resumed from the epoch's end: the next epoch starts whole
    assert sum(len(b.track_ids) for b in later) == len(ds)
    other = ResumableLoader(ds, batch_sampler=TwoLevelBatchSampler(ds.sample_shard, 5, seed=3, group_shards=2),
                            collate_fn=collate_agents)
    with pytest.raises(ValidationError, match="seed"):
        other.load_state_dict(state)


def test_shard_cache_extracts_each_scenario_once_per_epoch(store, monkeypatch):
    ds = AgentDataset(ScenarioStore(store, cache_shards=3), "train", cache_shards=3)
    calls = []
    extract = ds._extract
    monkeypatch.setattr(ds, "_extract", lambda si: calls.append(si) or extract(si))
    loader = ResumableLoader(ds, batch_sampler=TwoLevelBatchSampler(ds.sample_shard, 4, seed=0, group_shards=2),
                             collate_fn=collate_agents)
    n = sum(b.batch_size for b in loader)
    assert n == len(ds)
    assert sorted(calls) == sorted(set(ds.sample_scenario.tolist()))
    assert len(ds._cache.buckets) <= 3


class _Killed(RuntimeError):
    pass


class _Recorder:
    """A LightningModule that learns nothing and records what each training step saw."""

    @staticmethod
    def make(seen: list, stop_at: int | None):
        import pytorch_lightning as pl
        import torch

        class Module(pl.LightningModule):
            def __init__(self) -> None:
                super().__init__()
                self.w = torch.nn.Parameter(torch.zeros(1))

            def training_step(self, batch, batch_idx):
                if stop_at is not None and self.global_step == stop_at:
                    raise _Killed("killed mid-epoch")
                seen.append((self.current_epoch, tuple(batch.track_ids)))
                return (self.w - batch.future[..., 0].mean()) ** 2

            def configure_optimizers(self):
                return torch.optim.SGD(self.parameters(), lr=0.1)

        return Module()


def test_lightning_resumes_a_killed_epoch_where_it_stopped(store, tmp_path):
    import pytorch_lightning as pl
    from pytorch_lightning.callbacks import ModelCheckpoint

    from wm_bench.data.datamodule import ScenarioDataModule

    def fit(seen, stop_at=None, ckpt_path=None, run="whole"):
        dm = ScenarioDataModule(store, batch_size=4, val_split=None, test_split=None, sampler="two_level",
                                group_shards=2, seed=7)
        every = ModelCheckpoint(dirpath=tmp_path / run, every_n_train_steps=3, save_top_k=-1)
        trainer = pl.Trainer(max_epochs=2, callbacks=[every], logger=False, enable_progress_bar=False,
                             enable_model_summary=False, default_root_dir=tmp_path, num_sanity_val_steps=0)
        try:
            trainer.fit(_Recorder.make(seen, stop_at), datamodule=dm, ckpt_path=ckpt_path)
        except _Killed:
            pass
        return dm

    whole: list = []
    dm = fit(whole)
    per_epoch = len(dm.train_dataloader())
    assert len(whole) == 2 * per_epoch and per_epoch > 6
    head: list = []
    saved = (per_epoch // 3 + 1) * 3  # the first checkpoint inside the second epoch
    assert per_epoch < saved < 2 * per_epoch - 1
    fit(head, stop_at=saved + 1, run="killed")
    ckpt = [p for p in (tmp_path / "killed").glob("*.ckpt") if p.name == f"epoch=1-step={saved}.ckpt"]
    assert ckpt, sorted(p.name for p in (tmp_path / "killed").glob("*.ckpt"))
    tail: list = []
    fit(tail, ckpt_path=ckpt[0], run="resumed")
    assert head[:saved] + tail == whole
