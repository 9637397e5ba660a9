"""Observation <-> SceneGraphBatch: scene-level models (HiVT, LaneGCN) predict through the very
features they trained on.

`observation_scene_graphs` builds, from a world-frame `Observation` [S scenes, N rows], the
`SceneGraphBatch` that `wm_bench.data.scene_dataset.SceneGraphDataset` + `collate_scene_graphs`
would build for the same tracks: it calls the same builder (`scene_graph_item`) on the
observation's arrays, one scene after the other, so all S scenes go through the model in one
forward pass. Differences from a training sample, on purpose: every row with history is an agent
(`max_agents` is lifted, so that every row gets a prediction), the scene frame is centred on the
ego row (else the first row present at the last frame; an Observation has no focal track), and
there is no future (F empty frames, `future_mask` False).

`scene_graph_to_prediction` maps scene-frame outputs back to the world frame (float64) and sorts
modes (`sort_modes`); `predict_via_scene_graph` is the whole `Predictor.predict` of a model with
``forward_batch(batch, generator) -> (traj [A, K, F, 2] scene frame, prob [A, K])``.

A = agent rows of the batch, S/N/T/K/F as in `wm_bench.models.protocol`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import torch

from wm_bench.data.scene_batch import SceneGraphBatch, SceneGraphConfig, collate_scene_graphs, scene_graph_item
from wm_bench.data.types import Category
from wm_bench.models.adapt import _window, model_device, torch_generator, world_prediction
from wm_bench.models.protocol import Observation, Prediction, check_compatible, sort_modes


def observation_center(has: np.ndarray, present: np.ndarray, ego_row: int) -> int:
    """The scene frame's centre row: the ego when present at the last frame, else the first row
    present, else the first row with history."""
    if 0 <= ego_row < present.shape[0] and present[ego_row]:
        return int(ego_row)
    idx = np.flatnonzero(present)
    return int(idx[0]) if idx.size else int(np.flatnonzero(has)[0])


def observation_scene_graphs(obs: Observation, config: SceneGraphConfig = SceneGraphConfig(),
                             obs_len: int | None = None, fut_len: int | None = None
                             ) -> tuple[SceneGraphBatch | None, np.ndarray]:
    """The `SceneGraphBatch` of every scene of `obs` with an agent row, and index [A, 2] int64 of
    (scene, row) per batch agent row; (None, empty index) when no row has history.

    obs_len: history frames the model consumes (None = the observation's; longer histories are
    cropped, shorter ones padded with invalid frames in front).
    """
    xy, valid, heading, _ = _window(obs, obs_len)
    S, N, T = valid.shape
    F = obs.fut_len if fut_len is None else int(fut_len)
    config = dataclasses.replace(config, max_agents=None)
    items, index = [], []
    for s in range(S):
        mask = valid[s] & obs.agent_mask[s][:, None]
        has = mask.any(axis=1)
        if not has.any():
            continue
        ego = int(obs.ego_row[s])
        category = np.full(N, Category.UNSCORED, np.int8)
        if 0 <= ego < N:
            category[ego] = Category.EGO
        center = observation_center(has, mask[:, -1], ego)
        item = scene_graph_item(xy[s], mask, heading[s], obs.object_type[s], category, center, obs.graph, config,
                                mode="eval_all", fut_len=F, scenario_index=s, dt=float(obs.frame_dt))
        items.append(item)
        index.append(np.column_stack([np.full(item.num_agents, s, np.int64), item.rows]))
    if not items:
        return None, np.zeros((0, 2), np.int64)
    return collate_scene_graphs(items), np.concatenate(index)


def scene_graph_to_prediction(traj: torch.Tensor | np.ndarray, prob: torch.Tensor | np.ndarray,
                              batch: SceneGraphBatch | None, index: np.ndarray, obs: Observation) -> Prediction:
    """Scene-frame outputs traj [A, K, F, 2] / prob [A, K] -> a sorted world-frame `Prediction`
    [S, N, K, F, 2] (`adapt.world_prediction`, each row through its scene's `world_from_scene`);
    rows without a prediction get zeros with uniform probabilities."""
    traj = traj.detach().float().cpu().numpy() if isinstance(traj, torch.Tensor) else np.asarray(traj)
    prob = prob.detach().double().cpu().numpy() if isinstance(prob, torch.Tensor) else np.asarray(prob)
    W = (np.zeros((0, 3, 3)) if batch is None
         else batch.world_from_scene.numpy()[batch.agent_batch.numpy()])  # [A, 3, 3]
    return world_prediction(traj, prob, W, index, obs)


def predict_via_scene_graph(model: Any, obs: Observation, config: SceneGraphConfig | None = None) -> Prediction:
    """`Predictor.predict` of a scene-level model: check the frame rate and horizon, build the batch
    with the model's `sample_config`, run its `forward_batch` without gradients in eval mode (the
    module's mode is restored), map back to the world frame and sort the modes."""
    check_compatible(model, obs)
    if config is None:
        config = getattr(model, "sample_config", None) or SceneGraphConfig()
    batch, index = observation_scene_graphs(obs, config, obs_len=model.obs_len, fut_len=model.fut_len)
    K = int(model.num_modes)
    if batch is None:
        return scene_graph_to_prediction(np.zeros((0, K, model.fut_len, 2)), np.zeros((0, K)), None, index, obs)
    device = model_device(model)
    training = bool(getattr(model, "training", False))
    if training:
        model.eval()
    try:
        with torch.inference_mode():
            traj, prob = model.forward_batch(batch.to(device), torch_generator(obs.rng, device))
    finally:
        if training:
            model.train()
    return scene_graph_to_prediction(traj, prob, batch, index, obs)
