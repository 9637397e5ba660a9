"""The release's LSTM encoder-decoder and its social-features variant (slstm_features)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from wm_bench.errors import ValidationError
from wm_bench.models.lstm import LSTMPredictor, crop_frames, scene_normals
from wm_bench.models.slstm import SocialFeaturesLSTM

from tests.models._recurrent import (DT, batch_of, checkpoint_roundtrip, dataset, observation, one_thread,  # noqa: F401
                                     scenes, train_losses)

pytestmark = pytest.mark.usefixtures("one_thread")

MODELS = [LSTMPredictor, SocialFeaturesLSTM]


def test_parameter_counts_and_layers_are_the_releases():
    # enc Linear(2->8) 24 + LSTM(8->16) 4*16*(8+16)+2*64 = 1664; dec Linear(2->8) 24 + LSTMCell(8->24)
    # 4*24*(8+24)+2*96 = 3264; head Linear(24->2) 50: 5,026. Five inputs: 24 more weights -> 5,050.
    for cls, count, f in ((LSTMPredictor, 5026, 2), (SocialFeaturesLSTM, 5050, 5)):
        m = cls(DT)
        assert sum(p.numel() for p in m.parameters()) == count
        sizes = (m.enc_embed.in_features, m.encoder.hidden_size, m.decoder.hidden_size, m.head.out_features)
        assert sizes == (f, 16, 24, 2)


@pytest.mark.parametrize("cls", MODELS)
def test_predict_shapes_uniform_probabilities_and_padding(cls):
    torch.manual_seed(0)
    m = cls(DT)
    scen = scenes((12, 9))
    pred = m.predict(observation(scen, 4))
    assert pred.trajectories.shape == (2, 12, 6, 30, 2) and pred.trajectories.dtype == np.float64
    np.testing.assert_allclose(pred.probabilities, 1 / 6, rtol=1e-12)
    assert not pred.trajectories[1, 9:].any()  # padding rows: zeros
    with pytest.raises(ValidationError, match="frame_dt"):
        cls(0.3).predict(observation(scen))


@pytest.mark.parametrize("cls", MODELS)
def test_scenes_in_one_call_equal_separate_calls_and_seeds_give_bytes(cls):
    torch.manual_seed(0)
    m = cls(DT)
    scen = scenes()
    joint = m.predict(observation(scen, 7)).trajectories
    rng = np.random.default_rng(7)
    for i, s in enumerate(scen):  # one generator shared by the separate calls, as a planner would
        alone = m.predict(observation([s], rng)).trajectories[0]
        np.testing.assert_allclose(joint[i, : s.num_tracks], alone, rtol=0, atol=1e-5)
    again = m.predict(observation(scen, 7)).trajectories
    assert again.tobytes() == joint.tobytes()
    other = m.predict(observation(scen, 8)).trajectories
    assert np.abs(other - joint).max() > 1e-3


@pytest.mark.parametrize("cls", MODELS)
def test_predict_steps_are_the_first_points_of_predict_bit_for_bit(cls):
    # DESPOT's search and its logged rollout ask for the first point only (despot/exo.py).
    torch.manual_seed(0)
    m = cls(DT)
    scen = scenes((12, 9))
    full = m.predict(observation(scen, 5))
    for steps in (1, 4, 30, 99):
        short = m.predict_steps(observation(scen, 5), steps)
        F = min(steps, 30)
        assert short.trajectories.shape == (2, 12, 6, F, 2)
        assert short.trajectories.tobytes() == full.trajectories[..., :F, :].copy().tobytes()
        assert short.probabilities.tobytes() == full.probabilities.tobytes()


@pytest.mark.parametrize("cls", MODELS)
def test_predict_top_rows_is_the_top_mode_of_predict_steps_bit_for_bit(cls):
    # DESPOT's search (exo_mode=top) asks for it on the gathered histories: every row an agent, some
    # rows partly or never observed, histories shorter and longer than obs_len.
    torch.manual_seed(0)
    m = cls(DT)
    scen = scenes((12, 12))
    base = observation(scen, 5)
    for T in (20, 14, 26):
        xy, valid, heading = base.xy, base.valid.copy(), base.heading
        if T > xy.shape[2]:  # pad with older frames (valid, shifted copies of the oldest)
            extra = T - xy.shape[2]
            xy = np.concatenate([np.repeat(xy[:, :, :1], extra, 2), xy], 2)
            valid = np.concatenate([np.repeat(valid[:, :, :1], extra, 2), valid], 2)
            heading = np.concatenate([np.repeat(heading[:, :, :1], extra, 2), heading], 2)
        xy, valid, heading = xy[:, :, -T:].copy(), valid[:, :, -T:].copy(), heading[:, :, -T:].copy()
        valid[0, 3, : T // 2] = False
        valid[1, 4] = False
        obs = dataclasses.replace(base, xy=xy, valid=valid, heading=heading, agent_mask=np.ones(valid.shape[:2], bool),
                                  velocity=np.zeros(xy.shape))
        for steps in (1, 4, 30):
            ra, rb = np.random.default_rng(11), np.random.default_rng(11)
            top = m.predict_top_rows(xy, valid, heading, steps, ra, DT)
            full = m.predict_steps(dataclasses.replace(obs, rng=rb), steps).trajectories[:, :, 0]
            assert top.shape == (2, 12, min(steps, 30), 2) and top.dtype == np.float64
            assert top.tobytes() == full.tobytes()
            assert not top[1, 4].any()  # a row never observed: zeros, as predict gives
            assert ra.integers(2**62) == rb.integers(2**62)  # the same draws
    with pytest.raises(ValueError, match="frame_dt"):
        m.predict_top_rows(xy, valid, heading, 1, np.random.default_rng(0), 0.3)


@pytest.mark.parametrize("cls", MODELS)
def test_predict_uses_the_training_features(cls):
    """predict(obs) of a scenario = forward on the loader's batch of the same tracks, with mode k
    the row's k-th draw of its scene's noise."""
    torch.manual_seed(0)
    m = cls(DT)
    ds = dataset(m, n=1, mode="eval_all")
    b = batch_of(ds, range(len(ds)))
    scen = [ds.source.load(ds.scenario_ids[0])]
    pred = m.predict(observation(scen, 2))
    N = scen[0].num_tracks
    noise = scene_normals(np.random.default_rng(2), 1, (N, 6, 8))[0][b.agent_row.numpy()]
    with torch.no_grad():
        traj = m.trajectories(b, torch.from_numpy(noise)).numpy()
    W = b.world_from_agent.numpy()
    world = np.einsum("bij,bktj->bkti", W[:, :2, :2], traj) + W[:, None, None, :2, 2]
    np.testing.assert_allclose(pred.trajectories[0, b.agent_row.numpy()], world, atol=2e-4)


def test_social_features_reach_the_encoder():
    torch.manual_seed(0)
    m = SocialFeaturesLSTM(DT)
    ds = dataset(m, n=2)
    b = batch_of(ds, range(8))
    f = m.inputs(b).features
    assert f.shape == (8, 20, 5) and (f[:, 1:, 2:] != 0).any() and not f[:, 0].any()
    # moving the neighbours changes the social columns and the prediction; the plain LSTM ignores them
    moved = dataclasses.replace(b, neighbors=b.neighbors + torch.tensor([30.0, 0, 0, 0, 0, 0, 0]))
    g = torch.Generator
    assert not np.array_equal(m.inputs(moved).features[..., 2:], f[..., 2:])
    assert not torch.equal(m.forward_batch(moved, g().manual_seed(0))[0], m.forward_batch(b, g().manual_seed(0))[0])
    plain = LSTMPredictor(DT)
    assert torch.equal(plain.forward_batch(moved, g().manual_seed(0))[0], plain.forward_batch(b, g().manual_seed(0))[0])


@pytest.mark.parametrize("cls", MODELS)
def test_training_reduces_the_loss(cls):
    losses = train_losses(cls(DT), steps=60, batch_size=32, lr=3e-3)
    assert np.mean(losses[-10:]) < 0.5 * np.mean(losses[:5]), losses


def test_curriculum_stages_and_rollout_length():
    m = LSTMPredictor(DT, curriculum=(1, 10, 30), patience=2)
    assert m.rollout_len == 1
    for v in (1.0, 0.8, 0.9, 0.9, 0.85):  # the repeated 0.9 is one validation logged twice
        m.on_epoch_end(0, {"val/loss": v})
    assert m.rollout_len == 10  # 0.9 and 0.85 did not beat 0.8
    state = m.state_dict()
    fresh = LSTMPredictor(DT, curriculum=(1, 10, 30), patience=2)
    fresh.load_state_dict(state)
    assert fresh.rollout_len == 10  # a resumed run continues the schedule
    for v in (5.0, 6.0, 7.0, 8.0):
        fresh.on_epoch_end(0, {"val/loss": v})
    assert fresh.rollout_len == 30
    # the loss covers only the first rollout_len steps
    first = LSTMPredictor(DT, curriculum=(1, 10, 30))
    b = batch_of(dataset(first, n=2), range(6))
    far = dataclasses.replace(b, future=torch.cat([b.future[:, :1], b.future[:, 1:] + 50.0], 1))
    gen = torch.Generator
    assert first.loss(far, gen().manual_seed(0)) == first.loss(b, gen().manual_seed(0))
    full = LSTMPredictor(DT)
    assert full.rollout_len == 30 and full.loss(far, gen().manual_seed(0)) > full.loss(b, gen().manual_seed(0))


def test_crop_frames_pads_in_front():
    a = np.arange(2 * 1 * 3, dtype=float).reshape(2, 1, 3)
    assert crop_frames(a, 2, -1.0)[:, 0].tolist() == [[1, 2], [4, 5]]
    assert crop_frames(a, 5, -1.0)[0, 0].tolist() == [-1, -1, 0, 1, 2]


@pytest.mark.parametrize("name", ["lstm", "slstm_features"])
def test_checkpoint_reload_predicts_the_same_bytes(name, tmp_path):
    module, loaded = checkpoint_roundtrip({"name": name}, tmp_path)
    assert type(loaded) is type(module.model) and loaded.frame_dt == DT
    obs = scenes((10,))
    a = module.model.predict(observation(obs, 5)).trajectories
    b = loaded.predict(observation(obs, 5)).trajectories
    assert a.tobytes() == b.tobytes()
