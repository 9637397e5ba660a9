"""Grid neighbour search against a brute-force reference of RVO2's rule."""

from __future__ import annotations

import numpy as np
import pytest

from wm_bench.sim.neighbors import BRUTE_FORCE_MAX, all_neighbors


def brute_force(p: np.ndarray, nd: np.ndarray, mn: np.ndarray) -> list[list[int]]:
    """Other agents with d² < nd², sorted by (d², index), the first mn of them."""
    out = []
    for i in range(len(p)):
        d2 = np.sum((p - p[i]) ** 2, axis=1)
        cand = [(d2[j], j) for j in range(len(p)) if j != i and d2[j] < nd[i] ** 2]
        out.append([j for _, j in sorted(cand)[: mn[i]]])
    return out


def check(p, nd, mn) -> None:
    idx, count = all_neighbors(p, nd, mn)
    for i, ref in enumerate(brute_force(p, nd, mn)):
        assert list(idx[i, : count[i]]) == ref, f"agent {i}"
        assert np.all(idx[i, count[i]:] == -1)


# Below BRUTE_FORCE_MAX agents all_neighbors scans, above it uses the grid: test both.
SIZES = [BRUTE_FORCE_MAX // 2, 5 * BRUTE_FORCE_MAX]


@pytest.mark.parametrize("n", SIZES)
def test_random_agents_mixed_radii(n: int) -> None:
    rng = np.random.default_rng(n)
    p = rng.uniform(-5, 5, (n, 2)) * np.sqrt(n)
    check(p, rng.uniform(2, 15, n), rng.integers(0, 12, n).astype(np.int64))


@pytest.mark.parametrize("side", [5, 12])
def test_ties_are_broken_by_index(side: int) -> None:
    # A unit lattice: many neighbours at exactly the same distance.
    g = np.arange(side, dtype=float)
    p = np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)[::-1].copy()
    n = len(p)
    check(p, np.full(n, 1.5), np.full(n, 3, np.int64))
    check(p, np.full(n, 2.0), np.full(n, 5, np.int64))  # distance exactly 2: excluded (strict <)
    idx, count = all_neighbors(p, np.full(n, 1.01), np.full(n, 4, np.int64))
    inner = np.all((p > 0) & (p < side - 1), axis=1)
    assert np.all(count[inner] == 4) and np.all(count[~inner] < 4)


@pytest.mark.parametrize("spread", [1e-3, 1e4])
def test_far_apart_clusters_and_tiny_scenes(spread: float) -> None:
    rng = np.random.default_rng(1)
    centres = rng.uniform(-spread, spread, (4, 2))
    p = (centres[:, None, :] + rng.normal(0, 3, (4, 20, 2))).reshape(-1, 2)
    check(p, np.full(80, 8.0), np.full(80, 5, np.int64))
    idx, count = all_neighbors(p[:1], np.array([8.0]), np.array([5]))
    assert count[0] == 0
