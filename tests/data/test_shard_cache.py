"""The shard cache under the two-level order: each scenario extracted once, one shard at a time, paced."""

from __future__ import annotations

import math

import numpy as np
import pytest

from wm_bench.data.shard_cache import PACE, ShardCache
from wm_bench.data.shuffle import epoch_order

GROUP = 3


def _layout(shards: int = 12, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """shard_of [S] per scenario and sample_scenario [M]: 20-40 scenarios a shard, 1-30 samples each."""
    rng = np.random.default_rng(seed)
    shard_of = np.repeat(np.arange(shards), rng.integers(20, 41, shards))
    return shard_of, np.repeat(np.arange(shard_of.size), rng.integers(1, 31, shard_of.size))


def _cache(shard_of: np.ndarray, sample_scenario: np.ndarray, pace: float = PACE) -> ShardCache:
    return ShardCache.of_samples(GROUP + 1, shard_of, sample_scenario, pace)


def _walk(cache: ShardCache, order: np.ndarray) -> list[list[int]]:
    """Ask for each sample's scenario in `order`; the scenarios extracted during each ask."""
    made: list[list[int]] = []

    def make(si: int) -> tuple[str, int]:
        made[-1].append(si)
        return ("extracted", si)

    for si in order:
        made.append([])
        assert cache.get_or(int(si), make) == ("extracted", int(si))
    return made


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("pace", [PACE, 0.3])  # 0.3: shards are often left unfinished when the next opens
def test_an_epoch_extracts_every_scenario_once_and_one_shard_at_a_time(seed, pace):
    shard_of, sample_scenario = _layout(seed=seed)
    order = epoch_order(shard_of[sample_scenario], seed=seed, epoch=0, group_shards=GROUP)[0]
    made = [si for ask in _walk(_cache(shard_of, sample_scenario, pace=pace), sample_scenario[order]) for si in ask]
    assert sorted(made) == sorted(set(sample_scenario.tolist()))
    # once a shard's extraction has started, no other shard's begins until it is done: the store
    # needs only that shard decoded (each shard is read once)
    runs = [int(shard_of[si]) for k, si in enumerate(made) if k == 0 or shard_of[si] != shard_of[made[k - 1]]]
    assert len(runs) == len(set(runs)) == len(np.unique(shard_of[sample_scenario]))


def test_a_new_shard_is_extracted_at_a_pace_not_at_once():
    shard_of, sample_scenario = _layout(shards=16, seed=3)
    order = epoch_order(shard_of[sample_scenario], seed=3, epoch=0, group_shards=GROUP)[0]
    asked = sample_scenario[order]
    made = _walk(_cache(shard_of, sample_scenario), asked)
    per_shard = np.bincount(shard_of[sample_scenario])
    members = {int(k): np.unique(sample_scenario[shard_of[sample_scenario] == k]).size for k in np.unique(shard_of)}
    opened: dict[int, int] = {}
    for k, si in enumerate(asked):
        opened.setdefault(int(shard_of[si]), k)
    for shard, at in opened.items():
        rate = PACE * members[shard] / per_shard[shard]
        done_by = at + math.ceil(members[shard] / rate)
        extracted = {si for ask in made[: done_by + 1] for si in ask if shard_of[si] == shard}
        assert len(extracted) == members[shard], f"shard {shard} not done {done_by - at} asks after it opened"
    # an ask extracts its own scenario, the pace's share and, when it opens a shard, what the pace
    # left of the one before (here at most one): never a shard's 20-40 scenarios at once
    rate = max(PACE * members[s] / per_shard[s] for s in members)
    assert max(len(ask) for ask in made) <= 2 + math.ceil(rate)


def test_eviction_and_scenarios_without_samples():
    shard_of = np.array([0, 0, 1, 1, 2, 2])
    cache = ShardCache(2, shard_of, {0: np.array([0]), 1: np.array([2]), 2: np.array([4])}, {0: 1, 1: 1, 2: 1})
    made: list[int] = []

    def make(si: int) -> int:
        made.append(si)
        return si * 10

    assert cache.get_or(1, make) == 10  # not a member: extracted when asked, and kept
    assert made == [1, 0]
    assert cache.get_or(1, make) == 10 and made == [1, 0]
    cache.get_or(2, make)
    cache.get_or(4, make)  # a third shard: the least recently used (shard 0) goes
    assert sorted(cache.buckets) == [1, 2]
    cache.get_or(0, make)
    assert made == [1, 0, 2, 4, 0] and sorted(cache.buckets) == [0, 2]
    cache.get_or(4, make)  # shard 2 used last: opening shard 1 again evicts shard 0
    cache.get_or(2, make)
    assert sorted(cache.buckets) == [1, 2] and made == [1, 0, 2, 4, 0, 2]


def test_an_infinite_pace_extracts_a_shard_whole_when_first_asked():
    shard_of, sample_scenario = _layout(shards=4, seed=5)
    cache = _cache(shard_of, sample_scenario)
    cache.pace = float("inf")
    order = epoch_order(shard_of[sample_scenario], seed=5, epoch=0, group_shards=GROUP)[0]
    made = _walk(cache, sample_scenario[order])
    sizes = {int(k): np.unique(sample_scenario[shard_of[sample_scenario] == k]).size for k in np.unique(shard_of)}
    assert sorted(len(ask) for ask in made if ask) == sorted(sizes.values())
