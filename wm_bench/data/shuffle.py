"""Two-level shuffle over a sharded store: shard order, then samples within a rolling group of shards.

A plain random permutation of a large store touches a different shard at almost every sample, so
a bounded shard cache thrashes (19 samples/s on the 460-shard Alignment store). Here an epoch
(seed, epoch) first permutes the shards, deals them to `streams` streams (one per DataLoader
worker, balanced by sample count), and within each stream gives the samples of its j-th shard the
sort keys ``j + U(0, group_shards)``. Sorting by key is one permutation of the stream's samples in
which, at every point, the samples come from exactly `group_shards` consecutive shards: the group
rolls forward one shard at a time, each shard's samples spread uniformly over its stretch. A
dataset that holds `group_shards + 1` shards' worth of extracted scenarios therefore extracts each
scenario once per epoch, whatever the store's size.

Batches are cut within a stream and dealt round-robin (batch i from stream i mod streams), which is
the order in which `torch.utils.data.DataLoader` hands batches to its workers, so each worker only
ever extracts its own stream's shards. The epoch is a permutation of every sample whatever the
number of streams; the order itself depends on (seed, epoch, group_shards, streams, batch_size).

`ResumableLoader` is a DataLoader that Lightning checkpoints: it counts the batches it handed out
in the current epoch, and after `load_state_dict` the next epoch it starts skips exactly those.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np
from torch.utils.data import Sampler

from wm_bench.data.worker_batches import BatchLoader
from wm_bench.errors import ValidationError


def deal_shards(shard_sizes: np.ndarray, order: np.ndarray, streams: int) -> list[np.ndarray]:
    """Deal shards (in `order`) to `streams` streams, each next shard to the stream with the fewest
    samples so far (ties: lowest stream). Returns each stream's shards in dealing order."""
    load = np.zeros(streams, np.int64)
    dealt: list[list[int]] = [[] for _ in range(streams)]
    for shard in order.tolist():
        k = int(np.argmin(load))
        dealt[k].append(shard)
        load[k] += shard_sizes[shard]
    return [np.asarray(d, np.int64) for d in dealt]


def stream_order(sample_shard: np.ndarray, shards: np.ndarray, group_shards: int,
                 rng: np.random.Generator | None) -> np.ndarray:
    """The samples of `shards` (in that order) as one rolling-group permutation (module doc); with
    rng None, shard by shard in index order. sample_shard [M] int shard codes; returns [n] int64."""
    position = np.full(int(sample_shard.max(initial=-1)) + 1, -1, np.int64)
    position[shards] = np.arange(shards.size)
    pos = position[sample_shard]
    members = np.flatnonzero(pos >= 0)
    keys = pos[members] + (0.0 if rng is None else rng.random(members.size) * group_shards)
    return members[np.argsort(keys, kind="stable")]


def _dealt(sample_shard: np.ndarray, shuffle: bool, seed: int, epoch: int,
           streams: int) -> tuple[np.ndarray, list[np.ndarray], np.random.Generator | None]:
    """Shard sizes, each stream's shards and the generator that goes on to jitter the keys."""
    sizes = np.bincount(sample_shard, minlength=int(sample_shard.max(initial=-1)) + 1)
    order = np.flatnonzero(sizes > 0)
    rng = np.random.default_rng([seed, epoch]) if shuffle else None
    if rng is not None:
        order = order[rng.permutation(order.size)]
    return sizes, deal_shards(sizes, order, streams), rng


def epoch_order(sample_shard: np.ndarray, seed: int, epoch: int, group_shards: int = 4,
                streams: int = 1, shuffle: bool = True) -> list[np.ndarray]:
    """Every sample of the epoch, as `streams` rolling-group permutations whose union is a
    permutation of range(M); shuffle=False deals the shards in order and keeps index order.
    sample_shard [M] int shard code of each sample."""
    sample_shard = np.asarray(sample_shard, np.int64)
    _, dealt, rng = _dealt(sample_shard, shuffle, seed, epoch, streams)
    return [stream_order(sample_shard, shards, group_shards, rng) for shards in dealt]


def interleave(streams: list[np.ndarray], batch_size: int, drop_last: bool = False) -> list[np.ndarray]:
    """Batches cut within each stream, dealt round-robin: stream 0's first, stream 1's first, ...;
    a stream that runs out leaves the round to the others."""
    cut = []
    for s in streams:
        n = s.size // batch_size * batch_size if drop_last else s.size
        cut.append([s[i : i + batch_size] for i in range(0, n, batch_size)])
    out = []
    for r in range(max((len(c) for c in cut), default=0)):
        out.extend(c[r] for c in cut if r < len(c))
    return out


