"""`ScenarioDataModule`: train / val / test loaders over a scenario store, for Lightning.

Imports torch and pytorch_lightning; nothing in `wm_bench.data.__init__` imports this module, so the
simulator never pulls them in. Shuffling is seeded: the order of epoch e depends only on
(seed, e) and the loader settings. Two samplers:

- "grouped" (`ScenarioGroupedSampler`): scenarios shuffled in windows; every shard stays decoded in
  the store's cache, so it suits stores of at most `ScenarioStore`'s 64 cached shards.
- "two_level" (`wm_bench.data.shuffle`): shard order, then samples within a rolling group of
  `group_shards` shards, one stream per worker; memory is bounded by shards whatever the store's
  size, and the training loader's position within an epoch is saved with Lightning's checkpoint.

"auto" takes "two_level" for a store of more than 64 shards and "grouped" otherwise.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytorch_lightning as pl
from torch.utils.data import DataLoader

from wm_bench.data.batch import collate_agents, collate_scenes
from wm_bench.data.dataset import AgentDataset, ScenarioGroupedSampler, SceneDataset, seed_worker
from wm_bench.data.scene_batch import collate_scene_graphs
from wm_bench.data.scene_dataset import SceneGraphDataset
from wm_bench.data.shuffle import ResumableLoader, TwoLevelBatchSampler
from wm_bench.data.store import ScenarioStore, read_manifest
from wm_bench.data.worker_batches import PREFETCH_BATCHES, BatchLoader


CENTRIC = ("agent", "scene", "scene_graph")
SAMPLERS = ("auto", "grouped", "two_level")
GROUPED_MAX_SHARDS = 64  # ScenarioStore's default shard cache: beyond it the grouped order thrashes
COLLATE = {"agent": collate_agents, "scene": collate_scenes, "scene_graph": collate_scene_graphs}


class ScenarioDataModule(pl.LightningDataModule):
    """Loaders of `AgentBatch` (centric="agent"), `SceneBatch` (centric="scene") or `SceneGraphBatch`
    (centric="scene_graph": every agent of a scene, flat, for HiVT / LaneGCN).

    Args:
        root: the store folder.
        batch_size: samples per batch (the last batch of an epoch may be smaller).
        num_workers: DataLoader workers; > 0 makes them persistent across epochs.
        train_split, val_split, test_split: split names in the store (None skips that stage).
        val_mode, test_mode: `AgentDataset` / `SceneGraphDataset` modes for evaluation ("eval_focal" scores the focal
            agent, as the release did; "eval_all" every agent present at the last observed frame).
        seed: shuffling seed of the training loader.
        sampler: "auto" | "grouped" | "two_level" (module doc).
        shuffle_window: grouped only: scenarios whose samples are shuffled together.
        cache_size: grouped only: scenarios kept extracted per dataset (per worker); at least `shuffle_window`.
        group_shards: two_level only: shards whose samples are mixed at any point of an epoch (each
            worker then holds group_shards + 1 shards decoded and extracted).
        pin_memory: pin batches (for GPU training).
        prefetch_batches: with workers, batches each worker may have ready ahead (`PREFETCH_BATCHES`).
        center: scene-centric only, "ego" or "focal".
        sample: further dataset keywords (radius, max_neighbors, max_lanes, observed_only, ...).
    """

    def __init__(self, root: str | Path, batch_size: int = 64, num_workers: int = 0, centric: str = "agent",
                 train_split: str | None = "train", val_split: str | None = "val", test_split: str | None = "test",
                 val_mode: str = "eval_focal", test_mode: str = "eval_focal", seed: int = 0,
                 shuffle_window: int = 16, cache_size: int = 32, pin_memory: bool = False, center: str = "ego",
                 sample: dict[str, Any] | None = None, sampler: str = "auto", group_shards: int = 4,
                 prefetch_batches: int = PREFETCH_BATCHES) -> None:
        super().__init__()
        if centric not in CENTRIC:
            raise ValueError(f"centric {centric!r} is not one of {CENTRIC}")
        if sampler not in SAMPLERS:
            raise ValueError(f"sampler {sampler!r} is not one of {SAMPLERS}")
        self.save_hyperparameters(ignore=["root"])
        self.hparams["root"] = str(root)  # a Path would not load under torch.load(weights_only=True)
        self.root = Path(root)
        self.batch_size, self.num_workers, self.centric = batch_size, num_workers, centric
        self.splits = {"train": train_split, "val": val_split, "test": test_split}
        self.modes = {"train": "train", "val": val_mode, "test": test_mode}
        self.seed, self.shuffle_window, self.pin_memory, self.center = seed, shuffle_window, pin_memory, center
        self.cache_size = max(cache_size, shuffle_window)
        self.sample = dict(sample or {})
        self._sampler, self.group_shards = sampler, int(group_shards)
        if int(prefetch_batches) < 1:
            raise ValueError(f"prefetch_batches must be at least 1, got {prefetch_batches}")
        self.prefetch_batches = int(prefetch_batches)
        self.datasets: dict[str, AgentDataset | SceneDataset | SceneGraphDataset] = {}
        self._store: ScenarioStore | None = None

    @property
    def store(self) -> ScenarioStore:
        if self._store is None:  # under two_level one shard is extracted at a time (shard_cache): one decoded
            shards = 1 if self.sampler == "two_level" else GROUPED_MAX_SHARDS
            self._store = ScenarioStore(self.root, cache_shards=shards)
        return self._store

    @property
    def sampler(self) -> str:
        """The sampler in use ("auto" resolved against the store's shard count)."""
        if self._sampler == "auto":
            many = len(read_manifest(self.root)["shards"]) > GROUPED_MAX_SHARDS
            self._sampler = "two_level" if many else "grouped"
        return self._sampler

    def _dataset(self, stage: str) -> AgentDataset | SceneDataset | SceneGraphDataset:
        if stage not in self.datasets:
            split = self.splits[stage]
            if split is None:
                raise ValueError(f"no {stage} split configured")
            cache = {"cache_size": self.cache_size,
                     "cache_shards": self.group_shards + 1 if self.sampler == "two_level" else None}
            if self.centric == "agent":
                self.datasets[stage] = AgentDataset(self.store, split, mode=self.modes[stage], **cache, **self.sample)
            elif self.centric == "scene_graph":
                self.datasets[stage] = SceneGraphDataset(self.store, split, mode=self.modes[stage], **cache,
                                                         **self.sample)
            else:
                self.datasets[stage] = SceneDataset(self.store, split, center=self.center, **cache, **self.sample)
        return self.datasets[stage]

    def setup(self, stage: str | None = None) -> None:
        wanted = {"fit": ("train", "val"), "validate": ("val",), "test": ("test",), None: ("train", "val", "test")}
        for name in wanted.get(stage, ()):
            if self.splits[name] is not None and self.splits[name] in self.store.splits():
                self._dataset(name)

    def _loader(self, stage: str, shuffle: bool) -> DataLoader:
        ds = self._dataset(stage)
        workers = self.num_workers
        common = {"num_workers": workers, "collate_fn": COLLATE[self.centric], "persistent_workers": workers > 0,
                  "pin_memory": self.pin_memory, "worker_init_fn": seed_worker if workers > 0 else None,
                  **({"prefetch_factor": self.prefetch_batches} if workers > 0 else {})}
        if self.sampler == "two_level":
            world = getattr(self.trainer, "world_size", 1) if self._trainer_attached() else 1
            if world > 1:
                raise ValueError(f"sampler two_level deals streams to workers, not to {world} DDP processes yet; "
                                 "train with loader.sampler=grouped (Lightning then shards it per process)")
            batches = TwoLevelBatchSampler(ds.sample_shard, self.batch_size, shuffle=shuffle, seed=self.seed,
                                           group_shards=self.group_shards, streams=max(1, workers))
            return ResumableLoader(ds, batch_sampler=batches, **common)
        sampler = ScenarioGroupedSampler(ds.sample_scenario, shuffle=shuffle, seed=self.seed,
                                         window=self.shuffle_window)
        return BatchLoader(ds, batch_size=self.batch_size, sampler=sampler, **common)

    def _trainer_attached(self) -> bool:
        try:
            return self.trainer is not None
        except RuntimeError:  # Lightning raises when no trainer is attached
            return False

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", shuffle=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", shuffle=False)
