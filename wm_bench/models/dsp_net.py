"""DSP's network and loss (Zhang, Li, Chen, Shen, IROS 2022, "Trajectory Prediction with Graph-based
Dual-scale Context Fusion"; spec/predictors.md 3.10) in plain PyTorch, decoding every agent of a
scene in one forward pass.

Inputs are flat over the scenes of a batch, each scene in its own *scene frame* (origin at the
centre agent's last observed position, +x along its heading; `wm_bench.data.scene_batch`):

- actors [A, 7, T]: `dsp_actor_features` (x, y, vx, vy, pad flag, dt, t/T per step), actor_ctrs
  [A, 2] the last valid positions, actor_scene [A] int64 (rows of a scene contiguous, in order);
- lanes: the lane-segment (LS) layer, a `LaneNodesLike` (`LaneNodesBatch`; the first
  `ls_scales` (4) pre/suc scales are used, plus left/right);
- da: the drivable-area (DA) layer, a `DAGridLike` (`wm_bench.data.da_grid.DAGridBatch`): 1 m
  cells, their history occupancy, multi-scale lattice edges (both directions, no self-loops: the
  max-pool here includes the cell itself, which is DSP's self-loop) and DA2LS (cell, node) pairs.

The encoder is the spec's: ActorInput (LaneGCN's ActorNet on 7 channels), LSInput (LaneGCN's
MapNet with 2 LaneConv layers over 4 scales), Actor2LS (meta fusion + 2 `Att` within 7 m), LS2LS
(2 LaneConv), DAInput (LinearRes 22 -> 32 and 2 x 4 max-pool `GraphAggregation` blocks, one per
scale), DA -> LS (2 `GraphAtt`), LS2LS_f (4 LaneConv), LS -> DA (2 `GraphAtt`), DA2DA (2 x 4
aggregation blocks), LS2Actor (2 `Att` within 6 m), A2A (2 `Att` within 100 m).

Decoding, for many target agents at once (DSP decodes one target, in its own rotated frame; here
every decoded agent b of a scene shares the scene frame, with no per-target rotation, as this
repo's LaneGCN does; goals and trajectories are offsets from b's last position):

1. candidates: the DA cells of b's scene within `goal_radius` (60 m) of b's last position, as
   (target, cell) pairs;
2. goal classifier: per pair, the embedding e = DA feature + W_a x_b + W_p (cell - p_b) / 10 (the
   target's actor feature and the relative position tell the pair apart: DSP's DA features are
   already target-centric) through an MLP n_da -> n_da/2 -> n_da/4 -> 1 (32 -> 16 -> 8 -> 1) and a
   sigmoid. Its first layer is applied per cell, per target and per pair and then summed (it is
   linear in e), which equals applying it to e;
3. the top `num_candidates` (200) pairs of each target by score (fewer where b has fewer cells:
   padded [B, C] tensors with a mask), GoalGenerator: a kernel-1 conv 35 -> 32 over [relative
   coordinate / 10, score (no gradient), e], 2 transformer encoder layers (2 heads, dropout 0.1)
   across the candidates, K `GoalDecoder`s (per-candidate conv, global max-pool, a logit per
   candidate) each a softmax weighting over the candidates: goal = the weighted mean of their
   relative coordinates;
4. TrajCompletor: concat(x_b, goal) -> LinearRes(130 -> 128) -> Linear(128 -> F * 5) =
   (mu_x, mu_y, log sigma_x, log sigma_y, atanh rho) per step; sigma = exp, rho = tanh.

Training conditions the completor on the ground-truth goal (the endpoint); inference on the K
predicted goals, with the final point overwritten by the goal. A mode's score is the classifier's
value at the candidate cell nearest its goal plus the values of that cell's stride-1 neighbours
(a 1-hop sum, over the neighbours that are candidates of b); probabilities are the softmax of the
scores, and modes are sorted by probability. Rows that are not decoded (no history, or no DA cell
within `goal_radius`) get their last position repeated with uniform probabilities.

`dsp_loss` is 0.2 L_reg + 0.8 (0.8 L_goal_cls + 0.2 L_goal_reg): the bivariate-Gaussian NLL of the
GT-goal-conditioned trajectory over the valid future steps; a CenterNet-variant focal loss over the
target's candidate pairs (Gaussian label of the distance to the GT endpoint, sigma 2 m; positives
label > 0.85, else the nearest cell; alpha 2, beta 4; positives weighted `cls_pos_weight` (0.5)
and negatives 1 - that; divided by the number of positives); a winner-take-all smooth-L1 of the
Euclidean error of the best of the K goals. Targets whose last future frame is not valid are
skipped (the goal is the position at the horizon: a truncated future has none), as are targets
without a candidate cell.

At n_actor = n_ls = 128, n_da = 32 the network has 3,252,829 parameters (the released 3,246,188 +
0.2 %; `parameter_split` follows the spec's split: GraphAtt is written to the spec's block sizes,
not copied; the goal classifier's actor and position projections (4.2K) are this design's).

Where this departs from DSP, on purpose (besides the multi-target decoding above):
- the TrajCompletor's mean is an offset from the straight line to its goal, mu_t = (t / F) goal +
  10 o_t (the goal enters as goal / 10): LinearRes's GroupNorm keeps the goal's direction but
  hardly its magnitude, and without the ramp the means fit far more slowly;
- relative coordinates enter the goal networks in units of 10 m (`COORD_SCALE`); the classifier's
  last bias starts at -2.19 (a 0.1 prior, CenterNet's focal-loss init); the score fed to the
  GoalGenerator carries no gradient (the classifier learns from its focal loss only);
- the max-pool neighbourhood and the candidate layout are padded tables (`pool_table`, one [B, W]
  row of scene cells per target) gathered with ``index_select`` instead of scatter_max over edge
  lists: the same maxima (a test checks `scatter_max`), several times faster on the CPU;
- the transformer layer is written on `F.scaled_dot_product_attention` (`EncoderLayer`, the
  parameters of ``nn.TransformerEncoderLayer``); the K GoalDecoders run batched (`GoalGenerator.decode`);
  GraphAtt forms its per-pair products in the narrower of its two widths (the same values).

A = actors, T = history steps, S = scenes, N = LS nodes, M = DA cells, P = pairs, B = decoded
targets, C = candidates per target, K = modes, F = future steps.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from wm_bench.models.cpu_linear import Dense, linear
from wm_bench.models.graph_ops import scatter_max, scatter_sum, segment_softmax
from wm_bench.models.lanegcn_net import (Att, LaneConv, LaneEdges, LaneNodesLike, Linear, LinearRes, MapNet, Res1d,
                                         ActorNet, GroupNorm1, count_parameters, scene_radius_pairs, stacked_edges)

# The official config: fusion radii (m), the goal label and the loss weights.
ACTOR2LS_DIST = 7.0
LS2ACTOR_DIST = 6.0
ACTOR2ACTOR_DIST = 100.0
GOAL_RADIUS = 60.0
NUM_CANDIDATES = 200
GOAL_SIGMA, POS_TH, FOCAL_ALPHA, FOCAL_BETA, CLS_POS_WEIGHT = 2.0, 0.85, 2.0, 4.0, 0.5
REG_COEF, GOAL_COEF, GOAL_CLS_COEF, GOAL_REG_COEF = 0.2, 0.8, 0.8, 0.2
COORD_SCALE = 10.0  # relative coordinates enter the goal networks in units of 10 m
CLS_PRIOR_BIAS = -2.19  # the classifier's initial logit: a 0.1 prior, CenterNet's focal-loss init


class DAGridLike(Protocol):
    """What the network reads of a drivable-area grid batch (`DAGridBatch` is one).

    ctrs [M, 2] float (scene frames); occupancy [M, T] bool; edges: per lattice stride a [2, E_s]
    int64 (row 0 receiving cell, row 1 sending cell; both directions, no self-loops); da2ls [2, P]
    (cell, LS node); batch [M] int64 (non-decreasing); num_cells [S]. Indices offset across the batch.
    """

    ctrs: Tensor
    occupancy: Tensor
    edges: tuple[Tensor, ...]
    da2ls: Tensor
    batch: Tensor
    num_cells: Tensor


class _FirstScales(NamedTuple):
    """The lane edge sets `stacked_edges` reads, with only the first scales of pre/suc."""

    ctrs: Tensor
    pre: tuple[Tensor, ...]
    suc: tuple[Tensor, ...]
    left: Tensor
    right: Tensor


# --- features --------------------------------------------------------------------------------------
def dsp_actor_features(positions: Tensor, mask: Tensor, dt: float | Tensor) -> tuple[Tensor, Tensor]:
    """DSP's actor input from scene-frame histories.

    Args:
        positions: [A, T, 2] (anything where not `mask`); mask: [A, T] bool; dt: the frame period
            (s), a float or [A].

    Returns:
        feats [A, 7, T]: per step x, y, vx, vy, pad, dt, t / T. A step that is not valid takes the
        position of the nearest valid step (the earlier one on a tie) and pad 1; velocities are the
        finite differences of the filled track divided by dt (step 0 copies step 1's); a row
        without any valid step is all zero but for pad, dt and t / T.
        ctrs [A, 2]: the position at the last valid step (0 for a row without one).
    """
    A, T = mask.shape
    dev, dtype = positions.device, positions.dtype
    t = torch.arange(T, device=dev)
    prev = torch.where(mask, t, -1).cummax(dim=1).values  # last valid step <= t (-1: none)
    nxt = torch.where(mask, t, T).flip(1).cummin(dim=1).values.flip(1)  # first valid step >= t (T: none)
    use_prev = (prev >= 0) & ((nxt >= T) | (t[None] - prev <= nxt - t[None]))
    src = torch.where(use_prev, prev, nxt).clamp(0, T - 1)
    has = mask.any(dim=1)
    pos = positions.gather(1, src[..., None].expand(A, T, 2))
    pos = torch.where(has[:, None, None], pos, torch.zeros((), dtype=dtype, device=dev))
    dt_a = torch.as_tensor(dt, dtype=dtype, device=dev).expand(A)
    vel = torch.zeros_like(pos)
    if T > 1:
        vel[:, 1:] = (pos[:, 1:] - pos[:, :-1]) / dt_a[:, None, None]
        vel[:, 0] = vel[:, 1]
    pad = (~mask).to(dtype)
    feats = torch.cat([pos, vel, pad[..., None], dt_a[:, None, None].expand(A, T, 1),
                       (t.to(dtype) / T)[None, :, None].expand(A, T, 1)], -1).transpose(1, 2).contiguous()
    last = torch.where(mask, t, -1).max(dim=1).values.clamp(min=0)
    ctrs = pos.gather(1, last[:, None, None].expand(A, 1, 2))[:, 0]
    return feats, ctrs


# --- index ops -------------------------------------------------------------------------------------
def neighbour_table(edges: Tensor, num: int) -> Tensor:
    """[num, D] sending cells of each receiving cell of `edges` [2, E] (row 0 receiving), padded
    with -1; D = the largest in-degree. Loop-free: edges sorted by receiver (a no-op when they are)."""
    dst, src = edges[0], edges[1]
    if dst.numel() > 1 and bool((dst[1:] < dst[:-1]).any()):
        dst, order = torch.sort(dst, stable=True)
        src = src[order]
    deg = torch.bincount(dst, minlength=num)
    D = int(deg.max()) if dst.numel() else 0
    rank = torch.arange(dst.shape[0], device=dst.device) - (torch.cumsum(deg, 0) - deg).index_select(0, dst)
    table = torch.full((num * D,), -1, dtype=torch.int64, device=dst.device)
    table.scatter_(0, dst * D + rank, src)
    return table.view(num, D)


def pool_table(neighbours: Tensor) -> Tensor:
    """[num, 1 + D] the max-pool neighbourhood of every cell from its `neighbour_table` [num, D]:
    itself (DSP's self-loop), then its sending cells, padded with itself (which changes no maximum)."""
    self_idx = torch.arange(neighbours.shape[0], device=neighbours.device)[:, None]
    return torch.cat([self_idx, torch.where(neighbours >= 0, neighbours, self_idx)], 1)


def first_cells(batch: Tensor, num_scenes: int) -> Tensor:
    """[S] the first row of each scene in a non-decreasing batch vector [M]."""
    n = torch.bincount(batch, minlength=num_scenes)
    return torch.cumsum(n, 0) - n


def scene_cell_table(batch: Tensor, num_scenes: int) -> Tensor:
    """[S, W] the rows of each scene of a non-decreasing batch vector [M], padded with -1
    (W = the largest scene)."""
    n = torch.bincount(batch, minlength=num_scenes)
    W = int(n.max()) if batch.numel() else 0
    first = torch.cumsum(n, 0) - n
    table = torch.full((num_scenes, W), -1, dtype=torch.int64, device=batch.device)
    rows = torch.arange(batch.shape[0], device=batch.device)
    table[batch, rows - first[batch]] = rows
    return table


def scene_columns(table: Tensor, scene: Tensor, ctrs: Tensor, fill: Tensor) -> tuple[Tensor, Tensor]:
    """For queries of scenes `scene` [B]: the cells of their scene, cols [B, W] (`scene_cell_table`
    rows, -1 padded), and their positions [B, W, 2] from `ctrs` [M, 2] (padding at the query's own
    position `fill` [B, 2])."""
    cols = table.index_select(0, scene)
    pos = ctrs.index_select(0, cols.clamp(min=0).reshape(-1)).view(*cols.shape, 2)
    return cols, torch.where(cols[..., None] >= 0, pos, fill[:, None])


# --- layers ----------------------------------------------------------------------------------------
class LinearResIO(nn.Module):
    """LaneGCN's LinearRes with a Linear + GN shortcut when the widths differ (DSP's LinearRes)."""

    def __init__(self, n_in: int, n_out: int) -> None:
        super().__init__()
        self.linear1, self.linear2 = Dense(n_in, n_out, bias=False), Dense(n_out, n_out, bias=False)
        self.norm1, self.norm2 = GroupNorm1(n_out), GroupNorm1(n_out)
        self.transform = (nn.Sequential(Dense(n_in, n_out, bias=False), GroupNorm1(n_out))
                          if n_in != n_out else None)

    def forward(self, x: Tensor) -> Tensor:
        out = self.norm1.rows(self.linear1(x), relu=True)
        return self.norm2.rows(self.linear2(out), relu=True, residual=x if self.transform is None else self.transform(x))


class DSPActorNet(ActorNet):
    """LaneGCN's ActorNet (Res1d groups + FPN) on `in_channels` (7) input channels."""

    def __init__(self, n_actor: int = 128, channels: tuple[int, ...] = (32, 64, 128), in_channels: int = 7) -> None:
        super().__init__(n_actor, channels)
        self.groups[0][0] = Res1d(in_channels, channels[0])


class GraphAggregation(nn.Module):
    """DSP's GraphAggregationBlock: the context (Linear + GN + ReLU) max-pooled over each cell's
    neighbourhood (itself and its incoming edges), concatenated with the cell, then Linear + GN +
    ReLU, Linear + GN, the residual and a ReLU."""

    def __init__(self, n: int) -> None:
        super().__init__()
        self.ctx = Linear(n, n)
        self.fuse = Linear(2 * n, n)
        self.out = Linear(n, n, act=False)

    def forward(self, x: Tensor, table: Tensor) -> Tensor:
        """x [M, n]; table [M, 1 + D] (`pool_table`)."""
        M, n = x.shape
        h = self.ctx(x)
        pooled = h.index_select(0, table.reshape(-1)).view(M, table.shape[1], n).amax(dim=1)
        w = self.fuse.linear.weight  # [n, 2n]: columns (cell, pooled); the concatenation applied in two parts
        y = self.fuse.norm.rows(linear(x, w[:, :n]) + linear(pooled, w[:, n:]), relu=True)
        return self.out.norm.rows(self.out.linear(y), relu=True, residual=x)


class GraphAtt(nn.Module):
    """Cross-layer attention (DSP's CrossLayerAggregator block): every receiving node i gathers its
    sending nodes j over the pairs (i, j).

    ctx = relu(GN(W_c s_j)); score_ij = LeakyReLU_0.1(<W_q x_i, W_k ctx_j> / sqrt(n_dst)), softmax
    over the pairs of each i; x = relu(x + GN(W_o sum_j a_ij W_v ctx_j)); then LinearRes(n_dst). A
    node without pairs keeps the residual path (its aggregate is 0).
    """

    def __init__(self, n_dst: int, n_src: int) -> None:
        super().__init__()
        self.ctx = Linear(n_src, n_src)
        self.query = Dense(n_dst, n_dst, bias=False)
        self.key = Dense(n_src, n_dst, bias=False)
        self.value = Dense(n_src, n_dst, bias=False)
        self.out = Linear(n_dst, n_dst, act=False)
        self.ffn = LinearRes(n_dst)

    def forward(self, x: Tensor, src: Tensor, di: Tensor, si: Tensor) -> Tensor:
        """x [Nd, n_dst] receiving nodes, src [Ns, n_src] sending nodes, pairs di / si [P]."""
        Nd, n_dst = x.shape
        ctx = self.ctx(src)
        q = self.query(x)
        if ctx.shape[1] < n_dst:
            # Per pair in the narrower sending width: <q, W_k c> = <W_k^T q, c>, sum a W_v c = W_v sum a c.
            qk = linear(q, self.key.weight.t())  # [Nd, n_src]
            score = (qk.index_select(0, di) * ctx.index_select(0, si)).sum(-1)
            a = segment_softmax(F.leaky_relu(score / math.sqrt(n_dst), 0.1), di, Nd)
            agg = linear(scatter_sum(a[:, None] * ctx.index_select(0, si), di, Nd), self.value.weight)
        else:
            k, v = self.key(ctx), self.value(ctx)
            score = (q.index_select(0, di) * k.index_select(0, si)).sum(-1)
            a = segment_softmax(F.leaky_relu(score / math.sqrt(n_dst), 0.1), di, Nd)
            agg = scatter_sum(a[:, None] * v.index_select(0, si), di, Nd)
        return self.ffn(self.out.norm.rows(self.out.linear(agg), relu=True, residual=x))


class GoalDecoder(nn.Module):
    """One goal: per-candidate conv (n -> n/2, GN, ReLU), a global max-pool over the candidates,
    concatenated back, Linear + ReLU and a logit per candidate."""

    def __init__(self, n: int) -> None:
        super().__init__()
        h = max(n // 2, 1)
        self.conv = Linear(n, h)
        self.agg = Dense(2 * h, h)
        self.logit = Dense(h, 1)

    def forward(self, f: Tensor, valid: Tensor) -> Tensor:
        """f [B, C, n], valid [B, C] -> logits [B, C] (-inf where not valid)."""
        B, C, n = f.shape
        h = self.conv(f.reshape(B * C, n)).view(B, C, -1)
        g = h.masked_fill(~valid[..., None], float("-inf")).amax(dim=1)  # [B, h]
        h = F.relu(self.agg(torch.cat([h, g[:, None].expand_as(h)], -1)))
        return self.logit(h)[..., 0].masked_fill(~valid, float("-inf"))


class GoalClassifier(nn.Module):
    """The pair embedding e = DA feature + W_a x + W_p r (r = cell - target, / 10) and the MLP
    n -> n/2 -> n/4 -> 1 on it (a logit; the score is its sigmoid)."""

    def __init__(self, n_actor: int, n_da: int) -> None:
        super().__init__()
        self.actor = Dense(n_actor, n_da, bias=False)
        self.pos = Dense(2, n_da)
        h1, h2 = max(n_da // 2, 1), max(n_da // 4, 1)
        self.mlp = nn.Sequential(Dense(n_da, h1), nn.ReLU(), Dense(h1, h2), nn.ReLU(), Dense(h2, 1))
        nn.init.constant_(self.mlp[4].bias, CLS_PRIOR_BIAS)

    def embed(self, da: Tensor, xa: Tensor, rel: Tensor) -> Tensor:
        """e [..., n_da] from DA features, projected-or-raw actor features and r (all broadcast)."""
        return da + self.actor(xa) + self.pos(rel / COORD_SCALE)

    def pair_logits(self, da: Tensor, x: Tensor, pt: Tensor, pc: Tensor, rel: Tensor) -> Tensor:
        """Logits [P] of pairs (target pt, cell pc) with relative positions rel [P, 2]: the first MLP
        layer applied per cell / target / pair and summed (it is linear in e)."""
        first = self.mlp[0]
        w = first.weight  # [h1, n_da]
        cell = linear(da, w)  # [M, h1]
        tgt = linear(self.actor(x), w) + (first.bias + w @ self.pos.bias)  # [B, h1]
        wp = w @ self.pos.weight / COORD_SCALE  # [h1, 2]
        h = torch.addmm(cell.index_select(0, pc) + tgt.index_select(0, pt), rel, wp.t())
        h = F.relu(self.mlp[2](F.relu(h)))
        return self.mlp[4](h)[:, 0]


class EncoderLayer(nn.Module):
    """A post-norm transformer encoder layer (``nn.TransformerEncoderLayer``'s layout, ReLU, the same
    parameters) on `F.scaled_dot_product_attention`, whose masked CPU kernel is several times
    faster than the module's masked softmax."""

    def __init__(self, d: int, heads: int, ff: int, dropout: float) -> None:
        super().__init__()
        if d % heads:
            raise ValueError(f"width {d} is not a multiple of {heads} heads")
        self.heads, self.dropout = heads, dropout
        self.in_proj = Dense(d, 3 * d)
        self.out_proj = Dense(d, d)
        self.linear1, self.linear2 = Dense(d, ff), Dense(ff, d)
        self.norm1, self.norm2 = nn.LayerNorm(d), nn.LayerNorm(d)

    def forward(self, x: Tensor, mask: Tensor | None) -> Tensor:
        """x [B, C, d]; mask None or [B, 1, 1, C] bool (True: a key to attend)."""
        B, C, d = x.shape
        p = self.dropout if self.training else 0.0
        q, k, v = self.in_proj(x).view(B, C, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        a = F.scaled_dot_product_attention(q, k, v, attn_mask=mask, dropout_p=p)
        x = self.norm1(x + F.dropout(self.out_proj(a.transpose(1, 2).reshape(B, C, d)), p, self.training))
        h = F.dropout(F.relu(self.linear1(x)), p, self.training)
        return self.norm2(x + F.dropout(self.linear2(h), p, self.training))


class GoalGenerator(nn.Module):
    """conv1d (kernel 1) over [coordinate, score, pair embedding], transformer encoder layers across
    the candidates, K `GoalDecoder`s: goals [B, K, 2] as softmax-weighted means of the candidates."""

    def __init__(self, n_da: int = 32, num_modes: int = 6, heads: int = 2, layers: int = 2, ff: int = 256,
                 dropout: float = 0.1) -> None:
        super().__init__()
        self.input = Dense(n_da + 3, n_da)
        self.encoder = nn.ModuleList(EncoderLayer(n_da, heads, ff, dropout) for _ in range(layers))
        self.decoders = nn.ModuleList(GoalDecoder(n_da) for _ in range(num_modes))

    def forward(self, rel: Tensor, score: Tensor, emb: Tensor, valid: Tensor) -> tuple[Tensor, Tensor]:
        """rel [B, C, 2] (m), score [B, C], emb [B, C, n_da], valid [B, C] (each row has a valid
        entry) -> goals [B, K, 2] (m, relative) and weights [B, K, C]."""
        f = F.relu(self.input(torch.cat([rel / COORD_SCALE, score[..., None], emb], -1)))
        mask = None if bool(valid.all()) else valid[:, None, None, :]
        for layer in self.encoder:
            f = layer(f, mask)
        w = torch.softmax(self.decode(f, valid), dim=-1)  # [B, K, C]
        return w @ rel, w

    def decode(self, f: Tensor, valid: Tensor) -> Tensor:
        """The K `GoalDecoder`s at once (their weights stacked; equal to ``dec(f, valid)`` each):
        f [B, C, n] -> logits [B, K, C]."""
        B, C, n = f.shape
        decs = list(self.decoders)
        K, h = len(decs), decs[0].conv.linear.out_features
        w1 = torch.cat([d.conv.linear.weight for d in decs])  # [K h, n]
        g1 = torch.stack([d.conv.norm.weight for d in decs])
        b1 = torch.stack([d.conv.norm.bias for d in decs])
        z = F.layer_norm(linear(f.reshape(B * C, n), w1).view(B, C, K, h), (h,))
        z = F.relu(z * g1 + b1)  # [B, C, K, h]
        pooled = z.masked_fill(~valid[:, :, None, None], float("-inf")).amax(dim=1)  # [B, K, h]
        wa = torch.stack([d.agg.weight for d in decs])  # [K, h, 2h]: columns (own, pooled)
        ba = torch.stack([d.agg.bias for d in decs])
        own = torch.einsum("bckh,koh->bcko", z, wa[:, :, :h])
        glob = torch.einsum("bkh,koh->bko", pooled, wa[:, :, h:]) + ba
        z = F.relu(own + glob[:, None])
        wl = torch.stack([d.logit.weight[0] for d in decs])  # [K, h]
        bl = torch.cat([d.logit.bias for d in decs])
        logit = (z * wl).sum(-1) + bl  # [B, C, K]
        return logit.transpose(1, 2).masked_fill(~valid[:, None], float("-inf"))


class TrajCompletor(nn.Module):
    """concat(actor feature, goal) -> LinearRes(n + 2 -> n) -> Linear(n -> F * 5): per step
    (mu_x, mu_y, sigma_x, sigma_y, rho), sigma = exp (clamped), rho = tanh."""

    def __init__(self, n_actor: int = 128, fut_len: int = 30) -> None:
        super().__init__()
        self.fut_len = fut_len
        self.res = LinearResIO(n_actor + 2, n_actor)
        self.out = Dense(n_actor, fut_len * 5)

    def forward(self, x: Tensor, goal: Tensor) -> Tensor:
        """x [B, n], goal [B, K, 2] relative -> [B, K, F, 5] (mu relative, sigma, rho)."""
        B, K = goal.shape[:2]
        h = torch.cat([x[:, None].expand(B, K, x.shape[1]), goal / COORD_SCALE], -1).reshape(B * K, -1)
        o = self.out(self.res(h)).view(B, K, self.fut_len, 5)
        sigma = torch.exp(o[..., 2:4].clamp(-7.0, 7.0))
        rho = torch.tanh(o[..., 4:5]) * (1.0 - 1e-4)
        # The mean is an offset from the straight line to the goal (GroupNorm in LinearRes keeps the
        # goal's direction but hardly its magnitude: without this the means fit slowly).
        ramp = torch.arange(1, self.fut_len + 1, device=goal.device, dtype=goal.dtype) / self.fut_len
        mu = ramp[:, None] * goal[:, :, None] + o[..., :2] * COORD_SCALE
        return torch.cat([mu, sigma, rho], -1)


# --- the network -----------------------------------------------------------------------------------
class DSPEncoding(NamedTuple):
    """The encoder's output: actor features [A, n_actor], DA features [M, n_da], the DA ctrs [M, 2]
    in the network's dtype, and the stride-1 neighbour table [M, D] (-1 padded) for mode scores."""

    actors: Tensor
    da: Tensor
    da_ctrs: Tensor
    neighbours: Tensor


class DSPCandidates(NamedTuple):
    """Goal candidates of targets `rows` [B] (actor rows): pairs pt [P] (index into rows, sorted),
    pc [P] (cell), rel [P, 2] (cell - target), logit [P]; pair [B, W] the pair index of each cell of
    the target's scene, by its offset from the scene's first cell (-1: not a pair); the top C of
    each target: cand [B, C] pair index, valid [B, C]; goals [B, K, 2] (relative) from the
    GoalGenerator."""

    rows: Tensor
    pt: Tensor
    pc: Tensor
    rel: Tensor
    logit: Tensor
    pair: Tensor
    cand: Tensor
    valid: Tensor
    goals: Tensor


class DSPOutput(NamedTuple):
    """traj [A, K, F, 2] scene-frame positions; prob [A, K] (sorted, descending); goals [A, K, 2]
    scene frame; dist [A, K, F, 5] (mu relative to the actor, sigma, rho); decoded [A] bool."""

    traj: Tensor
    prob: Tensor
    goals: Tensor
    dist: Tensor
    decoded: Tensor


class DSPTrainOutput(NamedTuple):
    """What `dsp_loss` reads: candidates (pairs, logits, predicted goals) of the targets, their
    GT-goal-conditioned trajectory distributions dist [B, F, 5] and GT goals [B, 2] (relative)."""

    candidates: DSPCandidates
    dist: Tensor
    goal_gt: Tensor


class DSPNet(nn.Module):
    """The whole network (module doc for inputs, frames and outputs).

    Args:
        n_actor, n_ls, n_da: widths (128, 128, 32 in the published model).
        actor_channels: ActorInput's group widths (32, 64, 128).
        obs_len, fut_len, num_modes: T (the DA feature is 2 + T wide), F, K.
        ls_scales: pre/suc scales of the LS layer used (4; the batch must have at least as many).
        da_scales: lattice strides of the DA layer used (4: 1, 2, 4, 8).
        actor2ls_dist, ls2actor_dist, actor2actor_dist: fusion radii (m).
        goal_radius: candidate cells within this distance (m) of a target; num_candidates: top C.
        goal_heads, goal_layers, goal_ff, dropout: the GoalGenerator's transformer.
    """

    def __init__(self, n_actor: int = 128, n_ls: int = 128, n_da: int = 32,
                 actor_channels: tuple[int, ...] = (32, 64, 128), obs_len: int = 20, fut_len: int = 30,
                 num_modes: int = 6, ls_scales: int = 4, da_scales: int = 4, actor2ls_dist: float = ACTOR2LS_DIST,
                 ls2actor_dist: float = LS2ACTOR_DIST, actor2actor_dist: float = ACTOR2ACTOR_DIST,
                 goal_radius: float = GOAL_RADIUS, num_candidates: int = NUM_CANDIDATES, goal_heads: int = 2,
                 goal_layers: int = 2, goal_ff: int = 256, dropout: float = 0.1) -> None:
        super().__init__()
        if ls2actor_dist > actor2ls_dist:
            raise ValueError("ls2actor_dist must not exceed actor2ls_dist (LS2Actor pairs are a subset of Actor2LS's)")
        self.obs_len, self.fut_len, self.num_modes = int(obs_len), int(fut_len), int(num_modes)
        self.ls_scales, self.da_scales = int(ls_scales), int(da_scales)
        self.actor2ls_dist, self.ls2actor_dist = float(actor2ls_dist), float(ls2actor_dist)
        self.actor2actor_dist, self.goal_radius = float(actor2actor_dist), float(goal_radius)
        self.num_candidates = int(num_candidates)
        self.actor_input = DSPActorNet(n_actor, tuple(actor_channels), 7)
        self.ls_input = MapNet(n_ls, self.ls_scales, 2)
        self.a2ls_meta = Linear(n_ls + 4, n_ls)
        self.a2ls = nn.ModuleList(Att(n_ls, n_actor) for _ in range(2))
        self.ls2ls = LaneConv(n_ls, self.ls_scales, 2)
        self.da_input = LinearResIO(2 + self.obs_len, n_da)
        self.da_blocks = nn.ModuleList(GraphAggregation(n_da) for _ in range(2 * self.da_scales))
        self.da2ls = nn.ModuleList(GraphAtt(n_ls, n_da) for _ in range(2))
        self.ls2ls_f = LaneConv(n_ls, self.ls_scales, 4)
        self.ls2da = nn.ModuleList(GraphAtt(n_da, n_ls) for _ in range(2))
        self.da2da = nn.ModuleList(GraphAggregation(n_da) for _ in range(2 * self.da_scales))
        self.ls2a = nn.ModuleList(Att(n_actor, n_ls) for _ in range(2))
        self.a2a = nn.ModuleList(Att(n_actor, n_actor) for _ in range(2))
        self.goal_cls = GoalClassifier(n_actor, n_da)
        self.goal_gen = GoalGenerator(n_da, self.num_modes, goal_heads, goal_layers, goal_ff, dropout)
        self.completor = TrajCompletor(n_actor, self.fut_len)

    # -- encoder ------------------------------------------------------------------------------------
    def encode(self, actors: Tensor, actor_ctrs: Tensor, actor_scene: Tensor, lanes: LaneNodesLike,
               da: DAGridLike) -> DSPEncoding:
        if len(lanes.pre) < self.ls_scales or len(lanes.suc) < self.ls_scales:
            raise ValueError(f"DSPNet uses {self.ls_scales} LS scales, the lane nodes have {len(lanes.pre)}")
        if len(da.edges) < self.da_scales:
            raise ValueError(f"DSPNet uses {self.da_scales} DA strides, the grid has {len(da.edges)}")
        if da.occupancy.shape[1] != self.obs_len:
            raise ValueError(f"DA occupancy has {da.occupancy.shape[1]} steps, the model {self.obs_len}")
        dtype = actors.dtype
        S = int(lanes.num_nodes.shape[0])
        if int(da.num_cells.shape[0]) != S:
            raise ValueError(f"the DA grid has {int(da.num_cells.shape[0])} scenes, the lane nodes {S}")
        if actor_scene.numel() and int(actor_scene.max()) >= S:
            raise ValueError(f"actor_scene holds scene {int(actor_scene.max())}, the lane batch has {S} scenes")
        ctrs, feats = lanes.ctrs.to(dtype), lanes.feats.to(dtype)
        da_ctrs = da.ctrs.to(dtype)
        M = int(da_ctrs.shape[0])
        # The CPU inference path of LaneGCN: one sparse product per LaneConv layer.
        sparse = actors.device.type == "cpu" and dtype == torch.float32 and not torch.is_grad_enabled()
        edges: LaneEdges = stacked_edges(_FirstScales(lanes.ctrs, tuple(lanes.pre[:self.ls_scales]),
                                                      tuple(lanes.suc[:self.ls_scales]), lanes.left, lanes.right),
                                         sparse, dtype)
        neighbours = [neighbour_table(da.edges[s], M) for s in range(self.da_scales)]
        tables = [pool_table(nb) for nb in neighbours]
        cell_i, node_i = da.da2ls[0], da.da2ls[1]

        x = self.actor_input(actors)
        ls = self.ls_input(ctrs, feats, edges)
        ni, ai = scene_radius_pairs(ctrs, lanes.batch, actor_ctrs, actor_scene, S, self.actor2ls_dist)
        d = ctrs[ni] - actor_ctrs[ai]
        near = (d * d).sum(-1) <= self.ls2actor_dist ** 2
        order = torch.argsort(ai[near] * max(ctrs.shape[0], 1) + ni[near])
        l2a_a, l2a_n = ai[near][order], ni[near][order]
        aa_i, aa_j = scene_radius_pairs(actor_ctrs, actor_scene, actor_ctrs, actor_scene, S, self.actor2actor_dist)

        meta = torch.cat([lanes.turn, lanes.control[:, None], lanes.intersect[:, None]], 1).to(dtype)
        ls = self.a2ls_meta(torch.cat([ls, meta], 1))
        for att in self.a2ls:
            ls = att(ls, ctrs, x, actor_ctrs, ni, ai)
        ls = self.ls2ls(ls, edges)

        g = self.da_input(torch.cat([da_ctrs, da.occupancy.to(dtype)], 1))
        for i, blk in enumerate(self.da_blocks):
            g = blk(g, tables[i % self.da_scales])
        for att in self.da2ls:
            ls = att(ls, g, node_i, cell_i)
        ls = self.ls2ls_f(ls, edges)
        for att in self.ls2da:
            g = att(g, ls, cell_i, node_i)
        for i, blk in enumerate(self.da2da):
            g = blk(g, tables[i % self.da_scales])

        for att in self.ls2a:
            x = att(x, actor_ctrs, ls, ctrs, l2a_a, l2a_n)
        for att in self.a2a:
            x = att(x, actor_ctrs, x, actor_ctrs, aa_i, aa_j)
        return DSPEncoding(x, g, da_ctrs, neighbours[0])

    # -- decoder ------------------------------------------------------------------------------------
    def candidates(self, enc: DSPEncoding, actor_ctrs: Tensor, actor_scene: Tensor, da_batch: Tensor,
                   rows: Tensor) -> DSPCandidates:
        """Candidate pairs, classifier logits, the top C and the K goals of the targets `rows` [B]
        (those without a cell within `goal_radius` are dropped: `DSPCandidates.rows` is the rest)."""
        S = max(int(actor_scene.max()) + 1 if actor_scene.numel() else 0,
                int(da_batch.max()) + 1 if da_batch.numel() else 0)
        table = scene_cell_table(da_batch, S)
        cols, pos_all = scene_columns(table, actor_scene[rows], enc.da_ctrs, actor_ctrs[rows])
        d2 = ((pos_all - actor_ctrs[rows][:, None]) ** 2).sum(-1)  # [B, W]
        within = (cols >= 0) & (d2 <= self.goal_radius ** 2)
        keep = within.any(1)
        if not bool(keep.all()):
            rows, cols, pos_all, within = rows[keep], cols[keep], pos_all[keep], within[keep]
        B, W = within.shape
        pt, slot = torch.nonzero(within, as_tuple=True)  # by target, then cell
        pc = cols[pt, slot]
        pos = actor_ctrs.index_select(0, rows)
        rel = enc.da_ctrs.index_select(0, pc) - pos.index_select(0, pt)
        xb = enc.actors.index_select(0, rows)
        logit = self.goal_cls.pair_logits(enc.da, xb, pt, pc, rel)
        pair = torch.full((B, W), -1, dtype=torch.int64, device=pt.device)
        pair[pt, slot] = torch.arange(pt.shape[0], device=pt.device)
        if B == 0:
            return DSPCandidates(rows, pt, pc, rel, logit, pair, pair[:, :0], within[:, :0],
                                 rel.new_zeros((0, self.num_modes, 2)))
        dense = logit.new_full((B, W), float("-inf"))
        dense[pt, slot] = logit.detach()
        top, idx = dense.topk(min(self.num_candidates, int(torch.bincount(pt, minlength=B).max())), dim=1)
        valid = top > float("-inf")
        cand = torch.where(valid, pair.gather(1, idx), pair.gather(1, idx[:, :1]))  # invalid slots: a real pair
        c_rel = rel[cand]  # [B, C, 2]
        emb = self.goal_cls.embed(enc.da[pc[cand]], xb[:, None], c_rel)
        score = torch.sigmoid(top).masked_fill(~valid, 0.0)
        goals, _ = self.goal_gen(c_rel, score, emb, valid)
        return DSPCandidates(rows, pt, pc, rel, logit, pair, cand, valid, goals)

    def mode_scores(self, enc: DSPEncoding, cands: DSPCandidates, da_batch: Tensor) -> Tensor:
        """[B, K] score of each goal: the classifier's value at the candidate nearest the goal plus
        its stride-1 neighbours' values among the target's pairs (a 1-hop sum)."""
        B, K = cands.goals.shape[:2]
        if B == 0:
            return cands.goals.new_zeros((0, K))
        c_rel = cands.rel[cands.cand]  # [B, C, 2]
        d = torch.cdist(cands.goals, c_rel).masked_fill(~cands.valid[:, None], float("inf"))  # [B, K, C]
        near = cands.cand.gather(1, d.argmin(-1))  # [B, K] pair index
        prob = torch.sigmoid(cands.logit)
        cell = cands.pc[near]
        nb = enc.neighbours[cell]  # [B, K, D] cells, -1 padded
        # A neighbour's column in the target's row of `cands.pair`: its offset from the scene's first cell.
        col = nb - first_cells(da_batch, int(cands.pair.shape[0] and da_batch.max() + 1))[da_batch[cell]][..., None]
        W = cands.pair.shape[1]
        ok = (nb >= 0) & (col >= 0) & (col < W)
        q = cands.pair.gather(1, col.clamp(0, W - 1).view(B, -1)).view_as(col)
        found = ok & (q >= 0)
        return prob[near] + (prob[q.clamp(min=0)] * found).sum(-1)

    def forward(self, actors: Tensor, actor_ctrs: Tensor, actor_scene: Tensor, lanes: LaneNodesLike,
                da: DAGridLike, decode: Tensor | None = None) -> DSPOutput:
        """Inference: every row of `decode` [A] bool (None: all) is decoded (module doc)."""
        A, K, Fh = actors.shape[0], self.num_modes, self.fut_len
        enc = self.encode(actors, actor_ctrs, actor_scene, lanes, da)
        rows = torch.arange(A, device=actors.device) if decode is None else torch.nonzero(decode)[:, 0]
        cands = self.candidates(enc, actor_ctrs, actor_scene, da.batch, rows)
        r = cands.rows
        dist = self.completor(enc.actors[r], cands.goals)  # [B, K, F, 5]
        mu = torch.cat([dist[:, :, :-1, :2], cands.goals[:, :, None]], 2)
        prob = torch.softmax(self.mode_scores(enc, cands, da.batch), dim=-1)
        prob, order = torch.sort(prob, dim=1, descending=True, stable=True)
        mu = torch.take_along_dim(mu, order[:, :, None, None], dim=1)
        dist = torch.take_along_dim(dist, order[:, :, None, None], dim=1)
        goals = torch.take_along_dim(cands.goals, order[:, :, None], dim=1)
        base = actor_ctrs[:, None, None].expand(A, K, Fh, 2)
        traj = base.index_put((r,), mu + actor_ctrs[r][:, None, None])
        out_prob = actor_ctrs.new_full((A, K), 1.0 / K).index_put((r,), prob)
        out_goals = actor_ctrs[:, None].expand(A, K, 2).index_put((r,), goals + actor_ctrs[r][:, None])
        out_dist = actor_ctrs.new_zeros((A, K, Fh, 5)).index_put((r,), dist)
        decoded = torch.zeros(A, dtype=torch.bool, device=actors.device).index_fill(0, r, True)
        return DSPOutput(traj, out_prob, out_goals, out_dist, decoded)

    def train_forward(self, actors: Tensor, actor_ctrs: Tensor, actor_scene: Tensor, lanes: LaneNodesLike,
                      da: DAGridLike, rows: Tensor, goal_gt: Tensor) -> DSPTrainOutput:
        """Training: targets `rows` [B] with scene-frame GT goals `goal_gt` [B, 2]; the completor is
        conditioned on the GT goal. Targets without a candidate cell are dropped (in the output's
        ``candidates.rows`` and ``goal_gt``)."""
        enc = self.encode(actors, actor_ctrs, actor_scene, lanes, da)
        cands = self.candidates(enc, actor_ctrs, actor_scene, da.batch, rows)
        if cands.rows.shape[0] != rows.shape[0]:
            keep = torch.isin(rows, cands.rows)
            goal_gt = goal_gt[keep]
        rel_gt = goal_gt.to(actors.dtype) - actor_ctrs[cands.rows]
        dist = self.completor(enc.actors[cands.rows], rel_gt[:, None])[:, 0]
        return DSPTrainOutput(cands, dist, rel_gt)


# --- loss ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DSPLossConfig:
    """The official constants: the goal label's sigma (m) and positive threshold, the focal
    exponents, the positive weight, and the coefficients of the terms."""

    goal_sigma: float = GOAL_SIGMA
    pos_th: float = POS_TH
    alpha: float = FOCAL_ALPHA
    beta: float = FOCAL_BETA
    cls_pos_weight: float = CLS_POS_WEIGHT
    reg_coef: float = REG_COEF
    goal_coef: float = GOAL_COEF
    goal_cls_coef: float = GOAL_CLS_COEF
    goal_reg_coef: float = GOAL_REG_COEF


class DSPLoss(NamedTuple):
    """loss = reg_coef * reg + goal_coef * (goal_cls_coef * goal_cls + goal_reg_coef * goal_reg)."""

    loss: Tensor
    reg: Tensor
    goal_cls: Tensor
    goal_reg: Tensor
    num_targets: int
    num_pos: int


def gaussian_nll(dist: Tensor, gt: Tensor) -> Tensor:
    """Bivariate-Gaussian NLL per step: dist [..., 5] (mu_x, mu_y, sigma_x, sigma_y, rho), gt [..., 2]."""
    dx, dy = gt[..., 0] - dist[..., 0], gt[..., 1] - dist[..., 1]
    sx, sy, rho = dist[..., 2], dist[..., 3], dist[..., 4]
    one = (1.0 - rho * rho).clamp(min=1e-6)
    zx, zy = dx / sx, dy / sy
    return (math.log(2 * math.pi) + torch.log(sx) + torch.log(sy) + 0.5 * torch.log(one)
            + (zx * zx + zy * zy - 2.0 * rho * zx * zy) / (2.0 * one))


def goal_labels(cands: DSPCandidates, goal_gt: Tensor, config: DSPLossConfig = DSPLossConfig()
                ) -> tuple[Tensor, Tensor]:
    """Per pair: the Gaussian label [P] of the distance between the cell and its target's GT goal
    (relative, [B, 2]), and the positives [P] bool (label > pos_th, else the target's nearest cell)."""
    d2 = ((cands.rel - goal_gt[cands.pt]) ** 2).sum(-1)
    label = torch.exp(-d2 / (2.0 * config.goal_sigma ** 2))
    pos = label > config.pos_th
    B = goal_gt.shape[0]
    if cands.pt.numel():
        has = torch.zeros(B, dtype=torch.bool, device=pos.device).index_put_((cands.pt,), pos, accumulate=True)
        best = d2.new_full((B,), float("inf")).scatter_reduce(0, cands.pt, d2, "amin", include_self=True)
        nearest = (d2 == best[cands.pt]) & ~has[cands.pt]
        # the first nearest pair of each target without a positive
        first = torch.full((B,), cands.pt.shape[0], dtype=torch.int64, device=pos.device).scatter_reduce(
            0, cands.pt, torch.where(nearest, torch.arange(cands.pt.shape[0], device=pos.device),
                                     cands.pt.shape[0]), "amin", include_self=True)
        pos = pos.clone()
        ok = first < cands.pt.shape[0]
        pos[first[ok]] = True
    return label, pos


def dsp_loss(out: DSPTrainOutput, gt: Tensor, has: Tensor, config: DSPLossConfig = DSPLossConfig()) -> DSPLoss:
    """DSP's loss (module doc) over the decoded targets of `out`.

    Args:
        out: `DSPNet.train_forward`'s output for B targets.
        gt: [B, F, 2] the targets' futures relative to their last position; has: [B, F] bool.
    """
    c = out.candidates
    dist, goals, goal_gt = out.dist.float(), c.goals.float(), out.goal_gt.float()
    gt = gt.float()
    zero = 0.0 * (dist.sum() + goals.sum() + c.logit.sum())
    B = goals.shape[0]
    if B == 0:
        return DSPLoss(zero, zero, zero, zero, 0, 0)
    nll = gaussian_nll(dist, gt)
    reg = zero + nll[has].sum() / max(int(has.sum()), 1)
    label, pos = goal_labels(c, goal_gt, config)
    logit = c.logit.float()
    p = torch.sigmoid(logit)
    log_p, log_1p = F.logsigmoid(logit), F.logsigmoid(-logit)
    pos_term = -((1.0 - p) ** config.alpha) * log_p
    neg_term = -((1.0 - label) ** config.beta) * (p ** config.alpha) * log_1p
    w = config.cls_pos_weight
    num_pos = int(pos.sum())
    cls = zero + (w * pos_term[pos].sum() + (1.0 - w) * neg_term[~pos].sum()) / max(num_pos, 1)
    err = torch.linalg.vector_norm(goals - goal_gt[:, None], dim=-1).min(dim=1).values
    goal_reg = zero + F.smooth_l1_loss(err, torch.zeros_like(err), reduction="mean")
    loss = config.reg_coef * reg + config.goal_coef * (config.goal_cls_coef * cls + config.goal_reg_coef * goal_reg)
    return DSPLoss(loss, reg, cls, goal_reg, B, num_pos)


def parameter_split(net: DSPNet) -> dict[str, Any]:
    """Parameters per block, named as the spec's split."""
    n = count_parameters
    return {"ActorInput": n(net.actor_input), "LSInput": n(net.ls_input), "Actor2LS": n(net.a2ls_meta) + n(net.a2ls),
            "LS2LS": n(net.ls2ls), "DA2LS": n(net.da2ls), "LS2LS_f": n(net.ls2ls_f), "LS2DA": n(net.ls2da),
            "DA": n(net.da_input) + n(net.da_blocks) + n(net.da2da), "LS2Actor": n(net.ls2a), "A2A": n(net.a2a),
            "GoalGenerator": n(net.goal_cls) + n(net.goal_gen), "Completor": n(net.completor)}
