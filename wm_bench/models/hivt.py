"""HiVT (Zhou et al., CVPR 2022) in plain torch: every agent of a scene in one forward pass.

Spec: predictors.md 3.7, read against the official code (ZikangZhou/HiVT; nothing copied). Inputs
are a `SceneGraphBatch` (`wm_bench.data.scene_batch`): history positions and masks in the scene
frame, each agent's pose (its position and heading at its last valid history frame), and the lane
vectors within 50 m of the agents present at the last observed frame with their agent-lane edges.

Invariance. Every vector an agent sees (its own displacements, a neighbour's displacement and
relative position, a lane vector and its offset, a relative pose) is rotated into that agent's
frame (`pose` heading) before any embedding, and only differences of positions enter, so the
output in each agent's frame does not change when the whole scene is rotated and translated.
Outputs are mapped to the scene frame with the agent's pose (`forward_batch`).

Network (D = embed_dim, H = heads, T = obs_len, F = fut_len, K = modes):

- local encoder: (1) AAEncoder, for all T steps at once: centre embedding of the rotated
  displacement (a learned BOS token per step at the first frame of a run), neighbour embedding of
  (rotated neighbour displacement, rotated relative position) over the agents valid at that step
  within `local_radius`, one gated graph-attention block (softmax over each node's incoming edges,
  gate = sigmoid(W_ih msg + W_hh x), out = msg + gate (W_self x - msg)) and an FFN, pre-LN;
  (2) temporal transformer: padding token at missing steps, a CLS token, learned positions, causal
  mask, `num_temporal_layers` pre-LN layers, final LN, the CLS output; (3) ALEncoder: the same
  gated attention from lane vectors (rotated vector and offset, plus learned embeddings of
  intersection, turn direction and traffic control) to the agents within `local_radius`.
- global interactor: agents present at the last observed frame, all pairs of a scene, edge embedding
  of (relative position in the receiver's frame, cos/sin of the relative heading); key = K x_j +
  K_e e, value = V x_j + V_e e; `num_global_layers` layers, final LN, Linear(D -> K D).
- MLP decoder: Laplace locations and scales (ELU + 1 + min_scale) of F steps per mode, one logit
  per mode.

Loss (the official): the best mode of each target minimises the summed L2 error over its valid
future steps; Laplace NLL of that mode over the valid steps (in the agent's frame), plus the
soft-target cross-entropy of the mode logits against softmax(-L2 sum / valid steps) (detached).
Optimiser: AdamW (decay on Linear / attention weights only), cosine annealing (`configure_optimizers`).

Departures, all switchable: `agent_type_embed` adds a learned embedding of the agent's `ObjectType`
to its centre embedding at every step and `lane_kind_embed` one of the lane's `LaneKind` to the
lane embedding (Argoverse has neither: all of its actors are OTHERS and all lanes drive; our scenes
mix vehicles and pedestrians on lanes and sidewalks). With both off the parameter count is the
official code's exactly (653,369 for D = 64, 2,559,993 for D = 128; the paper quotes 662K / 2,529K).
Agent frames use the data's heading where it has one (HiVT: the last displacement, which is
undefined for a standing agent); traffic control is a constant False (`LaneVectors`).

Segment softmax and aggregation are `wm_bench.models.graph_ops` (scatter_reduce / index_add_).
"""

from __future__ import annotations

import math
from typing import Any, Mapping, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from wm_bench.data.scene_batch import SceneGraphBatch, SceneGraphConfig
from wm_bench.data.types import LaneKind, ObjectType
from wm_bench.models.cpu_linear import Dense, linear
from wm_bench.models.graph_ops import (from_frame, radius_pairs, rotation, scatter_sum, scene_pairs,
                                       segment_softmax, temporal_radius_edges, to_frame)
from wm_bench.models.protocol import Observation, Prediction

NUM_TURNS = 3  # TurnDirection NONE, LEFT, RIGHT


def init_weights(m: nn.Module) -> None:
    """The official initialisation: Xavier-uniform Linear / attention weights, zero biases, unit
    LayerNorm."""
    if isinstance(m, nn.Linear):
        nn.init.xavier_uniform_(m.weight)
        if m.bias is not None:
            nn.init.zeros_(m.bias)
    elif isinstance(m, nn.LayerNorm):
        nn.init.ones_(m.weight)
        nn.init.zeros_(m.bias)
    elif isinstance(m, nn.MultiheadAttention):
        bound = (6.0 / (2 * m.embed_dim)) ** 0.5
        nn.init.uniform_(m.in_proj_weight, -bound, bound)
        nn.init.zeros_(m.in_proj_bias)
        nn.init.xavier_uniform_(m.out_proj.weight)
        nn.init.zeros_(m.out_proj.bias)


