"""Sample extraction: agent frames, selection, neighbours, lane vectors, scene-centric samples."""

from __future__ import annotations

import sys
import subprocess

import numpy as np
import pytest
import shapely

from wm_bench.data.lane_vectors import build_lane_pieces, lane_pieces_of, query_pieces, segment_sq_distance
from wm_bench.data.maps.csr import build_lane_graph
from wm_bench.data.maps.lane_graph import ALLOW_VEHICLE, NO_LANE
from wm_bench.data.samples import (HISTORY_FEATURES, LANE_FEATURES, SampleConfig, extract_agents, extract_scene,
                                   sample_rows)
from wm_bench.data.scenario import Scenario
from wm_bench.data.synthetic import synthetic_scenarios, toy_lane_graph
from wm_bench.data.types import Category, LaneKind, ObjectType

X, Y, VX, VY, SIN, COS, VALID = (HISTORY_FEATURES.index(k) for k in HISTORY_FEATURES)


def make(x: np.ndarray, y: np.ndarray, obs_len: int, heading: np.ndarray | None = None,
         valid: np.ndarray | None = None, category: list[int] | None = None, dt: float = 0.1) -> Scenario:
    """A scenario from [A, T] positions; velocities by finite differences, NaN headings unless given."""
    A, T = x.shape
    valid = np.ones((A, T), bool) if valid is None else valid
    x, y = np.where(valid, x, np.nan), np.where(valid, y, np.nan)
    vx, vy = np.gradient(x, dt, axis=1), np.gradient(y, dt, axis=1)
    cat = np.array(category if category is not None else [Category.SCORED] * A, np.int8)
    return Scenario(
        scenario_id="hand", map_id="line", frame_dt=dt, obs_len=obs_len,
        timestamps_ns=np.arange(T, dtype=np.int64) * int(dt * 1e9), track_ids=np.array([f"t{a}" for a in range(A)], object),
        object_type=np.full(A, ObjectType.VEHICLE, np.int8), source_type=np.array(["car"] * A, object),
        category=cat, x=x, y=y, heading=np.full((A, T), np.nan) if heading is None else np.where(valid, heading, np.nan),
        vx=vx, vy=vy, length=np.full((A, T), 4.0), width=np.full((A, T), 2.0), valid=valid, observed=valid.copy(),
        routes=((),) * A)


def line_map(length: float = 100.0):
    pts = np.array([[0.0, 0.0], [length, 0.0]])
    return build_lane_graph(map_id="line", lane_ids=["a"], kind=[LaneKind.DRIVING], centerlines=[pts], width=[3.5],
                            allowed=[ALLOW_VEHICLE], speed_limit=[np.nan], is_intersection=[False],
                            links=(np.zeros(0, int), np.zeros(0, int)), left=np.array([NO_LANE]),
                            right=np.array([NO_LANE]), lefthand=False, drivable=shapely.MultiPolygon())


def test_north_heading_track_points_along_plus_x_in_agent_frame():
    T, obs = 8, 5
    t = np.arange(T)
    s = make(np.full((1, T), 10.0), (5.0 + 2.0 * t)[None], obs, heading=np.full((1, T), np.pi / 2))
    a = extract_agents(s, build_lane_pieces(line_map()), np.array([0]))
    h = a.history[0]
    np.testing.assert_allclose(h[:, X], 2.0 * (t[:obs] - (obs - 1)), atol=1e-12)
    np.testing.assert_allclose(h[:, Y], 0.0, atol=1e-12)
    np.testing.assert_allclose(h[:, VX], 20.0, atol=1e-9)  # 2 m per 0.1 s frame
    np.testing.assert_allclose(h[:, VY], 0.0, atol=1e-9)
    np.testing.assert_allclose(h[:, [SIN, COS, VALID]], np.tile([0.0, 1.0, 1.0], (obs, 1)), atol=1e-12)
    np.testing.assert_allclose(a.future[0], np.stack([2.0 * np.arange(1, T - obs + 1), np.zeros(T - obs)], 1),
                               atol=1e-12)
    np.testing.assert_allclose(a.world_from_agent[0], [[0, -1, 10], [1, 0, 13], [0, 0, 1]], atol=1e-15)


