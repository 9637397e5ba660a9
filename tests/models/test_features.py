"""The Argoverse baseline features: normalisation, deltas, column-major order, social features."""

from __future__ import annotations

import numpy as np
import pytest

from wm_bench.models.features import (SocialParams, argoverse_inputs, deltas_to_positions, edge_fill,
                                      flatten_column_major, future_deltas, future_offsets, offsets_to_positions,
                                      qualifying_neighbors, social_features)

DT = 0.1


def test_edge_fill_repeats_first_then_previous():
    xy = np.arange(12, dtype=float).reshape(1, 6, 2)
    xy[0, [0, 1, 3]] = np.nan
    valid = np.array([[False, False, True, False, True, True]])
    out = edge_fill(xy, valid)
    assert out[0, :, 0].tolist() == [4.0, 4.0, 4.0, 4.0, 8.0, 10.0]
    assert edge_fill(xy, np.zeros_like(valid)).tolist() == np.zeros((1, 6, 2)).tolist()


def test_normalisation_delta_and_column_major_by_hand():
    # first point (1, 1), last (1, 3): translate by -(1, 1), rotate by -90 deg -> last at (2, 0)
    xy = np.array([[[1.0, 1.0], [2.0, 1.0], [1.0, 3.0]]])
    a = argoverse_inputs(xy, np.ones((1, 3), bool))
    np.testing.assert_allclose(a.last, [[2.0, 0.0]], atol=1e-15)
    # normalised track: (0,0), (0,-1), (2,0) -> deltas (0,0) [zeroed], (0,-1), (2,1)
    np.testing.assert_allclose(a.features[0], [[0, 0], [0, -1], [2, 1]], atol=1e-15)
    np.testing.assert_allclose(flatten_column_major(a.features), [[0, 0, 2, 0, -1, 1]], atol=1e-15)
    # a future one step further along the original +y: normalised +x
    fut = np.array([[[1.0, 4.0], [1.0, 6.0]]])
    np.testing.assert_allclose(future_offsets(fut, a), [[[1, 0], [3, 0]]], atol=1e-15)
    np.testing.assert_allclose(future_deltas(fut, a), [[[1, 0], [2, 0]]], atol=1e-15)
    np.testing.assert_allclose(deltas_to_positions(future_deltas(fut, a), a), fut, atol=1e-12)


def test_still_track_is_not_rotated_and_partial_tracks_are_padded():
    xy = np.array([[[5.0, 5.0]] * 4])
    a = argoverse_inputs(xy, np.ones((1, 4), bool))
    assert a.frame.cos[0] == 1.0 and a.frame.sin[0] == 0.0
    xy = np.array([[[0.0, 0.0], [9.0, 9.0], [1.0, 0.0], [2.0, 0.0]]])
    a = argoverse_inputs(xy, np.array([[False, False, True, True]]))
    # padded to (1,0),(1,0),(1,0),(2,0): origin (1,0), no rotation, one unit step at the end
    np.testing.assert_allclose(a.features[0], [[0, 0], [0, 0], [0, 0], [1, 0]], atol=1e-15)


def test_features_are_invariant_to_a_rigid_motion_and_map_back():
    rng = np.random.default_rng(0)
    xy = rng.normal(size=(5, 20, 2)).cumsum(1)
    nb = xy[:, None] + rng.normal(size=(5, 4, 20, 2)) * 10
    valid, nbv = rng.random((5, 20)) > 0.2, rng.random((5, 4, 20)) > 0.1
    valid[:, -1] = True
    c, s = np.cos(0.7), np.sin(0.7)
    R = np.array([[c, -s], [s, c]])
    move = lambda p: p @ R.T + np.array([1234.5, -987.0])  # noqa: E731
    a = argoverse_inputs(xy, valid, nb, nbv, DT)
    b = argoverse_inputs(move(xy), valid, move(nb), nbv, DT)
    np.testing.assert_allclose(a.features, b.features, atol=1e-9)
    off = rng.normal(size=(5, 6, 30, 2))
    np.testing.assert_allclose(move(offsets_to_positions(off, a)), offsets_to_positions(off, b), atol=1e-9)


