"""Dense layers at CPU inference through oneDNN's float32 GEMM where it is the faster one.

Why: torch sends a float32 ``F.linear`` / ``@`` on the CPU to MKL, and MKL runs its AVX2 code on
AMD processors. On an AMD EPYC of the Zen 5 family (AVX-512; 2026-12-24), one thread, MKL
reached 67-87 GFLOP/s and oneDNN's AVX-512 kernel (``torch.ops.mkldnn._linear_pointwise``, the
op inductor emits for CPU linears) 160: LaneGCN's stacked LaneConv product [800, 128] x
[128, 1920] took 6.0 ms against 2.4, and [800, 128] x [128, 128] 0.33 against 0.17 ms
(`bench/cpu_linear.py`; docs/models.md "Products on oneDNN" has that run's figures). oneDNN costs
about 20 us a call to set up, so small products stay on MKL: below `MIN_WORK` multiply-adds
(rows x out x in) MKL was as fast or faster (64 x 128 x 128: 29 against 30 us; 128 x 128 x 128:
52 against 42). Both are float32 with float32 accumulation; the sums are grouped differently, so
results differ in the last bits (0 to 2e-4 on sums of 1,920 products of order-1 terms).

On an AVX2 host oneDNN loses: on an AMD EPYC of the Zen 3 family (AVX2, no AVX-512; 2026-12-25),
MKL took 5.1 ms for the stacked product and oneDNN 5.1, MKL 0.32 ms for the 128-wide layer and
oneDNN 0.35, and whole calls were slower routed (LaneGCN p50 93.1 against 85.0 ms, HiVT-64 40.2
against 36.1, DSP 235 against 196; docs/models.md). So the routing is on by default only where
torch's CPU capability is AVX-512 (`default_on`), the kernel that made oneDNN the faster one.
An Intel AVX-512 host, where MKL runs its own AVX-512 code, was not measured.

Two traps, both measured: a weight that is a strided view (a column block of a wider matrix) sends
oneDNN down a reorder path that took 393 ms for a 128 x 128 block, so `linear` passes contiguous
weights; and oneDNN builds its kernel for each new row count (0.5-0.8 ms the first time in one
run, about 6 ms in another), which a closed loop, whose scenes differ call to call, would pay in
every call. So the rows are padded with zeros up to one of eight sizes per octave (`row_bucket`,
at most 1/8 more rows): over 300 products of 600-1,000 random rows [R, 128] x [128, 1920] took 3.5 ms on average padded, 4.2 unpadded, 8.4 on MKL.

Only where nothing needs a gradient and no autocast is on (the op has no autograd formula and
would bypass autocast's casts): training keeps torch's ``F.linear``. ``WM_BENCH_ONEDNN_LINEAR``
in the environment overrides the default (`ENABLED`): ``0`` off, ``1`` on, ``auto`` (or unset) by
the CPU, to compare or to try another host; torch's own ``torch.backends.mkldnn.flags(enabled=False)``
does not (it governs torch's own uses).

Shapes: R rows, K inputs, N outputs.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from wm_bench.errors import ValidationError

# Multiply-adds of one product from which oneDNN was the faster (module doc; 2**21).
MIN_WORK = 1 << 21


def _find_op():
    try:
        return torch.ops.mkldnn._linear_pointwise if torch.backends.mkldnn.is_available() else None
    except (AttributeError, RuntimeError):  # a build without oneDNN, or without the op
        return None


def default_on(capability: str) -> bool:
    """Whether the routing pays on a CPU of torch's `capability`
    (``torch.backends.cpu.get_cpu_capability()``): only with AVX-512 (module doc)."""
    return capability.upper().startswith("AVX512")


def enabled_by(environ: Mapping[str, str], capability: str) -> bool:
    """Whether `linear` uses oneDNN: ``WM_BENCH_ONEDNN_LINEAR`` 0 / 1, or ``auto`` or unset for
    `default_on` of the CPU's `capability`."""
    value = environ.get("WM_BENCH_ONEDNN_LINEAR", "auto").strip().lower()
    if value not in ("0", "1", "auto"):
        raise ValidationError(f"WM_BENCH_ONEDNN_LINEAR={value!r}", file="environment",
                              expected="0 (torch's F.linear), 1 (oneDNN) or auto (oneDNN with AVX-512)")
    return default_on(capability) if value == "auto" else value == "1"


_OP = _find_op()
ENABLED = _OP is not None and enabled_by(os.environ, torch.backends.cpu.get_cpu_capability())


def onednn_applies(x: Tensor, weight: Tensor) -> bool:
    """Whether `linear` takes oneDNN for x [..., K] and weight [N, K]: enabled, float32 CPU tensors,
    a 2-D weight, no autograd, no autocast, and at least `MIN_WORK` multiply-adds."""
    if not ENABLED or torch.is_grad_enabled() or x.device.type != "cpu" or weight.dim() != 2:
        return False
    if x.dtype != torch.float32 or weight.dtype != torch.float32 or torch.is_autocast_enabled("cpu"):
        return False
    return x.numel() * weight.shape[0] >= MIN_WORK


def row_bucket(rows: int) -> int:
    """The row count oneDNN computes `rows` rows as: `rows` up to 16, else rounded up to a multiple of
    an eighth of its octave (17..31 by 2, 32..63 by 4, ..., 512..1023 by 64)."""
    if rows <= 16:
        return rows
    step = 1 << (rows.bit_length() - 4)
    return -(-rows // step) * step


def linear(x: Tensor, weight: Tensor, bias: Tensor | None = None) -> Tensor:
    """``F.linear(x, weight, bias)``: x [..., K], weight [N, K] (any strides), bias [N] -> [..., N];
    through oneDNN where `onednn_applies`."""
    if not onednn_applies(x, weight):
        return F.linear(x, weight, bias)
    K = x.shape[-1]
    if weight.shape[1] != K:  # the op's own message names no shapes
        raise ValueError(f"linear: input {tuple(x.shape)} has {K} features, weight {tuple(weight.shape)} "
                         f"takes {weight.shape[-1]}")
    lead = x.shape[:-1]
    x2 = x.reshape(-1, K)
    R, Rb = x2.shape[0], row_bucket(x2.shape[0])
    if Rb != R:
        x2 = F.pad(x2, (0, 0, 0, Rb - R))  # zero rows at the end
    out = _OP(x2, weight.contiguous(), None if bias is None else bias.contiguous(), "none", [], "")
    return out[:R].view(*lead, weight.shape[0])


class Dense(nn.Linear):
    """``nn.Linear`` whose CPU inference goes through `linear` (same parameters and state-dict keys,
    so checkpoints of either load into the other)."""

    def forward(self, x: Tensor) -> Tensor:
        return linear(x, self.weight, self.bias)