def test_world_from_agent_maps_agent_frame_future_back_exactly():
    rng = np.random.default_rng(3)
    T, obs, A = 30, 10, 5
    t = np.arange(T) * 0.1
    x = 4.0e4 + rng.uniform(-15, 15, (A, 1)) + np.cos(0.3 * t + rng.uniform(0, 6, (A, 1))) * 10
    y = -3.0e4 + rng.uniform(-15, 15, (A, 1)) + np.sin(0.3 * t) * 8 * rng.uniform(-1, 1, (A, 1))
    s = make(x, y, obs, heading=rng.uniform(-np.pi, np.pi, (A, T)))
    a = extract_agents(s, build_lane_pieces(line_map()), np.arange(A))
    hom = np.concatenate([a.future, np.ones(a.future.shape[:2] + (1,))], axis=-1)
    world = np.einsum("rij,rtj->rti", a.world_from_agent, hom)[..., :2]
    np.testing.assert_allclose(world, np.stack([x[:, obs:], y[:, obs:]], -1), rtol=0, atol=1e-9)
    # the neighbours of row 0 go back to their own world positions with the same transform
    n = int(a.num_neighbors[0])
    assert n == A - 1
    nb = a.neighbor_rows[0, :n]
    hom = np.concatenate([a.neighbors[0, :n, :, :2], np.ones((n, obs, 1))], -1)
    back = np.einsum("ij,ntj->nti", a.world_from_agent[0], hom)[..., :2]
    np.testing.assert_allclose(back, np.stack([x[nb, :obs], y[nb, :obs]], -1), rtol=0, atol=1e-9)


def test_nan_heading_falls_back_to_last_two_valid_positions():
    x = np.array([[0.0, 1.0, 2.0, 3.0, 4.0, 5.0]])
    y = np.array([[0.0, 0.0, 1.0, 99.0, 5.0, 6.0]])
    valid = np.array([[True, True, True, False, True, True]])
    s = make(x, y, 5, valid=valid)  # headings all NaN; frame 3 (the outlier) is not valid
    a = extract_agents(s, build_lane_pieces(line_map()), np.array([0]))
    # last observed frame 4 at (4, 5); last valid before it is frame 2 at (2, 1): heading atan2(4, 2)
    h = np.arctan2(4.0, 2.0)
    np.testing.assert_allclose(a.world_from_agent[0], [[np.cos(h), -np.sin(h), 4], [np.sin(h), np.cos(h), 5],
                                                       [0, 0, 1]], atol=1e-12)
    assert a.history_mask[0].tolist() == [True, True, True, False, True]
    assert not a.history[0, 3].any()
    # frame 2: velocity NaN (its neighbour frame 3 is invalid) -> backward difference (10, 10) m/s,
    # heading NaN and moving -> the velocity direction, 45 degrees in the map frame
    R = np.array([[np.cos(h), np.sin(h)], [-np.sin(h), np.cos(h)]])
    np.testing.assert_allclose(a.history[0, 2, [VX, VY]], R @ [10.0, 10.0], atol=1e-9)
    np.testing.assert_allclose(a.history[0, 2, [SIN, COS]], [np.sin(np.pi / 4 - h), np.cos(np.pi / 4 - h)], atol=1e-12)
    # frame 4: no valid neighbour inside the history -> velocity 0, too slow -> the frame heading
    np.testing.assert_allclose(a.history[0, 4], [0, 0, 0, 0, 0, 1, 1], atol=1e-12)
    assert sample_rows(make(x, y, 4, valid=valid), "eval_all").tolist() == []  # absent at its t0


def test_training_selection_excludes_incomplete_future_absent_and_ego():
    T, obs = 10, 4
    x = np.tile(np.arange(T, dtype=float), (5, 1)) + np.arange(5)[:, None] * 10
    valid = np.ones((5, T), bool)
    valid[1, -1] = False   # future incomplete
    valid[2, obs - 1] = False  # absent at the last observed frame
    valid[3, :obs - 1] = False  # enters late but is there at t0 and after: a sample
    cat = [Category.EGO, Category.SCORED, Category.FOCAL, Category.UNSCORED, Category.SCORED]
    s = make(x, np.zeros((5, T)), obs, valid=valid, category=cat)
    before = valid.copy()
    assert sample_rows(s, "train").tolist() == [3, 4]
    assert sample_rows(s, "train", SampleConfig(include_ego=True)).tolist() == [0, 3, 4]
    assert sample_rows(s, "eval_all").tolist() == [1, 3, 4]
    assert sample_rows(s, "eval_focal").tolist() == []  # the focal track is absent at t0
    with pytest.raises(ValueError, match="mode"):
        sample_rows(s, "bogus")
    assert np.array_equal(s.valid, before)  # selection never writes into the scenario


