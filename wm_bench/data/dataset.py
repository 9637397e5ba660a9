"""Torch datasets over a scenario store: agent-centric (`AgentDataset`) and scene-centric (`SceneDataset`).

Construction reads every scenario of the split once to build a flat index of samples (two int32
arrays: scenario position and track row); nothing per sample is kept. A `ScenarioStore` keeps that
index beside its manifest (`wm_bench.data.sample_index`), so later constructions read it instead.
`__getitem__` extracts all samples of a scenario at once with the vectorised functions of `wm_bench.data.samples` and keeps
the compact float32 result in a bounded LRU cache, so the other samples of that scenario are
slices. `ScenarioGroupedSampler` shuffles scenarios in windows so that a cache of `window`
scenarios extracts each one once per epoch while batches still mix `window` scenarios; on a large
store, `wm_bench.data.shuffle.TwoLevelBatchSampler` with `cache_shards` does the same per shard.

A *source* is anything with ``scenario_ids(split)``, ``load(id)`` and ``map(map_id)``: a
`ScenarioStore`, or a `MemorySource` of in-memory scenarios and maps.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
from torch.utils.data import Dataset, Sampler

from wm_bench.data.batch import AgentItem, SceneItem
from wm_bench.data.lane_vectors import LanePieces, build_lane_pieces, fill_lanes
from wm_bench.data.maps.lane_graph import LaneGraph
from wm_bench.data.sample_index import index_key, index_path, load_index, save_index
from wm_bench.data.samples import (LANE_FEATURES, SampleConfig, extract_agents, extract_scene, history_mask,
                                  sample_rows, windows)
from wm_bench.data.scenario import Scenario
from wm_bench.data.shard_cache import ShardCache
from wm_bench.errors import DataError, ValidationError


class ScenarioSource(Protocol):
    def scenario_ids(self, split: str | None = None) -> list[str]: ...
    def load(self, scenario_id: str) -> Scenario: ...
    def map(self, map_id: str) -> LaneGraph: ...


class MemorySource:
    """A source over scenarios and maps held in memory (tests, benchmarks, freshly generated data)."""

    def __init__(self, scenarios: Sequence[Scenario], maps: Sequence[LaneGraph]) -> None:
        self._scenarios = {s.scenario_id: s for s in scenarios}
        self._maps = {g.map_id: g for g in maps}

    def splits(self) -> list[str]:
        return sorted({s.split for s in self._scenarios.values()})

    def scenario_ids(self, split: str | None = None) -> list[str]:
        return [k for k, s in self._scenarios.items() if split is None or s.split == split]

    def load(self, scenario_id: str) -> Scenario:
        return self._scenarios[scenario_id]

    def map(self, map_id: str) -> LaneGraph:
        if map_id not in self._maps:
            raise DataError(f"no map {map_id!r} (have {sorted(self._maps)})", field="map_id")
        return self._maps[map_id]


class _LRU:
    """A bounded least-recently-used cache."""

    def __init__(self, size: int) -> None:
        self.size = max(1, size)
        self.items: OrderedDict[Any, Any] = OrderedDict()

    def __len__(self) -> int:
        return len(self.items)

    def get_or(self, key: Any, make: Any) -> Any:
        if key in self.items:
            self.items.move_to_end(key)
            return self.items[key]
        value = self.items[key] = make(key)
        while len(self.items) > self.size:
            self.items.popitem(last=False)
        return value


def _check_index(i: int, n: int) -> int:
    i = int(i)
    if not -n <= i < n:
        raise IndexError(f"sample {i} out of range for {n} samples")
    return i + n if i < 0 else i


def scenario_shards(source: ScenarioSource, scenario_ids: Sequence[str]) -> np.ndarray:
    """[S] int32 shard code of each scenario (codes in order of first appearance); a source without
    shards (`MemorySource`) counts each scenario as a shard of its own."""
    if not hasattr(source, "shard_of"):
        return np.arange(len(scenario_ids), dtype=np.int32)
    codes: dict[str, int] = {}
    return np.fromiter((codes.setdefault(source.shard_of(sid), len(codes)) for sid in scenario_ids),
                       np.int32, len(scenario_ids))


class _ScenarioDataset(Dataset):
    """Shared machinery: the source, scenario ids and windows, per-map lane pieces, the extraction
    cache (per scenario, or per shard with `cache_shards`), and the saved sample index."""

    def __init__(self, source: ScenarioSource, split: str | None, config: SampleConfig,
                 obs_len: int | None, fut_len: int | None, cache_size: int,
                 cache_shards: int | None = None) -> None:
        self.source, self.split, self.config = source, split, config
        self.scenario_ids: list[str] = list(source.scenario_ids(split))
        self.scenario_shard = scenario_shards(source, self.scenario_ids)
        self.map_ids: list[str] = []
        self.frame_dt: list[float] = []
        self.obs_len, self.fut_len = obs_len, fut_len
        self._from_data = (obs_len is None, fut_len is None)
        self.cache_size, self.cache_shards = cache_size, cache_shards
        self._cache: _LRU | ShardCache | None = None  # built on first use, once the samples are known
        self._pieces: dict[str, LanePieces] = {}
        self.index_file: Path | None = None

    def _cached(self, si: int) -> Any:
        """Scenario si's extraction, from the cache (built on first use)."""
        if self._cache is None:
            if self.cache_shards is None:
                self._cache = _LRU(self.cache_size)
            else:
                self._cache = ShardCache.of_samples(self.cache_shards, self.scenario_shard, self.sample_scenario)
        return self._cache.get_or(si, self._extract)

    @property
    def sample_shard(self) -> np.ndarray:
        """[M] int32 shard code of each sample (for `wm_bench.data.shuffle.TwoLevelBatchSampler`)."""
        return self.scenario_shard[self.sample_scenario]

    def _indexed(self, kind: str, params: dict[str, Any], build: Any) -> dict[str, np.ndarray]:
        """The arrays `build()` returns, read from the store's saved index when it has one for
        these settings and shards, else built and saved there (`wm_bench.data.sample_index`)."""
        params = {"split": self.split, "obs_len": self.obs_len, "fut_len": self.fut_len, **params}
        manifest, root = getattr(self.source, "manifest", None), getattr(self.source, "root", None)
        path = None if manifest is None or root is None else index_path(root, kind, index_key(manifest, kind, params))
        arrays = None if path is None else load_index(path)
        if arrays is not None and arrays["scenario_ids"].tolist() != self.scenario_ids:
            arrays = None  # same key, other ids: never trust it
        if arrays is None:
            arrays = build()
            arrays.update(scenario_ids=np.asarray(self.scenario_ids, dtype=str), map_ids=np.asarray(self.map_ids, dtype=str),
                          frame_dt=np.asarray(self.frame_dt, np.float64),
                          window=np.asarray([self.obs_len or 0, self.fut_len or 0], np.int64))
            if path is not None and save_index(path, arrays):
                self.index_file = path
        else:
            self.index_file = path
            self.map_ids, self.frame_dt = arrays["map_ids"].tolist(), arrays["frame_dt"].tolist()
            if self.scenario_ids:
                self.obs_len, self.fut_len = (int(v) for v in arrays["window"])
        return arrays

    def _scan(self, s: Scenario) -> None:
        """Record a scenario's map and time base, fixing obs_len/fut_len from the first one."""
        if self.obs_len is None:
            self.obs_len = s.obs_len
        if self.fut_len is None:
            self.fut_len = s.fut_len
        mine = (s.obs_len, s.fut_len)
        for k, name in enumerate(("obs_len", "fut_len")):
            if self._from_data[k] and mine[k] != getattr(self, name):
                raise ValidationError(f"{name} {mine[k]}, the split's first scenario has {getattr(self, name)}",
                                      file=f"scenario {s.scenario_id!r}", field=name,
                                      expected=f"one {name} per split, or pass {name} to crop")
        windows(s, self.obs_len, self.fut_len)
        self.map_ids.append(s.map_id)
        self.frame_dt.append(float(s.frame_dt))

    def pieces(self, map_id: str) -> LanePieces:
        if map_id not in self._pieces:
            self._pieces[map_id] = build_lane_pieces(self.source.map(map_id), self.config.lane_spacing,
                                                     self.config.lane_points)
        return self._pieces[map_id]

    def __getstate__(self) -> dict:
        # Workers rebuild caches themselves; shipping them would copy every extracted scenario.
        state = self.__dict__.copy()
        state["_cache"] = None
        state["_pieces"] = {}
        return state


