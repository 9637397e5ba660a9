"""LayerNorm over rows, with its residual and ReLU, in one numba pass: CPU inference of the
LaneGCN-family blocks (`GroupNorm1`, `Linear`, `LinearRes` in `wm_bench.models.lanegcn_net`, DSP's
drivable-area blocks in `wm_bench.models.dsp_net`).

Why: DSP's drivable-area layer normalises [6892, 32] rows 60 times a call (16 aggregation blocks
of three `Linear`s, the cross-layer blocks' residual MLPs). On narrow rows torch's layer_norm spends
its time per row, not per element: [6892, 32] took 430-520 us, its ReLU about 60 us more, and the
residual add another pass; this kernel does all three in one pass over the row in 220-240 us.

Each row is computed alone, in a fixed order (the mean, then the centred variance, as torch does),
so a row's result does not depend on how many rows share the call. ``fastmath`` lets LLVM vectorise
the two sums along the row, which reorders them: against torch's layer_norm the results differ by a
few float32 ulps (max 2e-6 on outputs of order 1). Training and anything with autograd keep torch's
ops (`fast_rows` says when the kernel applies).

Shapes: R rows, C channels.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

import wm_bench.jitcache  # noqa: F401  (before any @njit: caches keyed on all numba sources)
from numba import njit


@njit(cache=True, fastmath=True, error_model="numpy", boundscheck=False)
def _norm_rows(y, weight, bias, eps, residual, has_residual, relu, out):  # pragma: no cover - compiled
    R, C = y.shape
    inv = np.float32(1.0) / np.float32(C)
    zero = np.float32(0.0)
    for i in range(R):
        s = zero
        for j in range(C):
            s += y[i, j]
        mu = s * inv
        s2 = zero
        for j in range(C):
            d = y[i, j] - mu
            s2 += d * d
        r = np.float32(1.0) / np.sqrt(s2 * inv + eps)
        for j in range(C):
            v = (y[i, j] - mu) * r * weight[j] + bias[j]
            if has_residual:
                v += residual[i, j]
            out[i, j] = (v if v > zero else zero) if relu else v


def fast_rows(y: Tensor, *others: Tensor | None) -> bool:
    """Whether the kernel applies: float32 CPU rows [R, C] without autograd (and the same for the
    other tensors given)."""
    if torch.is_grad_enabled() or y.device.type != "cpu" or y.dtype != torch.float32 or y.dim() != 2:
        return False
    return all(t is None or (t.device.type == "cpu" and t.dtype == torch.float32) for t in others)


def layer_norm_rows(y: Tensor, weight: Tensor, bias: Tensor, eps: float, relu: bool = False,
                    residual: Tensor | None = None) -> Tensor:
    """relu?(LayerNorm over C of y [R, C] * weight + bias (+ residual [R, C])), a new [R, C]: the
    numba pass where `fast_rows` holds, torch's ops otherwise."""
    if not fast_rows(y, weight, bias, residual):
        out = F.layer_norm(y, (y.shape[-1],), weight, bias, eps)
        if residual is not None:
            out = out + residual
        return F.relu(out) if relu else out
    if residual is not None and residual.shape != y.shape:
        raise ValueError(f"residual {tuple(residual.shape)} does not match the rows {tuple(y.shape)}")
    y = y.contiguous()
    out = torch.empty_like(y)
    res = y if residual is None else residual.contiguous()
    _norm_rows(y.numpy(), weight.detach().contiguous().numpy(), bias.detach().contiguous().numpy(),
               np.float32(eps), res.numpy(), residual is not None, bool(relu), out.numpy())
    return out