def test_neighbors_nearest_first_within_radius():
    graph = toy_lane_graph()
    s = synthetic_scenarios(graph, 1, 7, num_agents=30)[0]
    cfg = SampleConfig(neighbor_radius=30.0, max_neighbors=6)
    rows = sample_rows(s, "eval_all")
    a = extract_agents(s, build_lane_pieces(graph), rows, cfg)
    t0 = s.obs_len - 1
    p0 = np.stack([s.x[:, t0], s.y[:, t0]], -1)
    for r, row in enumerate(rows):
        d = np.hypot(*(p0 - p0[row]).T)
        eligible = np.flatnonzero(s.valid[:, t0] & (d <= 30.0) & (np.arange(s.num_tracks) != row))
        n = int(a.num_neighbors[r])
        got = a.neighbor_rows[r, :n]
        assert n == min(eligible.size, 6)
        assert np.all(np.diff(d[got]) >= 0) and np.all(d[got] <= 30.0) and row not in got
        assert set(got) == set(eligible[np.argsort(d[eligible], kind="stable")][:n])
        assert np.all(a.neighbor_rows[r, n:] == -1) and not a.neighbors_mask[r, n:].any()
        assert np.array_equal(a.neighbors_mask[r, :n, -1], np.ones(n, bool))
        # the last-frame neighbour position in the agent frame has the world distance as its norm
        np.testing.assert_allclose(np.hypot(*a.neighbors[r, :n, -1, :2].T), d[got], atol=1e-9)


def test_lane_pieces_geometry():
    start, delta, mask = lane_pieces_of(np.array([[0.0, 0.0], [25.0, 0.0]]), spacing=2.0, size=10)
    # 25 m at <= 2 m: 13 equal segments, pieces of 10 -> 2 pieces, 3 valid vectors in the second
    assert start.shape == (2, 10, 2) and mask.sum(axis=1).tolist() == [10, 3]
    np.testing.assert_allclose(delta[mask][:, 0], 25.0 / 13)
    np.testing.assert_allclose(start[1, 0], [10 * 25.0 / 13, 0.0])
    assert not delta[~mask].any()


def test_lane_vectors_within_radius_only():
    pieces = build_lane_pieces(line_map(100.0))  # 50 segments of 2 m
    q = query_pieces(pieces, np.array([[50.0, 10.0]]), radius=20.0, max_lanes=100)
    # |x - 50| <= sqrt(20^2 - 10^2) = 17.32: segments [32, 34] .. [66, 68] -> 18 vectors
    assert q.mask.sum() == 18
    s = make(np.array([[50.0, 50.0, 50.0, 50.0]]), np.array([[8.0, 9.0, 10.0, 11.0]]), 3,
             heading=np.full((1, 4), 0.3))
    a = extract_agents(s, pieces, np.array([0]), SampleConfig(radius=20.0))
    lanes, m = a.lanes[0], a.lanes_mask[0]
    assert m.sum() == 18 and not lanes[~m].any()
    assert np.all(lanes[m][:, LANE_FEATURES.index("valid")] == 1.0)
    W = a.world_from_agent[0]
    start = (W[:2, :2] @ lanes[m][:, :2].T).T + W[:2, 2]
    delta = (W[:2, :2] @ lanes[m][:, 2:4].T).T
    d2 = segment_sq_distance(np.array([50.0, 10.0]), start, delta)
    assert np.all(d2 <= 400.0 + 1e-9)
    np.testing.assert_allclose(np.sort(start[:, 0]), np.arange(32.0, 67.0, 2.0), atol=1e-9)