def _scene():
    """Agent along +x at 1 m/frame (10 m/s); neighbours with known roles, all at 1 m/frame unless said."""
    T = 20
    t = np.arange(T, dtype=float)
    line = lambda x0, y0, v=1.0: np.stack([x0 + v * t, np.full(T, y0)], -1)  # noqa: E731
    agent = line(0.0, 0.0)
    nbs = [line(10.0, 0.0),  # A: 10 m ahead -> front 10
           line(-20.0, 0.0),  # B: 20 m behind -> back 20
           line(0.0, 10.0),  # C: 10 m to the side: a neighbour, neither front nor back
           line(5.0, 1.0, 0.0),  # D: parked ahead: stationary, ignored
           line(-3.0, 0.5),  # E: only 14 frames observed, ignored
           line(40.0, 0.0, 2.0)]  # G: ahead, 40 + t m away: counted while < 50 m (t < 10)
    nb_valid = np.ones((len(nbs), T), bool)
    nb_valid[4, :6] = False
    return agent[None], np.ones((1, T), bool), np.stack(nbs)[None], nb_valid[None]


def test_social_features_hand_made_scene():
    agent, valid, nb, nbv = _scene()
    f = social_features(agent, valid, nb, nbv, DT)
    assert f.shape == (1, 20, 3)
    np.testing.assert_allclose(f[0, :, 0], 10.0)
    np.testing.assert_allclose(f[0, :, 1], 20.0)
    assert f[0, :, 2].tolist() == [4.0] * 10 + [3.0] * 10
    # without A, the front is G: 40 + t m (front/back use <= 50 m, the count < 50 m)
    keep = [1, 2, 3, 4, 5]
    g = social_features(agent, valid, nb[:, keep], nbv[:, keep], DT)
    assert g[0, :, 0].tolist() == [40.0 + t for t in range(11)] + [100.0] * 9
    # an agent that never moves has no direction: nobody is front or back
    still = np.repeat(agent[:, :1], 20, axis=1)
    h = social_features(still, valid, nb, nbv, DT)
    assert (h[0, :, :2] == 100.0).all() and h[0, 0, 2] == 4.0


def test_qualifying_neighbors_thresholds():
    T = 20
    xy = np.zeros((1, 4, T, 2))
    xy[0, :, :, 0] = np.arange(T) * 0.5  # 5 m/s
    valid = np.ones((1, 4, T), bool)
    valid[0, 0, :5] = False  # 15 frames: enough
    valid[0, 1, :6] = False  # 14 frames: too few
    # moving only on the last 5 steps: 14 zero speeds, the 14th smallest (index 13) is 0 -> stationary
    xy[0, 2, :, 0] = np.maximum(np.arange(T) - 14, 0) * 0.5
    # moving on the last 6 steps: index 13 is a moving step -> not stationary
    xy[0, 3, :, 0] = np.maximum(np.arange(T) - 13, 0) * 0.5
    assert qualifying_neighbors(xy, valid, DT).tolist() == [[True, False, False, True]]
    slow = SocialParams(stationary_speed=6.0)  # 5 m/s is now "stationary"
    assert not qualifying_neighbors(xy, valid, DT, slow).any()


def _reference(agent, nb, nb_ok, p=SocialParams()):
    """The definitions of spec predictors.md 3.4, one neighbour and step at a time."""
    T = agent.shape[0]
    out = np.zeros((T, 3))
    for i in range(T):
        front = back = p.default_distance
        n = 0
        track = agent[:2] if i == 0 else agent[: i + 1]
        for m in np.flatnonzero(nb_ok):
            q = nb[m, i]
            dist = np.hypot(*(agent[i] - q))
            n += dist < p.radius
            if dist > p.radius:
                continue
            j = len(track) - 2
            while j >= 0 and (track[j] == track[-1]).all():
                j -= 1
            if j < 0:
                continue
            d = track[-1] - track[j]
            lateral = abs(d[0] * (track[j][1] - q[1]) - d[1] * (track[j][0] - q[0])) / np.hypot(*d)
            if lateral >= p.lateral:
                continue
            d_end, d_start = np.hypot(*(track[-1] - q)), np.hypot(*(track[0] - q))
            if d_end < d_start and d_start > np.hypot(*(track[-1] - track[0])):
                front = min(front, dist)
            else:
                back = min(back, dist)
        out[i] = front, back, n
    return out