class AgentDataset(_ScenarioDataset):
    """Agent-centric samples of one split; items are `AgentItem` (collate with `collate_agents`).

    Args:
        source: a `ScenarioStore` or any `ScenarioSource`.
        split: split name (None = every scenario).
        mode: "train" | "eval_focal" | "eval_all" (see `samples.sample_rows`).
        obs_len, fut_len: frames of history / future; None = the store's (must then be uniform).
        radius: lane vectors within this distance (m); neighbor_radius defaults to it.
        cache_size: scenarios whose extracted arrays are kept (LRU).
        cache_shards: keep extracted arrays by shard instead, this many shards (for the two-level
            shuffle of `wm_bench.data.shuffle`: its group_shards + 1).
        **config: further `SampleConfig` fields (max_neighbors, max_lanes, observed_only, ...).
    """

    def __init__(self, source: ScenarioSource, split: str | None = "train", mode: str = "train",
                 obs_len: int | None = None, fut_len: int | None = None, radius: float = 50.0,
                 neighbor_radius: float | None = None, cache_size: int = 32, cache_shards: int | None = None,
                 **config: Any) -> None:
        cfg = SampleConfig(radius=radius, neighbor_radius=radius if neighbor_radius is None else neighbor_radius,
                           **config)
        super().__init__(source, split, cfg, obs_len, fut_len, cache_size, cache_shards)
        self.mode = mode

        def build() -> dict[str, np.ndarray]:
            rows, counts = [], []
            for sid in self.scenario_ids:
                s = source.load(sid)
                self._scan(s)
                r = sample_rows(s, mode, cfg, self.obs_len, self.fut_len)
                rows.append(r.astype(np.int32))
                counts.append(r.shape[0])
            return {"counts": np.asarray(counts, np.int64),
                    "sample_row": np.concatenate(rows) if rows else np.zeros(0, np.int32)}

        arrays = self._indexed("agent", {"mode": mode, "observed_only": cfg.observed_only,
                                         "include_ego": cfg.include_ego}, build)
        counts = arrays["counts"]
        self.first_sample = np.concatenate([[0], np.cumsum(counts, dtype=np.int64)])
        self.sample_scenario = np.repeat(np.arange(counts.size, dtype=np.int32), counts)
        self.sample_row = arrays["sample_row"].astype(np.int32, copy=False)

    def __len__(self) -> int:
        return int(self.sample_row.shape[0])

    def _extract(self, si: int) -> tuple[dict[str, np.ndarray], np.ndarray]:
        s = self.source.load(self.scenario_ids[si])
        rows = self.sample_row[self.first_sample[si] : self.first_sample[si + 1]]
        # Lanes are filled per item: the cache keeps their selection, not 20x their features.
        smp = extract_agents(s, self.pieces(s.map_id), rows, self.config, self.obs_len, self.fut_len, np.float32,
                             lanes=False)
        return smp._asdict(), s.track_ids[rows]

    def __getitem__(self, i: int) -> AgentItem:
        """Sample i; its arrays (but lanes) are views of the cache (copy before writing to them)."""
        return self.__getitems__([i])[0]

    def __getitems__(self, indices: Sequence[int]) -> list[AgentItem]:
        """Samples at `indices` (what a DataLoader asks for a batch): the lanes of all of them are
        filled in one call per map."""
        n = len(self)
        found = []  # (scenario, row within its extraction, the extraction, its track ids)
        for i in indices:
            i = _check_index(i, n)
            si = int(self.sample_scenario[i])
            found.append((si, int(i - self.first_sample[si]), *self._cached(si)))
        lanes: list[Any] = [None] * len(found)
        for map_id in dict.fromkeys(self.map_ids[f[0]] for f in found):
            ks = [k for k, f in enumerate(found) if self.map_ids[f[0]] == map_id]
            W = np.stack([found[k][2]["world_from_agent"][found[k][1]] for k in ks])
            count = np.array([found[k][2]["num_lanes"][found[k][1]] for k in ks], np.int64)
            sel = np.full((len(ks), int(count.max(initial=0))), -1, np.int32)
            for r, k in enumerate(ks):
                _, j, a, _ = found[k]
                sel[r, : count[r]] = a["lanes"][j, : count[r]]
            feats, mask = fill_lanes(self.pieces(map_id), W, sel, count, self.config.radius, len(LANE_FEATURES),
                                     np.float32)
            for r, k in enumerate(ks):
                lanes[k] = (feats[r, : count[r]], mask[r, : count[r]])
        return [self._item(*f, *lanes[k]) for k, f in enumerate(found)]

    def _item(self, si: int, j: int, a: dict[str, np.ndarray], track_ids: np.ndarray, lanes: np.ndarray,
              lanes_mask: np.ndarray) -> AgentItem:
        nn = int(a["num_neighbors"][j])
        return AgentItem(
            history=a["history"][j], history_mask=a["history_mask"][j], future=a["future"][j],
            future_mask=a["future_mask"][j], neighbors=a["neighbors"][j, :nn],
            neighbors_mask=a["neighbors_mask"][j, :nn], neighbor_type=a["neighbor_type"][j, :nn],
            lanes=lanes, lanes_mask=lanes_mask, agent_type=int(a["agent_type"][j]),
            world_from_agent=a["world_from_agent"][j], scenario_index=si, agent_row=int(a["rows"][j]),
            scenario_id=self.scenario_ids[si], track_id=str(track_ids[j]), dt=self.frame_dt[si])


