"""Distinct rows of an integer array (a float array's bits, viewed), as ``np.unique(axis=0)`` finds
them, at a fraction of its cost.

``np.unique(axis=0)`` sorts the rows as structured records, field by field: 1.5 ms for 315 rows of
100 words, a third of an S-KNN call inside DESPOT's search. Here each row is hashed to one 64-bit
word, the words are sorted, and every row is compared with the representative of its hash, so the
answer is exact whatever the hash; a collision (never seen) falls back to ``np.unique``.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np


@lru_cache(maxsize=16)
def _multipliers(width: int) -> np.ndarray:
    """`width` fixed odd 64-bit multipliers: odd, so invertible mod 2^64, and rows that differ in
    one word never hash equal."""
    m = np.random.default_rng(20261224).integers(1, 2**63, size=width, dtype=np.uint64) * np.uint64(2) + np.uint64(1)
    m.flags.writeable = False
    return m


def distinct_rows(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """first [U], inverse [Q] of an integer array a [Q, ...]: ``a[first]`` holds each distinct row
    once (U <= Q, in no particular order) and ``a[first[inverse]]`` equals `a`."""
    if not np.issubdtype(a.dtype, np.integer):
        raise TypeError(f"distinct_rows wants integer words (a float array's bits, viewed), got {a.dtype}")
    rows = np.ascontiguousarray(a.reshape(a.shape[0], int(np.prod(a.shape[1:]))))
    if rows.shape[1] * rows.itemsize % 8 == 0:  # whole 64-bit words: hash those, no widening copy
        rows = rows.view(np.uint64)
    h = (rows.astype(np.uint64, copy=False) * _multipliers(rows.shape[1])).sum(1, dtype=np.uint64)
    _, first, inverse = np.unique(h, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    if not np.array_equal(rows[first[inverse]], rows):  # two distinct rows share a hash
        _, first, inverse = np.unique(rows, axis=0, return_index=True, return_inverse=True)
        inverse = inverse.reshape(-1)
    return first, inverse
