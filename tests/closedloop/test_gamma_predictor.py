"""model=gamma: GAMMA as a predictor — free agents keep their velocity, agents on a collision course avoid."""

from __future__ import annotations

import numpy as np
import pytest

from wm_bench.closedloop.gamma_predictor import GammaPredictor
from wm_bench.data.types import ObjectType
from wm_bench.models.protocol import Observation
from wm_bench.models.registry import UnknownModelKey, build_predictor


def _obs(xy0: np.ndarray, vel: np.ndarray, types: list[int]) -> Observation:
    """Histories of agents moving at constant velocity, arriving at xy0 [N, 2] at the last frame."""
    N, T, dt = len(xy0), 20, 0.3
    t = (np.arange(T) - (T - 1)) * dt
    xy = xy0[:, None, :] + vel[:, None, :] * t[None, :, None]
    return Observation(xy=xy[None], valid=np.ones((1, N, T), bool),
                       heading=np.broadcast_to(np.arctan2(vel[:, 1], vel[:, 0])[:, None], (N, T))[None].copy(),
                       velocity=np.broadcast_to(vel[:, None], (N, T, 2))[None].copy(),
                       object_type=np.array([types], np.int8), agent_mask=np.ones((1, N), bool),
                       ego_row=np.array([-1]), frame_dt=dt, fut_len=30, graph=None, rng=np.random.default_rng(0))


def test_a_lone_agent_keeps_its_velocity() -> None:
    p = GammaPredictor(frame_dt=0.3)
    pred = p.predict(_obs(np.array([[0.0, 0.0]]), np.array([[5.0, 0.0]]), [ObjectType.VEHICLE]))
    assert pred.trajectories.shape == (1, 1, 1, 30, 2)
    np.testing.assert_allclose(pred.trajectories[0, 0, 0, -1], [45.0, 0.0], atol=1e-6)


def test_head_on_agents_avoid_each_other_where_cv_would_collide() -> None:
    p = build_predictor({"name": "gamma"}, frame_dt=0.3, obs_len=20, fut_len=30)
    xy0 = np.array([[0.0, 0.0], [20.0, 0.3]])
    vel = np.array([[1.5, 0.0], [-1.5, 0.0]])
    fut = p.predict(_obs(xy0, vel, [ObjectType.PEDESTRIAN] * 2)).trajectories[0, :, 0]
    gap = np.hypot(*(fut[0] - fut[1]).T)
    cv_gap = np.hypot(*((xy0[0] + vel[0] * 0.3 * np.arange(1, 31)[:, None]) -
                        (xy0[1] + vel[1] * 0.3 * np.arange(1, 31)[:, None])).T)
    assert cv_gap.min() < 0.5 and gap.min() > 0.5


def test_an_unknown_key_is_an_error_naming_the_keys_gamma_takes() -> None:
    with pytest.raises(UnknownModelKey, match=r"model 'gamma' .*'substep' \(did you mean 'substeps'\?\).*"
                                              r"constructor's keys \[params_path, substeps\]"):
        build_predictor({"name": "gamma", "substep": 2}, frame_dt=0.3, obs_len=20, fut_len=30)
    with pytest.raises(TypeError, match="substep"):  # no **unused swallows it any more
        GammaPredictor(frame_dt=0.3, substep=2)


def _random_scenes(rng: np.random.Generator, S: int, N: int, T: int = 20) -> Observation:
    """S scenes of N rows with gaps, padding rows, an agent never observed and missing fields."""
    xy = rng.normal(0, 0.75, (S, N, T, 2)).cumsum(2) + rng.normal(0, 20, (S, N, 1, 2))
    valid = rng.random((S, N, T)) > 0.2
    valid[:, 0] = False
    vel = rng.normal(0, 3, (S, N, T, 2))
    vel[rng.random((S, N, T)) < 0.3] = np.nan
    heading = rng.uniform(-3, 3, (S, N, T))
    heading[rng.random((S, N, T)) < 0.3] = np.nan
    length, width = rng.uniform(0.5, 5, (S, N)), rng.uniform(0.5, 2, (S, N))
    length[rng.random((S, N)) < 0.3] = np.nan
    return Observation(xy=xy, valid=valid, heading=heading, velocity=vel,
                       object_type=rng.choice([1, 2, 3, 4, 5, 6], (S, N)).astype(np.int8),
                       agent_mask=rng.random((S, N)) > 0.1, ego_row=np.full(S, N - 1), frame_dt=0.3, fut_len=30,
                       graph=None, rng=rng, length=length, width=width)


def test_scenes_batched_in_one_call_equal_each_scene_alone() -> None:
    # A DESPOT search asks for K scenes per node in one call (one numba solve for all of them): the
    # batch must be exactly the scenes predicted one by one.
    rng = np.random.default_rng(3)
    gamma = GammaPredictor(0.3)
    obs = _random_scenes(rng, 6, 14)
    for steps in (1, 6, 30):
        batch = gamma.predict_steps(obs, steps).trajectories
        for s in range(6):
            one = Observation(**{k: (v[s:s + 1] if isinstance(v, np.ndarray) else v) for k, v in vars(obs).items()})
            np.testing.assert_array_equal(batch[s:s + 1], gamma.predict_steps(one, steps).trajectories)
        assert (batch[:, 0] == 0).all()  # the agent never observed stays at the origin


def test_repeated_scenes_are_simulated_once_with_the_same_numbers() -> None:
    # A DESPOT node's K scenarios are mostly the same scene: simulated once and copied, which must be
    # exactly what simulating each gives (and a scene that differs in one agent is simulated anew).
    rng = np.random.default_rng(5)
    gamma = GammaPredictor(0.3, substeps=1)
    obs = _random_scenes(rng, 1, 12)
    stack = {k: (np.repeat(v, 4, axis=0) if isinstance(v, np.ndarray) else v) for k, v in vars(obs).items()}
    stack["xy"] = stack["xy"].copy()
    stack["xy"][2, 3, -1] += 0.5  # scene 2 differs in one agent's last position
    many = gamma.predict_steps(Observation(**stack), 8).trajectories
    alone = gamma.predict_steps(obs, 8).trajectories[0]
    for s in (0, 1, 3):
        np.testing.assert_array_equal(many[s], alone)
    moved = Observation(**{k: (v[2:3] if isinstance(v, np.ndarray) else v) for k, v in stack.items()})
    np.testing.assert_array_equal(many[2], gamma.predict_steps(moved, 8).trajectories[0])
    assert not np.array_equal(many[2], alone)


def test_predict_rows_is_predict_steps_of_scenes_sharing_their_agents() -> None:
    rng = np.random.default_rng(7)
    gamma = GammaPredictor(0.3, substeps=1)
    obs = _random_scenes(rng, 5, 9)
    obs = Observation(**{**vars(obs), "agent_mask": np.ones((5, 9), bool),
                         "object_type": np.broadcast_to(obs.object_type[0], (5, 9)).copy(),
                         "length": np.broadcast_to(obs.length[0], (5, 9)).copy(),
                         "width": np.broadcast_to(obs.width[0], (5, 9)).copy()})
    rows = gamma.predict_rows(obs.xy, obs.valid, obs.heading, obs.velocity, obs.object_type[0].astype(np.int64),
                              obs.length[0], obs.width[0], 4)
    np.testing.assert_array_equal(rows, gamma.predict_steps(obs, 4).trajectories[:, :, 0])
