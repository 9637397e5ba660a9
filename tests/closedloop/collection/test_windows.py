"""Window scoring and selection, the interested-agent rule and track categories (spec/protocol.md 1.3)."""

from __future__ import annotations

import numpy as np
import pytest

from wm_bench.closedloop.collection.windows import (WindowPolicy, choose_focal, choose_windows, full_coverage,
                                         greedy_windows, release_window, track_categories, window_scores)
from wm_bench.data.types import Category

# 3 agents over 5 frames; windows of 3 frames start at 0, 1, 2.
OBS = np.array([
    [1, 1, 1, 1, 0],  # a
    [0, 1, 1, 1, 1],  # b
    [1, 0, 0, 0, 1],  # c
], bool)


def test_scores_by_hand() -> None:
    # s=0: {a, c} at start, a also at frame 2 -> 2 + 100; s=1: {a, b}, both at 3 -> 2 + 200;
    # s=2: {a, b}, only b at 4 -> 2 + 100.
    assert window_scores(OBS, 3).tolist() == [102, 202, 102]
    # Agents observed at all 3 frames: s=0 a; s=1 a, b; s=2 b.
    assert full_coverage(OBS, 3).tolist() == [1, 2, 1]
    assert window_scores(OBS, 6).size == 0 and full_coverage(OBS, 6).size == 0


def test_scores_need_both_ends_not_the_middle() -> None:
    obs = np.array([[1, 0, 1]], bool)  # present at both ends, missing in between
    assert window_scores(obs, 3).tolist() == [101]
    assert full_coverage(obs, 3).tolist() == [0]


def test_greedy_by_hand() -> None:
    scores = np.array([5, 9, 9, 3, 8, 1, 7, 2])
    every = np.ones(8, bool)
    # 1 (9, earlier of the tie) blocks 0..3; then 4 (8) blocks up to 6; then 7 (2).
    assert greedy_windows(scores, every, length=3).tolist() == [1, 4, 7]
    no4 = every.copy()
    no4[4] = False
    assert greedy_windows(scores, no4, length=3).tolist() == [1, 6]
    assert greedy_windows(scores, every, length=3, max_windows=2).tolist() == [1, 4]
    # Separation 1: every start, best first, ties by start.
    assert greedy_windows(scores, every, length=3, min_separation=1).tolist() == [1, 2, 4, 6, 0, 3, 7, 5]


def test_greedy_windows_never_share_a_frame_and_cover_the_best() -> None:
    rng = np.random.default_rng(0)
    obs = rng.random((30, 200)) < 0.98
    starts = choose_windows(obs, WindowPolicy(), rng)
    assert np.all(np.diff(starts) >= 50) and starts.size >= 2
    scores = window_scores(obs)
    eligible = full_coverage(obs) > 0
    assert scores[starts].max() == scores[eligible].max()
    assert all(eligible[starts])


def test_choose_windows_needs_a_fully_observed_agent() -> None:
    obs = np.ones((4, 60), bool)
    obs[:, 30] = False  # nobody is observed at frame 30: no window may contain it
    starts = choose_windows(obs, WindowPolicy(length=20), np.random.default_rng(0))
    assert starts.tolist() == [0, 31]
    assert choose_windows(obs[:, :10], WindowPolicy(length=20), np.random.default_rng(0)).size == 0


def test_release_window_bounds_and_argmax() -> None:
    rng = np.random.default_rng(1)
    # F = 300 frames, 251 starts; the release draws in [0, min(150, 299 - 50)) = [0, 150).
    up = np.arange(251)
    every = np.ones(251, bool)
    assert release_window(up, every, rng, num_candidates=150).tolist() == [149]
    assert release_window(-up, every, rng, num_candidates=150).tolist() == [0]
    # Short episode: F = 80 -> starts in [0, 29).
    assert release_window(np.arange(31), np.ones(31, bool), rng, num_candidates=100).tolist() == [28]
    # The best drawn start is not eligible: the release drops the episode.
    noteligible = every.copy()
    noteligible[149] = False
    assert release_window(up, noteligible, rng, num_candidates=150).size == 0
    # 50 of 150 candidates: the result is the best of a random subset, different across seeds.
    picks = {int(release_window(up, every, np.random.default_rng(s))[0]) for s in range(20)}
    assert max(picks) <= 149 and len(picks) > 1


def test_release_policy_one_window_and_min_frames() -> None:
    obs = np.ones((5, 200), bool)
    pol = WindowPolicy(kind="release")
    assert choose_windows(obs, pol, np.random.default_rng(0)).size == 1
    assert choose_windows(obs[:, :59], pol, np.random.default_rng(0)).size == 0  # final step < 60
    with pytest.raises(ValueError, match="window policy"):
        WindowPolicy(kind="best")


def test_focal_is_uniform_among_three_nearest_fully_observed() -> None:
    L = 4
    ego_x, ego_y = np.zeros(L), np.zeros(L)
    # Mean squared distance: track 0: 1 (but not fully observed), 1: 4, 2: 9, 3: 16, 4: 25, 5: 36.
    d = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])
    x = np.repeat(d[:, None], L, 1)
    y = np.zeros_like(x)
    full = np.array([False, True, True, True, True, True])
    picks = np.array([choose_focal(x, y, full, ego_x, ego_y, np.random.default_rng(s)) for s in range(600)])
    assert set(picks.tolist()) == {1, 2, 3}
    counts = np.bincount(picks, minlength=6)[1:4]
    assert counts.min() > 150  # uniform: 200 each expected
    # Distance is the mean over the window, not the last frame: track 5 is far except at the end.
    x2 = x.copy()
    x2[5] = [9.0, 9.0, 9.0, 0.0]
    picks2 = {choose_focal(x2, y, full, ego_x, ego_y, np.random.default_rng(s)) for s in range(100)}
    assert picks2 == {1, 2, 3}
    # Fewer than three candidates: pick among those.
    only = np.zeros(6, bool)
    only[4] = True
    assert choose_focal(x, y, only, ego_x, ego_y, np.random.default_rng(0)) == 4
    with pytest.raises(ValueError, match="no track"):
        choose_focal(x, y, np.zeros(6, bool), ego_x, ego_y, np.random.default_rng(0))


def test_track_categories() -> None:
    cat = track_categories(OBS[:, 1:4], focal=1)
    assert cat.dtype == np.int8
    assert cat.tolist() == [Category.SCORED, Category.FOCAL, Category.UNSCORED]
