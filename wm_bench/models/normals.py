"""Per-scene float32 standard normals: ``np.random.default_rng(seed).standard_normal(n, dtype=float32)``
for many seeds in one numba call, bit for bit numpy's.

Why: the LSTMs draw each scene's noise from a generator of its own (`lstm.scene_normals`), so that a
call on S scenes equals S one-scene calls. Building S numpy generators cost about 20 us each, a fifth
of a DESPOT search call on five scenes (0.21 of 1.05 ms). Here the three stages numpy runs are
reproduced in numba:

1. `SeedSequence(seed).generate_state(4, uint64)`: the seed's 32-bit words hashed into a pool of
   four, then four 64-bit words drawn from the pool (numpy's ``bit_generator.pyx``);
2. PCG64 seeded from those words: a 128-bit LCG with numpy's default multiplier, XSL-RR output, and
   the 32-bit draws taken from a 64-bit draw low half first;
3. the float32 ziggurat of 256 boxes (numpy's ``random_standard_normal_f``), using the tables numba
   ships for its own copy of numpy's generator. (That copy tests a wedge against a float32 exp where
   numpy's C takes the double exp; here it is numpy's. The float32 test flips about one draw in
   3e7, and with it every later draw of that scene.)

`tests/models/test_normals.py` checks every stage against numpy (the pool, the PCG64 state, millions
of normals that reach the ziggurat's wedges and tail); a numpy or numba release that changes any of
them fails there, not silently in a rollout.
"""

from __future__ import annotations

import math

import numpy as np
import wm_bench.jitcache  # noqa: F401  (before any @njit: caches keyed on all numba sources)
from numba import njit

from numba.np.random._constants import fi_float, ki_float, wi_float, ziggurat_nor_inv_r_f, ziggurat_nor_r_f

U32 = np.uint64(0xFFFFFFFF)
# SeedSequence's hash constants (numpy.random.bit_generator)
INIT_A, MULT_A = np.uint64(0x43B0D7E5), np.uint64(0x931E8875)
INIT_B, MULT_B = np.uint64(0x8B51F9DD), np.uint64(0x58F38DED)
MIX_MULT_L, MIX_MULT_R = np.uint64(0xCA01F9DD), np.uint64(0x4973F715)
# PCG's default 128-bit multiplier, high and low words
MULT_HI, MULT_LO = np.uint64(0x2360ED051FC65DA4), np.uint64(0x4385DF649FCCF645)
KI = np.asarray(ki_float, np.uint32)
WI = np.asarray(wi_float, np.float32)
FI = np.asarray(fi_float, np.float32)
NOR_R = np.float32(ziggurat_nor_r_f)
NOR_INV_R = np.float32(ziggurat_nor_inv_r_f)


@njit(cache=True, inline="always")
def _hashmix(value, hash_const):  # pragma: no cover - compiled
    """SeedSequence's hashmix on 32-bit words kept in uint64: (mixed value, next hash constant)."""
    value = (value ^ hash_const) & U32
    hash_const = (hash_const * MULT_A) & U32
    value = (value * hash_const) & U32
    return value ^ (value >> np.uint64(16)), hash_const


@njit(cache=True, inline="always")
def _mix(x, y):  # pragma: no cover - compiled
    r = (MIX_MULT_L * x - MIX_MULT_R * y) & U32
    return r ^ (r >> np.uint64(16))


