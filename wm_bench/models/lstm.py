"""The release's LSTM encoder-decoder ("LSTM ED" of the Argoverse baselines, made multimodal by noise).

Spec: predictors.md 3.5. Inputs: the Argoverse normalisation + delta of each track's own history
(`wm_bench.models.features.argoverse_inputs`: edge-padded, first point at the origin, last point
on +x, first differences with step 0 zeroed). Encoder: per step Linear(F -> 8) + ReLU, LSTM(8 -> 16)
from a zero state. One 8-d N(0, I) draw is appended to both h and c (24-d decoder state), at
training time too. Decoder: Linear(2 -> 8) + ReLU, LSTMCell(8 -> 24), Linear(24 -> 2) predicting the
next delta, fed back for `fut_len` steps; its first input is the last encoder input's delta. Loss:
MSE on the deltas. K modes are K independent noise draws with uniform probabilities, in draw order
(the release's closed loop used the first draw). 5,026 parameters with F = 2; 5,050 with F = 5,
the release's "S-LSTM" (`wm_bench.models.slstm.SocialFeaturesLSTM`).

Prediction runs the network through `wm_bench.models.lstm_kernel` (one numba call, a third of
torch's time at these sizes, and a row's output does not depend on the rows or modes beside it);
training runs torch's forward (`rollout`) for its gradients. The two agree to a few float32 ulps
(the kernel's activations are rational approximations), and every prediction (static evaluation,
RVO, DESPOT) goes through the kernel, so the static table and the closed loop see one network.

Training and prediction see the same features: `predict` builds the very `AgentBatch` the
training loader builds (`wm_bench.models.adapt.observation_to_batch`); the normalisation does not
depend on the agent frame the batch is in, and outputs go back through `world_from_agent` (float64).
Noise: each scene draws its rows' noise [N, K, noise_dim] from its own generator (`scene_normals`:
one draw of `obs.rng` per scene, in scene order), so one call on S scenes equals S calls sharing
the generator, padding rows included.

Training: by default every step back-propagates through the full autoregressive rollout (what
inference runs, and what trains best on small data). `curriculum=(1, 10, 30)` reproduces the
release's schedule: the loss covers the first `curriculum[stage]` rollout steps and the stage
advances after `patience` validations without improvement of ``val/loss`` (`on_epoch_end`).
"""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
import torch
from torch import Tensor, nn

from wm_bench.data.batch import AgentBatch
from wm_bench.data.samples import SampleConfig, world_from_agent
from wm_bench.models.adapt import batch_to_prediction, observation_to_batch, row_positions
from wm_bench.models.features import ArgoInputs, argoverse_inputs, deltas_to_positions, future_deltas
from wm_bench.models import lstm_kernel
from wm_bench.models.normals import seeded_normals
from wm_bench.models.protocol import Observation, Prediction, check_compatible


def crop_frames(a: np.ndarray, obs_len: int, fill: Any) -> np.ndarray:
    """The last `obs_len` frames of [S, N, T, ...] arrays, front-padded with `fill` when T is shorter."""
    T = a.shape[2]
    if T >= obs_len:
        return a[:, :, T - obs_len :]
    pad = np.full(a.shape[:2] + (obs_len - T,) + a.shape[3:], fill, dtype=a.dtype)
    return np.concatenate([pad, a], axis=2)


def lstm_cell(x: Tensor, h: Tensor, c: Tensor, cell: nn.LSTMCell) -> tuple[Tensor, Tensor]:
    """`cell`'s step in fewer torch ops than `nn.LSTMCell.forward` (per-op dispatch dominates at
    these sizes): one sigmoid over all gates, gate order i, f, g, o."""
    H = cell.hidden_size
    g = torch.addmm(cell.bias_ih + cell.bias_hh, x, cell.weight_ih.t()).addmm_(h, cell.weight_hh.t())
    s = torch.sigmoid(g)
    c = torch.addcmul(s[:, H : 2 * H] * c, s[:, :H], torch.tanh(g[:, 2 * H : 3 * H]))
    return s[:, 3 * H :] * torch.tanh(c), c