def test_social_features_match_a_loop_reference_on_random_scenes():
    rng = np.random.default_rng(3)
    R, M, T = 6, 7, 20
    agent = np.cumsum(rng.normal(0.5, 1.0, size=(R, T, 2)), axis=1)
    agent[0, 5:9] = agent[0, 4]  # stops for a while: distinct-point search
    agent[1] = agent[1, :1]  # never moves
    nb = agent[:, None, :1] + rng.uniform(-40, 40, (R, M, 1, 2)) + np.cumsum(rng.normal(0.5, 1.0, (R, M, T, 2)), 2)
    nbv = rng.random((R, M, T)) > 0.15
    got = social_features(agent, np.ones((R, T), bool), nb, nbv, DT)
    ok = qualifying_neighbors(nb, nbv, DT)
    filled = edge_fill(nb, nbv)
    assert ok.any() and (~ok).any()
    for r in range(R):
        np.testing.assert_allclose(got[r], _reference(agent[r], filled[r], ok[r]), atol=1e-12)


def test_social_columns_follow_the_deltas_and_step_zero_is_zeroed():
    agent, valid, nb, nbv = _scene()
    a = argoverse_inputs(agent, valid, nb, nbv, DT)
    assert a.features.shape == (1, 20, 5)
    assert (a.features[0, 0] == 0).all()  # the release zeroes data[:, 0, :], social columns included
    np.testing.assert_allclose(a.features[0, 1:, 2], 10.0)
    x = flatten_column_major(a.features)
    assert x.shape == (1, 100)
    np.testing.assert_array_equal(x[0, 40:60], a.features[0, :, 2])
    np.testing.assert_array_equal(x[0, 80:], a.features[0, :, 4])
    with pytest.raises(ValueError, match="frame_dt"):
        argoverse_inputs(agent, valid, nb, nbv)


def _reference_edge_fill(xy, valid):  # the numpy expressions the numba pass replaced
    T = valid.shape[-1]
    idx = np.where(valid, np.arange(T), -1)
    np.maximum.accumulate(idx, axis=-1, out=idx)
    idx = np.where(idx < 0, np.argmax(valid, axis=-1)[..., None], idx)
    out = np.take_along_axis(xy, idx[..., None], axis=-2)
    return np.where(valid.any(-1)[..., None, None], out, 0.0)


def _reference_from_norm(points, frame):
    ex = (slice(None),) + (None,) * (points.ndim - 2)
    c, s = frame.cos[ex], frame.sin[ex]
    x, y = points[..., 0], points[..., 1]
    return np.stack([c * x - s * y + frame.origin[:, 0][ex], s * x + c * y + frame.origin[:, 1][ex]], axis=-1)


def _reference_to_norm(points, frame):
    ex = (slice(None),) + (None,) * (points.ndim - 2)
    x, y = points[..., 0] - frame.origin[:, 0][ex], points[..., 1] - frame.origin[:, 1][ex]
    c, s = frame.cos[ex], frame.sin[ex]
    return np.stack([c * x + s * y, c * y - s * x], axis=-1)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_compiled_frames_and_fills_are_the_numpy_expressions_bit_for_bit(dtype):
    from wm_bench.models.features import from_norm, norm_frame, to_norm

    rng = np.random.default_rng(3)
    for trial in range(40):
        R, T = int(rng.integers(1, 30)), int(rng.integers(1, 22))
        xy = rng.normal(0, 40, (R, T, 2)).astype(dtype)
        valid = rng.random((R, T)) < rng.random()
        if trial % 4 == 0:
            xy[rng.random((R, T)) < 0.2] = np.nan  # NaN at valid frames travels as it is
        got = edge_fill(xy, valid)
        assert got.dtype == dtype and np.array_equal(got, _reference_edge_fill(xy, valid), equal_nan=True)
        assert np.array_equal(edge_fill(xy[None], valid[None])[0], got, equal_nan=True)  # leading axes
        inp = argoverse_inputs(np.nan_to_num(xy), valid)
        pts = rng.normal(0, 20, (R, 6, 5, 2)).astype(dtype)
        assert np.array_equal(to_norm(pts, inp.frame), _reference_to_norm(pts, inp.frame))
        assert np.array_equal(from_norm(pts, inp.frame), _reference_from_norm(pts, inp.frame))
        for d in (pts, pts[:, 0]):  # [R, K, F, 2] and [R, F, 2]
            want = _reference_from_norm(np.cumsum(d, axis=-2) + inp.last[(slice(None),) + (None,) * (d.ndim - 2)],
                                        inp.frame)
            assert np.array_equal(deltas_to_positions(d, inp), want)
        assert np.array_equal(norm_frame(edge_fill(np.nan_to_num(xy).astype(np.float64), valid)).cos, inp.frame.cos)
