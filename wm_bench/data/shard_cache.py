"""Extracted scenarios kept by shard, for the two-level shuffle (`wm_bench.data.shuffle`).

Under the two-level shuffle a stream mixes `group_shards` shards at a time and never returns to
one it has left, so keeping `group_shards + 1` shards' extractions extracts each scenario once per
epoch and bounds memory by shards, not by the store's size.

When a stream reaches a new shard, that shard's scenarios are extracted as they are asked for, and
the rest at a steady pace beside them (`PACE`), rather than all at once. All at once, a worker
stopped at each shard for its decoding (60-80 ms on the full Alignment store) and the extraction
of its hundred-odd scenarios (1.4 ms each): the slowest 1 % of a 0-worker loop's batches took
195-220 ms. A DataLoader returns batches in order, so the other worker, once it was
`prefetch_factor` batches ahead, waited. Paced, those batches took 60-86 ms, mostly the decoding,
and the extraction costs a few ms in each of the batches that follow (docs/benchmarks.md, "Whole
epochs, and a shard extracted at a pace"). At most one shard is being extracted at a time (a new shard first
finishes the one before), so the store needs only that shard decoded.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import numpy as np

# How much faster than its samples arrive a new shard's scenarios are extracted: PACE times the
# shard's scenarios per sample asked (of any shard). The shard is then extracted after half as many
# asks as it has samples, before the stream usually reaches its next shard (one shard's worth of
# samples later): finishing a shard then rarely has anything left to do at once.
PACE = 2.0


class _Opening:
    """The shard being extracted: its scenarios in order, how many are done, and how many are due."""

    def __init__(self, shard: int, bucket: dict[int, Any], todo: list[int], rate: float) -> None:
        self.shard, self.bucket, self.todo, self.rate = shard, bucket, todo, rate
        self.next, self.due = 0, 0.0

    def advance(self, make: Callable[[int], Any], until: float) -> bool:
        """Extract the next scenarios not yet in the bucket until `until` of them are; True when all are."""
        while self.next < len(self.todo) and self.next < until:
            si = self.todo[self.next]
            self.next += 1  # first: a scenario that fails to extract raises once, then when it is asked for
            if si not in self.bucket:
                self.bucket[si] = make(si)
        return self.next >= len(self.todo)


class ShardCache:
    """Extracted scenarios bucketed by shard, at most `shards` buckets (least recently used out);
    a shard's scenarios with samples (`members`) are extracted when asked and at `PACE` (module doc).

    shard_of [S] int: shard code of each scenario; members: shard code -> scenario positions with
    samples; samples: shard code -> samples of that shard (the pace's denominator; default: one per
    scenario); pace: `PACE`, or inf to extract a shard whole when it is first asked."""

    def __init__(self, shards: int, shard_of: np.ndarray, members: dict[int, np.ndarray],
                 samples: dict[int, int] | None = None, pace: float = PACE) -> None:
        self.size, self.shard_of, self.pace = max(1, shards), shard_of, float(pace)
        self.members = {int(k): [int(si) for si in v] for k, v in members.items()}
        self.samples = {int(k): int(v) for k, v in (samples or {}).items()}
        self.buckets: OrderedDict[int, dict[int, Any]] = OrderedDict()
        self._opening: _Opening | None = None

    @classmethod
    def of_samples(cls, shards: int, shard_of: np.ndarray, sample_scenario: np.ndarray,
                   pace: float = PACE) -> ShardCache:
        """The cache for a dataset's samples: sample_scenario [M] int, each sample's scenario position
        (members and per-shard sample counts follow from it)."""
        used = np.unique(sample_scenario)
        shard = shard_of[used]
        per_shard = np.bincount(shard_of[sample_scenario])
        keys = np.unique(shard)
        return cls(shards, shard_of, {int(k): used[shard == k] for k in keys},
                   {int(k): int(per_shard[k]) for k in keys}, pace)

    def get_or(self, key: int, make: Callable[[int], Any]) -> Any:
        """The value of scenario `key`; make(si) extracts scenario si."""
        shard = int(self.shard_of[key])
        bucket = self.buckets.get(shard)
        if bucket is None:
            self._finish(make)
            while len(self.buckets) >= self.size:
                self.buckets.popitem(last=False)
            bucket = self.buckets[shard] = {}
            todo = self.members.get(shard, [])
            if todo:
                rate = self.pace * len(todo) / max(self.samples.get(shard, len(todo)), 1)
                self._opening = _Opening(shard, bucket, todo, rate)
        else:
            self.buckets.move_to_end(shard)
        if key not in bucket:  # asked before its turn in the pace, or a scenario without samples
            if self._opening is not None and self._opening.shard != shard:
                self._finish(make)  # (the latter, of an older shard) the store decodes one shard at a time
            bucket[key] = make(key)
        opening = self._opening
        if opening is not None:
            opening.due += opening.rate
            if opening.advance(make, opening.due):
                self._opening = None
        return bucket[key]

    def _finish(self, make: Callable[[int], Any]) -> None:
        """Extract what is left of the shard being extracted (while the store still has it decoded)."""
        if self._opening is not None:
            self._opening.advance(make, float("inf"))
            self._opening = None
