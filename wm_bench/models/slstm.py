"""Social LSTM (Alahi et al., CVPR 2016; predictors.md 3.6(b)) and the release's "S-LSTM".

`SocialLSTM` ("slstm"): one LSTM per agent with shared weights, run jointly over all agents of a
scene. At every step agent i sums the previous hidden states of the other present agents into an
N0 x N0 grid of `neighborhood` metres centred on i and oriented with i's agent frame (x forward,
cell = row * N0 + col, row along y); the social tensor [N0*N0*D] and i's displacement in its own
frame are each embedded by Linear + ReLU and fed to the LSTM. The head gives a bivariate Gaussian
(mu, sigma, rho) of the next displacement in the agent's frame; training minimises its NLL.

Frames. An agent's frame is its heading at its last observed frame: in `predict` the data heading,
else the direction of its last two observed positions (`samples.agent_poses`); in training the
batch's heading features there (the same data heading; when it is missing they fall back to the
velocity direction, which differs only for slow agents). Positions and the grid use one common
frame per scene. Unobserved frames are edge-padded (`features.edge_fill`); an agent joins the
pooling and updates its state from its first observed frame on.

Design for training on `AgentBatch` (one sample agent and its nearest neighbours, no neighbour
futures): each sample is a local scene of the sample agent (row 0) and its `max_neighbors` nearest
neighbours. The history runs jointly; in the future the sample agent is teacher-forced with its
true displacements (Alahi's training), while the neighbours, whose futures the batch does not hold,
move along the model's own mean prediction (detached), so the pooling in the future sees a
plausible scene at no extra data cost. The loss is the NLL of the sample agent's future steps.
The pooled tensor is never built: the social embedding is linear in it, so each hidden state is
projected once per cell and the (i, j) pairs found by a numba kernel add up the projections
(`social_embedding`); with positions in numpy and no [B, A, N0^2, D] buffer, one scene of 21
agents predicts 6 modes in about 12 ms on one CPU thread (default sizes).

Modes. Mode 0 is the mean rollout (every agent follows its Gaussian mean: deterministic, the
single trajectory a closed-loop planner should use); modes 1..K-1 are joint samples of the whole
scene (`mean_first=False`: all K are samples). Probabilities are uniform, so the stable sort keeps
this order. Each scene draws all its noise up front from its own generator, in row order.

`SocialFeaturesLSTM` ("slstm_features") is what the release evaluated as "S-LSTM": the LSTM of
`wm_bench.models.lstm` fed the three hand-made social features of `wm_bench.models.features` per
step (min distance front, back, number of neighbours; 5-d input, 5,050 parameters).
"""

from __future__ import annotations

import math
from typing import Callable

import wm_bench.jitcache  # noqa: F401  (before any @njit: caches keyed on all numba sources)
import numba
import numpy as np
import torch
from torch import Tensor, nn

from wm_bench.data.batch import AgentBatch
from wm_bench.data.samples import SampleConfig, agent_poses
from wm_bench.models.features import edge_fill
from wm_bench.models.lstm import LSTMPredictor, crop_frames, lstm_cell, scene_normals
from wm_bench.models.protocol import Observation, Prediction, check_compatible, sort_modes


@numba.njit(cache=True)
def _pairs_kernel(p, cs, present, size, n, dest, src):  # pragma: no cover - compiled
    B, A = present.shape
    scale, half, k = n / size, n / 2.0, 0
    for b in range(B):
        for i in range(A):
            if not present[b, i]:
                continue
            c, s = cs[b, i, 0], cs[b, i, 1]
            for j in range(A):
                if j == i or not present[b, j]:
                    continue
                dx, dy = p[b, j, 0] - p[b, i, 0], p[b, j, 1] - p[b, i, 1]
                col = math.floor((c * dx + s * dy) * scale + half)
                row = math.floor((c * dy - s * dx) * scale + half)
                if 0 <= col < n and 0 <= row < n:
                    dest[k] = b * A + i
                    src[k] = (b * A + j) * n * n + int(row) * n + int(col)
                    k += 1
    return k