def test_lane_query_sorted_and_truncated():
    graph = toy_lane_graph()
    pieces = build_lane_pieces(graph)
    qpt = np.array([[100.0, -2.0], [205.0, 50.0]])
    full = query_pieces(pieces, qpt, 50.0, 10_000)
    cut = query_pieces(pieces, qpt, 50.0, 5)
    assert cut.counts.tolist() == [5, 5]
    for r in range(2):
        d = segment_sq_distance(qpt[r], pieces.start[full.piece[full.row == r]], pieces.delta[full.piece[full.row == r]])
        dmin = np.where(full.mask[full.row == r], d, np.inf).min(axis=1)
        assert np.all(np.diff(dmin) >= 0)
        assert cut.piece[cut.row == r].tolist() == full.piece[full.row == r][:5].tolist()
    # every piece with a segment within 50 m is found (brute force over all pieces)
    d_all = segment_sq_distance(qpt[0], pieces.start, pieces.delta)
    assert set(full.piece[full.row == 0]) == set(np.flatnonzero((np.where(pieces.mask, d_all, np.inf) <= 2500).any(1)))


def test_scene_sample_centered_on_ego():
    graph = toy_lane_graph()
    s = synthetic_scenarios(graph, 1, 11)[0]
    sc = extract_scene(s, build_lane_pieces(graph), SampleConfig(max_agents=8))
    assert sc.rows[0] == s.ego_index and sc.rows.shape[0] <= 8 and sc.history.shape[0] == sc.rows.shape[0]
    assert len(set(sc.rows.tolist())) == sc.rows.shape[0]
    np.testing.assert_allclose(sc.history[0, -1, :2], 0.0, atol=1e-12)
    t0 = s.obs_len - 1
    hom = np.concatenate([sc.history[:, -1, :2], np.ones((sc.rows.shape[0], 1))], -1)
    back = (sc.world_from_scene @ hom.T).T[:, :2]
    np.testing.assert_allclose(back, np.stack([s.x[sc.rows, t0], s.y[sc.rows, t0]], -1), atol=1e-9)
    d = np.hypot(*(back - back[0]).T)
    assert np.all(np.diff(d[1:]) >= 0)
    assert sc.lanes_mask.any() and sc.lanes.shape[1:] == (10, len(LANE_FEATURES))


def test_sample_modules_do_not_import_torch():
    code = ("import sys, wm_bench.data, wm_bench.data.samples, wm_bench.data.synthetic, wm_bench.data.lane_vectors;"
            "assert 'torch' not in sys.modules and 'pytorch_lightning' not in sys.modules, sorted(sys.modules)")
    subprocess.run([sys.executable, "-c", code], check=True)


def _reference_lanes(pieces, poses, radius, max_lanes):
    """Lane features from the numpy `query_pieces`, written out plainly."""
    q = query_pieces(pieces, poses[:, :2], radius, max_lanes)
    out = np.zeros((poses.shape[0], int(q.counts.max()), pieces.points, len(LANE_FEATURES)))
    slot = np.arange(q.row.size) - np.searchsorted(q.row, q.row)
    for k in range(q.row.size):
        ox, oy, h = poses[q.row[k]]
        c, s = np.cos(h), np.sin(h)
        st, de = pieces.start[q.piece[k]], pieces.delta[q.piece[k]]
        x, y = st[:, 0] - ox, st[:, 1] - oy
        f = np.stack([c * x + s * y, c * y - s * x, c * de[:, 0] + s * de[:, 1], c * de[:, 1] - s * de[:, 0],
                      np.full(len(x), pieces.kind[q.piece[k]]), np.full(len(x), pieces.is_intersection[q.piece[k]]),
                      np.ones(len(x))], -1)
        out[q.row[k], slot[k]] = np.where(q.mask[k][:, None], f, 0.0)
    return q, out


@pytest.mark.realdata
def test_compiled_lane_features_match_numpy_reference_on_a_summit_map(summit_maps):
    from wm_bench.data.lane_vectors import lane_features_into
    from wm_bench.data.maps.sumo import read_sumo_net

    graph = read_sumo_net(summit_maps["meskel_square"])
    pieces = build_lane_pieces(graph)
    rng = np.random.default_rng(0)
    pts = pieces.center[rng.integers(pieces.num_pieces, size=40)] + rng.normal(0, 20, (40, 2))
    poses = np.column_stack([pts, rng.uniform(-np.pi, np.pi, 40)])
    for radius, max_lanes in ((50.0, 128), (15.0, 7)):
        q, ref = _reference_lanes(pieces, poses, radius, max_lanes)
        out, mask, counts = lane_features_into(pieces, poses, radius, max_lanes, len(LANE_FEATURES))
        assert counts.tolist() == q.counts.tolist() and (counts == max_lanes).any()
        np.testing.assert_array_equal(out, ref)
        assert np.array_equal(mask, out[..., LANE_FEATURES.index("valid")] == 1.0)
        out32, _, _ = lane_features_into(pieces, poses, radius, max_lanes, len(LANE_FEATURES), np.float32)
        assert out32.dtype == np.float32 and np.abs(out32 - ref).max() < 1e-4


