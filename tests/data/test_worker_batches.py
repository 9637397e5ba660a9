"""Batches through workers' shared ring buffers: the same batches as without workers, nothing shared."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from tests.data._make import write_sharded_store
from wm_bench.data.batch import AgentBatch, collate_agents
from wm_bench.data.dataset import AgentDataset, seed_worker
from wm_bench.data.shuffle import ResumableLoader, TwoLevelBatchSampler
from wm_bench.data.store import ScenarioStore
from wm_bench.data.worker_batches import (
    FILLED, HELD_BATCHES, RELEASED, BatchLoader, PackingCollate, _Ring, _RingAllocator, pack, unpack)


def _equal(a, b) -> None:
    assert type(a) is type(b)
    for f in dataclasses.fields(a):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(x, torch.Tensor):
            assert x.dtype == y.dtype and x.shape == y.shape and torch.equal(x, y), f.name
        else:
            assert x == y, f.name


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    root = tmp_path_factory.mktemp("wb_store")
    write_sharded_store(root, shards=4, per_shard=4, seed=30, num_agents=8)
    return root


def test_pack_and_unpack_give_back_the_batch_as_views_of_the_slot(store):
    ds = AgentDataset(ScenarioStore(store), "train")
    batch = collate_agents(ds.__getitems__(list(range(12))))
    ring = _Ring(2)
    packed = pack(batch, ring)
    assert packed.buffer is not None and packed.buffer.is_shared() and packed.states is ring.states
    back = unpack(packed, packed.buffer)
    _equal(back, batch)
    assert isinstance(back, AgentBatch) and back.batch_size == 12
    assert back.lanes.untyped_storage().data_ptr() == packed.buffer.data_ptr()  # nothing copied
    again = pack(batch, ring)
    assert again.slot == 1 and again.buffer is not None and again.serial == 2  # second slot, first use
    held = pack(batch, ring)  # slot 0, whose batch was not released: a new buffer, the old one untouched
    assert held.slot == 0 and held.buffer is not None and held.buffer.data_ptr() != packed.buffer.data_ptr()
    _equal(back, batch)
    ring.states[RELEASED, 0] = held.serial  # the main process let go of it
    ring.states[RELEASED, 1] = again.serial
    pack(batch, ring)
    reused = pack(batch, ring)
    assert reused.slot == 0 and reused.buffer is None and reused.states is None  # named, not sent
    assert ring.states[FILLED].tolist() == [5, 4]


def test_a_collate_that_takes_alloc_writes_the_batch_into_the_ring_and_pack_copies_nothing(store):
    ds = AgentDataset(ScenarioStore(store), "train")
    items = ds.__getitems__(list(range(12)))
    want = collate_agents(items)
    ring = _Ring(2)
    stale = pack(want, ring)  # slot 0 now holds this batch's bytes; slot 1 is fresh
    stale.buffer.fill_(7)  # a reused slot holds anything: the padding must be written, not assumed
    pack(want, ring)
    ring.states[RELEASED] = ring.states[FILLED]  # both batches released
    alloc = _RingAllocator(ring, collate_agents)
    batch = collate_agents(items, alloc=alloc)
    assert alloc.placed.slot == 0 and not alloc.placed.fresh
    base = stale.buffer.data_ptr()
    assert all(base <= t.data_ptr() < base + stale.buffer.numel()
               for t in (getattr(batch, f.name) for f in dataclasses.fields(batch)) if isinstance(t, torch.Tensor))
    packed = pack(batch, ring, alloc.placed)
    assert packed.slot == 0 and packed.buffer is None
    _equal(unpack(packed, stale.buffer), want)
    with pytest.raises(RuntimeError, match="twice"):
        alloc([((1,), torch.float32)])
    # a batch without neighbours: its zero-size tensors carry no bytes, and still come back
    alone = [it._replace(neighbors=it.neighbors[:0], neighbors_mask=it.neighbors_mask[:0],
                         neighbor_type=it.neighbor_type[:0]) for it in items[:3]]
    alloc = _RingAllocator(ring, collate_agents)
    packed = pack(collate_agents(alone, alloc=alloc), ring, alloc.placed)
    back = unpack(packed, ring.buffers[packed.slot])
    _equal(back, collate_agents(alone))
    assert back.neighbors.shape == (3, 0, *want.neighbors.shape[2:])


def test_a_tensor_the_allocator_did_not_make_is_a_clear_error(store):
    ds = AgentDataset(ScenarioStore(store), "train")
    items = ds.__getitems__([0, 1])

    def sloppy(items, alloc):
        b = collate_agents(items, alloc=alloc)
        return dataclasses.replace(b, dt=b.dt.clone())

    alloc = _RingAllocator(_Ring(1), sloppy)
    batch = sloppy(items, alloc)
    with pytest.raises(ValueError, match="not one its allocator handed out"):
        pack(batch, _Ring(1), alloc.placed)


def test_nested_and_odd_fields_survive():
    @dataclasses.dataclass(frozen=True)
    class Inner:
        a: torch.Tensor
        ids: tuple[str, ...]

    @dataclasses.dataclass(frozen=True)
    class Outer:
        x: torch.Tensor
        inner: Inner
        maybe: Inner | None
        many: tuple[torch.Tensor, ...]
        flag: torch.Tensor

    o = Outer(torch.arange(7, dtype=torch.float64).reshape(7, 1), Inner(torch.ones(3, dtype=torch.int8), ("a", "b")),
              None, (torch.zeros(0), torch.tensor([1.5])), torch.tensor([True, False]))
    p = pack(o, _Ring(1))
    back = unpack(p, p.buffer)
    assert back.maybe is None and back.inner.ids == ("a", "b") and back.flag.dtype == torch.bool
    assert torch.equal(back.x, o.x) and torch.equal(back.inner.a, o.inner.a) and torch.equal(back.many[1], o.many[1])
    assert back.many[0].shape == (0,)


@pytest.mark.parametrize("workers", [1, 2])
def test_workers_give_the_batches_the_main_process_gives(store, workers):
    ds = AgentDataset(ScenarioStore(store, cache_shards=3), "train", cache_shards=3)

    def loader(n: int) -> ResumableLoader:
        sampler = TwoLevelBatchSampler(ds.sample_shard, 5, seed=1, group_shards=2, streams=workers)
        return ResumableLoader(ds, batch_sampler=sampler, collate_fn=collate_agents, num_workers=n,
                               persistent_workers=n > 0, worker_init_fn=seed_worker if n else None,
                               prefetch_factor=1 if n else None)

    alone = list(loader(0))
    through = loader(workers)
    assert isinstance(through.collate_fn, PackingCollate)
    for epoch in range(2):  # the rings go round several times, and persist across epochs
        got = list(through)
        assert len(got) == len(alone) > 3 * (1 + 2) * workers
        for a, b in zip(alone, got):
            _equal(a, b)
            assert b.history.is_shared()  # views of a worker's buffer
    # batches held by the caller are never overwritten by later ones: their slots get new buffers
    before = through.new_buffers
    held = list(through)
    for a, b in zip(alone, held):
        _equal(a, b)
    assert through.new_buffers - before >= len(held) - (1 + HELD_BATCHES) * workers


@pytest.mark.parametrize("hold", [1, 3])
def test_a_loop_holding_a_few_batches_reuses_every_buffer(store, hold):
    """A loop holds the batch before the one it asks for (Lightning's fetcher one more): released
    slots are written again, so no new buffer comes across after each slot's first."""
    ds = AgentDataset(ScenarioStore(store, cache_shards=3), "train", cache_shards=3)
    sampler = TwoLevelBatchSampler(ds.sample_shard, 3, seed=4, group_shards=2, streams=2)
    through = ResumableLoader(ds, batch_sampler=sampler, collate_fn=collate_agents, num_workers=2,
                              persistent_workers=True, worker_init_fn=seed_worker, prefetch_factor=1)
    alone = [collate_agents(ds.__getitems__(b)) for b in sampler]
    slots = 2 * (1 + HELD_BATCHES)
    for epoch in range(3):
        recent = []
        for a, b in zip(alone, through, strict=True):
            recent = [*recent, (a, b)][-hold:]
            for want, got in recent:  # still whole while held
                _equal(want, got)
    assert len(alone) * 3 > 4 * slots
    # a slot's buffer is replaced only when a batch needs more room (a quarter more each time)
    assert through.new_buffers <= 2 * slots


def test_pinned_loaders_and_plain_ones_are_left_to_torch(store):
    ds = AgentDataset(ScenarioStore(store), "train")
    assert not isinstance(BatchLoader(ds, batch_size=4, collate_fn=collate_agents).collate_fn, PackingCollate)
    pinned = BatchLoader(ds, batch_size=4, collate_fn=collate_agents, num_workers=1, pin_memory=True)
    assert not isinstance(pinned.collate_fn, PackingCollate)
    plain = BatchLoader(ds, batch_size=4, collate_fn=collate_agents, num_workers=1)
    first = next(iter(plain))
    np.testing.assert_array_equal(first.history.numpy(), collate_agents(ds.__getitems__([0, 1, 2, 3])).history.numpy())


@pytest.mark.parametrize("workers", [1, 3])
def test_a_loop_stopped_early_leaves_the_next_epochs_whole(store, workers):
    """Persistent workers: the batches in flight when a loop stops early are dropped by torch when
    the next epoch starts; the buffers they brought must still be known (it was a KeyError)."""
    ds = AgentDataset(ScenarioStore(store, cache_shards=3), "train", cache_shards=3)

    def loader(n: int) -> ResumableLoader:
        sampler = TwoLevelBatchSampler(ds.sample_shard, 3, seed=2, group_shards=2, streams=max(1, n))
        return ResumableLoader(ds, batch_sampler=sampler, collate_fn=collate_agents, num_workers=n,
                               persistent_workers=n > 0, worker_init_fn=seed_worker if n else None)

    alone = list(loader(0)) if workers == 1 else None
    through = loader(workers)
    next(iter(through))  # a sanity check of one batch
    for epoch in range(2):
        got = list(through)
        assert len(got) == len(through.batch_sampler)
        if alone is not None:
            for a, b in zip(alone, got):
                _equal(a, b)


def test_without_use_counts_batches_are_copied_out_and_released_at_once(store, monkeypatch):
    """A torch without the storage use count: each batch is copied out of its slot, which is
    released as it arrives, so nothing the caller holds is a view of a worker's buffer."""
    import wm_bench.data.worker_batches as wb

    monkeypatch.setattr(wb, "_use_count", None)
    ds = AgentDataset(ScenarioStore(store, cache_shards=3), "train", cache_shards=3)
    sampler = TwoLevelBatchSampler(ds.sample_shard, 3, seed=5, group_shards=2, streams=2)
    through = ResumableLoader(ds, batch_sampler=sampler, collate_fn=collate_agents, num_workers=2,
                              persistent_workers=True, worker_init_fn=seed_worker, prefetch_factor=1)
    alone = [collate_agents(ds.__getitems__(b)) for b in sampler]
    held = list(through)  # all held, yet every slot is reused
    for a, b in zip(alone, held, strict=True):
        _equal(a, b)
        assert not b.history.is_shared()
    assert len(held) > 2 * 2 * (1 + HELD_BATCHES)
    assert through.new_buffers <= 2 * 2 * (1 + HELD_BATCHES)
