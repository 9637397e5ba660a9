"""wm_bench.heap: freed blocks stay in the process (no page faults when a call's tensors come back)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from wm_bench import heap

# Eight 6 MiB blocks alive at once, then freed: the shape of a LaneGCN call's LaneConv products.
_CYCLE = textwrap.dedent("""
    import json, resource, sys
    import numpy as np
    try:
        from numpy._core.multiarray import _set_madvise_hugepage
    except ImportError:  # numpy 1.x
        from numpy.core.multiarray import _set_madvise_hugepage
    _set_madvise_hugepage(False)  # 4 KiB pages: the fault count must not depend on THP
    from wm_bench.heap import retain_freed_memory
    applied = retain_freed_memory() if sys.argv[1] == "retain" else None
    def cycle():
        blocks = [np.ones(6 << 20, dtype=np.uint8) for _ in range(8)]
        del blocks
    cycle(); cycle()
    r0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(10):
        cycle()
    print(json.dumps({"applied": applied,
                      "faults": (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - r0) / 10}))
""")


def _faults(mode: str, env: dict[str, str] | None = None) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in (*heap.ENV_VARS, "WM_BENCH_HEAP")} | (env or {})
    out = subprocess.run([sys.executable, "-c", _CYCLE, mode], capture_output=True, text=True, check=True, env=env)
    return json.loads(out.stdout)


@pytest.mark.skipif(heap._libc() is None, reason="mallopt thresholds are glibc's")
def test_retained_heap_takes_no_faults_where_the_default_trims_it():
    default, retained = _faults("default"), _faults("retain")
    assert default["applied"] is None and default["faults"] > 1000  # 48 MiB trimmed and faulted back each cycle
    assert retained["applied"] == {"mmap_threshold": 32 * heap.MIB, "trim_threshold": 1024 * heap.MIB,
                                   "top_pad": 64 * heap.MIB}
    assert retained["faults"] < 50


@pytest.mark.skipif(heap._libc() is None, reason="mallopt thresholds are glibc's")
def test_a_users_malloc_environment_is_left_alone():
    assert _faults("retain", {"MALLOC_TRIM_THRESHOLD_": "131072"})["applied"] is None
    default = _faults("retain", {"WM_BENCH_HEAP": "glibc"})
    assert default["applied"] is None and default["faults"] > 1000

