"""`SceneGraphDataset`: one scene-graph sample per scenario of a split (`wm_bench.data.scene_batch`).

Items are `SceneGraphItem`s (collate with `collate_scene_graphs`); like the other datasets of
`wm_bench.data.dataset` it reads each scenario once at construction (to fix the time base and
to drop scenarios with no track at the last observed frame; a store keeps that index for next
time) and keeps extracted samples in a bounded LRU cache. Lane vectors and lane nodes are cached per map by the data API itself.
"""

from __future__ import annotations

from typing import Any

from wm_bench.data.dataset import ScenarioSource, _PerScenarioDataset
from wm_bench.data.samples import MODES
from wm_bench.data.scene_batch import SceneGraphConfig, SceneGraphItem, extract_scene_graph


class SceneGraphDataset(_PerScenarioDataset):
    """Scene-graph samples of one split.

    Args:
        source: a `ScenarioStore` or any `ScenarioSource`.
        split: split name (None = every scenario).
        mode: "train" | "eval_focal" | "eval_all": which agents a sample marks `scored`.
        obs_len, fut_len: frames of history / future; None = the store's (must then be uniform).
        cache_size: scenarios whose samples are kept (LRU).
        cache_shards: keep samples by shard instead, this many shards (for the two-level shuffle).
        **config: `SceneGraphConfig` fields (lane_radius, max_agents, observed_only, lane_nodes, ...).
    """

    def __init__(self, source: ScenarioSource, split: str | None = "train", mode: str = "train",
                 obs_len: int | None = None, fut_len: int | None = None, cache_size: int = 32,
                 cache_shards: int | None = None, **config: Any) -> None:
        if mode not in MODES:
            raise ValueError(f"mode {mode!r} is not one of {MODES}")
        cfg = SceneGraphConfig(**config)
        super().__init__(source, split, cfg, obs_len, fut_len, cache_size, cache_shards)  # type: ignore[arg-type]
        self.mode = mode
        self._keep_present_scenarios()

    def _extract(self, si: int) -> SceneGraphItem:
        s = self.source.load(self.scenario_ids[si])
        return extract_scene_graph(s, self.source.map(s.map_id), self.config, self.mode, self.obs_len,  # type: ignore[arg-type]
                                   self.fut_len, scenario_index=si)
