"""One episode of data collection: observation model, recording, scenarios, states and routes."""

from __future__ import annotations

import dataclasses
import functools

import numpy as np
import pytest

from tests.closedloop._fake_sim import FakeFrame, FakeParams, FakeSimulator
from wm_bench.closedloop.collection.collect import (CollectConfig, build_recording, collect_episode, episode_split,
                                         observed_set, steps_per_frame)
from wm_bench.closedloop.collection.windows import WindowPolicy
from wm_bench.data.maps.builtin import builtin_map
from wm_bench.data.maps.lane_graph import NO_LANE
from wm_bench.data.types import Category, ObjectType


def test_steps_per_frame() -> None:
    assert steps_per_frame(0.3, 1 / 30) == 9
    assert steps_per_frame(0.1, 1 / 30) == 3
    for bad in (0.25, 0.01, 0.0):
        with pytest.raises(ValueError, match="whole multiple"):
            steps_per_frame(bad, 1 / 30)


def test_observed_set_is_twenty_nearest_within_fifty_metres() -> None:
    # Ego at (10, 5); agents on a ray at distances 1..30 m, two at exactly 50 m and 50.001 m, and
    # 30 m-ring agents so that more than 20 lie in range.
    d = np.concatenate([[0.0], np.arange(1.0, 31.0), [50.0, 50.001]])
    ang = np.linspace(0, 2 * np.pi, d.size, endpoint=False)
    x, y = 10 + d * np.cos(ang), 5 + d * np.sin(ang)
    obs = observed_set(x, y, ego_row=0)
    assert not obs[0]
    assert np.flatnonzero(obs).tolist() == list(range(1, 21))  # distances 1..20
    # Fewer candidates: everybody within 50 m (inclusive), nobody beyond.
    keep = np.r_[0, 25, 26, 31, 32]
    assert observed_set(x[keep], y[keep], 0).tolist() == [False, True, True, True, False]
    # Ties at equal distance go to the lower row.
    xt, yt = np.array([0.0, 1.0, -1.0, 0.0]), np.array([0.0, 0.0, 0.0, 1.0])
    assert observed_set(xt, yt, 0, max_agents=2).tolist() == [False, True, True, False]
    # The ego need not be row 0.
    assert observed_set(xt, yt, 3, radius=1.0).tolist() == [True, False, False, False]


def _frame(ids: list[int], xs: list[float], ego_row: int = 0) -> FakeFrame:
    n = len(ids)
    z = np.zeros(n)
    return FakeFrame(time=0.0, agent_id=np.array(ids, np.int64), object_type=np.full(n, ObjectType.VEHICLE, np.int8),
                     x=np.array(xs, float), y=z.copy(), heading=z.copy(), vx=z.copy(), vy=z.copy(),
                     length=z + 4.5, width=z + 1.8, ego_row=ego_row, lane=np.arange(n, dtype=np.int32))


def test_build_recording_keys_agents_by_id() -> None:
    # Agent 7 leaves after frame 0, agent 9 appears at frame 1 and is out of range (60 m).
    frames = [_frame([5, 7, 3], [0.0, 10.0, 20.0]), _frame([3, 9, 5], [21.0, 60.0, 1.0], ego_row=2)]
    rec = build_recording(frames, np.array([0, 9]), radius=50.0, max_agents=20)
    assert rec.agent_id.tolist() == [3, 5, 7, 9] and rec.ego == 1
    assert rec.present.tolist() == [[True, True], [True, True], [True, False], [False, True]]
    assert rec.observed.tolist() == [[True, True], [False, False], [True, False], [False, False]]
    np.testing.assert_array_equal(rec.x, [[20.0, 21.0], [0.0, 1.0], [10.0, np.nan], [np.nan, 60.0]])
    assert rec.lane[2].tolist() == [1, NO_LANE]


GRAPHS = [builtin_map("builtin_4way"), builtin_map("builtin_straight")]
CFG = CollectConfig(run_name="t", run_seed=3, episode_s=45.0)


@dataclasses.dataclass(frozen=True)
class Backend:
    name: str
    simulator: type
    params: object

    def collect(self, cfg: CollectConfig = CFG, episode: int = 2, params: object | None = None):
        return collect_episode(GRAPHS, params or self.params, cfg, episode, simulator=self.simulator)


