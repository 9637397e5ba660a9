"""Inference of the release's LSTM encoder-decoder (`wm_bench.models.lstm`) in one numba call.

Why: DESPOT calls the model up to a thousand times a planning step, and at the release's sizes
(hidden 16, decoder 24, 100-600 rows a call) torch's forward took 1.4-1.7 ms for 105 rows and one
decoded step. The same network with the rows on the innermost (vectorised) axis takes about a third
of that, and can decode only the modes a caller reads.

Row invariance, by construction: every output is made of IEEE float32 additions, multiplications,
divisions and comparisons in a fixed order per row (weights accumulated in index order, no fused
multiply-add: numba compiles without ``fastmath``, so LLVM may not contract), and the vectorised loop
body computes exactly what its scalar remainder computes. A row's result therefore does not depend
on how many rows share the call, where it sits among them, or which modes are decoded: the top
mode alone equals the top mode of all modes, bit for bit (`tests/models/test_lstm_kernel.py`).

The activations are rational approximations (Eigen's float tanh, sigmoid(x) = (1 + tanh(x / 2)) / 2)
rather than libm calls, which LLVM cannot vectorise without a vector math library. Against torch's
forward the deltas differ by a few float32 ulps (measured max 3e-7 on deltas of order 1); training
keeps torch's forward and its gradients, prediction uses this one everywhere (static evaluation,
RVO and DESPOT alike), so the closed loop and the static table see the same network.

Shapes: R rows, T history steps, F input features, K noise draws (modes), Z noise size, E embedding,
H encoder hidden, D = H + Z decoder hidden, S decoded steps.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

import wm_bench.jitcache  # noqa: F401  (before any @njit: caches keyed on all numba sources)
from numba import njit

_F32 = np.float32
_TANH_CLAMP = _F32(7.90531110763549805)  # tanh(x) rounds to +-1 in float32 beyond it


@njit(cache=True, inline="always", error_model="numpy")
def tanh32(x):  # pragma: no cover - compiled
    """float32 tanh as x * P(x^2) / Q(x^2) (Eigen's coefficients; a few ulps from libm's)."""
    x = x if x < _TANH_CLAMP else _TANH_CLAMP
    x = x if x > -_TANH_CLAMP else -_TANH_CLAMP
    x2 = x * x
    p = _F32(-2.76076847742355e-16)
    p = p * x2 + _F32(2.00018790482477e-13)
    p = p * x2 + _F32(-8.60467152213735e-11)
    p = p * x2 + _F32(5.12229709037114e-08)
    p = p * x2 + _F32(1.48572235717979e-05)
    p = p * x2 + _F32(6.37261928875436e-04)
    p = p * x2 + _F32(4.89352455891786e-03)
    q = _F32(1.19825839466702e-06)
    q = q * x2 + _F32(1.18534705686654e-04)
    q = q * x2 + _F32(2.26843463243900e-03)
    q = q * x2 + _F32(4.89352518554385e-03)
    return x * p / q


@njit(cache=True, inline="always", error_model="numpy")
def sigmoid32(x):  # pragma: no cover - compiled
    return _F32(0.5) + _F32(0.5) * tanh32(_F32(0.5) * x)


@njit(cache=True, error_model="numpy")
def affine(out, w, b, u, add, relu):  # pragma: no cover - compiled
    """out [J, n] = w [J, I] @ u[:I] (u [>= I, n]) + (out if add else b [J]), then max(., 0) if relu.

    Each output is summed in index order, ((o + w0 u0) + w1 u1) + ..., whatever the blocking: four
    outputs by four inputs per pass over the n axis (innermost, vectorised), so that each pass loads
    and stores an output once for four products instead of once for each."""
    J, n = out.shape
    I = w.shape[1]
    for j0 in range(0, J, 4):
        j1 = min(j0 + 4, J)
        if not add:
            for j in range(j0, j1):
                o, bj = out[j], b[j]
                for r in range(n):
                    o[r] = bj
        i = 0
        if j1 - j0 == 4:
            o0, o1, o2, o3 = out[j0], out[j0 + 1], out[j0 + 2], out[j0 + 3]
            while i + 4 <= I:
                u0, u1, u2, u3 = u[i], u[i + 1], u[i + 2], u[i + 3]
                a0, a1, a2, a3 = w[j0, i], w[j0, i + 1], w[j0, i + 2], w[j0, i + 3]
                b0, b1, b2, b3 = w[j0 + 1, i], w[j0 + 1, i + 1], w[j0 + 1, i + 2], w[j0 + 1, i + 3]
                c0, c1, c2, c3 = w[j0 + 2, i], w[j0 + 2, i + 1], w[j0 + 2, i + 2], w[j0 + 2, i + 3]
                d0, d1, d2, d3 = w[j0 + 3, i], w[j0 + 3, i + 1], w[j0 + 3, i + 2], w[j0 + 3, i + 3]
                for r in range(n):
                    v0, v1, v2, v3 = u0[r], u1[r], u2[r], u3[r]
                    o0[r] = (((o0[r] + a0 * v0) + a1 * v1) + a2 * v2) + a3 * v3
                    o1[r] = (((o1[r] + b0 * v0) + b1 * v1) + b2 * v2) + b3 * v3
                    o2[r] = (((o2[r] + c0 * v0) + c1 * v1) + c2 * v2) + c3 * v3
                    o3[r] = (((o3[r] + d0 * v0) + d1 * v1) + d2 * v2) + d3 * v3
                i += 4
        for k in range(i, I):  # inputs left over (or every input of the last outputs, one by one)
            uk = u[k]
            for j in range(j0, j1):
                o, wk = out[j], w[j, k]
                for r in range(n):
                    o[r] += wk * uk[r]
        if relu:
            for j in range(j0, j1):
                o = out[j]
                for r in range(n):
                    v = o[r]
                    o[r] = v if v > _F32(0) else _F32(0)


@njit(cache=True, error_model="numpy")
def lstm_step(g, h, c):  # pragma: no cover - compiled
    """One LSTM update of h, c [Hd, n] from the pre-activation gates g [4 Hd, n] (order i, f, g, o)."""
    Hd, n = h.shape
    for j in range(Hd):
        gi, gf, gg, go, cj, hj = g[j], g[Hd + j], g[2 * Hd + j], g[3 * Hd + j], c[j], h[j]
        for r in range(n):
            cc = sigmoid32(gf[r]) * cj[r] + sigmoid32(gi[r]) * tanh32(gg[r])
            cj[r] = cc
            hj[r] = sigmoid32(go[r]) * tanh32(cc)


@njit(cache=True, error_model="numpy")
def _rollout(x, noise, modes, steps, enc_w, enc_b, w_ih, w_hh, b_g, dec_w, dec_b, d_ih, d_hh, d_b,
             fb_w, fb_b, head_w, head_b, out):  # pragma: no cover - compiled
    R, T, F = x.shape
    Z = noise.shape[2]
    E, H = enc_w.shape[0], w_hh.shape[1]
    D = H + Z
    xt = np.empty((T, F, R), np.float32)
    for r in range(R):
        for t in range(T):
            for f in range(F):
                xt[t, f, r] = x[r, t, f]
    # Encoder over all rows from a zero state. Gates: bias, then the input terms, then the hidden
    # ones, each in index order (what one sum over [input; hidden] would add).
    e = np.empty((E, R), np.float32)
    h = np.zeros((H, R), np.float32)
    c = np.zeros((H, R), np.float32)
    g = np.empty((4 * H, R), np.float32)
    for t in range(T):
        affine(e, enc_w, enc_b, xt[t], False, True)
        affine(g, w_ih, b_g, e, False, False)
        affine(g, w_hh, b_g, h, True, False)
        lstm_step(g, h, c)
    # Decoder rows are (mode, row), mode-major: [h; noise] is both its h and its c.
    n = modes * R
    ed = np.empty((E, n), np.float32)
    hd = np.empty((D, n), np.float32)
    cd = np.empty((D, n), np.float32)
    gd = np.empty((4 * D, n), np.float32)
    e0 = np.empty((E, R), np.float32)
    affine(e0, dec_w, dec_b, xt[T - 1], False, True)  # the last encoder input's delta (features 0, 1)
    for m in range(modes):
        for r in range(R):
            k = m * R + r
            for i in range(E):
                ed[i, k] = e0[i, r]
            for i in range(H):
                hd[i, k] = h[i, r]
                cd[i, k] = c[i, r]
            for i in range(Z):
                hd[H + i, k] = noise[r, m, i]
                cd[H + i, k] = noise[r, m, i]
    o = np.empty((2, n), np.float32)
    for s in range(steps):
        affine(gd, d_ih, d_b, ed, False, False)
        affine(gd, d_hh, d_b, hd, True, False)
        lstm_step(gd, hd, cd)
        affine(o, head_w, head_b, hd, False, False)
        for m in range(modes):
            for r in range(R):
                out[r, m, s, 0] = o[0, m * R + r]
                out[r, m, s, 1] = o[1, m * R + r]
        if s + 1 < steps:
            affine(ed, fb_w, fb_b, hd, False, True)  # the fed-back delta's embedding, head folded in


class KernelWeights(NamedTuple):
    """The network's weights as `_rollout` reads them (float32, C order, [out, in])."""

    enc_w: np.ndarray  # [E, F]
    enc_b: np.ndarray  # [E]
    w_ih: np.ndarray  # [4H, E]
    w_hh: np.ndarray  # [4H, H]
    b_g: np.ndarray  # [4H]
    dec_w: np.ndarray  # [E, 2]
    dec_b: np.ndarray  # [E]
    d_ih: np.ndarray  # [4D, E]
    d_hh: np.ndarray  # [4D, D]
    d_b: np.ndarray  # [4D]
    fb_w: np.ndarray  # [E, D]: dec_embed . head, folded
    fb_b: np.ndarray  # [E]
    head_w: np.ndarray  # [2, D]
    head_b: np.ndarray  # [2]


