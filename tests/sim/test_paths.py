"""Agent paths (protocol 2.2): 1 m route points, SUMMIT's cut and resize, branches, plans, walkers."""

from __future__ import annotations

import numpy as np
import pytest

from wm_bench.sim.mapdata import Walks
from wm_bench.sim.params import load_sim_params
from wm_bench.sim.paths import across_road, update_path
from wm_bench.sim.scene import place_agent, place_ego
from wm_bench.sim.simulator import Simulator
from wm_bench.sim.world import F_X, F_Y, GI_REM_PATH, I_ACTIVE, I_ID, I_PATH_LEN, I_PLAN_DEAD, I_PLAN_LEN
from wm_bench.data.maps.queries import lane_lengths

pytestmark = pytest.mark.usefixtures("warm_sim")
NO_CROWD = {"num_cars": 2, "num_bikes": 0, "num_peds": 2}


def _scene(graph, overrides=None, seed=0, params=None) -> Simulator:
    p = params or load_sim_params({**NO_CROWD, **(overrides or {})})
    sim = Simulator.empty(graph, p, seed=seed, ego_policy="constant_velocity")
    far = int(np.argmax(lane_lengths(graph)))
    place_ego(sim, far, 0.0)
    return sim


def _slot(sim: Simulator, agent_id: int) -> int:
    return int(np.flatnonzero((sim.world.ii[I_ID] == agent_id) & (sim.world.ii[I_ACTIVE] == 1))[0])


def _update(sim: Simulator, slot: int, x: float, y: float) -> bool:
    m, c = sim._m, sim._c
    return update_path(sim.world, m.lanes, m.walks, m.raster, c, slot, x, y, sim.params.path_min_points,
                       1, np.random.default_rng(0).random(64), np.zeros(1, np.int64))


def _path(sim: Simulator, slot: int) -> np.ndarray:
    return sim.world.path_xy[slot, :sim.world.ii[I_PATH_LEN, slot]].copy()


def test_vehicle_path_points_and_cut(straight):
    sim = _scene(straight)
    a = _slot(sim, place_agent(sim, "car", "east_1", 10.0))
    p = _path(sim, a)
    np.testing.assert_allclose(p, np.stack([10.0 + np.arange(20), np.full(20, -5.25)], axis=1), atol=1e-9)
    # Within 1 m of x = 13.2 are the points at 13 and 14: cut after 14, refill to 20 points.
    assert _update(sim, a, 13.2, -5.25)
    np.testing.assert_allclose(_path(sim, a)[[0, -1], 0], [15.0, 34.0])
    # Nothing within 1 m: cut to the nearest point of the first half (SUMMIT's "too far" branch).
    assert _update(sim, a, 17.3, 0.0)
    np.testing.assert_allclose(_path(sim, a)[0, 0], 17.0)


def test_branches_are_uniform_and_plans_follow_successors(four_way):
    counts: dict[int, int] = {}
    lane = int(np.flatnonzero(four_way.lane_ids == "arm0_in_0")[0])
    succ = four_way.lane_successors(lane)
    assert len(succ) == 2  # straight on and right turn
    length = lane_lengths(four_way)[lane]
    params = load_sim_params(NO_CROWD)
    for seed in range(200):
        sim = _scene(four_way, seed=seed, params=params)
        a = _slot(sim, place_agent(sim, "car", lane, length - 5.0))
        w = sim.world
        plan = w.plan[a, :w.ii[I_PLAN_LEN, a]]
        for prev, nxt in zip(plan[:-1], plan[1:]):
            assert nxt in four_way.lane_successors(prev)
        counts[int(plan[1])] = counts.get(int(plan[1]), 0) + 1
        # Past the junction the path runs on the successor, 1 m apart along the lanes.
        steps = np.linalg.norm(np.diff(_path(sim, a), axis=0), axis=1)
        assert np.all((steps > 0.9) & (steps <= 1.0 + 1e-9))
    assert set(counts) == set(succ.tolist())
    assert 70 <= counts[int(succ[0])] <= 130  # 200 fair draws: 100 +- 4 sigma


def test_dead_end_removes_the_agent(four_way):
    lane = int(np.flatnonzero(four_way.lane_ids == "arm0_out_0")[0])
    length = lane_lengths(four_way)[lane]
    sim = _scene(four_way)
    with pytest.raises(ValueError):
        place_agent(sim, "car", lane, length - 10.0)  # no 20 m of route left
    aid = place_agent(sim, "car", lane, length - 21.0, speed=3.0)
    assert sim.world.ii[I_PLAN_DEAD, _slot(sim, aid)] == 1  # the plan already knows the dead end
    before = int(sim.world.gi[GI_REM_PATH])
    sim.step(60)  # 2 s at ~3 m/s: the path can no longer be resized
    assert sim.world.gi[GI_REM_PATH] == before + 1 and aid not in sim.frame().agent_id


def test_pedestrian_walks_its_ring(straight):
    sim = _scene(straight, {"cross_probability": 0.0})
    a = _slot(sim, place_agent(sim, "pedestrian", 0, 5, direction=1))
    w = sim.world
    k = w.path_s[a, :w.ii[I_PATH_LEN, a]].astype(int)
    n_ring = int(np.diff(straight.walk_line_offsets)[0]) - 1
    np.testing.assert_array_equal(k, (5 + np.arange(20)) % n_ring)
    steps = np.linalg.norm(np.diff(_path(sim, a), axis=0), axis=1)
    assert steps.max() <= 1.0 + 1e-9