def scene_normals(rng: np.random.Generator, num_scenes: int, shape: tuple[int, ...]) -> np.ndarray:
    """[num_scenes, *shape] float32 standard normals, scene s from its own numpy generator seeded by
    the s-th draw of `rng`: a call on S scenes draws what S one-scene calls sharing `rng` draw, and
    numpy fills in order, so the entries of row r do not depend on how many padding rows follow
    (torch's vectorised normal fill redraws the tail of a tensor whose size is not a multiple of 16)."""
    # One array draw of the seeds is the S scalar draws; `normals` fills numpy's streams in numba.
    return seeded_normals(rng.integers(2**63, size=num_scenes), shape)


class LSTMPredictor(nn.Module):
    """The release's multimodal LSTM encoder-decoder (see the module doc).

    Args:
        frame_dt, obs_len, fut_len, num_modes: the time base it is built for.
        embed, hidden, noise_dim: 8, 16, 8 in the release (decoder state hidden + noise_dim).
        curriculum: rollout lengths of the release's schedule, e.g. (1, 10, 30); () = full rollout.
        patience: validations without improvement before the next curriculum stage.
    """

    name = "lstm"
    kind = "learned"
    social = False

    def __init__(self, frame_dt: float, obs_len: int = 20, fut_len: int = 30, num_modes: int = 6,
                 embed: int = 8, hidden: int = 16, noise_dim: int = 8, curriculum: Sequence[int] = (),
                 patience: int = 3) -> None:
        super().__init__()
        self.frame_dt, self.obs_len, self.fut_len = float(frame_dt), int(obs_len), int(fut_len)
        self.num_modes, self.noise_dim = int(num_modes), int(noise_dim)
        self.curriculum, self.patience = tuple(int(c) for c in curriculum), int(patience)
        if any(not 1 <= c <= self.fut_len for c in self.curriculum):
            raise ValueError(f"curriculum {self.curriculum} must lie in 1..{self.fut_len}")
        # Lanes are never read; neighbours only for the social features.
        self.sample_config = SampleConfig(max_lanes=0, max_neighbors=32 if self.social else 0)
        self.enc_embed = nn.Linear(5 if self.social else 2, embed)
        self.encoder = nn.LSTM(embed, hidden, batch_first=True)
        self.dec_embed = nn.Linear(2, embed)
        self.decoder = nn.LSTMCell(embed, hidden + self.noise_dim)
        self.head = nn.Linear(hidden + self.noise_dim, 2)
        # (stage, validations without improvement, best val/loss, last val/loss seen), saved with the
        # weights so that a resumed run continues the schedule.
        self.register_buffer("curriculum_state", torch.tensor([0.0, 0.0, np.inf, np.nan], dtype=torch.float64))

    # --- features and network ---------------------------------------------------------------------
    def inputs(self, batch: AgentBatch) -> ArgoInputs:
        """The Argoverse inputs [B, T_obs, 2 | 5] of a batch (in float64, like the release's)."""
        return self.position_inputs(batch.history[..., :2].numpy(), batch.history_mask.numpy(),
                                    batch.neighbors[..., :2].numpy(), batch.neighbors_mask.numpy())

    def position_inputs(self, history: np.ndarray, mask: np.ndarray, neighbors: np.ndarray,
                        neighbors_mask: np.ndarray) -> ArgoInputs:
        """`inputs` from the batch's agent-frame positions: history [B, T, 2] float32, mask [B, T];
        neighbors [B, M, T, 2] float32, neighbors_mask [B, M, T] (read only with social features)."""
        xy = history.astype(np.float64)
        if not self.social:
            return argoverse_inputs(xy, mask)
        return argoverse_inputs(xy, mask, neighbors.astype(np.float64), neighbors_mask, self.frame_dt)

    def rollout(self, x: Tensor, noise: Tensor, steps: int | None = None) -> Tensor:
        """Encoder inputs x [R, T, F], noise [R, K, noise_dim] -> predicted deltas [R, K, steps, 2]."""
        R, K = noise.shape[:2]
        _, (h, c) = self.encoder(torch.relu(self.enc_embed(x)))
        z = noise.reshape(R * K, -1)
        h = torch.cat([h[0].repeat_interleave(K, dim=0), z], -1)
        c = torch.cat([c[0].repeat_interleave(K, dim=0), z], -1)
        # The fed-back delta only enters through dec_embed, so head and embedding fold into one affine map
        # of h (one op per step less); the deltas themselves come from one head call at the end.
        w = self.dec_embed.weight @ self.head.weight
        b = self.dec_embed.weight @ self.head.bias + self.dec_embed.bias
        e = torch.relu(self.dec_embed(x[:, -1, :2])).repeat_interleave(K, dim=0)
        hs = []
        for _ in range(self.fut_len if steps is None else steps):
            h, c = lstm_cell(e, h, c, self.decoder)
            hs.append(h)
            e = torch.relu(nn.functional.linear(h, w, b))
        return self.head(torch.stack(hs, dim=1)).reshape(R, K, -1, 2)

    def kernel_weights(self) -> lstm_kernel.KernelWeights:
        """The weights `lstm_kernel` reads, rebuilt when a parameter has changed (an optimiser step or
        `load_state_dict` bumps the tensor's version; a copy of the module has new storage)."""
        key = tuple((t.data_ptr(), t._version) for t in lstm_kernel.source_tensors(self))
        cached = self.__dict__.get("_kernel_cache")
        if cached is None or cached[0] != key:
            cached = (key, lstm_kernel.kernel_weights(self))
            self.__dict__["_kernel_cache"] = cached
        return cached[1]

    def decode(self, features: np.ndarray, noise: np.ndarray, steps: int, modes: int | None = None) -> np.ndarray:
        """Predicted deltas [R, M, steps, 2] float64 of encoder inputs [R, T, F] (float64, rounded to
        float32 as `rollout`'s callers round them) and noise [R, K, noise_dim], the first M = `modes`
        draws (default all): the inference network (`lstm_kernel`)."""
        out = lstm_kernel.rollout(self.kernel_weights(), features.astype(np.float32), noise, steps, modes)
        return out.astype(np.float64)

    def trajectories(self, batch: AgentBatch, noise: Tensor, steps: int | None = None) -> Tensor:
        """[B, K, steps (T_fut), 2] agent-frame positions for noise [B, K, noise_dim]."""
        inp = self.inputs(batch)
        deltas = self.rollout(torch.from_numpy(inp.features).float(), noise, steps)
        return torch.from_numpy(deltas_to_positions(deltas.detach().double().numpy(), inp))

    # --- the trainable-model interface ------------------------------------------------------------
    def forward_batch(self, batch: AgentBatch, generator: torch.Generator | None = None) -> tuple[Tensor, Tensor]:
        """[B, K, T_fut, 2] agent-frame trajectories (draw order) and [B, K] uniform probabilities."""
        noise = torch.randn((batch.batch_size, self.num_modes, self.noise_dim), generator=generator)
        traj = self.trajectories(batch, noise).float()
        return traj, torch.full(traj.shape[:2], 1.0 / self.num_modes)

    @property
    def rollout_len(self) -> int:
        """Future steps the loss covers now (the curriculum stage's length, else fut_len)."""
        if not self.curriculum:
            return self.fut_len
        return self.curriculum[min(int(self.curriculum_state[0]), len(self.curriculum) - 1)]

    def loss(self, batch: AgentBatch, generator: torch.Generator | None = None) -> Tensor:
        """MSE of one noise draw's predicted deltas against the true ones (normalised frame), over the
        first `rollout_len` steps whose delta has both ends valid."""
        inp = self.inputs(batch)
        n = self.rollout_len
        noise = torch.randn((batch.batch_size, 1, self.noise_dim), generator=generator)
        pred = self.rollout(torch.from_numpy(inp.features).float(), noise, n)[:, 0]
        target = torch.from_numpy(future_deltas(batch.future[:, :n].double().numpy(), inp)).float()
        fm = batch.future_mask[:, :n]
        ok = fm & torch.cat([torch.ones_like(fm[:, :1]), fm[:, :-1]], dim=1)
        err = ((pred - target) ** 2).mean(-1)
        return (err * ok).sum() / ok.sum().clamp(min=1)

    def on_epoch_end(self, epoch: int, metrics: Mapping[str, float]) -> None:
        """Curriculum: count a new ``val/loss`` (a repeated value is the same validation, logged again
        in an epoch without one) and advance after `patience` without improvement."""
        value = metrics.get("val/loss")
        st = self.curriculum_state
        if not self.curriculum or value is None or value == st[3].item():
            return
        st[3] = value
        if value < st[2].item():
            st[2], st[1] = value, 0.0
            return
        st[1] += 1
        if st[1] >= self.patience and st[0] < len(self.curriculum) - 1:
            st[0] += 1
            st[1], st[2] = 0.0, np.inf  # the release kept a best checkpoint per rollout length

    # --- the Predictor protocol -------------------------------------------------------------------
    def predict(self, obs: Observation) -> Prediction:
        """World-frame [S, N, K, T_fut, 2]; rows without history get zeros."""
        return self.predict_steps(obs, self.fut_len)

    @torch.inference_mode()
    def predict_steps(self, obs: Observation, steps: int) -> Prediction:
        """`predict`'s first `steps` future points, [S, N, K, steps, 2], decoding only those: a DESPOT
        search that moves the agents to their first predicted point asks for 1 (the decoder's 30
        steps were half the cost of a call). The noise drawn is `predict`'s, so are the points."""
        check_compatible(self, obs)
        steps = min(max(int(steps), 1), self.fut_len)
        batch, index = observation_to_batch(obs, self.sample_config, obs_len=self.obs_len, fut_len=self.fut_len)
        S, N = obs.agent_mask.shape
        noise = scene_normals(obs.rng, S, (N, self.num_modes, self.noise_dim))[index[:, 0], index[:, 1]]
        inp = self.inputs(batch)
        traj = deltas_to_positions(self.decode(inp.features, noise, steps), inp)
        return batch_to_prediction(traj, np.full(traj.shape[:2], 1.0 / self.num_modes), batch, index, obs)

    @torch.inference_mode()
    def predict_top_rows(self, xy: np.ndarray, valid: np.ndarray, heading: np.ndarray, steps: int,
                         rng: np.random.Generator, frame_dt: float) -> np.ndarray:
        """[S, N, steps, 2] float64: the top mode of `predict_steps` on scenes whose every row is an
        agent (xy [S, N, T, 2], valid [S, N, T], heading [S, N, T]; `rng` as ``obs.rng``), bit for bit,
        as DESPOT's search asks for it (``exo_mode=top``): the modes have uniform probabilities, so the
        top one is the first draw. No `AgentBatch` is built (`adapt.row_positions`), nothing is sorted,
        and only the first draw is decoded (a kernel row does not depend on the rows or modes beside
        it). It draws from `rng` what `predict_steps` draws."""
        if abs(float(frame_dt) - self.frame_dt) > 1e-9:
            raise ValueError(f"model {self.name!r} was trained at frame_dt {self.frame_dt} s, the search runs at "
                             f"{frame_dt} s")
        steps = min(max(int(steps), 1), self.fut_len)
        cfg = self.sample_config
        rp = row_positions(xy, valid, heading, self.obs_len, cfg.max_neighbors, cfg.neighbor_radius)
        S, N = valid.shape[:2]
        noise = scene_normals(rng, S, (N, self.num_modes, self.noise_dim))[rp.index[:, 0], rp.index[:, 1]]
        inp = self.position_inputs(rp.history, rp.history_mask, rp.neighbors, rp.neighbors_mask)
        traj = deltas_to_positions(self.decode(inp.features, noise, steps, 1), inp)  # [B, 1, steps, 2] agent frame
        W = world_from_agent(rp.poses)
        world = np.einsum("bij,bktj->bkti", W[:, :2, :2], traj) + W[:, None, None, :2, 2]  # as `world_prediction`
        out = np.zeros((S, N, steps, 2))
        out[rp.index[:, 0], rp.index[:, 1]] = world[:, 0]
        return out