class TwoLevelBatchSampler(Sampler[list[int]]):
    """Batches of the two-level shuffle (module doc); `shuffle=False` deals the shards in order and
    keeps each stream in index order (store order when streams is 1).

    Args:
        sample_shard: [M] shard code of each sample (`_ScenarioDataset.sample_shard`).
        batch_size: samples per batch (each stream's last batch may be smaller unless drop_last).
        seed: the order of epoch e depends only on (seed, e) and the settings below.
        group_shards: shards whose samples are mixed at any point of an epoch.
        streams: independent streams, one per DataLoader worker (0 workers: 1).
    """

    def __init__(self, sample_shard: np.ndarray, batch_size: int, shuffle: bool = True, seed: int = 0,
                 group_shards: int = 4, streams: int = 1, drop_last: bool = False) -> None:
        if batch_size < 1 or group_shards < 1 or streams < 1:
            raise ValidationError(f"batch_size {batch_size}, group_shards {group_shards}, streams {streams}",
                                  field="TwoLevelBatchSampler", expected="each at least 1")
        self.sample_shard = np.asarray(sample_shard, np.int64)
        self.batch_size, self.shuffle, self.seed = int(batch_size), bool(shuffle), int(seed)
        self.group_shards, self.streams, self.drop_last = int(group_shards), int(streams), bool(drop_last)
        self.epoch, self.skip = 0, 0

    def set_epoch(self, epoch: int) -> None:
        """Lightning calls this before each epoch; a skip loaded for another epoch is dropped (a run
        resumed from an epoch's last checkpoint starts the next epoch whole)."""
        if int(epoch) != self.epoch:
            self.skip = 0
        self.epoch = int(epoch)

    def settings(self) -> dict[str, Any]:
        """What the order depends on besides the epoch (checked when a saved state is loaded)."""
        return {"samples": int(self.sample_shard.size), "batch_size": self.batch_size, "shuffle": self.shuffle,
                "seed": self.seed, "group_shards": self.group_shards, "streams": self.streams,
                "drop_last": self.drop_last}

    def batches(self) -> list[np.ndarray]:
        """This epoch's batches, in order."""
        streams = epoch_order(self.sample_shard, self.seed, self.epoch, self.group_shards, self.streams, self.shuffle)
        return interleave(streams, self.batch_size, self.drop_last)

    def __len__(self) -> int:
        sizes, dealt, _ = _dealt(self.sample_shard, self.shuffle, self.seed, self.epoch, self.streams)
        n = [int(sizes[d].sum()) for d in dealt]
        return sum(k // self.batch_size if self.drop_last else -(-k // self.batch_size) for k in n)

    def __iter__(self) -> Iterator[list[int]]:
        skip, self.skip = self.skip, 0
        for b in self.batches()[skip:]:
            yield b.tolist()


class ResumableLoader(BatchLoader):
    """A DataLoader over a `TwoLevelBatchSampler` whose position within an epoch is saved with a
    Lightning checkpoint (Lightning calls `state_dict` / `load_state_dict` on stateful loaders);
    its workers send batches through reused shared buffers (`wm_bench.data.worker_batches`)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        if not isinstance(self.batch_sampler, TwoLevelBatchSampler):
            raise ValidationError(f"batch_sampler {type(self.batch_sampler).__name__}", field="batch_sampler",
                                  expected="a TwoLevelBatchSampler")
        self.handed_out = 0

    def __iter__(self) -> Iterator[Any]:
        self.handed_out = self.batch_sampler.skip
        for batch in super().__iter__():
            self.handed_out += 1
            yield batch
        self.handed_out = 0

    def state_dict(self) -> dict[str, Any]:
        return {"epoch": self.batch_sampler.epoch, "batches": self.handed_out, **self.batch_sampler.settings()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        mine = self.batch_sampler.settings()
        theirs = {k: state.get(k) for k in mine}
        if theirs != mine:
            diff = {k: (theirs[k], mine[k]) for k in mine if theirs[k] != mine[k]}
            raise ValidationError(f"saved loader state has other settings (saved, now): {diff}",
                                  field="combined_loader", expected="the settings the checkpoint was written with")
        self.batch_sampler.set_epoch(int(state["epoch"]))
        self.batch_sampler.skip = int(state["batches"])
