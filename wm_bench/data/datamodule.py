"""`ScenarioDataModule`: train / val / test loaders over a scenario store, for Lightning.

Imports torch and pytorch_lightning; nothing in `wm_bench.data.__init__` imports this module, so the
simulator never pulls them in. Shuffling is seeded: the order of epoch e depends only on
(seed, e) (`ScenarioGroupedSampler`), whatever the number of workers.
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
from wm_bench.data.store import ScenarioStore


CENTRIC = ("agent", "scene", "scene_graph")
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
        shuffle_window: scenarios whose samples are shuffled together (see `ScenarioGroupedSampler`).
        cache_size: scenarios kept extracted per dataset (per worker); at least `shuffle_window`.
        pin_memory: pin batches (for GPU training).
        center: scene-centric only, "ego" or "focal".
        sample: further dataset keywords (radius, max_neighbors, max_lanes, observed_only, ...).
    """

    def __init__(self, root: str | Path, batch_size: int = 64, num_workers: int = 0, centric: str = "agent",
                 train_split: str | None = "train", val_split: str | None = "val", test_split: str | None = "test",
                 val_mode: str = "eval_focal", test_mode: str = "eval_focal", seed: int = 0,
                 shuffle_window: int = 16, cache_size: int = 32, pin_memory: bool = False, center: str = "ego",
                 sample: dict[str, Any] | None = None) -> None:
        super().__init__()
        if centric not in CENTRIC:
            raise ValueError(f"centric {centric!r} is not one of {CENTRIC}")
        self.save_hyperparameters()
        self.root = Path(root)
        self.batch_size, self.num_workers, self.centric = batch_size, num_workers, centric
        self.splits = {"train": train_split, "val": val_split, "test": test_split}
        self.modes = {"train": "train", "val": val_mode, "test": test_mode}
        self.seed, self.shuffle_window, self.pin_memory, self.center = seed, shuffle_window, pin_memory, center
        self.cache_size = max(cache_size, shuffle_window)
        self.sample = dict(sample or {})
        self.datasets: dict[str, AgentDataset | SceneDataset | SceneGraphDataset] = {}
        self._store: ScenarioStore | None = None

    @property
    def store(self) -> ScenarioStore:
        if self._store is None:
            self._store = ScenarioStore(self.root)
        return self._store

    def _dataset(self, stage: str) -> AgentDataset | SceneDataset | SceneGraphDataset:
        if stage not in self.datasets:
            split = self.splits[stage]
            if split is None:
                raise ValueError(f"no {stage} split configured")
            if self.centric == "agent":
                self.datasets[stage] = AgentDataset(self.store, split, mode=self.modes[stage],
                                                    cache_size=self.cache_size, **self.sample)
            elif self.centric == "scene_graph":
                self.datasets[stage] = SceneGraphDataset(self.store, split, mode=self.modes[stage],
                                                         cache_size=self.cache_size, **self.sample)
            else:
                self.datasets[stage] = SceneDataset(self.store, split, center=self.center,
                                                    cache_size=self.cache_size, **self.sample)
        return self.datasets[stage]

    def setup(self, stage: str | None = None) -> None:
        wanted = {"fit": ("train", "val"), "validate": ("val",), "test": ("test",), None: ("train", "val", "test")}
        for name in wanted.get(stage, ()):
            if self.splits[name] is not None and self.splits[name] in self.store.splits():
                self._dataset(name)

    def _loader(self, stage: str, shuffle: bool) -> DataLoader:
        ds = self._dataset(stage)
        sampler = ScenarioGroupedSampler(ds.sample_scenario, shuffle=shuffle, seed=self.seed,
                                         window=self.shuffle_window)
        workers = self.num_workers
        return DataLoader(ds, batch_size=self.batch_size, sampler=sampler, num_workers=workers,
                          collate_fn=COLLATE[self.centric],
                          persistent_workers=workers > 0, pin_memory=self.pin_memory,
                          worker_init_fn=seed_worker if workers > 0 else None)

    def train_dataloader(self) -> DataLoader:
        return self._loader("train", shuffle=True)

    def val_dataloader(self) -> DataLoader:
        return self._loader("val", shuffle=False)

    def test_dataloader(self) -> DataLoader:
        return self._loader("test", shuffle=False)