def _table(n: int, d: int) -> nn.Parameter:
    p = nn.Parameter(torch.empty(n, d))
    nn.init.normal_(p, mean=0.0, std=0.02)
    return p


class SingleInputEmbedding(nn.Module):
    """Linear, LN, ReLU, Linear, LN, ReLU, Linear, LN."""

    def __init__(self, cin: int, d: int) -> None:
        super().__init__()
        self.embed = nn.Sequential(Dense(cin, d), nn.LayerNorm(d), nn.ReLU(inplace=True), Dense(d, d),
                                   nn.LayerNorm(d), nn.ReLU(inplace=True), Dense(d, d), nn.LayerNorm(d))

    def forward(self, x: Tensor) -> Tensor:
        return self.embed(x)


class MultipleInputEmbedding(nn.Module):
    """Per input Linear, LN, ReLU, Linear; summed (plus categorical embeddings); LN, ReLU, Linear, LN."""

    def __init__(self, cins: Sequence[int], d: int) -> None:
        super().__init__()
        self.module_list = nn.ModuleList([nn.Sequential(Dense(c, d), nn.LayerNorm(d), nn.ReLU(inplace=True),
                                                        Dense(d, d)) for c in cins])
        self.aggr_embed = nn.Sequential(nn.LayerNorm(d), nn.ReLU(inplace=True), Dense(d, d), nn.LayerNorm(d))

    def forward(self, inputs: Sequence[Tensor], categorical: Tensor | None = None) -> Tensor:
        out = self.module_list[0](inputs[0])
        for mod, x in zip(self.module_list[1:], inputs[1:]):
            out = out + mod(x)
        if categorical is not None:
            out = out + categorical
        return self.aggr_embed(out)


class GatedGraphAttention(nn.Module):
    """HiVT's message-passing block: multi-head attention of each destination over its incoming
    edges, the gated update, out_proj, then the FFN; pre-LN residuals. Subclasses make the keys
    and values of the edges."""

    def __init__(self, d: int, heads: int, dropout: float) -> None:
        super().__init__()
        if d % heads:
            raise ValueError(f"embed_dim {d} is not a multiple of num_heads {heads}")
        self.d, self.heads = d, heads
        self.lin_q = Dense(d, d)
        self.lin_self = Dense(d, d)
        self.lin_ih = Dense(d, d)
        self.lin_hh = Dense(d, d)
        self.out_proj = Dense(d, d)
        self.attn_drop = nn.Dropout(dropout)
        self.proj_drop = nn.Dropout(dropout)
        self.norm1 = nn.LayerNorm(d)
        self.norm2 = nn.LayerNorm(d)
        self.mlp = nn.Sequential(Dense(d, 4 * d), nn.ReLU(inplace=True), nn.Dropout(dropout),
                                 Dense(4 * d, d), nn.Dropout(dropout))

    def attend(self, xn: Tensor, key: Tensor, value: Tensor, dst: Tensor) -> Tensor:
        """Gated attention update of the (normalised) destinations xn [N, D] from edge keys / values
        [E, D] into `dst` [E]; out_proj applied."""
        N, H = xn.shape[0], self.heads
        dh = self.d // H
        q = self.lin_q(xn).view(N, H, dh)
        alpha = (q[dst] * key.view(-1, H, dh)).sum(-1) * (1.0 / math.sqrt(dh))  # [E, H]
        alpha = self.attn_drop(segment_softmax(alpha, dst, N))
        msg = scatter_sum(value.view(-1, H, dh) * alpha.unsqueeze(-1), dst, N).view(N, self.d)
        gate = torch.sigmoid(self.lin_ih(msg) + self.lin_hh(xn))
        return self.proj_drop(self.out_proj(msg + gate * (self.lin_self(xn) - msg)))

    def ffn(self, x: Tensor) -> Tensor:
        return x + self.mlp(self.norm2(x))