def source_tensors(model) -> tuple:
    """The parameters of an `LSTMPredictor` that `kernel_weights` reads, in a fixed order."""
    # Straight from the modules' parameter dicts: nn.Module's attribute fallback costs a DESPOT search
    # more than the lookup is worth, and this runs on every call.
    m = model._modules
    enc, dec = m["encoder"]._parameters, m["decoder"]._parameters
    emb, demb, head = m["enc_embed"]._parameters, m["dec_embed"]._parameters, m["head"]._parameters
    return (emb["weight"], emb["bias"], enc["weight_ih_l0"], enc["weight_hh_l0"], enc["bias_ih_l0"], enc["bias_hh_l0"],
            demb["weight"], demb["bias"], dec["weight_ih"], dec["weight_hh"], dec["bias_ih"], dec["bias_hh"],
            head["weight"], head["bias"])


def kernel_weights(model) -> KernelWeights:
    """`KernelWeights` of an `LSTMPredictor`, the head folded into the fed-back embedding as its
    torch `rollout` folds them."""
    import torch

    def f(t: "torch.Tensor") -> np.ndarray:
        return np.ascontiguousarray(t.detach().cpu().numpy().astype(np.float32))

    enc_w, enc_b, e_ih, e_hh, e_bi, e_bh, emb_w, emb_b, d_ih, d_hh, d_bi, d_bh, head_w, head_b = source_tensors(model)
    with torch.no_grad():
        return KernelWeights(f(enc_w), f(enc_b), f(e_ih), f(e_hh), f(e_bi + e_bh), f(emb_w), f(emb_b), f(d_ih), f(d_hh),
                             f(d_bi + d_bh), f(emb_w @ head_w), f(emb_w @ head_b + emb_b), f(head_w), f(head_b))


def rollout(weights: KernelWeights, x: np.ndarray, noise: np.ndarray, steps: int, modes: int | None = None) -> np.ndarray:
    """Predicted deltas [R, M, steps, 2] float32 of encoder inputs x [R, T, F] and noise [R, K, Z]
    for the first M = `modes` (default K) draws."""
    R, T, F = x.shape
    K, Z = noise.shape[1:]
    M = K if modes is None else int(modes)
    if x.shape[0] != noise.shape[0] or not 1 <= M <= K or weights.enc_w.shape[1] != F or T < 1 or F < 2:
        raise ValueError(f"lstm kernel: x {x.shape}, noise {noise.shape}, modes {M}, features {weights.enc_w.shape[1]}")
    if Z + weights.w_hh.shape[1] != weights.d_hh.shape[1]:
        raise ValueError(f"lstm kernel: noise size {Z} does not fit decoder {weights.d_hh.shape[1]}")
    out = np.empty((R, M, int(steps), 2), np.float32)
    if R == 0 or steps < 1:
        return out
    _rollout(np.ascontiguousarray(x, dtype=np.float32), np.ascontiguousarray(noise, dtype=np.float32), M, int(steps),
             *weights, out)
    return out
