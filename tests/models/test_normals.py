"""numpy's per-seed float32 normals reproduced in numba (`wm_bench.models.normals`), stage by stage."""

from __future__ import annotations

import numpy as np
import pytest

from wm_bench.models import normals
from wm_bench.models.lstm import scene_normals

SEEDS = [0, 1, 2**32 - 1, 2**32, 2**63 - 1, 2**64 - 1, 123456789]


@pytest.mark.parametrize("seed", SEEDS + list(np.random.default_rng(0).integers(2**63, size=20)))
def test_seed_words_and_pcg64_state_are_numpys(seed):
    want = np.random.SeedSequence(int(seed)).generate_state(4, np.uint64)
    assert normals.seed_words(np.uint64(seed)).tolist() == want.tolist()
    st = normals.pcg64_state(np.uint64(seed))
    ref = np.random.PCG64(int(seed)).state["state"]
    assert (int(st[0]) << 64 | int(st[1]), int(st[2]) << 64 | int(st[3])) == (ref["state"], ref["inc"])


def test_normals_are_numpys_bit_for_bit_wedges_and_tail_included():
    seeds = np.random.default_rng(1).integers(2**63, size=100)
    got = normals.seeded_normals(seeds, (200, 100))
    want = np.stack([np.random.default_rng(int(s)).standard_normal((200, 100), dtype=np.float32) for s in seeds])
    assert got.dtype == np.float32 and got.shape == (100, 200, 100)
    assert np.array_equal(got, want)
    # 2M draws pass through the ziggurat's rare branches: beyond its base box (|x| > r) and its wedges
    assert (np.abs(got) > normals.NOR_R).sum() > 100


# Seeds whose draws reach a wedge test on the boundary within their first 1e5 normals: a float32
# exp(-x^2 / 2) (numba's copy of numpy's generator) decides it the other way from numpy's double exp, and
# every later draw differs (found by a search of 1,200 seeds x 1e6 draws against numpy: 47 such seeds).
@pytest.mark.parametrize("seed", [794, 1015, 604, 736])
def test_wedge_decisions_are_numpys_where_a_float32_exp_flips_them(seed):
    want = np.random.default_rng(seed).standard_normal(100_000, dtype=np.float32)
    assert np.array_equal(normals.seeded_normals(np.array([seed]), (100_000,))[0], want)


def test_scene_normals_is_one_numpy_generator_per_scene():
    a, b = np.random.default_rng(7), np.random.default_rng(7)
    got = scene_normals(a, 3, (21, 6, 8))
    want = np.stack([np.random.default_rng(int(b.integers(2**63))).standard_normal((21, 6, 8), dtype=np.float32)
                     for _ in range(3)])
    assert np.array_equal(got, want)
    assert a.integers(2**63) == b.integers(2**63)  # the caller's generator advanced by the same draws
    assert scene_normals(a, 0, (4, 2)).shape == (0, 4, 2)


def test_bad_seeds_are_named():
    with pytest.raises(ValueError, match="seeds"):
        normals.seeded_normals(np.zeros((2, 2), np.int64), (3,))
    with pytest.raises(ValueError, match="seeds"):
        normals.seeded_normals(np.array([0.5]), (3,))