def _kv(lin_k: nn.Linear, lin_v: nn.Linear, x: Tensor) -> tuple[Tensor, Tensor]:
    """lin_k(x), lin_v(x) as one matmul (the edges are the hot path)."""
    kv = linear(x, torch.cat([lin_k.weight, lin_v.weight]), torch.cat([lin_k.bias, lin_v.bias]))
    return kv.chunk(2, dim=-1)


class AAEncoder(GatedGraphAttention):
    """Agent-agent attention at every history step, in the centre agent's frame."""

    def __init__(self, steps: int, d: int, heads: int, dropout: float, num_types: int = 0) -> None:
        super().__init__(d, heads, dropout)
        self.center_embed = SingleInputEmbedding(2, d)
        self.nbr_embed = MultipleInputEmbedding([2, 2], d)
        self.lin_k = Dense(d, d)
        self.lin_v = Dense(d, d)
        self.bos_token = _table(steps, d)
        self.type_embed = _table(num_types, d) if num_types else None

    def forward(self, disp: Tensor, pos: Tensor, valid: Tensor, bos: Tensor, rot: Tensor, agent_type: Tensor,
                src: Tensor, dst: Tensor, radius: float | None) -> Tensor:
        """disp, pos [A, T, 2], valid, bos [A, T], rot [A, 2, 2], agent_type [A], pairs src/dst [P]
        -> [A, T, D]."""
        A, T = valid.shape
        c = self.center_embed(to_frame(disp, rot[:, None]))
        c = torch.where(bos.unsqueeze(-1), self.bos_token.unsqueeze(0), c)
        if self.type_embed is not None:
            c = c + self.type_embed[agent_type.clamp(0, self.type_embed.shape[0] - 1)].unsqueeze(1)
        c = c.reshape(A * T, self.d)  # node a * T + t
        s, d, t = temporal_radius_edges(pos, valid, src, dst, radius)
        r = rot[d]
        nbr = self.nbr_embed([to_frame(disp[s, t], r), to_frame(pos[s, t] - pos[d, t], r)])
        k, v = _kv(self.lin_k, self.lin_v, nbr)
        c = c + self.attend(self.norm1(c), k, v, d * T + t)
        return self.ffn(c).view(A, T, self.d)


class TemporalEncoderLayer(nn.Module):
    """Pre-LN transformer layer: self-attention then FFN (4 D)."""

    def __init__(self, d: int, heads: int, dropout: float) -> None:
        super().__init__()
        self.self_attn = nn.MultiheadAttention(d, heads, dropout=dropout, batch_first=True)
        self.linear1 = Dense(d, 4 * d)
        self.linear2 = Dense(4 * d, d)
        self.norm1 = nn.LayerNorm(d)
        self.norm2 = nn.LayerNorm(d)
        self.dropout = nn.Dropout(dropout)
        self.dropout1 = nn.Dropout(dropout)
        self.dropout2 = nn.Dropout(dropout)

    def forward(self, x: Tensor, mask: Tensor) -> Tensor:
        h = self.norm1(x)
        x = x + self.dropout1(self.self_attn(h, h, h, attn_mask=mask, need_weights=False)[0])
        return x + self.dropout2(self.linear2(self.dropout(F.relu(self.linear1(self.norm2(x))))))


class TemporalEncoder(nn.Module):
    """Padding token at missing steps, CLS appended, learned positions, causal mask, final LN."""

    def __init__(self, steps: int, d: int, heads: int, layers: int, dropout: float) -> None:
        super().__init__()
        self.layers = nn.ModuleList([TemporalEncoderLayer(d, heads, dropout) for _ in range(layers)])
        self.norm = nn.LayerNorm(d)
        self.padding_token = _table(steps, d)
        self.cls_token = _table(1, d)
        self.pos_embed = _table(steps + 1, d)
        causal = torch.full((steps + 1, steps + 1), float("-inf")).triu(1)
        self.register_buffer("attn_mask", causal, persistent=False)

    def forward(self, x: Tensor, valid: Tensor) -> Tensor:
        """x [A, T, D], valid [A, T] -> [A, D] (the CLS output)."""
        x = torch.where(valid.unsqueeze(-1), x, self.padding_token.unsqueeze(0))
        x = torch.cat([x, self.cls_token.expand(x.shape[0], 1, -1)], dim=1) + self.pos_embed.unsqueeze(0)
        for layer in self.layers:
            x = layer(x, self.attn_mask)
        return self.norm(x[:, -1])