@pytest.mark.realdata
def test_lanes_left_for_later_fill_to_the_same_features(summit_maps):
    """extract_agents(lanes=False) keeps the selection; fill_lanes from world_from_agent gives the
    very features lanes=True computes (bit for bit), whole or for any subset of rows."""
    from wm_bench.data.lane_vectors import fill_lanes
    from wm_bench.data.maps.sumo import read_sumo_net
    from wm_bench.data.synthetic import synthetic_scenarios

    graph = read_sumo_net(summit_maps["beijing"])
    pieces = build_lane_pieces(graph)
    s = synthetic_scenarios(graph, 1, 3, num_agents=12)[0]
    rows = sample_rows(s, "train")
    full = extract_agents(s, pieces, rows, dtype=np.float32)
    lazy = extract_agents(s, pieces, rows, dtype=np.float32, lanes=False)
    assert lazy.lanes_mask is None and lazy.lanes.dtype == np.int32 and lazy.lanes.ndim == 2
    np.testing.assert_array_equal(lazy.num_lanes, full.num_lanes)
    feats, mask = fill_lanes(pieces, lazy.world_from_agent, lazy.lanes, lazy.num_lanes, 50.0, len(LANE_FEATURES),
                             np.float32)
    np.testing.assert_array_equal(feats, full.lanes)
    np.testing.assert_array_equal(mask, full.lanes_mask)
    one = slice(1, 2)
    f1, m1 = fill_lanes(pieces, lazy.world_from_agent[one], lazy.lanes[one], lazy.num_lanes[one], 50.0,
                        len(LANE_FEATURES), np.float32)
    n = int(full.num_lanes[1])
    np.testing.assert_array_equal(f1[0], full.lanes[1, :n])
    np.testing.assert_array_equal(m1[0], full.lanes_mask[1, :n])


def _reference_agent_poses(pos, heading, mask):  # the numpy expressions the numba pass replaced
    R, T = mask.shape
    idx = np.where(mask, np.arange(T), -1)
    i1 = idx.max(axis=1)
    i0 = np.where(idx == i1[:, None], -1, idx).max(axis=1)
    r = np.arange(R)
    p1 = np.where((i1 >= 0)[:, None], pos[r, np.maximum(i1, 0)], 0.0)
    with np.errstate(invalid="ignore"):
        d = p1 - pos[r, np.maximum(i0, 0)]
        h_disp = np.where((i0 >= 0) & (np.hypot(d[:, 0], d[:, 1]) > 0), np.arctan2(d[:, 1], d[:, 0]), 0.0)
    h = heading[r, np.maximum(i1, 0)]
    return np.column_stack([np.nan_to_num(p1), np.where((i1 >= 0) & np.isfinite(h), h, h_disp)])


def test_compiled_agent_poses_are_the_numpy_expressions_bit_for_bit():
    from wm_bench.data.samples import agent_poses

    rng = np.random.default_rng(4)
    for trial in range(60):
        R, T = int(rng.integers(0, 30)), int(rng.integers(1, 22))
        pos = rng.normal(0, 50, (R, T, 2))
        mask = rng.random((R, T)) < rng.random()
        heading = np.where(rng.random((R, T)) < 0.4, np.nan, rng.normal(0, 2, (R, T)))
        if trial % 3 == 0 and T > 1:
            pos[:, -2] = pos[:, -1]  # no displacement: heading 0
        if trial % 5 == 0 and R:
            pos[0, :, 0] = [np.nan, np.inf, -np.inf][trial % 3]
        got = agent_poses(pos, heading, mask)
        assert got.shape == (R, 3)
        assert np.array_equal(got, _reference_agent_poses(pos, heading, mask), equal_nan=True)
