"""LaneGCN's network and loss (Liang et al., ECCV 2020; spec/predictors.md 3.8) in plain PyTorch.

Every agent of a scene is an actor and all are predicted in one forward pass. Inputs are flat over
the scenes of a batch, each scene in its own *scene frame* (LaneGCN's: origin at a reference
agent's last observed position, +x along its heading; `wm_bench.data.scene_batch` builds it):

- actors [A, 3, T]: per step (dx, dy, valid) -- `actor_features`: the displacement from the step
  before over the last contiguous valid run, 0 at the run's first step and outside the run;
- actor_ctrs [A, 2]: each actor's position at its last valid step;
- actor_scene [A] int64: scene of each actor, rows of a scene contiguous and scenes in order;
- lanes: a `wm_bench.data.lane_nodes.LaneNodesBatch` whose ctrs / feats are in the scene frames
  (float64 is cast to the network's dtype), edges offset across the batch, ``num_nodes`` [S].

`LaneGCNNet.forward` returns reg [A, K, F, 2] scene-frame positions and cls [A, K] raw scores,
modes sorted by score (descending, stable), as LaneGCN's PredNet does. `lanegcn_loss` is the
official PredLoss + Loss.

Layout and sizes follow the official code (n_actor = n_map = 128: 3,701,161 parameters, the
count of the released model): ActorNet (3 groups of 2 Res1d, 32/64/128 channels, stride 2 at
groups 2 and 3, an FPN of kernel-3 lateral convs -- not 1x1 as the spec has it -- with linear
upsampling, a final Res1d, the last step's feature), MapNet (centre and segment embeddings, 4
LaneConv layers over pre/suc at every scale plus left/right), A2M (meta features, 2 `Att` blocks
within 7 m), M2M (4 LaneConv layers), M2A (2 `Att` within 6 m), A2A (2 `Att` within 100 m, self
pairs included), PredNet (K LinearRes heads + AttDest scoring). Norms are GroupNorm with 1 group.

Where this departs from the official code, on purpose:
- the official `Att` advances its per-scene offsets only for scenes with at least one pair within
  the threshold, so a scene without pairs shifts every later scene's indices; here pairs are
  formed per scene with fixed offsets (`scene_radius_pairs`), so scenes never interact;
- an empty map (no lane nodes) is an empty context, not the official special case that also drops
  maps without edges at the largest dilation; an `Att` block without pairs runs its normal path
  (the official skips the GroupNorm when the context set is empty);
- the FPN upsamples to the size of the finer level (equal to scale 2 for T = 20; any T works);
- the computation is regrouped for speed, with the same result up to float rounding: a LaneConv
  layer applies its 15 weight matrices as one matmul and aggregates all edge sets at once (one
  gather + one index_add_; at inference on the CPU one sparse CSR product); `Att` applies the query
  / context parts of its first message layer per node, then gathers (the layers are per row, so
  this equals applying them per pair), at inference on the CPU only to the rows that have pairs;
  GroupNorm(1) on [N, C] rows runs as the LayerNorm it equals;
- at inference on the CPU, M2M computes only the node rows M2A reads, and the rows they depend on
  (`LaneConv`'s `keep`: its last layer runs on about a third of the crop's nodes): the actors'
  outputs are the same, the other nodes' M2M features are never formed;
- at inference on the CPU the dense products run through `wm_bench.models.cpu_linear` (oneDNN's
  float32 GEMM on AVX-512 hosts, where it is the faster one; the same sums in another order).

A = actors, T = history steps, S = scenes, N = lane nodes, P = pairs, K = modes, F = future steps.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any, NamedTuple, Protocol

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from wm_bench.models.cpu_linear import Dense, linear
from wm_bench.models.norm_kernels import layer_norm_rows

# The official config: distances (m) of the fusion blocks and the PredLoss constants.
ACTOR2MAP_DIST = 7.0
MAP2ACTOR_DIST = 6.0
ACTOR2ACTOR_DIST = 100.0
CLS_TH, CLS_IGNORE, MGN, CLS_COEF, REG_COEF = 2.0, 0.2, 0.2, 1.0, 1.0


class LaneNodesLike(Protocol):
    """What the network reads of a lane-node batch (`LaneNodesBatch` is one)."""

    ctrs: Tensor
    feats: Tensor
    turn: Tensor
    control: Tensor
    intersect: Tensor
    pre: tuple[Tensor, ...]
    suc: tuple[Tensor, ...]
    left: Tensor
    right: Tensor
    batch: Tensor
    num_nodes: Tensor


# --- index ops ------------------------------------------------------------------------------------
def scene_radius_pairs(a_pos: Tensor, a_scene: Tensor, b_pos: Tensor, b_scene: Tensor, num_scenes: int,
                       radius: float) -> tuple[Tensor, Tensor]:
    """Index pairs (i, j) with a_pos[i] and b_pos[j] [., 2] in the same scene and at most `radius`
    apart (LaneGCN's ``dist <= th``), sorted by i then j.

    `a_scene` [Na] may be in any order; `b_scene` [Nb] must be non-decreasing (each scene's rows
    contiguous, scenes in order), as batch vectors are. Loop-free: every same-scene block is
    enumerated (sum over scenes of Na_s * Nb_s candidates), which is cheap at scene sizes.
    """
    dev = a_pos.device
    if b_scene.numel() > 1 and bool((b_scene[1:] < b_scene[:-1]).any()):
        raise ValueError("scene_radius_pairs: b_scene must be non-decreasing (rows grouped by scene, in order)")
    nb = torch.bincount(b_scene, minlength=num_scenes)
    b_first = torch.cumsum(nb, 0) - nb
    per = nb[a_scene]  # candidates of each a row
    i = torch.repeat_interleave(torch.arange(a_pos.shape[0], device=dev), per)
    start = torch.cumsum(per, 0) - per
    j = torch.arange(i.shape[0], device=dev) - start[i] + b_first[a_scene[i]]
    d = a_pos[i] - b_pos[j]
    keep = (d * d).sum(-1) <= radius * radius
    return i[keep], j[keep]


def stacked_edges(lanes: LaneNodesLike, sparse: bool = False, dtype: torch.dtype = torch.float32) -> LaneEdges:
    """LaneConv's edge sets as one list (`LaneEdges`), built once per forward for all 8 layers;
    `sparse` also builds the aggregation as a CSR matrix of `dtype`."""
    sets = [e for k in range(len(lanes.pre)) for e in (lanes.pre[k], lanes.suc[k])] + [lanes.left, lanes.right]
    n = len(sets)
    u = torch.cat([e[0] for e in sets])
    src = torch.cat([e[1] * (n + 1) + 1 + s for s, e in enumerate(sets)])
    out = LaneEdges(u, src, n, int(lanes.ctrs.shape[0]))
    return out._replace(matrix=out.csr(dtype)) if sparse else out


class LaneEdges(NamedTuple):
    """All LaneConv edge sets of a batch: u [E] receiving node; src [E] = v * (1 + num_sets) + 1 + set,
    the row of the sending node's transform in a layer's ``x @ W_all^T`` viewed as [N * (1 + num_sets), C]
    (block 0 is W_ctr, then sets pre0, suc0, pre1, suc1, ..., left, right: `LaneConv.keys`' order)."""

    u: Tensor
    src: Tensor
    num_sets: int
    num_nodes: int
    matrix: Tensor | None = None  # `csr`, when built: LaneConv then aggregates with one sparse product

    def csr(self, dtype: torch.dtype) -> Tensor:
        """The aggregation as a sparse CSR matrix [N, N * (1 + num_sets)] (u, src) -> 1."""
        return ones_csr(self.u, self.src, (self.num_nodes, self.num_nodes * (1 + self.num_sets)), dtype)

    def senders(self) -> tuple[Tensor, Tensor]:
        """v [E], the sending node of each edge, and its block 1 + set [E] (`src` decoded)."""
        width = self.num_sets + 1
        return torch.div(self.src, width, rounding_mode="floor"), self.src % width


def ones_csr(rows: Tensor, cols: Tensor, shape: tuple[int, int], dtype: torch.dtype) -> Tensor:
    """A sparse CSR matrix of `shape` with a 1 at each (rows[k], cols[k]) (repeats add up)."""
    order = torch.argsort(rows * shape[1] + cols)  # rows, then columns, in order
    crow = torch.zeros(shape[0] + 1, dtype=torch.int64, device=rows.device)
    crow[1:] = torch.cumsum(torch.bincount(rows, minlength=shape[0]), 0)
    vals = torch.ones(rows.shape[0], dtype=dtype, device=rows.device)
    with warnings.catch_warnings():  # "Sparse CSR tensor support is in beta state": CPU spmm is what we use
        warnings.filterwarnings("ignore", message="Sparse CSR tensor support is in beta")
        return torch.sparse_csr_tensor(crow, cols[order], vals, shape, check_invariants=False)


# --- layers (official layers.py, GroupNorm with one group) -----------------------------------------
class GroupNorm1(nn.GroupNorm):
    """GroupNorm with one group; on [N, C] rows that is a LayerNorm over C, which runs as one."""

    def __init__(self, c: int) -> None:
        super().__init__(1, c)

    def forward(self, x: Tensor) -> Tensor:
        if x.dim() == 2:
            return F.layer_norm(x, (self.num_channels,), self.weight, self.bias, self.eps)
        return super().forward(x)

    def rows(self, y: Tensor, relu: bool = False, residual: Tensor | None = None) -> Tensor:
        """relu?(self(y) (+ residual)): one numba pass on [N, C] rows at CPU inference
        (`wm_bench.models.norm_kernels`), torch's ops otherwise."""
        if y.dim() == 2:  # the LayerNorm it equals (torch's ops where the kernel does not apply)
            return layer_norm_rows(y, self.weight, self.bias, self.eps, relu, residual)
        out = self(y)
        if residual is not None:
            out = out + residual
        return F.relu(out) if relu else out


def _gn(c: int) -> GroupNorm1:
    return GroupNorm1(c)


class Linear(nn.Module):
    """Linear (no bias) + GroupNorm(1) (+ ReLU): the official ``Linear``."""

    def __init__(self, n_in: int, n_out: int, act: bool = True) -> None:
        super().__init__()
        self.linear, self.norm, self.act = Dense(n_in, n_out, bias=False), _gn(n_out), act

    def forward(self, x: Tensor) -> Tensor:
        return self.norm.rows(self.linear(x), relu=self.act)


class LinearRes(nn.Module):
    """Two Linear + GN layers with a residual and a final ReLU (n_in == n_out, as LaneGCN uses it)."""

    def __init__(self, n: int) -> None:
        super().__init__()
        self.linear1, self.linear2 = Dense(n, n, bias=False), Dense(n, n, bias=False)
        self.norm1, self.norm2 = _gn(n), _gn(n)

    def forward(self, x: Tensor) -> Tensor:
        out = self.norm1.rows(self.linear1(x), relu=True)
        return self.norm2.rows(self.linear2(out), relu=True, residual=x)


class Conv1d(nn.Module):
    """Conv1d (kernel 3, no bias) + GN (+ ReLU): the official ``Conv1d`` (FPN laterals, act=False)."""

    def __init__(self, n_in: int, n_out: int, act: bool = True) -> None:
        super().__init__()
        self.conv, self.norm, self.act = nn.Conv1d(n_in, n_out, 3, padding=1, bias=False), _gn(n_out), act

    def forward(self, x: Tensor) -> Tensor:
        out = self.norm(self.conv(x))
        return F.relu(out) if self.act else out


class Res1d(nn.Module):
    """Residual block of two kernel-3 convs with GN; a 1x1 conv + GN downsample when the shape changes."""

    def __init__(self, n_in: int, n_out: int, stride: int = 1) -> None:
        super().__init__()
        self.conv1 = nn.Conv1d(n_in, n_out, 3, stride=stride, padding=1, bias=False)
        self.conv2 = nn.Conv1d(n_out, n_out, 3, padding=1, bias=False)
        self.bn1, self.bn2 = _gn(n_out), _gn(n_out)
        self.downsample = (nn.Sequential(nn.Conv1d(n_in, n_out, 1, stride=stride, bias=False), _gn(n_out))
                           if stride != 1 or n_in != n_out else None)

    def forward(self, x: Tensor) -> Tensor:
        out = self.bn2(self.conv2(F.relu(self.bn1(self.conv1(x)))))
        return F.relu(out + (x if self.downsample is None else self.downsample(x)))


# --- encoders ---------------------------------------------------------------------------------------
class ActorNet(nn.Module):
    """1-D CNN over an actor's history with an FPN: [A, 3, T] -> [A, n_actor] (last step's feature)."""

    def __init__(self, n_actor: int = 128, channels: tuple[int, ...] = (32, 64, 128), blocks: int = 2) -> None:
        super().__init__()
        groups, n_in = [], 3
        for g, c in enumerate(channels):
            layers = [Res1d(n_in, c, stride=1 if g == 0 else 2)] + [Res1d(c, c) for _ in range(blocks - 1)]
            groups.append(nn.Sequential(*layers))
            n_in = c
        self.groups = nn.ModuleList(groups)
        self.lateral = nn.ModuleList(Conv1d(c, n_actor, act=False) for c in channels)
        self.output = Res1d(n_actor, n_actor)

    def forward(self, actors: Tensor) -> Tensor:
        levels, out = [], actors
        for group in self.groups:
            out = group(out)
            levels.append(out)
        out = self.lateral[-1](levels[-1])
        for i in range(len(levels) - 2, -1, -1):
            out = F.interpolate(out, size=levels[i].shape[-1], mode="linear", align_corners=False)
            out = out + self.lateral[i](levels[i])
        return self.output(out)[:, :, -1]


class LaneConv(nn.Module):
    """`layers` residual LaneConv layers (MapNet's fusion and M2M): per layer
    temp = W_ctr x + sum over edge sets e of index_add(u_e, W_e x[v_e]); x = relu(x_res +
    GN-Linear(relu(GN(temp)))). Parameter names follow the official ``fuse`` dict.

    With `keep` (sorted node indices) only the rows of `keep` are returned; with CSR edges of the
    rows' dtype (inference on the CPU) each layer then computes only the rows its successors read:
    walking back from `keep`, a layer's rows are the next layer's plus their edges' sending nodes
    (`needed_rows`). A layer with few enough rows aggregates first and transforms after (the layer's
    15 matrices applied to [rows, 15 C] sums instead of to all N nodes), the same sum regrouped.
    """

    def __init__(self, n: int = 128, num_scales: int = 6, layers: int = 4) -> None:
        super().__init__()
        self.num_scales = num_scales
        self.keys = ["ctr"] + [f"{d}{k}" for k in range(num_scales) for d in ("pre", "suc")] + ["left", "right"]
        fuse: dict[str, nn.ModuleList] = {key: nn.ModuleList(Dense(n, n, bias=False) for _ in range(layers))
                                          for key in self.keys}
        fuse["norm"] = nn.ModuleList(_gn(n) for _ in range(layers))
        fuse["ctr2"] = nn.ModuleList(Linear(n, n, act=False) for _ in range(layers))
        self.fuse = nn.ModuleDict(fuse)

    def stacked_weight(self, i: int, rows_first: bool = False) -> Tensor:
        """Layer i's matrices stacked: [(1 + sets) C_out, C_in] (``linear(x, w)`` gives every block), or
        with `rows_first` side by side, [C_out, (1 + sets) C_in] (``linear(z, w)`` for z [M, (1 + sets) C_in]
        of per-set sums)."""
        ws = [self.fuse[key][i].weight for key in self.keys]
        return torch.cat(ws, 1 if rows_first else 0)

    def forward(self, x: Tensor, edges: LaneEdges, keep: Tensor | None = None) -> Tensor:
        """x [N, C] -> [N, C], or [len(keep), C] for the rows of `keep` (class doc)."""
        if edges.num_sets != len(self.keys) - 1:
            raise ValueError(f"LaneConv built for {self.num_scales} scales got {edges.num_sets - 2} scales of edges")
        N, C = x.shape
        layers = len(self.fuse["norm"])
        csr = edges.matrix
        if keep is not None and keep.numel() > 1 and bool((keep[1:] <= keep[:-1]).any()):
            raise ValueError("LaneConv: keep must be sorted node indices without repeats")
        # Subsets need the CSR edges of the rows' dtype (not built for autograd, nor under autocast).
        subsets = (keep is not None and csr is not None and csr.dtype == x.dtype
                   and not torch.is_autocast_enabled(x.device.type))
        plan = needed_rows(edges, keep, layers) if subsets else [None] * layers
        rows_in: Tensor | None = None  # the node of each row of x (None: all N in order)
        for i in range(layers):
            rows = plan[i]
            if rows is None:  # every node: transform, then aggregate
                y = linear(x, self.stacked_weight(i))  # [N, (1 + sets) C]: block 0 W_ctr x, block 1 + s W_s x
                flat = y.view(N * len(self.keys), C)
                if csr is not None and csr.dtype == flat.dtype:  # not under autocast (bfloat16 rows)
                    temp = y[:, :C] + csr @ flat
                else:
                    temp = y[:, :C] + flat.new_zeros((N, C)).index_add_(0, edges.u, flat[edges.src])
                res = x
            else:  # the rows the next layers read: aggregate, then transform
                gather, local = _row_sums(edges, rows, rows_in, N, x.dtype)
                temp = linear((gather @ x).view(rows.shape[0], len(self.keys) * C), self.stacked_weight(i, True))
                res = x[local]
            x = self.fuse["norm"][i].rows(temp, relu=True)
            ctr2 = self.fuse["ctr2"][i]
            x = ctr2.norm.rows(ctr2.linear(x), relu=True, residual=res)
            rows_in = rows
        if keep is not None and rows_in is None:
            x = x[keep]
        return x


# A layer runs on a subset of rows only where it has at most this share of the graph's: building
# the subset's sums costs about what a full layer's products of that many rows do (measured on the
# bench scene: 245 of 800 rows 2.1 ms against 5.2 for all, 714 rows 5.3 ms).
SUBSET_SHARE = 0.5


def needed_rows(edges: LaneEdges, keep: Tensor, layers: int) -> list[Tensor | None]:
    """For each of `layers` LaneConv layers, the sorted nodes whose output a later layer (or `keep`
    after the last) reads; None where those are more than `SUBSET_SHARE` of the nodes (and so for
    every layer before: each reads a superset of the next one's rows)."""
    N = edges.num_nodes
    v, _ = edges.senders()
    need = torch.zeros(N, dtype=torch.bool, device=keep.device)
    need[keep] = True
    plan: list[Tensor | None] = [None] * layers
    for i in range(layers - 1, -1, -1):
        if int(need.sum()) > N * SUBSET_SHARE:
            break
        plan[i] = torch.nonzero(need).flatten()  # a new tensor: `need` may grow in place below
        if i:
            need[v[need[edges.u]]] = True
    return plan


def _row_sums(edges: LaneEdges, rows: Tensor, rows_in: Tensor | None, N: int, dtype: torch.dtype
              ) -> tuple[Tensor, Tensor]:
    """The CSR matrix [M (1 + sets), R] that sums, for each of the M `rows` and each block (0: the
    node itself, 1 + s: its senders in set s), the rows of x [R, C] (R: `rows_in`, or all N nodes),
    and the row of x of each of `rows`."""
    width = edges.num_sets + 1
    M = rows.shape[0]
    where = _positions(rows, N)  # node -> row of the output
    in_x = torch.arange(N, device=rows.device) if rows_in is None else _positions(rows_in, N)
    sel = where[edges.u] >= 0
    v, block = edges.senders()
    r = torch.cat([torch.arange(M, device=rows.device) * width, where[edges.u[sel]] * width + block[sel]])
    c = torch.cat([in_x[rows], in_x[v[sel]]])
    gather = ones_csr(r, c, (M * width, N if rows_in is None else int(rows_in.shape[0])), dtype)
    return gather, in_x[rows]


def _positions(rows: Tensor, N: int) -> Tensor:
    """[N] int64: the position of each node in `rows` (its sorted subset), -1 for the others."""
    out = torch.full((N,), -1, dtype=torch.int64, device=rows.device)
    out[rows] = torch.arange(rows.shape[0], device=rows.device)
    return out


class MapNet(nn.Module):
    """Lane-node embeddings (centre and segment MLPs, summed) followed by `LaneConv`."""

    def __init__(self, n_map: int = 128, num_scales: int = 6, layers: int = 4) -> None:
        super().__init__()
        self.input = nn.Sequential(Dense(2, n_map), nn.ReLU(), Linear(n_map, n_map, act=False))
        self.seg = nn.Sequential(Dense(2, n_map), nn.ReLU(), Linear(n_map, n_map, act=False))
        self.conv = LaneConv(n_map, num_scales, layers)

    def forward(self, ctrs: Tensor, feats: Tensor, edges: LaneEdges) -> Tensor:
        return self.conv(F.relu(self.input(ctrs) + self.seg(feats)), edges)


class Att(nn.Module):
    """LaneGCN's ``Att``: targets gather messages from context nodes within a distance (no softmax).

    For each pair (i, j): m = W_o relu(GN(W [d(p_i - q_j), query(x_i), c_j])); then
    x = relu(x_res + GN-Linear(relu(GN(W_agt x_i + sum_j m_ij)))).
    """

    def __init__(self, n_agt: int, n_ctx: int) -> None:
        super().__init__()
        self.dist = nn.Sequential(Dense(2, n_ctx), nn.ReLU(), Linear(n_ctx, n_ctx))
        self.query = Linear(n_agt, n_ctx)
        self.ctx = nn.Sequential(Linear(3 * n_ctx, n_agt), Dense(n_agt, n_agt, bias=False))
        self.agt = Dense(n_agt, n_agt, bias=False)
        self.norm = _gn(n_agt)
        self.linear = Linear(n_agt, n_agt, act=False)

    def forward(self, agts: Tensor, agt_ctrs: Tensor, ctx: Tensor, ctx_ctrs: Tensor, hi: Tensor, wi: Tensor) -> Tensor:
        res = agts
        out = self.agt(agts)
        if hi.numel():
            n_ctx = ctx.shape[1]
            first, out_lin = self.ctx[0], self.ctx[1]
            w = first.linear.weight  # [n_agt, 3 n_ctx]: columns (dist, query, ctx)
            d = self.dist(agt_ctrs[hi] - ctx_ctrs[wi])
            wq, wc = w[:, n_ctx:2 * n_ctx], w[:, 2 * n_ctx:]
            h = linear(d, w[:, :n_ctx])
            if agts.device.type == "cpu" and not torch.is_grad_enabled():
                # Inference: the query and context parts only for the rows that have pairs
                # (`unique` would cost a device sync per block on a GPU, and gains nothing in training).
                qi, q_at = torch.unique(hi, return_inverse=True)
                ci, c_at = torch.unique(wi, return_inverse=True)
                h = h + linear(self.query(agts[qi]), wq)[q_at] + linear(ctx[ci], wc)[c_at]
            else:
                h = h + linear(self.query(agts), wq)[hi] + linear(ctx, wc)[wi]
            msg = out_lin(first.norm.rows(h, relu=True))
            out = out.index_add(0, hi, msg)
        out = self.norm.rows(out, relu=True)
        return self.linear.norm.rows(self.linear.linear(out), relu=True, residual=res)


class AttDest(nn.Module):
    """Scoring features of each mode: the actor-to-endpoint offset through an MLP, with the actor."""

    def __init__(self, n_agt: int) -> None:
        super().__init__()
        self.dist = nn.Sequential(Dense(2, n_agt), nn.ReLU(), Linear(n_agt, n_agt))
        self.agt = Linear(2 * n_agt, n_agt)

    def forward(self, agts: Tensor, agt_ctrs: Tensor, dest: Tensor) -> Tensor:
        """agts [A, C], agt_ctrs [A, 2], dest [A, K, 2] -> [A * K, C]."""
        A, K = dest.shape[:2]
        d = self.dist((agt_ctrs[:, None] - dest).reshape(A * K, 2))
        return self.agt(torch.cat([d, agts.repeat_interleave(K, dim=0)], 1))


class PredNet(nn.Module):
    """K regression heads (LinearRes + Linear -> F x 2, offsets from the actor's position) and the
    AttDest scoring head; modes sorted by score."""

    def __init__(self, n_actor: int = 128, num_modes: int = 6, fut_len: int = 30) -> None:
        super().__init__()
        self.fut_len = fut_len
        self.pred = nn.ModuleList(nn.Sequential(LinearRes(n_actor), Dense(n_actor, 2 * fut_len))
                                  for _ in range(num_modes))
        self.att_dest = AttDest(n_actor)
        self.cls = nn.Sequential(LinearRes(n_actor), Dense(n_actor, 1))

    def forward(self, actors: Tensor, actor_ctrs: Tensor) -> tuple[Tensor, Tensor]:
        A = actors.shape[0]
        reg = torch.stack([head(actors) for head in self.pred], 1).view(A, len(self.pred), self.fut_len, 2)
        reg = reg + actor_ctrs[:, None, None]
        cls = self.cls(self.att_dest(actors, actor_ctrs, reg[:, :, -1].detach())).view(A, len(self.pred))
        cls, order = torch.sort(cls, dim=1, descending=True, stable=True)
        return torch.take_along_dim(reg, order[:, :, None, None], dim=1), cls


# --- the network ----------------------------------------------------------------------------------
class LaneGCNOutput(NamedTuple):
    """reg [A, K, F, 2] scene-frame positions; cls [A, K] scores; both sorted by score, descending."""

    reg: Tensor
    cls: Tensor


class LaneGCNNet(nn.Module):
    """The whole network (module doc for inputs, frames and outputs).

    Args:
        n_actor, n_map: widths (128 each in the published model).
        actor_channels: ActorNet's group widths (32, 64, 128).
        num_scales: dilation scales of the lane graph (6: hops 1..32); the batch must have as many.
        num_modes, fut_len: K and F of the regression header.
        map_layers: LaneConv layers of MapNet and of M2M (4 each).
        actor2map_dist, map2actor_dist, actor2actor_dist: fusion radii (m).
    """

    def __init__(self, n_actor: int = 128, n_map: int = 128, actor_channels: tuple[int, ...] = (32, 64, 128),
                 num_scales: int = 6, num_modes: int = 6, fut_len: int = 30, map_layers: int = 4,
                 actor2map_dist: float = ACTOR2MAP_DIST, map2actor_dist: float = MAP2ACTOR_DIST,
                 actor2actor_dist: float = ACTOR2ACTOR_DIST) -> None:
        super().__init__()
        if map2actor_dist > actor2map_dist:
            raise ValueError("map2actor_dist must not exceed actor2map_dist (M2A pairs are a subset of A2M's)")
        self.num_scales, self.num_modes, self.fut_len = int(num_scales), int(num_modes), int(fut_len)
        self.actor2map_dist, self.map2actor_dist = float(actor2map_dist), float(map2actor_dist)
        self.actor2actor_dist = float(actor2actor_dist)
        self.actor_net = ActorNet(n_actor, tuple(actor_channels))
        self.map_net = MapNet(n_map, num_scales, map_layers)
        self.a2m_meta = Linear(n_map + 4, n_map)
        self.a2m = nn.ModuleList(Att(n_map, n_actor) for _ in range(2))
        self.m2m = LaneConv(n_map, num_scales, map_layers)
        self.m2a = nn.ModuleList(Att(n_actor, n_map) for _ in range(2))
        self.a2a = nn.ModuleList(Att(n_actor, n_actor) for _ in range(2))
        self.pred_net = PredNet(n_actor, num_modes, fut_len)

    def forward(self, actors: Tensor, actor_ctrs: Tensor, actor_scene: Tensor, lanes: LaneNodesLike) -> LaneGCNOutput:
        if len(lanes.pre) != self.num_scales or len(lanes.suc) != self.num_scales:
            raise ValueError(f"LaneGCNNet has {self.num_scales} scales, the lane nodes {len(lanes.pre)}")
        dtype = actors.dtype
        S = int(lanes.num_nodes.shape[0])
        if actor_scene.numel() and int(actor_scene.max()) >= S:
            raise ValueError(f"actor_scene holds scene {int(actor_scene.max())}, the lane batch has {S} scenes")
        ctrs, feats = lanes.ctrs.to(dtype), lanes.feats.to(dtype)
        # Inference on the CPU in float32: one sparse product per layer aggregates every edge set
        # (4x faster than gather + index_add_; its backward is slower, and MKL has no bfloat16 kernel).
        sparse = actors.device.type == "cpu" and dtype == torch.float32 and not torch.is_grad_enabled()
        edges = stacked_edges(lanes, sparse, dtype)
        x = self.actor_net(actors)
        nodes = self.map_net(ctrs, feats, edges)

        # Pairs once for all fusion blocks: (node, actor) within 7 m; M2A's 6 m is a subset.
        ni, ai = scene_radius_pairs(ctrs, lanes.batch, actor_ctrs, actor_scene, S, self.actor2map_dist)
        d = ctrs[ni] - actor_ctrs[ai]
        near = (d * d).sum(-1) <= self.map2actor_dist ** 2
        order = torch.argsort(ai[near] * max(ctrs.shape[0], 1) + ni[near])  # by actor, then node
        m2a_a, m2a_n = ai[near][order], ni[near][order]
        aa_i, aa_j = scene_radius_pairs(actor_ctrs, actor_scene, actor_ctrs, actor_scene, S, self.actor2actor_dist)

        meta = torch.cat([lanes.turn, lanes.control[:, None], lanes.intersect[:, None]], 1).to(dtype)  # [N, 4]
        nodes = self.a2m_meta(torch.cat([nodes, meta], 1))
        for att in self.a2m:
            nodes = att(nodes, ctrs, x, actor_ctrs, ni, ai)
        if sparse:  # M2A reads only the nodes near actors: M2M computes what they depend on
            keep, m2a_n = torch.unique(m2a_n, return_inverse=True)
            nodes, node_ctrs = self.m2m(nodes, edges, keep), ctrs[keep]
        else:
            nodes, node_ctrs = self.m2m(nodes, edges), ctrs
        for att in self.m2a:
            x = att(x, actor_ctrs, nodes, node_ctrs, m2a_a, m2a_n)
        for att in self.a2a:
            x = att(x, actor_ctrs, x, actor_ctrs, aa_i, aa_j)
        return LaneGCNOutput(*self.pred_net(x, actor_ctrs))


# --- features and loss -----------------------------------------------------------------------------
def actor_features(positions: Tensor, mask: Tensor) -> tuple[Tensor, Tensor]:
    """LaneGCN's actor input from scene-frame histories.

    Args:
        positions: [A, T, 2] (anything where not `mask`); mask: [A, T] bool.

    Returns:
        feats [A, 3, T]: over the last contiguous valid run (ending at the last valid step; LaneGCN's
        actors are present at the last step, so their run ends there) the displacement from the step
        before, 0 at the run's first step, and flag 1; all 0 outside the run.
        ctrs [A, 2]: the position at the last valid step (0 for a row without one).
    """
    A, T = mask.shape
    t = torch.arange(T, device=mask.device)
    last = torch.where(mask, t, -1).max(dim=1).values  # [A], -1: no valid step
    gap = torch.where(~mask & (t[None] < last[:, None]), t, -1).max(dim=1).values  # last hole before `last`
    run = (t[None] > gap[:, None]) & (t[None] <= last[:, None])
    pos = torch.where(run[..., None], positions, torch.zeros((), dtype=positions.dtype, device=positions.device))
    delta = torch.zeros_like(pos)
    delta[:, 1:] = pos[:, 1:] - pos[:, :-1]
    delta = torch.where((run & (t[None] > gap[:, None] + 1))[..., None], delta, torch.zeros_like(delta))
    feats = torch.cat([delta, run[..., None].to(positions.dtype)], -1).transpose(1, 2).contiguous()
    ctrs = pos.gather(1, last.clamp(min=0)[:, None, None].expand(A, 1, 2))[:, 0]
    return feats, ctrs


@dataclass(frozen=True)
class LossConfig:
    """The official PredLoss constants: classification only when the best endpoint error is below
    `cls_th` (m), over modes whose endpoint error exceeds the best's by more than `cls_ignore` (m),
    max-margin `mgn`; coefficients of the two terms."""

    cls_th: float = CLS_TH
    cls_ignore: float = CLS_IGNORE
    mgn: float = MGN
    cls_coef: float = CLS_COEF
    reg_coef: float = REG_COEF


class LaneGCNLoss(NamedTuple):
    """loss = cls_loss / num_cls + reg_loss / num_reg (the official ``Loss``; 1e-10 guards each)."""

    loss: Tensor
    cls_loss: Tensor
    reg_loss: Tensor
    num_cls: int
    num_reg: int


def lanegcn_loss(reg: Tensor, cls: Tensor, gt: Tensor, has: Tensor, config: LossConfig = LossConfig()) -> LaneGCNLoss:
    """LaneGCN's loss over all actors with a valid future step.

    Args:
        reg: [A, K, F, 2]; cls: [A, K]; gt: [A, F, 2] (same frame as reg); has: [A, F] bool.

    The best mode has the smallest endpoint error at the actor's last valid future step (first
    minimum on ties). Regression: SmoothL1 (beta 1, summed over both coordinates) of the best mode
    on the valid steps, divided by the number of valid steps. Classification: for actors whose best
    error is < cls_th, each mode whose error exceeds the best's by > cls_ignore with
    ``s_best - s_mode < mgn`` adds ``mgn - (s_best - s_mode)``, divided by the count of those terms.
    """
    reg, cls, gt = reg.float(), cls.float(), gt.float()  # the margins in float32 under bfloat16 autocast
    zero = 0.0 * (cls.sum() + reg.sum())
    F_ = has.shape[1]
    score = has.to(reg.dtype) + 0.1 * torch.arange(F_, device=has.device, dtype=reg.dtype) / F_
    top, last = score.max(1)
    keep = top > 1.0
    reg, cls, gt, has, last = reg[keep], cls[keep], gt[keep], has[keep], last[keep]
    rows = torch.arange(reg.shape[0], device=reg.device)
    end = reg[rows, :, last]  # [A', K, 2]
    dist = torch.linalg.vector_norm(end - gt[rows, last][:, None], dim=-1)  # [A', K]
    min_dist, best = dist.min(1)
    margin = cls[rows, best][:, None] - cls
    sel = (min_dist < config.cls_th)[:, None] & (dist - min_dist[:, None] > config.cls_ignore)
    m = margin[sel]
    viol = m < config.mgn
    cls_loss = zero + config.cls_coef * (config.mgn * viol.sum() - m[viol].sum())
    reg_loss = zero + config.reg_coef * F.smooth_l1_loss(reg[rows, best][has], gt[has], reduction="sum")
    num_cls, num_reg = int(viol.sum()), int(has.sum())
    loss = cls_loss / (num_cls + 1e-10) + reg_loss / (num_reg + 1e-10)
    return LaneGCNLoss(loss, cls_loss, reg_loss, num_cls, num_reg)


def count_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def parameter_split(net: LaneGCNNet) -> dict[str, Any]:
    """Parameters per block, named as the spec's split (ActorNet, MapNet, A2M, M2M, M2A, A2A, PredNet)."""
    n = count_parameters
    return {"ActorNet": n(net.actor_net), "MapNet": n(net.map_net), "A2M": n(net.a2m_meta) + n(net.a2m),
            "M2M": n(net.m2m), "M2A": n(net.m2a), "A2A": n(net.a2a), "PredNet": n(net.pred_net)}
