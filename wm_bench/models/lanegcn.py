"""LaneGCN as a `Predictor` and a trainable model (spec/predictors.md 3.8; the network and loss are
`wm_bench.models.lanegcn_net`).

Batches are scene graphs (`wm_bench.data.scene_batch.SceneGraphBatch`): every agent of a scene in
the scene frame (origin at the centre agent's last observed position, +x along its heading: the
frame LaneGCN rotates its sequences into), with the lane-node graph of the map cropped to the nodes
within `node_radius` (100 m) of the centre -- LaneGCN's crop is the +-100 m box -- over the vehicle
lanes (driving, bike, bus: Argoverse's map has no sidewalks or crossings). Every agent row is an
actor; its input is `actor_features` of its history (the last contiguous valid run), its centre
the last valid position. LaneGCN drops actors absent at the last observed step; here they stay
actors (the closed loop wants a prediction for every row), centred where they were last seen, and
are not trained on (`future_mask` covers only targets, which are present at the last frame).

Training: `lanegcn_loss` (regression of the best mode by endpoint + max-margin scoring) on the
batch's targets, Adam with the official step schedule (lr 1e-3, then 1e-4 from epoch 32).
Prediction: `predict_via_scene_graph`; probabilities are the softmax of the mode scores (LaneGCN's
scores are not probabilities; softmax keeps their order), modes sorted by score.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch
from torch import Tensor, nn

from wm_bench.data.lane_nodes import NUM_SCALES
from wm_bench.data.scene_batch import SceneGraphBatch, SceneGraphConfig
from wm_bench.data.types import LaneKind
from wm_bench.models.lanegcn_net import (ACTOR2ACTOR_DIST, ACTOR2MAP_DIST, CLS_COEF, CLS_IGNORE, CLS_TH, MAP2ACTOR_DIST,
                                         MGN, REG_COEF, LaneGCNNet, LaneGCNOutput, LossConfig, actor_features,
                                         lanegcn_loss)
from wm_bench.models.protocol import Observation, Prediction

VEHICLE_LANES = (int(LaneKind.DRIVING), int(LaneKind.BIKE), int(LaneKind.BUS))


class LaneGCN(nn.Module):
    """LaneGCN (module doc).

    Args:
        frame_dt, obs_len, fut_len, num_modes: the time base it is built for (T, F, K).
        n_actor, n_map, actor_channels, num_scales, map_layers, actor2map_dist, map2actor_dist,
            actor2actor_dist: `LaneGCNNet`'s (the published model: 128, 128, (32, 64, 128), 6, 4,
            7 m, 6 m, 100 m).
        node_radius: the lane-node crop around the scene's centre (m).
        cls_th, cls_ignore, mgn, cls_coef, reg_coef: the loss's (`LossConfig`).
    """

    name = "lanegcn"
    kind = "learned"

    def __init__(self, frame_dt: float, obs_len: int = 20, fut_len: int = 30, num_modes: int = 6,
                 n_actor: int = 128, n_map: int = 128, actor_channels: Sequence[int] = (32, 64, 128),
                 num_scales: int = NUM_SCALES, map_layers: int = 4, actor2map_dist: float = ACTOR2MAP_DIST,
                 map2actor_dist: float = MAP2ACTOR_DIST, actor2actor_dist: float = ACTOR2ACTOR_DIST,
                 node_radius: float = 100.0, cls_th: float = CLS_TH, cls_ignore: float = CLS_IGNORE,
                 mgn: float = MGN, cls_coef: float = CLS_COEF, reg_coef: float = REG_COEF) -> None:
        super().__init__()
        self.frame_dt, self.obs_len, self.fut_len = float(frame_dt), int(obs_len), int(fut_len)
        self.num_modes = int(num_modes)
        self.loss_config = LossConfig(float(cls_th), float(cls_ignore), float(mgn), float(cls_coef), float(reg_coef))
        # No lane vectors (lane_radius 0: HiVT's input, unused here), the lane-node crop instead.
        self.sample_config = SceneGraphConfig(lane_radius=0.0, lane_kinds=VEHICLE_LANES, max_agents=None,
                                              lane_nodes=True, node_radius=float(node_radius),
                                              node_around="center", num_scales=int(num_scales))
        self.net = LaneGCNNet(int(n_actor), int(n_map), tuple(int(c) for c in actor_channels), int(num_scales),
                              self.num_modes, self.fut_len, int(map_layers), float(actor2map_dist),
                              float(map2actor_dist), float(actor2actor_dist))

    # --- network ----------------------------------------------------------------------------------
    def run(self, batch: SceneGraphBatch) -> LaneGCNOutput:
        """The network on a scene-graph batch: reg [A, K, F, 2] scene frame, cls [A, K], sorted."""
        T = batch.history_mask.shape[1]
        if T != self.obs_len:
            raise ValueError(f"batch has {T} history frames, the model {self.obs_len}")
        if batch.nodes is None:
            raise ValueError("LaneGCN needs the lane-node graph: a SceneGraphConfig with lane_nodes=True")
        feats, ctrs = actor_features(batch.positions, batch.history_mask)
        return self.net(feats, ctrs, batch.agent_batch, batch.nodes)

    # --- the trainable-model interface ------------------------------------------------------------
    def forward_batch(self, batch: SceneGraphBatch, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """[A, K, F, 2] scene-frame trajectories of every agent and [A, K] probabilities (softmax of
        the scores), modes sorted by score."""
        reg, cls = self.run(batch)
        return reg, torch.softmax(cls, dim=-1)

    def loss(self, batch: SceneGraphBatch, generator: torch.Generator | None = None) -> Tensor:
        """LaneGCN's loss over the batch's targets (`lanegcn_loss`)."""
        reg, cls = self.run(batch)
        return lanegcn_loss(reg, cls, batch.future.to(reg.dtype), batch.future_mask, self.loss_config).loss

    def configure_optimizers(self, optim: Mapping[str, Any]) -> Any:
        """Adam (no weight decay by default), lr ``optim["lr"]`` (1e-3) times ``gamma`` (0.1) at each
        epoch of ``optim["lr_epochs"]`` (the official [32]; empty: constant)."""
        opt = torch.optim.Adam(self.parameters(), lr=float(optim.get("lr", 1e-3)),
                               weight_decay=float(optim.get("weight_decay", 0.0)))
        milestones = [int(e) for e in (optim.get("lr_epochs") or ())]
        if not milestones:
            return opt
        return {"optimizer": opt, "lr_scheduler": torch.optim.lr_scheduler.MultiStepLR(
            opt, milestones=milestones, gamma=float(optim.get("gamma", 0.1)))}

    # --- the Predictor protocol -------------------------------------------------------------------
    def predict(self, obs: Observation) -> Prediction:
        """World-frame [S, N, K, F, 2] for every row with history, modes sorted by probability."""
        from wm_bench.models.scene_adapt import predict_via_scene_graph

        return predict_via_scene_graph(self, obs)