def grid_pairs(p: np.ndarray, cs: np.ndarray, present: np.ndarray, size: float,
               n: int) -> tuple[np.ndarray, np.ndarray]:
    """Who pools whom into which cell: dest [P] = b * A + i and src [P] = (b * A + j) * n * n + cell,
    for every present neighbour j inside present agent i's grid, in (b, i, j) order.

    p [B, A, 2] common-frame positions, cs [B, A, 2] (cos, sin) of each agent's frame heading,
    present [B, A]; the grid is `size` metres square, n x n cells centred on i, cell = row * n + col
    with col along i's +x (forward) and row along its +y (left).
    """
    B, A = present.shape
    dest = np.empty(B * A * A, np.int64)
    src = np.empty(B * A * A, np.int64)
    k = _pairs_kernel(p, cs, present, float(size), int(n), dest, src)
    return dest[:k], src[:k]


def social_embedding(h: Tensor, dest: np.ndarray, src: np.ndarray, layer: nn.Linear, n_cells: int) -> Tensor:
    """``layer(social tensor)`` [B, A, E] without building the sum-pooled tensor [B, A, n_cells * D].

    The layer is linear, so W vec(H_i) = sum_j W[:, cell_ij, :] h_j: every hidden state is projected
    once per cell (h @ W as [D, n_cells * E]) and the pairs of `grid_pairs` add up the projections.
    Besides skipping a mostly-zero tensor, the only matrix product reduces over D, which keeps each
    row's result independent of how many rows are batched with it (MKL's float32 products over a
    long reduction, like n_cells * D, are not).
    """
    B, A, D = h.shape
    E = layer.out_features
    w = layer.weight.view(E, n_cells, D).permute(2, 1, 0).reshape(D, n_cells * E)
    proj = (h.reshape(B * A, D) @ w).view(B * A * n_cells, E)
    out = proj.new_zeros(B * A, E).index_add(0, torch.from_numpy(dest), proj[torch.from_numpy(src)])
    return (out + layer.bias).view(B, A, E)


_LOG_SIG = (-5.0, 3.0)
_RHO = 0.99


