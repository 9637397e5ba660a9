"""Choosing 50-frame windows from an episode recording, and the roles of their tracks.

The release's rule (spec/protocol.md 1.3): a window starting at frame s scores
``(#tracks observed at s) + 100 * (#tracks observed at both s and s + 49)``; the interested agent
is drawn uniformly among the 3 tracks, observed at all 50 frames, nearest the ego (mean squared
distance over the window). Here the tracks are the exo agents only: the ego is in every frame, so
counting it would add the same 101 to every score.

Two policies:
- ``greedy`` (default): every start ``0..F-L`` is a candidate; repeatedly take the best-scoring one
  (earliest on ties) that lies at least `min_separation` frames (default L: no shared frame) from
  every window taken so far, until none is left or `max_windows` are taken.
- ``release``: one window per episode, as the release: `num_candidates` distinct starts drawn from
  ``[0, min(max_start, F - L))``, the best (first drawn on ties) kept.
A window qualifies only if some exo agent is observed at all L frames (the release drops a file
whose AGENT lacks a full window), and an episode shorter than `min_frames` gives none.

All functions are pure numpy. N = agents of the episode (exo only), F = recorded frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wm_bench.data.types import Category

WINDOW_LEN = 50
END_BONUS = 100
FOCAL_POOL = 3


@dataclass(frozen=True)
class WindowPolicy:
    """How windows are chosen (see the module docstring)."""

    kind: str = "greedy"  # "greedy" | "release"
    length: int = WINDOW_LEN
    min_separation: int | None = None  # greedy: None = length (windows never share a frame)
    max_windows: int | None = None  # greedy: per episode
    num_candidates: int = 50  # release
    max_start: int = 150  # release: starts drawn from [0, min(max_start, F - length))
    min_frames: int = 60  # release: episodes need this many frames (the release's "final step >= 60")

    def __post_init__(self) -> None:
        if self.kind not in ("greedy", "release"):
            raise ValueError(f"window policy {self.kind!r}; expected 'greedy' or 'release'")
        if self.length < 1:
            raise ValueError(f"window length {self.length} < 1")


def window_scores(observed: np.ndarray, length: int = WINDOW_LEN) -> np.ndarray:
    """Release score of every start frame.

    Args:
        observed: [N, F] bool, agent n is in the ego's observed set at frame f (exo agents only).
    Returns:
        [max(F - length + 1, 0)] int64, score of the window starting at each frame.
    """
    F = observed.shape[1]
    n = F - length + 1
    if n <= 0:
        return np.zeros(0, np.int64)
    at_start = observed[:, :n]
    at_end = observed[:, length - 1:]
    return at_start.sum(0, dtype=np.int64) + END_BONUS * (at_start & at_end).sum(0, dtype=np.int64)


def full_coverage(observed: np.ndarray, length: int = WINDOW_LEN) -> np.ndarray:
    """[max(F - length + 1, 0)] int64: per start, how many agents are observed at all `length` frames."""
    F = observed.shape[1]
    n = F - length + 1
    if n <= 0:
        return np.zeros(0, np.int64)
    # A run is complete iff the count of observed frames in [s, s + length) equals length.
    c = np.concatenate([np.zeros((observed.shape[0], 1), np.int64), np.cumsum(observed, 1, dtype=np.int64)], 1)
    return ((c[:, length:] - c[:, :n]) == length).sum(0, dtype=np.int64)


def greedy_windows(scores: np.ndarray, eligible: np.ndarray, length: int = WINDOW_LEN,
                   min_separation: int | None = None, max_windows: int | None = None) -> np.ndarray:
    """Greedy non-overlapping selection by score.

    Args:
        scores: [S] int64 per start frame.
        eligible: [S] bool, the start may be chosen at all.
    Returns:
        [K] int64 chosen start frames, in the order taken (best first).
    """
    sep = length if min_separation is None else min_separation
    order = np.lexsort((np.arange(scores.size), -scores))  # best score, then earliest
    blocked = ~eligible.copy()
    chosen: list[int] = []
    for s in order:
        if blocked[s]:
            continue
        chosen.append(int(s))
        blocked[max(0, s - sep + 1):s + sep] = True
        if max_windows is not None and len(chosen) >= max_windows:
            break
    return np.asarray(chosen, np.int64)


def release_window(scores: np.ndarray, eligible: np.ndarray, rng: np.random.Generator,
                   num_candidates: int = 50, max_start: int = 150) -> np.ndarray:
    """The release's one window: best of `num_candidates` distinct random starts in [0, hi).

    hi = min(max_start, F - 1 - length) = min(max_start, S - 2) with S = F - length + 1 scores: the
    release's ``[0, min(150, last_step - 50))`` with last_step = F - 1.
    Returns [0] or [1] int64 (empty when the best drawn start is not eligible: the release drops it).
    """
    hi = min(max_start, scores.size - 2)
    if hi <= 0:
        return np.zeros(0, np.int64)
    cand = rng.choice(hi, size=min(num_candidates, hi), replace=False)
    best = int(cand[np.argmax(scores[cand])])
    return np.asarray([best] if eligible[best] else [], np.int64)


def choose_windows(observed: np.ndarray, policy: WindowPolicy, rng: np.random.Generator) -> np.ndarray:
    """[K] int64 window start frames for one episode, sorted by start.

    Args:
        observed: [N, F] bool observed sets of the exo agents.
        rng: the episode's generator (used by the ``release`` policy only).
    """
    L = policy.length
    scores = window_scores(observed, L)
    eligible = full_coverage(observed, L) > 0
    if policy.kind == "greedy":
        starts = greedy_windows(scores, eligible, L, policy.min_separation, policy.max_windows)
    else:
        if observed.shape[1] < policy.min_frames:
            return np.zeros(0, np.int64)
        starts = release_window(scores, eligible, rng, policy.num_candidates, policy.max_start)
    return np.sort(starts)


def choose_focal(x: np.ndarray, y: np.ndarray, full: np.ndarray, ego_x: np.ndarray, ego_y: np.ndarray,
                 rng: np.random.Generator, pool: int = FOCAL_POOL) -> int:
    """The interested agent of one window.

    Args:
        x, y: [N, L] float64 positions of the window's exo tracks (any value where not observed).
        full: [N] bool, the track is observed at all L frames (only these may be chosen).
        ego_x, ego_y: [L] float64 ego positions.
        rng: draws the uniform choice among the `pool` nearest.
    Returns:
        row index into the N tracks. Raises ValueError when no track is fully observed.
    """
    rows = np.flatnonzero(full)
    if rows.size == 0:
        raise ValueError("no track is observed at every frame of the window")
    d2 = ((x[rows] - ego_x) ** 2 + (y[rows] - ego_y) ** 2).mean(1)
    nearest = rows[np.lexsort((rows, d2))[:pool]]  # ties: lower row first
    return int(nearest[rng.integers(nearest.size)])


def track_categories(observed: np.ndarray, focal: int) -> np.ndarray:
    """[N] int8 `Category` of a window's exo tracks: FOCAL, SCORED (observed at all frames) or UNSCORED.

    Args:
        observed: [N, L] bool over the window.
        focal: row of the interested agent.
    """
    cat = np.where(observed.all(1), Category.SCORED, Category.UNSCORED).astype(np.int8)
    cat[focal] = Category.FOCAL
    return cat