class ALEncoder(GatedGraphAttention):
    """Lane-vector -> agent attention in the agent's frame, with the lanes' categorical attributes."""

    def __init__(self, d: int, heads: int, dropout: float, lane_kinds: int = 0) -> None:
        super().__init__(d, heads, dropout)
        self.lane_embed = MultipleInputEmbedding([2, 2], d)
        self.lin_k = Dense(d, d)
        self.lin_v = Dense(d, d)
        self.is_intersection_embed = _table(2, d)
        self.turn_direction_embed = _table(NUM_TURNS, d)
        self.traffic_control_embed = _table(2, d)
        self.kind_embed = _table(lane_kinds, d) if lane_kinds else None

    def forward(self, x: Tensor, agent_pos: Tensor, rot: Tensor, lane_pos: Tensor, lane_vec: Tensor,
                intersection: Tensor, turn: Tensor, control: Tensor, kind: Tensor, agent: Tensor, lane: Tensor,
                radius: float | None) -> Tensor:
        """x [A, D] agents, agent_pos [A, 2], rot [A, 2, 2]; lanes [U, ...]; edges (agent, lane) [E]."""
        rel = lane_pos[lane] - agent_pos[agent]
        if radius is not None:
            keep = (rel * rel).sum(-1) < radius * radius
            agent, lane, rel = agent[keep], lane[keep], rel[keep]
        r = rot[agent]
        cat = (self.is_intersection_embed[intersection] + self.turn_direction_embed[turn]
               + self.traffic_control_embed[control])
        if self.kind_embed is not None:
            cat = cat + self.kind_embed[kind.clamp(0, self.kind_embed.shape[0] - 1)]
        emb = self.lane_embed([to_frame(lane_vec[lane], r), to_frame(rel, r)], cat[lane])
        k, v = _kv(self.lin_k, self.lin_v, emb)
        x = x + self.attend(self.norm1(x), k, v, agent)
        return self.ffn(x)


class GlobalInteractorLayer(GatedGraphAttention):
    """Agent-agent attention with relative-pose edge embeddings in keys and values."""

    def __init__(self, d: int, heads: int, dropout: float) -> None:
        super().__init__(d, heads, dropout)
        self.lin_k_node = Dense(d, d)
        self.lin_k_edge = Dense(d, d)
        self.lin_v_node = Dense(d, d)
        self.lin_v_edge = Dense(d, d)

    def forward(self, x: Tensor, edge: Tensor, src: Tensor, dst: Tensor) -> Tensor:
        xn = self.norm1(x)
        kn, vn = _kv(self.lin_k_node, self.lin_v_node, xn)  # per node, gathered per edge
        ke, ve = _kv(self.lin_k_edge, self.lin_v_edge, edge)
        x = x + self.attend(xn, kn[src] + ke, vn[src] + ve, dst)
        return self.ffn(x)


class GlobalInteractor(nn.Module):
    def __init__(self, d: int, heads: int, layers: int, modes: int, dropout: float) -> None:
        super().__init__()
        self.d, self.modes = d, modes
        self.rel_embed = MultipleInputEmbedding([2, 2], d)
        self.global_interactor_layers = nn.ModuleList([GlobalInteractorLayer(d, heads, dropout)
                                                       for _ in range(layers)])
        self.norm = nn.LayerNorm(d)
        self.multihead_proj = Dense(d, modes * d)

    def forward(self, x: Tensor, pose: Tensor, rot: Tensor, src: Tensor, dst: Tensor) -> Tensor:
        """x [A, D] local embeddings, pose [A, 3], rot [A, 2, 2], pairs (src, dst) -> [A, K, D]."""
        r = rot[dst]
        rel_pos = to_frame(pose[src, :2] - pose[dst, :2], r)
        dtheta = pose[src, 2] - pose[dst, 2]
        edge = self.rel_embed([rel_pos, torch.stack([torch.cos(dtheta), torch.sin(dtheta)], -1)])
        for layer in self.global_interactor_layers:
            x = layer(x, edge, src, dst)
        return self.multihead_proj(self.norm(x)).view(-1, self.modes, self.d)