class _PerScenarioDataset(_ScenarioDataset):
    """One sample per scenario with a track present at the last observed frame (the scene-centric
    datasets: `SceneDataset`, `wm_bench.data.scene_dataset.SceneGraphDataset`); a subclass calls
    `_keep_present_scenarios` at the end of its `__init__` and defines `_extract(si)`."""

    def _keep_present_scenarios(self) -> None:
        """`sample_scenario` [M] int32: the scenarios kept (each read once, its time base scanned;
        or read from the store's saved index)."""
        def build() -> dict[str, np.ndarray]:
            keep = []
            for si, sid in enumerate(self.scenario_ids):
                s = self.source.load(sid)
                self._scan(s)
                hist, _ = windows(s, self.obs_len, self.fut_len)
                if history_mask(s, hist, self.config.observed_only)[:, -1].any():
                    keep.append(si)
            return {"keep": np.asarray(keep, np.int32)}

        arrays = self._indexed("scene", {"observed_only": self.config.observed_only}, build)
        self.sample_scenario = arrays["keep"].astype(np.int32, copy=False)

    def __len__(self) -> int:
        return int(self.sample_scenario.shape[0])

    def __getitem__(self, i: int) -> Any:
        """The sample of the i-th kept scenario; its arrays are the cache's (copy before writing)."""
        si = int(self.sample_scenario[_check_index(i, len(self))])
        return self._cached(si)