@njit(cache=True)
def seed_words(seed):  # pragma: no cover - compiled
    """[4] uint64: ``SeedSequence(seed).generate_state(4, np.uint64)`` for 0 <= seed < 2**64."""
    seed = np.uint64(seed)
    entropy = np.zeros(2, np.uint64)
    entropy[0], entropy[1] = seed & U32, seed >> np.uint64(32)
    n_entropy = 2 if entropy[1] != 0 else 1  # an int's words, least significant first, no leading zero word
    pool = np.zeros(4, np.uint64)
    h = INIT_A
    for i in range(4):
        pool[i], h = _hashmix(entropy[i] if i < n_entropy else np.uint64(0), h)
    for src in range(4):
        for dst in range(4):
            if src != dst:
                v, h = _hashmix(pool[src], h)
                pool[dst] = _mix(pool[dst], v)
    out = np.zeros(4, np.uint64)
    h = INIT_B
    for i in range(8):
        v = (pool[i % 4] ^ h) & U32
        h = (h * MULT_B) & U32
        v = (v * h) & U32
        v ^= v >> np.uint64(16)
        if i % 2 == 0:
            out[i // 2] = v
        else:
            out[i // 2] |= v << np.uint64(32)
    return out


@njit(cache=True, inline="always")
def _mulhi(a, b):  # pragma: no cover - compiled
    """The high 64 bits of the 128-bit product a * b."""
    a_lo, a_hi, b_lo, b_hi = a & U32, a >> np.uint64(32), b & U32, b >> np.uint64(32)
    p0, p1, p2 = a_lo * b_lo, a_lo * b_hi, a_hi * b_lo
    mid = (p0 >> np.uint64(32)) + (p1 & U32) + (p2 & U32)
    return a_hi * b_hi + (p1 >> np.uint64(32)) + (p2 >> np.uint64(32)) + (mid >> np.uint64(32))


@njit(cache=True, inline="always")
def _add128(a_hi, a_lo, b_hi, b_lo):  # pragma: no cover - compiled
    """(hi, lo) of the 128-bit sum a + b, modulo 2**128."""
    lo = a_lo + b_lo
    return a_hi + b_hi + (np.uint64(1) if lo < a_lo else np.uint64(0)), lo


@njit(cache=True, inline="always")
def _advance(hi, lo, inc_hi, inc_lo):  # pragma: no cover - compiled
    """PCG64's LCG step, state * multiplier + increment modulo 2**128, as (hi, lo)."""
    return _add128(_mulhi(lo, MULT_LO) + hi * MULT_LO + lo * MULT_HI, lo * MULT_LO, inc_hi, inc_lo)


@njit(cache=True)
def pcg64_state(seed):  # pragma: no cover - compiled
    """[4] uint64, PCG64(seed) as numpy seeds it: state hi, lo, increment hi, lo."""
    w = seed_words(seed)
    inc_hi = (w[2] << np.uint64(1)) | (w[3] >> np.uint64(63))  # inc = (initseq << 1) | 1, 128 bits
    inc_lo = (w[3] << np.uint64(1)) | np.uint64(1)
    hi, lo = _advance(np.uint64(0), np.uint64(0), inc_hi, inc_lo)
    hi, lo = _add128(hi, lo, w[0], w[1])
    hi, lo = _advance(hi, lo, inc_hi, inc_lo)
    st = np.empty(4, np.uint64)
    st[0], st[1], st[2], st[3] = hi, lo, inc_hi, inc_lo
    return st


@njit(cache=True, inline="always")
def _next32(hi, lo, inc_hi, inc_lo, has, buf):  # pragma: no cover - compiled
    """The next 32-bit draw of PCG64 (hi, lo; increment inc_hi, inc_lo), which buffers the high half of
    each 64-bit draw: (hi, lo, has, buf, draw). Scalars in and out, so the state stays in registers."""
    if has:
        return hi, lo, False, buf, np.uint32(buf)
    hi, lo = _advance(hi, lo, inc_hi, inc_lo)
    x, rot = hi ^ lo, hi >> np.uint64(58)
    v = (x >> rot) | (x << ((np.uint64(64) - rot) & np.uint64(63)))
    return hi, lo, True, v >> np.uint64(32), np.uint32(v & U32)


@njit(cache=True, inline="always")
def _float(r):  # pragma: no cover - compiled
    """A 32-bit draw as numpy's next_float: 24 bits in [0, 1)."""
    return np.float32(r >> np.uint32(8)) * np.float32(1.0 / 16777216.0)


@njit(cache=True)
def fill_normals(seeds, out):  # pragma: no cover - compiled
    """out[s] (float32 [S, n]) = ``default_rng(seeds[s]).standard_normal(n, dtype=np.float32)``: numpy's
    float ziggurat on each seed's PCG64 stream."""
    for s in range(seeds.shape[0]):
        st = pcg64_state(seeds[s])
        hi, lo, ihi, ilo, has, buf = st[0], st[1], st[2], st[3], False, np.uint64(0)
        for i in range(out.shape[1]):
            while True:
                hi, lo, has, buf, r = _next32(hi, lo, ihi, ilo, has, buf)
                idx = r & np.uint32(0xFF)
                rabs = (r >> np.uint32(9)) & np.uint32(0x7FFFFF)
                x = np.float32(np.float32(rabs) * WI[idx])
                if (r >> np.uint32(8)) & np.uint32(1):
                    x = -x
                if rabs < KI[idx]:
                    break  # most draws end here, inside a box
                if idx == 0:
                    while True:  # the tail beyond r, by Marsaglia's exponential method
                        hi, lo, has, buf, r1 = _next32(hi, lo, ihi, ilo, has, buf)
                        hi, lo, has, buf, r2 = _next32(hi, lo, ihi, ilo, has, buf)
                        xx = np.float32(-NOR_INV_R * np.log1p(-_float(r1)))
                        yy = np.float32(-np.log1p(-_float(r2)))
                        if np.float32(yy + yy) > np.float32(xx * xx):
                            break
                    x = np.float32(NOR_R + xx)
                    if (rabs >> np.uint32(8)) & np.uint32(1):
                        x = -x
                    break
                hi, lo, has, buf, r1 = _next32(hi, lo, ihi, ilo, has, buf)
                # a wedge's point under the density: numpy's C compares the float32 point with the
                # double exp(-0.5 * x * x); a float32 exp flips about one draw in 3e7, and
                # every draw of the scene after it (numba's own copy of the generator tests in float32)
                y = (FI[idx - 1] - FI[idx]) * _float(r1) + FI[idx]
                x64 = np.float64(x)
                if np.float64(y) < math.exp(-0.5 * x64 * x64):
                    break
            out[s, i] = x


def seeded_normals(seeds: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """[S, *shape] float32: scene s is ``np.random.default_rng(int(seeds[s])).standard_normal(shape,
    dtype=np.float32)``, bit for bit. seeds [S] integers in [0, 2**64) (as ``rng.integers(2**63,
    size=S)`` draws them)."""
    seeds = np.asarray(seeds)
    if seeds.ndim != 1 or seeds.dtype.kind not in "iu":
        raise ValueError(f"seeds: expected a 1-D integer array, got {seeds.dtype} of shape {seeds.shape}")
    out = np.empty((seeds.shape[0], math.prod(shape)), np.float32)
    fill_normals(seeds.astype(np.uint64), out)
    return out.reshape(seeds.shape[0], *shape)