class MLPDecoder(nn.Module):
    """Laplace locations and scales of F steps per mode, and the mode logits."""

    def __init__(self, d: int, steps: int, modes: int, min_scale: float) -> None:
        super().__init__()
        self.steps, self.modes, self.min_scale = steps, modes, min_scale
        self.aggr_embed = nn.Sequential(Dense(2 * d, d), nn.LayerNorm(d), nn.ReLU(inplace=True))
        self.loc = nn.Sequential(Dense(d, d), nn.LayerNorm(d), nn.ReLU(inplace=True), Dense(d, 2 * steps))
        self.scale = nn.Sequential(Dense(d, d), nn.LayerNorm(d), nn.ReLU(inplace=True), Dense(d, 2 * steps))
        self.pi = nn.Sequential(Dense(2 * d, d), nn.LayerNorm(d), nn.ReLU(inplace=True), Dense(d, d),
                                nn.LayerNorm(d), nn.ReLU(inplace=True), Dense(d, 1))

    def forward(self, local: Tensor, glob: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """local [A, D], glob [A, K, D] -> loc, scale [A, K, F, 2] (agent frames), logits [A, K]."""
        A, K = glob.shape[:2]
        loc_e = local.unsqueeze(1).expand(A, K, -1)
        pi = self.pi(torch.cat([loc_e, glob], -1)).squeeze(-1)
        out = self.aggr_embed(torch.cat([glob, loc_e], -1))
        loc = self.loc(out).view(A, K, self.steps, 2)
        scale = F.elu(self.scale(out), alpha=1.0).view(A, K, self.steps, 2) + (1.0 + self.min_scale)
        return loc, scale, pi


class HiVT(nn.Module):
    """HiVT (see the module doc).

    Args:
        frame_dt, obs_len, fut_len, num_modes: the time base it is built for (T, F, K).
        embed_dim: D (64: HiVT-64, 128: HiVT-128); num_heads: H.
        dropout: everywhere (0.1).
        num_temporal_layers, num_global_layers: 4 and 3 in the paper.
        local_radius: agent-agent and agent-lane edges within this distance (m); also the
            scene samples' `lane_radius`.
        min_scale: added to the Laplace scales.
        agent_type_embed, lane_kind_embed: the two departures of the module doc.
    """

    name = "hivt"
    kind = "learned"

    def __init__(self, frame_dt: float, obs_len: int = 20, fut_len: int = 30, num_modes: int = 6,
                 embed_dim: int = 64, num_heads: int = 8, dropout: float = 0.1, num_temporal_layers: int = 4,
                 num_global_layers: int = 3, local_radius: float = 50.0, min_scale: float = 1e-3,
                 agent_type_embed: bool = True, lane_kind_embed: bool = True) -> None:
        super().__init__()
        self.frame_dt, self.obs_len, self.fut_len = float(frame_dt), int(obs_len), int(fut_len)
        self.num_modes, self.embed_dim = int(num_modes), int(embed_dim)
        self.local_radius = None if local_radius is None else float(local_radius)
        self.sample_config = SceneGraphConfig(lane_radius=self.local_radius or 50.0)
        D, H = self.embed_dim, int(num_heads)
        self.aa_encoder = AAEncoder(self.obs_len, D, H, dropout, len(ObjectType) if agent_type_embed else 0)
        self.temporal_encoder = TemporalEncoder(self.obs_len, D, H, int(num_temporal_layers), dropout)
        self.al_encoder = ALEncoder(D, H, dropout, len(LaneKind) if lane_kind_embed else 0)
        self.global_interactor = GlobalInteractor(D, H, int(num_global_layers), self.num_modes, dropout)
        self.decoder = MLPDecoder(D, self.fut_len, self.num_modes, float(min_scale))
        self.apply(init_weights)

    # --- network ----------------------------------------------------------------------------------
    def encode(self, batch: SceneGraphBatch) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """loc, scale [A, K, F, 2] in each agent's frame, logits [A, K], rotations [A, 2, 2]."""
        pos, valid = batch.positions, batch.history_mask
        pose = batch.pose
        rot = rotation(pose[:, 2])
        A, T = valid.shape
        if T != self.obs_len:
            raise ValueError(f"batch has {T} history frames, the model {self.obs_len}")
        both = valid[:, 1:] & valid[:, :-1]
        disp = torch.cat([torch.zeros_like(pos[:, :1]), torch.where(both.unsqueeze(-1), pos[:, 1:] - pos[:, :-1],
                                                                     torch.zeros_like(pos[:, 1:]))], dim=1)
        bos = valid & torch.cat([torch.ones_like(valid[:, :1]), ~valid[:, :-1]], dim=1)
        src, dst = scene_pairs(batch.num_agents)
        x = self.aa_encoder(disp, pos, valid, bos, rot, batch.agent_type, src, dst, self.local_radius)
        x = self.temporal_encoder(x, valid)
        ln = batch.lanes
        x = self.al_encoder(x, pose[:, :2], rot, ln.position.to(pos.dtype), ln.delta.to(pos.dtype),
                            ln.is_intersection, ln.turn, ln.traffic_control, ln.kind, ln.edge_index[0],
                            ln.edge_index[1], self.local_radius)
        gs, gd = radius_pairs(pose[:, :2], valid[:, -1], src, dst, None)
        g = self.global_interactor(x, pose, rot, gs, gd)
        loc, scale, pi = self.decoder(x, g)
        return loc, scale, pi, rot

    def forward_batch(self, batch: SceneGraphBatch, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """[A, K, F, 2] scene-frame trajectories of every agent and [A, K] mode probabilities."""
        loc, _, pi, rot = self.encode(batch)
        traj = from_frame(loc, rot[:, None, None]) + batch.pose[:, None, None, :2]
        return traj, torch.softmax(pi, dim=-1)

    def loss(self, batch: SceneGraphBatch, generator: torch.Generator | None = None) -> Tensor:
        """Laplace NLL of the best mode + soft-target cross-entropy of the mode logits (module doc)."""
        loc, scale, pi, rot = self.encode(batch)
        return hivt_loss(loc, scale, pi, to_frame(batch.future - batch.pose[:, None, :2], rot[:, None]),
                         batch.future_mask)

    def configure_optimizers(self, optim: Mapping[str, Any]) -> Any:
        """AdamW with weight decay on Linear / attention weights only, cosine annealing over
        ``optim["T_max"]`` epochs (the official recipe: lr 5e-4, weight decay 1e-4, T_max 64;
        T_max null: constant lr)."""
        decay, no_decay = [], []
        for mod in self.modules():
            for pname, p in mod.named_parameters(recurse=False):
                if pname.endswith("weight") and isinstance(mod, (nn.Linear, nn.MultiheadAttention)):
                    decay.append(p)  # Linear weights and the attention's in_proj_weight
                else:
                    no_decay.append(p)
        lr, wd = float(optim.get("lr", 5e-4)), float(optim.get("weight_decay", 1e-4))
        opt = torch.optim.AdamW([{"params": decay, "weight_decay": wd}, {"params": no_decay, "weight_decay": 0.0}],
                                lr=lr, weight_decay=wd)
        t_max = optim.get("T_max", 64)
        if not t_max:
            return opt
        return {"optimizer": opt,
                "lr_scheduler": torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=int(t_max), eta_min=0.0)}

    # --- the Predictor protocol -------------------------------------------------------------------
    def predict(self, obs: Observation) -> Prediction:
        """World-frame [S, N, K, F, 2] for every row with history, modes sorted by probability."""
        from wm_bench.models.scene_adapt import predict_via_scene_graph

        return predict_via_scene_graph(self, obs)


def hivt_loss(loc: Tensor, scale: Tensor, logits: Tensor, target: Tensor, mask: Tensor) -> Tensor:
    """HiVT's loss for loc, scale [A, K, F, 2], logits [A, K] against target [A, F, 2] (same frame)
    at the valid steps mask [A, F]: Laplace NLL (log 2b + |y - mu| / b, averaged over valid steps and
    both coordinates) of each agent's best mode (least summed L2 over its valid steps) plus the
    soft-target cross-entropy of the logits, target softmax(-L2 sum / valid steps) over modes."""
    m = mask.to(loc.dtype)
    l2 = (torch.linalg.vector_norm(loc - target.unsqueeze(1), dim=-1) * m.unsqueeze(1)).sum(-1)  # [A, K]
    has = mask.any(dim=1)
    if not bool(has.any()):
        return (loc.sum() + scale.sum() + logits.sum()) * 0.0
    best = l2.argmin(dim=1)
    ar = torch.arange(loc.shape[0], device=loc.device)
    mu, b = loc[ar, best], scale[ar, best]  # [A, F, 2]
    nll = torch.log(2.0 * b) + (target - mu).abs() / b
    reg = nll[mask].mean()
    steps = mask.sum(dim=1)[has].to(loc.dtype)
    soft = torch.softmax(-l2[has] / steps.unsqueeze(-1), dim=-1).detach()
    cls = (-soft * torch.log_softmax(logits[has], dim=-1)).sum(-1).mean()
    return reg + cls