def gaussian(params: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Head output [..., 5] -> mu [..., 2], sigma [..., 2] (exp, clamped), rho [...] in (-0.99, 0.99)."""
    return params[..., :2], torch.exp(params[..., 2:4].clamp(*_LOG_SIG)), _RHO * torch.tanh(params[..., 4])


def gaussian_nll(params: Tensor, x: Tensor) -> Tensor:
    """[...] negative log-likelihood of x [..., 2] under the bivariate Gaussians params [..., 5]."""
    mu, sig, rho = gaussian(params)
    z = (x - mu) / sig
    one = 1.0 - rho * rho
    q = (z[..., 0] ** 2 + z[..., 1] ** 2 - 2.0 * rho * z[..., 0] * z[..., 1]) / one
    return np.log(2 * np.pi) + torch.log(sig).sum(-1) + 0.5 * torch.log(one) + 0.5 * q


@numba.njit(cache=True)
def _sample_kernel(prm, z, cs, p, d):  # pragma: no cover - compiled
    B, A = p.shape[:2]
    for b in range(B):
        for a in range(A):
            sx = math.exp(min(max(prm[b, a, 2], _LOG_SIG[0]), _LOG_SIG[1]))
            sy = math.exp(min(max(prm[b, a, 3], _LOG_SIG[0]), _LOG_SIG[1]))
            rho = _RHO * math.tanh(prm[b, a, 4])
            z0, z1 = z[b, a, 0], z[b, a, 1]
            dx = prm[b, a, 0] + sx * z0
            dy = prm[b, a, 1] + sy * (rho * z0 + math.sqrt(1.0 - rho * rho) * z1)
            d[b, a, 0], d[b, a, 1] = dx, dy
            c, s = cs[b, a, 0], cs[b, a, 1]
            p[b, a, 0] += c * dx - s * dy
            p[b, a, 1] += s * dx + c * dy


def gaussian_step(params: np.ndarray, z: np.ndarray, cs: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Draw own-frame displacements d = mu + L z (L the covariance's Cholesky factor) from params
    [B, A, 5] and standard normals z [B, A, 2]; moves the common-frame positions p [B, A, 2] in place
    by d rotated out of the frames cs [B, A, 2]. Returns d [B, A, 2]."""
    d = np.empty(p.shape, p.dtype)
    _sample_kernel(params, z, cs, p, d)
    return d


def _rot(v: Tensor, cs: Tensor, inverse: bool = False) -> Tensor:
    """Vectors v [..., 2] into (inverse: out of) the frames with (cos, sin) cs [..., 2]."""
    c, s = cs[..., 0], cs[..., 1]
    s = -s if inverse else s
    return torch.stack([c * v[..., 0] + s * v[..., 1], c * v[..., 1] - s * v[..., 0]], -1)


class SocialLSTM(nn.Module):
    """Alahi's Social LSTM for all agents of a scene (see the module doc).

    Args:
        frame_dt, obs_len, fut_len, num_modes: the time base it is built for.
        embed: size of the displacement and social-tensor embeddings (paper 64).
        hidden: LSTM state size D (paper 128).
        grid: N0, cells per side (paper 8); neighborhood: side of the grid in metres.
        max_neighbors: neighbours of an AgentBatch sample that join its local scene in training.
        mean_first: mode 0 is the mean rollout (else all K modes are samples).
    """

    name = "slstm"
    kind = "learned"

    def __init__(self, frame_dt: float, obs_len: int = 20, fut_len: int = 30, num_modes: int = 6,
                 embed: int = 32, hidden: int = 32, grid: int = 4, neighborhood: float = 32.0,
                 max_neighbors: int = 16, mean_first: bool = True) -> None:
        super().__init__()
        self.frame_dt, self.obs_len, self.fut_len = float(frame_dt), int(obs_len), int(fut_len)
        self.num_modes = int(num_modes)
        self.grid, self.neighborhood = int(grid), float(neighborhood)
        self.max_neighbors, self.mean_first = int(max_neighbors), bool(mean_first)
        self.sample_config = SampleConfig(max_lanes=0, max_neighbors=self.max_neighbors)
        self.pos_embed = nn.Linear(2, embed)
        self.social_embed = nn.Linear(self.grid * self.grid * hidden, embed)
        self.cell = nn.LSTMCell(2 * embed, hidden)
        self.head = nn.Linear(hidden, 5)

    # --- the recurrence (positions, frames and presence are numpy: they carry no gradient) ---------
    def step(self, p: np.ndarray, d: Tensor, present: np.ndarray, cs: np.ndarray, h: Tensor, c: Tensor,
             keep: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """One step of all agents: positions p [B, A, 2], own-frame displacements d [B, A, 2], state
        (h, c) [B, A, D]; rows where keep [B, A, 1] is False keep their state."""
        B, A, D = h.shape
        dest, src = grid_pairs(p, cs, present, self.neighborhood, self.grid)
        social = social_embedding(h, dest, src, self.social_embed, self.grid * self.grid)
        x = torch.relu(torch.cat([self.pos_embed(d), social], -1))
        h2, c2 = lstm_cell(x.view(B * A, -1), h.view(B * A, D), c.view(B * A, D), self.cell)
        h2, c2 = h2.view(B, A, D), c2.view(B, A, D)
        if keep is None:
            return h2, c2
        return torch.where(keep, h2, h), torch.where(keep, c2, c)

    def encode(self, pos: Tensor, mask: Tensor, cs: np.ndarray) -> tuple[Tensor, Tensor, np.ndarray, np.ndarray]:
        """Run the history pos [B, A, T, 2] float32, mask [B, A, T]: -> h, c [B, A, D], last positions
        [B, A, 2] and present [B, A] (observed at some history frame) as numpy."""
        B, A, T = mask.shape
        p = torch.from_numpy(edge_fill(pos.numpy(), mask.numpy()).astype(np.float32))
        appeared = mask.cummax(dim=-1).values
        d = _rot(torch.diff(p, dim=2, prepend=p[:, :, :1]), torch.from_numpy(cs)[:, :, None])
        p_np, app_np = p.detach().numpy(), appeared.numpy()
        h = pos.new_zeros(B, A, self.cell.hidden_size)
        c = torch.zeros_like(h)
        for t in range(T):
            h, c = self.step(np.ascontiguousarray(p_np[:, :, t]), d[:, :, t], np.ascontiguousarray(app_np[:, :, t]),
                             cs, h, c, appeared[:, :, t, None])
        return h, c, p_np[:, :, -1].copy(), app_np[:, :, -1].copy()

    def decode(self, h: Tensor, c: Tensor, p: np.ndarray, present: np.ndarray, cs: np.ndarray,
               choose: Callable[[int, Tensor, np.ndarray], Tensor], steps: int | None = None
               ) -> tuple[np.ndarray, Tensor]:
        """Roll out `steps` (fut_len) steps from positions p [B, A, 2] (moved in place): choose(k, params
        [B, A, 5], p) returns the own-frame displacements [B, A, 2] and moves p by them. Returns
        positions [B, A, steps, 2] and the Gaussian parameters [B, A, steps, 5]."""
        F = self.fut_len if steps is None else steps
        out_p, out_params = [], []
        for k in range(F):
            prm = self.head(h)
            d = choose(k, prm, p)
            out_p.append(p.copy())
            out_params.append(prm)
            if k < F - 1:
                h, c = self.step(p, d, present, cs, h, c)
        return np.stack(out_p, 2), torch.stack(out_params, 2)

    def sample(self, pos: Tensor, mask: Tensor, cs: np.ndarray, noise: np.ndarray, steps: int | None = None
               ) -> np.ndarray:
        """K joint rollouts per scene: noise [B, K, A, T_fut, 2] -> positions [B, K, A, steps (T_fut), 2]
        (the first `steps` of the same rollouts)."""
        B, K, A = noise.shape[:3]
        h, c, p, present = self.encode(pos, mask, cs)
        z = noise.reshape(B * K, A, self.fut_len, 2).transpose(2, 0, 1, 3).copy()  # [T_fut, B*K, A, 2]
        if self.mean_first:
            z[:, ::K] = 0.0
        rep = lambda x: np.repeat(x, K, axis=0)  # noqa: E731 - the K rollouts share the history
        cs_k = rep(cs)

        def draw(k: int, prm: Tensor, q: np.ndarray) -> Tensor:
            return torch.from_numpy(gaussian_step(prm.detach().numpy(), z[k], cs_k, q))

        traj, _ = self.decode(h.repeat_interleave(K, 0), c.repeat_interleave(K, 0), rep(p), rep(present), cs_k, draw,
                              steps)
        return traj.reshape(B, K, A, traj.shape[2], 2)

    # --- AgentBatch: local scenes -----------------------------------------------------------------
    def local_scene(self, batch: AgentBatch) -> tuple[Tensor, Tensor, np.ndarray]:
        """Sample agent + nearest neighbours in its agent frame: pos [B, A, T, 2], mask [B, A, T] and
        the (cos, sin) of each one's heading at its last observed frame, cs [B, A, 2]."""
        n = self.max_neighbors
        feats = torch.cat([batch.history[:, None], batch.neighbors[:, :n]], 1).float()
        mask = torch.cat([batch.history_mask[:, None], batch.neighbors_mask[:, :n]], 1)
        si, ci = batch.HISTORY_FEATURES.index("sin_heading"), batch.HISTORY_FEATURES.index("cos_heading")
        t = torch.arange(mask.shape[-1]).expand_as(mask)
        last = torch.where(mask, t, torch.zeros_like(t)).amax(-1)
        sc = torch.gather(feats[..., [ci, si]], 2, last[..., None, None].expand(*last.shape, 1, 2))[:, :, 0]
        sc = torch.where(mask.any(-1, keepdim=True), sc, torch.tensor([1.0, 0.0]))
        sc = sc / torch.linalg.vector_norm(sc, dim=-1, keepdim=True).clamp(min=1e-6)
        return feats[..., :2].contiguous(), mask, np.ascontiguousarray(sc.numpy())

    def forward_batch(self, batch: AgentBatch, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """[B, K, T_fut, 2] agent-frame trajectories of the sample agents and [B, K] uniform probabilities."""
        pos, mask, cs = self.local_scene(batch)
        B, A = mask.shape[:2]
        noise = torch.randn((B, A, self.num_modes, self.fut_len, 2), generator=generator).transpose(1, 2).numpy()
        with torch.no_grad():
            traj = torch.from_numpy(self.sample(pos, mask, cs, noise)[:, :, 0])
        return traj, torch.full(traj.shape[:2], 1.0 / self.num_modes)

    def loss(self, batch: AgentBatch, generator: torch.Generator | None = None) -> Tensor:
        """NLL of the sample agents' true future displacements (teacher-forced; neighbours follow their
        mean), averaged over future steps whose delta has both ends valid."""
        pos, mask, cs = self.local_scene(batch)
        h, c, p, present = self.encode(pos, mask, cs)
        fut = torch.cat([torch.from_numpy(p[:, 0:1]), batch.future.float()], 1)  # [B, 1 + T_fut, 2]
        fm = batch.future_mask
        ok = fm & torch.cat([torch.ones_like(fm[:, :1]), fm[:, :-1]], 1)
        true_d = _rot(torch.diff(fut, dim=1), torch.from_numpy(cs[:, 0:1]))  # [B, T_fut, 2], own frame
        cs_t = torch.from_numpy(cs)

        def choose(k: int, prm: Tensor, q: np.ndarray) -> Tensor:
            d = prm[..., :2].detach().clone()
            d[:, 0] = torch.where(ok[:, k, None], true_d[:, k], d[:, 0])
            q += _rot(d, cs_t, inverse=True).numpy()
            return d

        _, params = self.decode(h, c, p, present, cs, choose)
        nll = gaussian_nll(params[:, 0], true_d)
        return (nll * ok).sum() / ok.sum().clamp(min=1)

    # --- the Predictor protocol -------------------------------------------------------------------
    def predict(self, obs: Observation) -> Prediction:
        """World-frame [S, N, K, T_fut, 2], all agents of a scene rolled out jointly; rows without history get zeros."""
        return self.predict_steps(obs, self.fut_len)

    @torch.inference_mode()
    def predict_steps(self, obs: Observation, steps: int) -> Prediction:
        """`predict`'s first `steps` future points, [S, N, K, steps, 2], rolling out only those (a DESPOT
        search that moves the agents to their first predicted point asks for 1: no recurrent step
        after the history). The noise drawn is `predict`'s, so are the points."""
        check_compatible(self, obs)
        steps = min(max(int(steps), 1), self.fut_len)
        S, N = obs.xy.shape[:2]
        xy = crop_frames(obs.xy, self.obs_len, 0.0)
        heading = crop_frames(obs.heading, self.obs_len, np.nan)
        mask = crop_frames(obs.valid, self.obs_len, False) & obs.agent_mask[..., None]
        T = mask.shape[-1]
        poses = agent_poses(xy.reshape(S * N, T, 2), heading.reshape(S * N, T), mask.reshape(S * N, T))
        cs = np.stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])], -1).reshape(S, N, 2).astype(np.float32)
        # One origin per scene keeps float32 positions small; it is added back in float64.
        last, live = poses[:, :2].reshape(S, N, 2), mask.any(-1)
        origin = (last * live[..., None]).sum(1) / np.maximum(live.sum(1), 1)[:, None]
        pos = torch.from_numpy(np.where(mask[..., None], xy - origin[:, None, None], 0.0).astype(np.float32))
        noise = scene_normals(obs.rng, S, (N, self.num_modes, self.fut_len, 2)).transpose(0, 2, 1, 3, 4)
        traj = self.sample(pos, torch.from_numpy(mask), cs, noise, steps)  # [S, K, N, steps, 2]
        traj = traj.transpose(0, 2, 1, 3, 4).astype(np.float64) + origin[:, None, None, None]
        traj[~live] = 0.0  # rows without history (padding): zeros, as `adapt.batch_to_prediction` gives
        return sort_modes(traj, np.full((S, N, self.num_modes), 1.0 / self.num_modes))


class SocialFeaturesLSTM(LSTMPredictor):
    """The release's "S-LSTM": `LSTMPredictor` with MIN_DISTANCE_FRONT, MIN_DISTANCE_BACK and
    NUM_NEIGHBORS per history step appended to the deltas (5-d input, 5,050 parameters). The
    neighbours are the batch's: the nearest 32 within 50 m at the last observed frame, in training
    and in `predict` alike (the release used every track of the sequence)."""

    name = "slstm_features"
    social = True