class SceneDataset(_PerScenarioDataset):
    """Scene-centric samples, one per scenario whose centre track (`center`: "ego" or "focal", else
    the other, else the first present) exists at the last observed frame; items are `SceneItem`."""

    def __init__(self, source: ScenarioSource, split: str | None = "train", center: str = "ego",
                 obs_len: int | None = None, fut_len: int | None = None, radius: float = 50.0,
                 cache_size: int = 32, cache_shards: int | None = None, **config: Any) -> None:
        super().__init__(source, split, SampleConfig(radius=radius, **config), obs_len, fut_len, cache_size,
                         cache_shards)
        self.center = center
        self._keep_present_scenarios()

    def _extract(self, si: int) -> SceneItem:
        s = self.source.load(self.scenario_ids[si])
        sm = extract_scene(s, self.pieces(s.map_id), self.config, self.center, self.obs_len, self.fut_len, np.float32)
        return SceneItem(
            history=sm.history, history_mask=sm.history_mask, future=sm.future,
            future_mask=sm.future_mask, lanes=sm.lanes, lanes_mask=sm.lanes_mask,
            agent_type=sm.agent_type, category=sm.category, agent_rows=sm.rows, world_from_scene=sm.world_from_scene,
            scenario_index=si, scenario_id=s.scenario_id, track_ids=tuple(s.track_ids[sm.rows].tolist()),
            dt=float(s.frame_dt))


class ScenarioGroupedSampler(Sampler[int]):
    """Sample order that visits scenarios in shuffled windows of `window` scenarios.

    Each epoch (seed, epoch) draws a permutation of the scenarios; the samples of each run of
    `window` consecutive scenarios are shuffled together. With a dataset cache of at least
    `window` scenarios every scenario is extracted once per epoch. `shuffle=False` keeps dataset
    order. Lightning calls `set_epoch` before each epoch.
    """

    def __init__(self, sample_scenario: np.ndarray, shuffle: bool = True, seed: int = 0, window: int = 16) -> None:
        self.sample_scenario = np.asarray(sample_scenario)
        self.shuffle, self.seed, self.window, self.epoch = shuffle, seed, max(1, window), 0

    def set_epoch(self, epoch: int) -> None:
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return int(self.sample_scenario.shape[0])

    def __iter__(self) -> Iterator[int]:
        n = len(self)
        if not self.shuffle or n == 0:
            return iter(range(n))
        rng = np.random.default_rng([self.seed, self.epoch])
        S = int(self.sample_scenario.max()) + 1
        rank = np.empty(S, np.int64)
        rank[rng.permutation(S)] = np.arange(S)
        group = rank[self.sample_scenario] // self.window
        order = np.lexsort((rng.random(n), group))
        return iter(order.tolist())


def seed_worker(worker_id: int) -> None:
    """DataLoader worker init: one torch thread per worker (two cores are not oversubscribed)."""
    torch.set_num_threads(1)
