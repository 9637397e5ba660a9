"""Alahi's Social LSTM: grid assignment, pooled embedding, Gaussian head, joint prediction, training."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.stats
import torch

from wm_bench.errors import ValidationError
from wm_bench.models.slstm import SocialLSTM, gaussian_nll, gaussian_step, grid_pairs, social_embedding

from tests.models._obs import make_obs
from tests.models._recurrent import (DT, batch_of, checkpoint_roundtrip, dataset, observation, one_thread,  # noqa: F401
                                     scenes, train_losses)

pytestmark = pytest.mark.usefixtures("one_thread")

# A 32 m grid of 4 x 4 cells (8 m): agent 0 at the origin facing +x, agent 1 facing +y.
HAND_P = np.array([[0.0, 0.0], [5.0, 3.0], [-10.0, 12.0], [20.0, 0.0], [1.0, 1.0]], np.float32)
HAND_CS = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0], [1.0, 0.0], [1.0, 0.0]], np.float32)
HAND_PRESENT = np.array([True, True, True, True, False])  # agent 4 is not there yet


def test_grid_pairs_hand_made_scene():
    p = np.stack([HAND_P, HAND_P])  # two identical scenes: the second is offset by A rows
    cs = np.stack([HAND_CS, HAND_CS])
    dest, src = grid_pairs(p, cs, np.stack([HAND_PRESENT, HAND_PRESENT]), 32.0, 4)
    C, A = 16, 5
    # (i, j, cell = row * 4 + col) worked out by hand in each i's frame:
    # 0 sees 1 at (5, 3) -> col 2, row 2 = 10; 2 at (-10, 12) -> col 0, row 3 = 12; 3 at (20, 0) is outside.
    # 1 (facing +y) sees 0 at (-3, 5) -> col 1, row 2 = 9; 2 at (9, 15) -> 15; 3 at (-3, -15) -> col 1, row 0 = 1.
    # 2 sees 0 at (10, -12) -> col 3, row 0 = 3; 1 at (15, -9) -> 3; 3 at (30, -12) is outside.
    # 3 sees 0 at (-20, 0): outside (col -1); 1 at (-15, 3) -> col 0, row 2 = 8; 2 is outside.
    want = [(0, 1, 10), (0, 2, 12), (1, 0, 9), (1, 2, 15), (1, 3, 1), (2, 0, 3), (2, 1, 3), (3, 1, 8)]
    got = [(d % A, (s // C) % A, s % C) for d, s in zip(dest.tolist(), src.tolist())]
    assert got == want + want
    assert (dest[8:] // A == 1).all() and (src[8:] // (A * C) == 1).all() and (dest[:8] < A).all()


def test_social_embedding_equals_the_dense_sum_pooled_tensor():
    torch.manual_seed(0)
    B, A, D, n = 2, 5, 3, 4
    p = np.stack([HAND_P, HAND_P[[1, 0, 2, 3, 4]]])
    present = np.stack([HAND_PRESENT, HAND_PRESENT])
    dest, src = grid_pairs(p, np.stack([HAND_CS, HAND_CS]), present, 32.0, n)
    h = torch.randn(B, A, D, dtype=torch.float64)
    layer = torch.nn.Linear(n * n * D, 7).double()
    dense = torch.zeros(B, A, n * n, D, dtype=torch.float64)  # Alahi's H_i(m, n, :), by brute force
    cs = np.stack([HAND_CS, HAND_CS])
    for b in range(B):
        for i in range(A):
            for j in range(A):
                if i == j or not (present[b, i] and present[b, j]):
                    continue
                c, s = cs[b, i]
                dx, dy = p[b, j] - p[b, i]
                col, row = math.floor((c * dx + s * dy) / 8 + 2), math.floor((c * dy - s * dx) / 8 + 2)
                if 0 <= col < n and 0 <= row < n:
                    dense[b, i, row * n + col] += h[b, j]
    ref = layer(dense.reshape(B, A, -1))
    got = social_embedding(h, dest, src, layer, n * n)
    torch.testing.assert_close(got, ref, rtol=1e-12, atol=1e-12)
    assert not torch.equal(got[0, 0], got[0, 1]) and torch.equal(got[0, 4], layer.bias)  # nobody pooled: bias


def test_gaussian_nll_and_sampling():
    mu, sig, rho = np.array([1.0, -2.0]), np.array([2.0, 0.5]), 0.6
    raw = torch.tensor([mu[0], mu[1], math.log(sig[0]), math.log(sig[1]), math.atanh(rho / 0.99)], dtype=torch.float64)
    cov = np.array([[sig[0] ** 2, rho * sig[0] * sig[1]], [rho * sig[0] * sig[1], sig[1] ** 2]])
    x = np.array([[0.3, -1.1], [4.0, -2.5], [1.0, -2.0]])
    got = gaussian_nll(raw.expand(3, 5), torch.from_numpy(x)).numpy()
    np.testing.assert_allclose(got, -scipy.stats.multivariate_normal(mu, cov).logpdf(x), rtol=1e-12)
    # draws: mean and covariance of the Gaussian; positions move by d rotated out of the agent frame
    M = 40000
    z = np.random.default_rng(0).standard_normal((M, 1, 2)).astype(np.float32)
    prm = np.broadcast_to(raw.float().numpy(), (M, 1, 5)).copy()
    cs = np.broadcast_to(np.array([math.cos(0.5), math.sin(0.5)], np.float32), (M, 1, 2)).copy()
    p = np.zeros((M, 1, 2), np.float32)
    d = gaussian_step(prm, z, cs, p)
    np.testing.assert_allclose(d[:, 0].mean(0), mu, atol=0.03)
    np.testing.assert_allclose(np.cov(d[:, 0].T), cov, atol=0.05)
    rot = np.array([[math.cos(0.5), -math.sin(0.5)], [math.sin(0.5), math.cos(0.5)]])
    np.testing.assert_allclose(p[:, 0], d[:, 0] @ rot.T, atol=1e-5)


def test_parameter_counts_default_and_paper_preset():
    # pos Linear(2->E) + social Linear(N0^2 * D -> E) + LSTMCell(2E -> D) + head Linear(D -> 5)
    assert sum(p.numel() for p in SocialLSTM(DT).parameters()) == 96 + 16_416 + 12_544 + 165
    paper = SocialLSTM(DT, embed=64, hidden=128, grid=8, neighborhood=32.0)
    assert sum(p.numel() for p in paper.parameters()) == 192 + 524_352 + 132_096 + 645


def test_predict_modes_mean_first_and_padding():
    torch.manual_seed(0)
    m = SocialLSTM(DT)
    scen = scenes((12, 9))
    a = m.predict(observation(scen, 1))
    b = m.predict(observation(scen, 2))
    assert a.trajectories.shape == (2, 12, 6, 30, 2)
    np.testing.assert_allclose(a.probabilities, 1 / 6, rtol=1e-12)
    assert a.trajectories[:, :, 0].tobytes() == b.trajectories[:, :, 0].tobytes()  # the mean: no draw
    assert np.abs(a.trajectories[:, :9, 1:] - b.trajectories[:, :9, 1:]).min(axis=(-1, -2)).max() > 0
    assert not a.trajectories[1, 9:].any()  # padding rows
    with pytest.raises(ValidationError, match="frame_dt"):
        SocialLSTM(0.3).predict(observation(scen))
    sampled = SocialLSTM(DT, mean_first=False)
    sampled.load_state_dict(m.state_dict())
    c = sampled.predict(observation(scen, 1))
    assert not np.array_equal(c.trajectories[:, :9, 0], a.trajectories[:, :9, 0])


def test_scenes_in_one_call_equal_separate_calls_and_seeds_give_bytes():
    torch.manual_seed(0)
    m = SocialLSTM(DT)
    scen = scenes()
    joint = m.predict(observation(scen, 7)).trajectories
    rng = np.random.default_rng(7)
    for i, s in enumerate(scen):
        alone = m.predict(observation([s], rng)).trajectories[0]
        np.testing.assert_allclose(joint[i, : s.num_tracks], alone, rtol=0, atol=1e-5)
    assert m.predict(observation(scen, 7)).trajectories.tobytes() == joint.tobytes()


def test_predict_steps_are_the_first_points_of_predict_bit_for_bit():
    torch.manual_seed(0)
    m = SocialLSTM(DT)
    scen = scenes((12, 9))
    full = m.predict(observation(scen, 5))
    for steps in (1, 4, 30):
        short = m.predict_steps(observation(scen, 5), steps)
        assert short.trajectories.shape == (2, 12, 6, steps, 2)
        assert short.trajectories.tobytes() == full.trajectories[..., :steps, :].copy().tobytes()


def test_only_neighbours_inside_the_grid_change_a_prediction():
    torch.manual_seed(0)
    m = SocialLSTM(DT)
    t = np.arange(20) * DT
    me = np.stack([8.0 * t, np.zeros(20)], -1)

    def mean_mode(other: np.ndarray, present: bool = True) -> np.ndarray:
        xy = np.stack([me, other])[None]
        mask = np.array([[True, present]])
        return m.predict(make_obs(xy, frame_dt=DT, agent_mask=mask)).trajectories[0, 0, 0]

    alone = mean_mode(me + 200.0, present=False)
    far = mean_mode(me + np.array([0.0, 60.0]))  # 60 m to the left: never in the 32 m grid
    near = mean_mode(me + np.array([0.0, 4.0]))
    # (the far agent moves the scene's float32 origin: equal up to rounding)
    np.testing.assert_allclose(far, alone, rtol=0, atol=2e-5)
    assert np.abs(near - alone).max() > 1e-2


def test_local_scene_frames_and_forward_batch():
    torch.manual_seed(0)
    m = SocialLSTM(DT)
    b = batch_of(dataset(m, n=2), range(10))
    pos, mask, cs = m.local_scene(b)
    assert pos.shape[:2] == mask.shape[:2] == cs.shape[:2] == (10, 1 + min(16, b.neighbors.shape[1]))
    np.testing.assert_allclose(cs[:, 0], np.tile([1.0, 0.0], (10, 1)), atol=1e-6)  # the sample's own frame
    traj, prob = m.forward_batch(b, torch.Generator().manual_seed(0))
    again, _ = m.forward_batch(b, torch.Generator().manual_seed(1))
    assert traj.shape == (10, 6, 30, 2) and torch.allclose(prob, torch.full((10, 6), 1 / 6))
    assert torch.equal(traj[:, 0], again[:, 0]) and not torch.equal(traj[:, 1:], again[:, 1:])


def test_training_reduces_the_nll():
    losses = train_losses(SocialLSTM(DT), steps=25, batch_size=16, lr=3e-3)
    assert np.mean(losses[-5:]) < np.mean(losses[:3]) - 1.0, losses


def test_checkpoint_reload_predicts_the_same_bytes(tmp_path):
    module, loaded = checkpoint_roundtrip({"name": "slstm", "grid": 3, "hidden": 8, "embed": 8}, tmp_path)
    assert type(loaded) is SocialLSTM and loaded.grid == 3 and loaded.cell.hidden_size == 8
    scen = scenes((10,))
    a = module.model.predict(observation(scen, 5)).trajectories
    assert a.tobytes() == loaded.predict(observation(scen, 5)).trajectories.tobytes()