@functools.cache
def _backend(name: str) -> Backend:
    if name == "fake":
        return Backend("fake", FakeSimulator, FakeParams())
    from wm_bench.sim.params import load_sim_params
    from wm_bench.sim.simulator import Simulator

    return Backend("real", Simulator, load_sim_params())


@functools.cache
def _default(name: str):
    return _backend(name).collect()


@pytest.fixture(params=["fake", "real"])
def backend(request: pytest.FixtureRequest) -> Backend:
    return _backend(request.param)


def test_scenarios_of_an_episode(backend: Backend) -> None:
    scenarios, states = _default(backend.name)
    assert len(scenarios) == len(states) >= 2
    starts = [int(s.source_id.rsplit("@", 1)[1]) for s in scenarios]
    assert starts == sorted(starts) and np.all(np.diff(starts) >= 50)
    for w, (s, st) in enumerate(zip(scenarios, states)):
        assert s.scenario_id == f"t-e000002-w{w}" == st.scenario_id
        assert s.num_frames == 50 and s.obs_len == 20 and s.frame_dt == 0.3 and s.source == "sim"
        assert s.split == episode_split(3, 2) and s.map_id in {"builtin_4way", "builtin_straight"}
        np.testing.assert_array_equal(s.timestamps_ns, 300_000_000 * np.arange(starts[w], starts[w] + 50))
        # Roles: ego first, the interested agent second, then the rest.
        assert s.category[0] == Category.EGO and s.category[1] == Category.FOCAL
        assert (s.category == Category.FOCAL).sum() == 1
        assert s.valid[0].all() and s.observed[0].all()
        exo = s.observed[1:]
        assert exo.any(1).all()  # every kept track is observed in the window
        assert (exo.sum(0) <= 20).all()
        np.testing.assert_array_equal(s.category[1:] != Category.UNSCORED, exo.all(1))
        # Observed tracks are within 50 m of the ego.
        d = np.hypot(s.x[1:] - s.x[0], s.y[1:] - s.y[0])
        assert (d[exo] <= 50.0).all()
        # Valid is the truth: it covers the observed frames, and fields are NaN exactly elsewhere.
        assert (s.valid >= s.observed).all() and np.array_equal(np.isfinite(s.x), s.valid)
        assert np.array_equal(np.isfinite(s.heading), s.valid) and np.isfinite(s.length[s.valid]).all()
        ids = s.track_ids[2:].astype(np.int64)
        assert np.all(np.diff(ids) > 0)
        # The state is the world at the last observed frame.
        assert st.frame == 19 and st.sim_time == pytest.approx(s.timestamps_ns[19] / 1e9)
        rows = {str(a): i for i, a in enumerate(st.agent_id)}
        alive = np.flatnonzero(s.valid[:, 19])
        assert len(rows) == st.agent_id.size >= alive.size
        np.testing.assert_array_equal(st.x[[rows[s.track_ids[a]] for a in alive]], s.x[alive, 19])


def test_focal_is_among_three_nearest_and_fully_observed(backend: Backend) -> None:
    for s in _default(backend.name)[0]:
        full = np.flatnonzero(s.observed[1:].all(1)) + 1
        d2 = ((s.x[full] - s.x[0]) ** 2 + (s.y[full] - s.y[0]) ** 2).mean(1)
        assert 1 in full[np.argsort(d2, kind="stable")[:3]]


def test_state_resumes_into_the_recorded_future(backend: Backend) -> None:
    scenarios, states = _default(backend.name)
    graph = {g.map_id: g for g in GRAPHS}[scenarios[0].map_id]
    for s, st in zip(scenarios, states):
        sim = backend.simulator.from_state(graph, backend.params, st)
        for t in range(20, 50):
            sim.step(9)
            f = sim.frame()
            pos = {str(a): (x, y) for a, x, y in zip(f.agent_id, f.x, f.y)}
            for a in np.flatnonzero(s.valid[:, t]):
                assert pos[s.track_ids[a]] == (s.x[a, t], s.y[a, t])


