"""Keep freed heap memory in the process, so that a predictor's next call does not fault it back in.

A predictor call allocates and frees the same few large tensors every time (LaneGCN: eight
[800, 1920] LaneConv products of 6 MB per call). glibc hands such blocks back to the kernel when
they are freed: blocks over its mmap threshold are unmapped, and the heap's top is trimmed once
more than the trim threshold is free. The next call then takes a minor page fault for every 4 KiB
page it touches again. On the development VM that costs about 3 us a fault: LaneGCN took 6,858
faults a call (about 20 ms of its ~100 ms), HOME 157,000 or more (docs/models.md, "Page faults,
and the heap"; bench/predictors.py --heap default|retain).

`retain_freed_memory` raises the three thresholds with `mallopt`, so freed blocks stay in the
heap and are reused. Setting any of them turns off glibc's own sliding mmap threshold, so all
three are set together (the trim threshold alone made LaneGCN 1.6x slower: every block over the
fixed 128 KiB default was mapped and unmapped on each use). The price is that a process keeps its
peak heap (up to `trim_threshold` of free memory at the top) instead of returning it; the
processes that call this (closed-loop workers, evaluate.py, the latency profiler, bench/predictors.py)
are long-lived and run one model each. Training does not: its forked loader workers would inherit it.

Only glibc has `mallopt`; elsewhere this does nothing and says so. A user who set the
``MALLOC_*_`` environment variables keeps them, and ``WM_BENCH_HEAP=glibc`` keeps glibc's defaults
(to measure what this saves).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

# mallopt parameter numbers (glibc malloc.h)
M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_THRESHOLD = -1, -2, -3
ENV_VARS = ("MALLOC_TRIM_THRESHOLD_", "MALLOC_TOP_PAD_", "MALLOC_MMAP_THRESHOLD_")
MIB = 1 << 20

_applied: dict[str, int] | None = None


def _libc() -> ctypes.CDLL | None:
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.gnu_get_libc_version  # glibc only (musl has no mallopt thresholds)
        return libc
    except (OSError, AttributeError):
        return None


def retain_freed_memory(mmap_threshold: int = 32 * MIB, trim_threshold: int = 1024 * MIB,
                        top_pad: int = 64 * MIB) -> dict[str, int] | None:
    """Set glibc's mmap threshold (bytes; blocks above it are still mapped per use: none of a
    21-agent predictor call is that large), trim threshold and top pad for this process. Returns
    the settings applied (the same dict on later calls), or None where the C library is not glibc,
    the user's environment already sets one of them or asks for glibc's defaults (module doc)."""
    global _applied
    if _applied is not None:
        return _applied
    if any(v in os.environ for v in ENV_VARS) or os.environ.get("WM_BENCH_HEAP") == "glibc":
        return None
    libc = _libc()
    if libc is None:
        return None
    settings = {"mmap_threshold": mmap_threshold, "trim_threshold": trim_threshold, "top_pad": top_pad}
    for param, value in ((M_MMAP_THRESHOLD, mmap_threshold), (M_TRIM_THRESHOLD, trim_threshold),
                         (M_TOP_PAD, top_pad)):
        if libc.mallopt(ctypes.c_int(param), ctypes.c_int(value)) != 1:
            raise ValueError(f"mallopt({param}, {value}) was refused by the C library: expected positive "
                             "thresholds it accepts (older glibc caps mmap_threshold at 32 MiB)")
    _applied = settings
    return settings
