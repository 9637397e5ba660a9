"""Batches of samples as frozen dataclasses of torch tensors, and the collate functions that pad them.

Feature orders are those of `wm_bench.data.samples` (HISTORY_FEATURES, LANE_FEATURES); the batch
classes repeat them as class attributes so a model needs only the batch. B = batch, N = neighbours,
L = lane pieces, P = vectors per piece, A = agents of a scene. Padding is zeros with mask False and
type -1. Features are float32; `world_from_agent` stays float64 so that positions far from the map
origin go back to the map frame without rounding.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable, NamedTuple, Sequence

import numpy as np
import torch

from wm_bench.data.samples import FUTURE_FEATURES, HISTORY_FEATURES, LANE_FEATURES


class AgentItem(NamedTuple):
    """One agent-centric sample as the dataset returns it (numpy; N and L are this sample's own)."""

    history: np.ndarray  # [T_obs, F] float32
    history_mask: np.ndarray  # [T_obs] bool
    future: np.ndarray  # [T_fut, 2] float32
    future_mask: np.ndarray  # [T_fut] bool
    neighbors: np.ndarray  # [N, T_obs, F] float32
    neighbors_mask: np.ndarray  # [N, T_obs] bool
    neighbor_type: np.ndarray  # [N] int8
    lanes: np.ndarray  # [L, P, F_lane] float32
    lanes_mask: np.ndarray  # [L, P] bool
    agent_type: int
    world_from_agent: np.ndarray  # [3, 3] float64
    scenario_index: int
    agent_row: int
    scenario_id: str
    track_id: str
    dt: float


class SceneItem(NamedTuple):
    """One scene-centric sample (numpy; A and L are this scene's own)."""

    history: np.ndarray  # [A, T_obs, F] float32
    history_mask: np.ndarray  # [A, T_obs] bool
    future: np.ndarray  # [A, T_fut, 2] float32
    future_mask: np.ndarray  # [A, T_fut] bool
    lanes: np.ndarray  # [L, P, F_lane] float32
    lanes_mask: np.ndarray  # [L, P] bool
    agent_type: np.ndarray  # [A] int8
    category: np.ndarray  # [A] int8
    agent_rows: np.ndarray  # [A] int64
    world_from_scene: np.ndarray  # [3, 3] float64
    scenario_index: int
    scenario_id: str
    track_ids: tuple[str, ...]
    dt: float


class _TensorFields:
    """`to`, `pin_memory` and `filter` for a frozen dataclass whose fields are tensors or tuples."""

    def _map(self, fn: Callable[[torch.Tensor], torch.Tensor]) -> Any:
        return dataclasses.replace(self, **{f.name: fn(v) for f in dataclasses.fields(self)
                                            if isinstance(v := getattr(self, f.name), torch.Tensor)})

    def to(self, device: torch.device | str, non_blocking: bool = False) -> Any:
        return self._map(lambda t: t.to(device, non_blocking=non_blocking))

    def pin_memory(self) -> Any:
        return self._map(lambda t: t.pin_memory())

    def filter(self, mask: torch.Tensor) -> Any:
        """The batch elements where `mask` [B] bool is True."""
        keep = torch.as_tensor(mask, dtype=torch.bool).cpu()
        idx = torch.nonzero(keep).flatten().tolist()
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = v[keep.to(v.device)] if isinstance(v, torch.Tensor) else tuple(v[i] for i in idx)
        return dataclasses.replace(self, **out)

    @property
    def batch_size(self) -> int:
        return int(self.scenario_index.shape[0])  # type: ignore[attr-defined]

    def __len__(self) -> int:
        return self.batch_size


@dataclass(frozen=True, eq=False)
class AgentBatch(_TensorFields):
    """Agent-centric batch: every sample in its own agent frame (see `wm_bench.data.samples`).

    history [B, T_obs, F], history_mask [B, T_obs]; future [B, T_fut, 2], future_mask [B, T_fut];
    neighbors [B, N, T_obs, F], neighbors_mask [B, N, T_obs], neighbor_type [B, N];
    lanes [B, L, P, F_lane], lanes_mask [B, L, P]; agent_type [B]; world_from_agent [B, 3, 3]
    float64; scenario_index [B] (position in the dataset's scenario list), agent_row [B] (track row
    in the scenario); dt [B] float64 seconds per frame; scenario_ids, track_ids: B strings.
    """

    history: torch.Tensor
    history_mask: torch.Tensor
    future: torch.Tensor
    future_mask: torch.Tensor
    neighbors: torch.Tensor
    neighbors_mask: torch.Tensor
    neighbor_type: torch.Tensor
    lanes: torch.Tensor
    lanes_mask: torch.Tensor
    agent_type: torch.Tensor
    world_from_agent: torch.Tensor
    scenario_index: torch.Tensor
    agent_row: torch.Tensor
    dt: torch.Tensor
    scenario_ids: tuple[str, ...]
    track_ids: tuple[str, ...]

    HISTORY_FEATURES = HISTORY_FEATURES
    FUTURE_FEATURES = FUTURE_FEATURES
    LANE_FEATURES = LANE_FEATURES


@dataclass(frozen=True, eq=False)
class SceneBatch(_TensorFields):
    """Scene-centric batch: all agents of a scene in the frame of its centre track (agent 0).

    history [B, A, T_obs, F], history_mask [B, A, T_obs]; future [B, A, T_fut, 2], future_mask
    [B, A, T_fut]; agent_mask [B, A] (the slot holds an agent); lanes [B, L, P, F_lane], lanes_mask
    [B, L, P]; agent_type, category, agent_row [B, A] (-1 padded); world_from_scene [B, 3, 3]
    float64; scenario_index [B]; dt [B]; scenario_ids: B strings; track_ids: B tuples of A_b strings.
    """

    history: torch.Tensor
    history_mask: torch.Tensor
    future: torch.Tensor
    future_mask: torch.Tensor
    agent_mask: torch.Tensor
    lanes: torch.Tensor
    lanes_mask: torch.Tensor
    agent_type: torch.Tensor
    category: torch.Tensor
    agent_row: torch.Tensor
    world_from_scene: torch.Tensor
    scenario_index: torch.Tensor
    dt: torch.Tensor
    scenario_ids: tuple[str, ...]
    track_ids: tuple[tuple[str, ...], ...]

    HISTORY_FEATURES = HISTORY_FEATURES
    FUTURE_FEATURES = FUTURE_FEATURES
    LANE_FEATURES = LANE_FEATURES


# Hands out a batch's tensors, uninitialised, given each one's (shape, dtype) in order. A
# DataLoader worker passes one that lays them out in its shared buffer
# (`wm_bench.data.worker_batches`), so the batch is written once, where the main process reads it.
Allocator = Callable[[Sequence[tuple[tuple[int, ...], torch.dtype]]], list[torch.Tensor]]


def fresh_tensors(specs: Sequence[tuple[tuple[int, ...], torch.dtype]]) -> list[torch.Tensor]:
    """The default `Allocator`: a new tensor each."""
    return [torch.empty(shape, dtype=dtype) for shape, dtype in specs]


def _pad(arrays: Sequence[np.ndarray], dtype: np.dtype, fill: float = 0) -> np.ndarray:
    """Stack arrays that differ in their first dimension, padding it to the longest with `fill`."""
    n = max((a.shape[0] for a in arrays), default=0)
    tail = arrays[0].shape[1:] if arrays else ()
    out = np.empty((len(arrays), n, *tail), dtype=dtype)
    _pad_into(out, arrays, fill)
    return out


def _pad_into(out: np.ndarray, arrays: Sequence[np.ndarray], fill: float = 0) -> None:
    """`_pad` into `out` [len(arrays), n, ...], which may hold anything: filled first, then each
    array copied in (writing the padding row by row instead cost more)."""
    out.fill(fill)
    for i, a in enumerate(arrays):
        out[i, : a.shape[0]] = a


def _t(a: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(a))


def collate_agents(items: Sequence[AgentItem], alloc: Allocator = fresh_tensors) -> AgentBatch:
    """Stack `AgentItem`s into an `AgentBatch`, padding neighbours and lanes to the batch maximum;
    the batch's tensors come from `alloc` (all in one call)."""
    if not items:
        raise ValueError("collate_agents: no items to collate")
    first, B = items[0], len(items)
    N = max(it.neighbors.shape[0] for it in items)
    L = max(it.lanes.shape[0] for it in items)
    f32, i64, f64, b = torch.float32, torch.int64, torch.float64, torch.bool
    specs = {"history": ((B, *first.history.shape), f32), "history_mask": ((B, *first.history_mask.shape), b),
             "future": ((B, *first.future.shape), f32), "future_mask": ((B, *first.future_mask.shape), b),
             "neighbors": ((B, N, *first.neighbors.shape[1:]), f32),
             "neighbors_mask": ((B, N, *first.neighbors_mask.shape[1:]), b), "neighbor_type": ((B, N), i64),
             "lanes": ((B, L, *first.lanes.shape[1:]), f32), "lanes_mask": ((B, L, *first.lanes_mask.shape[1:]), b),
             "agent_type": ((B,), i64), "world_from_agent": ((B, 3, 3), f64), "scenario_index": ((B,), i64),
             "agent_row": ((B,), i64), "dt": ((B,), f64)}
    tensors = dict(zip(specs, alloc(list(specs.values()))))
    a = {k: t.numpy() for k, t in tensors.items()}
    for k in ("history", "history_mask", "future", "future_mask", "world_from_agent"):
        np.stack([getattr(it, k) for it in items], out=a[k])
    for k, fill in (("neighbors", 0), ("neighbors_mask", False), ("neighbor_type", -1), ("lanes", 0),
                    ("lanes_mask", False)):
        _pad_into(a[k], [getattr(it, k) for it in items], fill)
    a["agent_type"][:] = [int(it.agent_type) for it in items]
    for k in ("scenario_index", "agent_row", "dt"):
        a[k][:] = [getattr(it, k) for it in items]
    return AgentBatch(**tensors, scenario_ids=tuple(it.scenario_id for it in items),
                      track_ids=tuple(it.track_id for it in items))


def collate_scenes(items: Sequence[SceneItem]) -> SceneBatch:
    """Stack `SceneItem`s into a `SceneBatch`, padding agents and lanes to the batch maximum."""
    agent_mask = _pad([np.ones(it.agent_rows.shape[0], bool) for it in items], np.bool_)
    return SceneBatch(
        history=_t(_pad([it.history for it in items], np.float32)),
        history_mask=_t(_pad([it.history_mask for it in items], np.bool_)),
        future=_t(_pad([it.future for it in items], np.float32)),
        future_mask=_t(_pad([it.future_mask for it in items], np.bool_)),
        agent_mask=_t(agent_mask),
        lanes=_t(_pad([it.lanes for it in items], np.float32)),
        lanes_mask=_t(_pad([it.lanes_mask for it in items], np.bool_)),
        agent_type=_t(_pad([it.agent_type for it in items], np.int64, -1)),
        category=_t(_pad([it.category for it in items], np.int64, -1)),
        agent_row=_t(_pad([it.agent_rows for it in items], np.int64, -1)),
        world_from_scene=_t(np.stack([it.world_from_scene for it in items]).astype(np.float64, copy=False)),
        scenario_index=torch.tensor([it.scenario_index for it in items], dtype=torch.int64),
        dt=torch.tensor([it.dt for it in items], dtype=torch.float64),
        scenario_ids=tuple(it.scenario_id for it in items),
        track_ids=tuple(tuple(it.track_ids) for it in items),
    )