def test_across_road_lands_on_the_facing_sidewalk(straight):
    sim = _scene(straight)
    wk: Walks = sim._m.walks
    pts = straight.walk_line(0)
    k = int(np.argmin(np.hypot(pts[:-1, 0] - 200.0, pts[:-1, 1] + 12.0)))  # south side, mid-road
    w2, k2 = across_road(wk, sim._m.raster, 0, k, 50.0)
    assert w2 == 0
    land = straight.walk_line(0)[k2]
    assert land[1] == pytest.approx(12.0, abs=0.05) and abs(land[0] - pts[k, 0]) <= 0.6
    # At the road's end cap the facing sidewalk is 400 m away: no crossing.
    k_end = int(np.argmin(np.hypot(pts[:-1, 0] + 1.5, pts[:-1, 1])))
    assert across_road(wk, sim._m.raster, 0, k_end, 50.0) == (-1, 0)


def test_one_crossing_at_a_time(straight):
    sim = _scene(straight, {"cross_probability": 1.0})
    pts = straight.walk_line(0)
    k = int(np.argmin(np.hypot(pts[:-1, 0] - 200.0, pts[:-1, 1] + 12.0)))
    a = _slot(sim, place_agent(sim, "pedestrian", 0, k, direction=1))
    gaps = np.linalg.norm(np.diff(_path(sim, a), axis=0), axis=1) > 1.5
    assert gaps.sum() == 1 and gaps[0]  # it crosses at once, and only once
    assert _path(sim, a)[1, 1] > 11.0
    # Walking over: the path keeps the far side (no second jump while on the road).
    w = sim.world
    w.f[F_X, a], w.f[F_Y, a] = pts[k, 0], 3.0  # past the middle of the road
    assert _update(sim, a, pts[k, 0], 3.0)
    assert np.all(_path(sim, a)[:, 1] > 11.0)


def test_junction_crossings_follow_crossing_lines(four_way):
    sim = _scene(four_way, {"ped_crossing": "junctions", "junction_cross_probability": 1.0})
    wk = sim._m.walks
    entries = np.flatnonzero(wk.entry_line >= 0)
    assert len(entries)
    q = int(entries[0])
    line = int(np.searchsorted(wk.off, q, side="right") - 1)
    a = _slot(sim, place_agent(sim, "pedestrian", line, q - int(wk.off[line]), direction=1))
    w = sim.world
    refs = w.path_ref[a, :w.ii[I_PATH_LEN, a]]
    cross = int(wk.entry_line[q])
    assert refs[1] == cross  # takes the crossing at its entry
    on = np.flatnonzero(refs == cross)
    n_cross = int(np.diff(wk.off)[cross])
    assert len(on) == min(n_cross, 19) and np.all(np.diff(on) == 1)
    if n_cross < 19:  # landed on a ring after the far end
        assert wk.closed[refs[on[-1] + 1]]
        assert cross not in refs[on[-1] + 1:]  # and does not turn straight back
    steps = np.linalg.norm(np.diff(_path(sim, a), axis=0), axis=1)
    assert steps.max() <= sim.params.junction_entry_radius + 1e-9


def test_a_mid_block_crossing_is_annotated_until_the_walker_is_off_the_road(straight):
    one = {"num_cars": 0, "num_bikes": 0, "num_peds": 1}
    sim = Simulator.empty(straight, load_sim_params({**one, "cross_probability": 1.0}), seed=0,
                          ego_policy="constant_velocity")
    place_ego(sim, "east_1", 160.0, 0.0)  # parked 40 m away: the walker stays in the world
    pts = straight.walk_line(0)
    k = int(np.argmin(np.hypot(pts[:-1, 0] - 200.0, pts[:-1, 1] + 12.0)))  # south sidewalk, mid-road
    aid = place_agent(sim, "pedestrian", 0, k, direction=1)

    def crossing() -> np.ndarray | None:
        fr = sim.frame()
        r = np.flatnonzero(fr.agent_id == aid)
        return None if not r.size else (fr.crossing[r[0]], fr.x[r[0]], fr.y[r[0]])

    seg, _, _ = crossing()
    np.testing.assert_array_equal(seg[:2], pts[k])  # leaves from where it decided to cross
    assert seg[3] == pytest.approx(12.0, abs=0.05)  # for the facing sidewalk
    assert np.isnan(sim.frame().crossing[0]).all()  # the ego is on no crossing
    # Resumed without further crossings, so that the annotation must end once it is over.
    sim = Simulator.from_state(straight, load_sim_params({**one, "cross_probability": 0.0}),
                               sim.snapshot("x", 0))
    np.testing.assert_array_equal(crossing()[0], seg)  # the state carries it
    on_road, ended = 0, None
    for t in range(60 * 30):
        sim.step(1)
        seg_t, x, y = crossing()
        if np.isnan(seg_t).all():
            ended = ended or (t, y)
            continue
        assert ended is None  # once over, it stays over
        on_road += abs(y) < 10.5
        a, b = seg_t[:2], seg_t[2:]
        u = np.clip(np.dot([x, y] - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
        assert np.hypot(*([x, y] - a - u * (b - a))) < 1.0  # it walks the segment it is annotated with
    assert on_road > 20 * 30  # 21 m of road at ~1 m/s, annotated all the way
    assert ended is not None and ended[1] > 10.5  # ended on the far side, off the road
