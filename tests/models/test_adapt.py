"""Observation -> AgentBatch gives the training features bit for bit; agent-frame outputs map back."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from wm_bench.data.batch import collate_agents
from wm_bench.data.dataset import AgentDataset, MemorySource
from wm_bench.data.maps.builtin import builtin_map
from wm_bench.data.samples import SampleConfig
from wm_bench.data.synthetic import synthetic_scenarios
from wm_bench.models.adapt import batch_to_prediction, observation_to_batch, predict_via_batch, row_positions
from wm_bench.models.protocol import observation_from_scenarios

PADDED = ("neighbors", "neighbors_mask", "neighbor_type", "lanes", "lanes_mask")


@pytest.fixture(scope="module")
def scenes():
    graph = builtin_map("builtin_4way")
    # different agent counts: the observation pads the smaller scenes
    scen = [s for n in (21, 9, 14) for s in synthetic_scenarios(graph, 1, n, num_agents=n, split="train")]
    return graph, scen


def _matches(batch, j, one):
    for f in ("history", "history_mask", "world_from_agent", "agent_type", *PADDED):
        a, b = getattr(one, f)[0], getattr(batch, f)[j]
        if f in PADDED:  # the batch pads to its own maximum: zeros (-1 for types) beyond the sample's own
            n = a.shape[0]
            pad = b[n:]
            assert torch.equal(a, b[:n]), f
            assert bool((pad == (-1 if f == "neighbor_type" else 0)).all()), f
        else:
            assert torch.equal(a, b), f


@pytest.mark.parametrize("config", [SampleConfig(), SampleConfig(max_neighbors=3, max_lanes=5, radius=20.0)])
def test_batch_of_an_observation_equals_the_training_samples(scenes, config):
    graph, scen = scenes
    ds = AgentDataset(MemorySource(scen, [graph]), "train", mode="eval_all", radius=config.radius,
                      neighbor_radius=config.neighbor_radius,
                      max_neighbors=config.max_neighbors, max_lanes=config.max_lanes)
    obs = observation_from_scenarios(scen, graph, np.random.default_rng(0))
    batch, index = observation_to_batch(obs, config)
    assert index.shape == (int((obs.agent_mask & obs.valid.any(-1)).sum()), 2)
    assert batch.future.shape == (index.shape[0], 30, 2) and not batch.future_mask.any()
    assert len(ds) > 30
    for i in range(len(ds)):
        it = ds[i]
        j = np.flatnonzero((index[:, 0] == it.scenario_index) & (index[:, 1] == it.agent_row))
        assert j.size == 1
        _matches(batch, int(j[0]), collate_agents([it]))


def test_history_is_cropped_or_padded_to_the_model_length(scenes):
    graph, scen = scenes
    obs = observation_from_scenarios(scen[:1], graph, np.random.default_rng(0))
    full, _ = observation_to_batch(obs, SampleConfig(max_lanes=0))
    short, _ = observation_to_batch(obs, SampleConfig(max_lanes=0), obs_len=8)
    torch.testing.assert_close(short.history, full.history[:, -8:], rtol=0, atol=0)
    long, _ = observation_to_batch(obs, SampleConfig(max_lanes=0), obs_len=26)
    assert not long.history_mask[:, :6].any() and not long.history[:, :6].any()
    torch.testing.assert_close(long.history[:, 6:], full.history, rtol=0, atol=0)


@pytest.mark.parametrize("obs_len,neighbors", [(None, 0), (8, 3), (26, 32)])
def test_row_positions_are_the_batchs_positions_bit_for_bit(scenes, obs_len, neighbors):
    graph, scen = scenes
    obs = observation_from_scenarios(scen, graph, np.random.default_rng(0))
    live = obs.agent_mask  # the search's scenes have no padding rows: pass only agent rows' frames
    valid = obs.valid & live[..., None]
    batch, index = observation_to_batch(obs, SampleConfig(max_lanes=0, max_neighbors=neighbors), obs_len=obs_len)
    rp = row_positions(obs.xy, valid, obs.heading, obs_len, neighbors, 50.0)
    assert np.array_equal(rp.index, index)
    assert np.array_equal(rp.poses[:, :2], batch.world_from_agent[:, :2, 2].numpy())
    assert rp.history.tobytes() == batch.history[..., :2].numpy().tobytes()
    assert np.array_equal(rp.history_mask, batch.history_mask.numpy())
    assert rp.neighbors.tobytes() == batch.neighbors[..., :2].contiguous().numpy().tobytes()
    assert np.array_equal(rp.neighbors_mask, batch.neighbors_mask.numpy())
    assert (rp.neighbors.shape[1] == 0) == (neighbors == 0)


def test_agent_frame_futures_map_back_to_the_world(scenes):
    graph, scen = scenes
    ds = AgentDataset(MemorySource(scen, [graph]), "train", mode="train", max_lanes=0)
    obs = observation_from_scenarios(scen, graph, np.random.default_rng(0))
    batch, index = observation_to_batch(obs, SampleConfig(max_lanes=0))
    traj = np.zeros((index.shape[0], 2, 30, 2))
    prob = np.tile([0.25, 0.75], (index.shape[0], 1))
    want = {}
    for i in range(len(ds)):
        it = ds[i]
        j = int(np.flatnonzero((index[:, 0] == it.scenario_index) & (index[:, 1] == it.agent_row))[0])
        traj[j, 1] = it.future  # float32 agent-frame ground truth in mode 1 (the likelier one)
        s = scen[it.scenario_index]
        want[(it.scenario_index, it.agent_row)] = np.stack([s.x[it.agent_row, 20:], s.y[it.agent_row, 20:]], -1)
    pred = batch_to_prediction(torch.from_numpy(traj), torch.from_numpy(prob), batch, index, obs)
    assert pred.trajectories.shape == (3, 21, 2, 30, 2)
    np.testing.assert_allclose(pred.probabilities[index[:, 0], index[:, 1]], [[0.75, 0.25]] * index.shape[0])
    for (si, row), gt in want.items():
        np.testing.assert_allclose(pred.trajectories[si, row, 0], gt, atol=1e-4)  # float32 agent frame
    pad = ~np.zeros(obs.agent_mask.shape, bool)
    pad[index[:, 0], index[:, 1]] = False
    assert np.all(pred.trajectories[pad] == 0) and np.all(pred.probabilities[pad] == 0.5)


def test_predict_via_batch_is_reproducible_from_the_generator(scenes):
    from tests.models.toy_models import ToyLinear

    graph, scen = scenes
    torch.manual_seed(0)
    model = ToyLinear(frame_dt=0.3)
    a = model.predict(observation_from_scenarios(scen, graph, np.random.default_rng(5)))
    b = predict_via_batch(model, observation_from_scenarios(scen, graph, np.random.default_rng(5)))
    c = model.predict(observation_from_scenarios(scen, graph, np.random.default_rng(6)))
    assert a.trajectories.tobytes() == b.trajectories.tobytes()
    assert not np.array_equal(a.trajectories, c.trajectories)
    assert np.all(np.diff(a.probabilities, axis=-1) <= 0)  # sorted
