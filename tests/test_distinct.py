"""Distinct rows by hash, checked against np.unique(axis=0) and against a forced collision."""

from __future__ import annotations

import numpy as np
import pytest

import wm_bench.distinct as distinct
from wm_bench.distinct import distinct_rows


@pytest.mark.parametrize("dtype, width", [(np.uint32, 100), (np.uint32, 7), (np.uint64, 41), (np.uint8, 3)])
def test_the_same_rows_as_np_unique(dtype, width) -> None:
    rng = np.random.default_rng(width)
    base = rng.integers(0, 4, size=(9, width)).astype(dtype)  # few values: rows that differ in one word
    a = base[rng.integers(0, 9, size=60)]
    first, inverse = distinct_rows(a)
    assert np.array_equal(a[first[inverse]], a)
    assert first.size == np.unique(a, axis=0).shape[0] and np.unique(a[first], axis=0).shape[0] == first.size
    floats = np.repeat(np.array([[0.0, -0.0], [1.5, 2.0]], np.float32), 3, axis=0)  # -0.0 and 0.0: other bits
    assert distinct_rows(floats.view(np.uint32))[0].size == 2
    assert distinct_rows(np.zeros((0, width), dtype))[0].size == 0


def test_a_hash_collision_falls_back_to_np_unique(monkeypatch) -> None:
    monkeypatch.setattr(distinct, "_multipliers", lambda width: np.zeros(width, np.uint64))  # every row hashes to 0
    a = np.array([[1, 2], [3, 4], [1, 2]], np.uint32)
    first, inverse = distinct_rows(a)
    assert first.size == 2 and np.array_equal(a[first[inverse]], a)
    with pytest.raises(TypeError, match="integer"):
        distinct_rows(a.astype(np.float32))