def test_routes_follow_the_lane_graph(backend: Backend) -> None:
    scenarios, _ = _default(backend.name)
    graph = {g.map_id: g for g in GRAPHS}[scenarios[0].map_id]
    index = {lane: i for i, lane in enumerate(graph.lane_ids)}
    for s in scenarios:
        for a in range(s.num_tracks):
            route = [index[r] for r in s.routes[a]]
            assert len(set(route)) == len(route)
            if s.object_type[a] == ObjectType.PEDESTRIAN:
                assert route == []  # pedestrians walk off the lane graph
                continue
            if s.valid[a, 19:].any():
                assert route, (s.scenario_id, a)
            if backend.name == "fake":
                if s.valid[a, 49]:  # fake agents keep their lane: that lane and its first successor
                    succ = graph.successors[graph.successor_offsets[route[0]]:graph.successor_offsets[route[0] + 1]]
                    assert route == [route[0], *succ[:1].tolist()]
                continue
            # Consecutive lanes are successors, or same-direction neighbours (a lane change).
            for u, v in zip(route, route[1:]):
                succ = graph.successors[graph.successor_offsets[u]:graph.successor_offsets[u + 1]]
                assert v in succ or v in (graph.left[u], graph.right[u]), (s.scenario_id, a, s.routes[a])


def test_checkpoint_spacing_does_not_change_the_output(backend: Backend) -> None:
    a, sa = _default(backend.name)  # a checkpoint every 10 frames
    for every in (1, 7, 10_000):  # every frame / some / only frame 0 (replay from the start)
        b, sb = backend.collect(dataclasses.replace(CFG, checkpoint_every=every))
        assert [x.scenario_id for x in a] == [x.scenario_id for x in b]
        assert all(x.equals(y) for x, y in zip(a, b)) and all(x.equals(y) for x, y in zip(sa, sb)), every


def test_same_seed_same_episode_and_seed_changes_it(backend: Backend) -> None:
    a, _ = _default(backend.name)
    b, _ = backend.collect()
    assert all(x.equals(y) for x, y in zip(a, b))
    c, _ = backend.collect(episode=3)
    assert not a[0].equals(dataclasses.replace(c[0], scenario_id=a[0].scenario_id))


def test_release_policy_and_ten_hertz(backend: Backend) -> None:
    rel = dataclasses.replace(CFG, window=WindowPolicy(kind="release"))
    scenarios, _ = backend.collect(rel)
    assert len(scenarios) == 1
    assert int(scenarios[0].source_id.rsplit("@", 1)[1]) < 150
    fast = dataclasses.replace(CFG, frame_dt=0.1, episode_s=12.0)
    s10, st10 = backend.collect(fast)
    assert s10 and s10[0].frame_dt == 0.1 and np.diff(s10[0].timestamps_ns).tolist() == [100_000_000] * 49
    assert st10[0].sim_time == pytest.approx(s10[0].timestamps_ns[19] / 1e9)
    with pytest.raises(ValueError, match="whole multiple"):
        backend.collect(dataclasses.replace(CFG, frame_dt=0.25))


def test_warmup_shifts_the_clock() -> None:
    fake = _backend("fake")
    warm, states = fake.collect(dataclasses.replace(CFG, episode_s=16.0, warmup_s=3.0))
    assert len(warm) == 1
    start = int(warm[0].source_id.rsplit("@", 1)[1])
    assert warm[0].timestamps_ns[0] == 3_000_000_000 + 300_000_000 * start
    assert states[0].sim_time == pytest.approx(warm[0].timestamps_ns[19] / 1e9)
    # The fake ego drives along +x at 4 m/s from the origin.
    np.testing.assert_allclose(warm[0].x[0], 4.0 * warm[0].timestamps_ns / 1e9)


def test_episode_ending_early_and_too_short() -> None:
    fake = _backend("fake")
    # The ego's route ends after 20 s: at most one window of 15 s fits.
    scenarios, _ = fake.collect(params=FakeParams(ego_life_s=20.0))
    assert len(scenarios) == 1
    assert fake.collect(params=FakeParams(ego_life_s=10.0)) == ([], [])


def test_split_is_a_stable_hash() -> None:
    splits = [episode_split(0, e) for e in range(2000)]
    frac = {k: splits.count(k) / 2000 for k in ("train", "val", "test")}
    assert abs(frac["train"] - 0.8) < 0.03 and abs(frac["val"] - 0.1) < 0.02
    assert splits[:20] == [episode_split(0, e) for e in range(20)]
    assert splits != [episode_split(1, e) for e in range(2000)]
