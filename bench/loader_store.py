"""Loader figures on a real store (``python bench/loader.py --store DIR``): index time, samples/s and
peak memory of the plain random shuffle and of the two-level shuffle, with 0 and 2 workers.

Each configuration runs in a fresh subprocess, so its peak memory (VmHWM of the main process and of
each worker) is its own. Settings are the bench's: agent-centric training samples, lanes within 50 m,
32 neighbours, 128 lanes, batch 64. num_workers=0 runs pinned to one core with one torch thread;
2 workers get both cores (they extract and collate; the main process only receives batches), each with
the data module's `PREFETCH_BATCHES` batches of prefetch (`wm_bench.data.worker_batches`).

Memory "does not grow with the store's size" is shown by running the two-level loader also on a
sub-store holding every `--fraction`-th shard (hard links to the same files, its own manifest).
"""

from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

BATCH, RADIUS, MAX_NEIGHBORS, MAX_LANES = 64, 50.0, 32, 128


def _proc_mb(pid: int, file: str, key: str) -> float | None:
    """A ``<key>: <n> kB`` line of /proc/<pid>/<file>, in MB (None when the process is gone)."""
    try:
        for line in Path(f"/proc/{pid}/{file}").read_text().splitlines():
            if line.startswith(key):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def _hwm_mb(pid: int) -> float | None:
    """Peak resident memory of a live process (Linux VmHWM), MB."""
    return _proc_mb(pid, "status", "VmHWM:")


def _children(pid: int) -> list[int]:
    """Child processes of `pid` (the DataLoader's workers)."""
    kids = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        try:
            kids += [int(k) for k in (task / "children").read_text().split()]
        except OSError:
            pass
    return sorted(set(kids))


def _pss_mb(pid: int) -> float | None:
    """Proportional set size now (shared pages split between the processes that map them), MB."""
    return _proc_mb(pid, "smaps_rollup", "Pss:")


def run_one(store: str, sampler: str, workers: int, batches: int, seconds: float, group_shards: int,
            prefetch: int | None = None) -> dict:
    """One configuration, in this process: returns its figures. `batches` 0: the whole epoch after
    the warm-up. `prefetch`: batches each worker may have ready ahead (None:
    `wm_bench.data.worker_batches.PREFETCH_BATCHES`, the data module's)."""
    import numpy as np
    import torch
    from torch.utils.data import DataLoader, RandomSampler

    from wm_bench.data.batch import collate_agents
    from wm_bench.data.dataset import AgentDataset, seed_worker
    from wm_bench.data.shuffle import ResumableLoader, TwoLevelBatchSampler
    from wm_bench.data.worker_batches import PREFETCH_BATCHES
    from wm_bench.data.store import ScenarioStore

    torch.set_num_threads(1)
    if workers == 0 and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[-1]})
    prefetch = PREFETCH_BATCHES if prefetch is None else int(prefetch)
    t0 = time.perf_counter()
    shards = group_shards + 1 if sampler == "two_level" else 64
    st = ScenarioStore(store, cache_shards=1 if sampler == "two_level" else 64)
    ds = AgentDataset(st, "train", radius=RADIUS, max_neighbors=MAX_NEIGHBORS, max_lanes=MAX_LANES,
                      cache_shards=shards if sampler == "two_level" else None)
    t_index = time.perf_counter() - t0
    common = {"num_workers": workers, "collate_fn": collate_agents, "persistent_workers": workers > 0,
              "worker_init_fn": seed_worker if workers > 0 else None,
              **({"prefetch_factor": prefetch} if workers > 0 else {})}
    if sampler == "two_level":
        loader = ResumableLoader(ds, batch_sampler=TwoLevelBatchSampler(ds.sample_shard, BATCH, seed=0,
                                                                        group_shards=group_shards,
                                                                        streams=max(1, workers)), **common)
    else:
        loader = DataLoader(ds, batch_size=BATCH, sampler=RandomSampler(ds, generator=torch.Generator().manual_seed(0)),
                            **common)
    it = iter(loader)
    warm = 20 if sampler == "two_level" else 2
    for _ in range(warm):
        next(it)
    pids = _children(os.getpid())
    n, k, t = 0, 0, time.perf_counter()
    rss_track = []
    batches = batches or 2**62
    every = max(1, min(batches, len(loader)) // 8)  # len() of the two-level sampler deals the epoch's shards: once
    while k < batches and time.perf_counter() - t < seconds:
        try:
            n += next(it).batch_size
        except StopIteration:  # a small store's epoch ran out
            break
        k += 1
        if k % every == 0:
            rss_track.append(round(sum(_hwm_mb(p) or 0 for p in [os.getpid(), *pids]), 1))
    dt = time.perf_counter() - t
    peak = {"main_mb": round(_hwm_mb(os.getpid()) or 0, 1),
            "workers_mb": [round(_hwm_mb(p) or 0, 1) for p in pids]}
    peak["total_mb"] = round(peak["main_mb"] + sum(peak["workers_mb"]), 1)
    # Forked workers share the main process's pages until written: the sum of peaks counts those
    # twice; the PSS at the end of the run splits them.
    peak["pss_at_end_total_mb"] = round(sum(_pss_mb(p) or 0 for p in [os.getpid(), *pids]), 1)
    del it
    return {"sampler": sampler, "workers": workers, "group_shards": group_shards if sampler == "two_level" else None,
            "prefetch_batches": prefetch if workers else None,
            "samples_per_s": round(n / dt, 1), "samples_timed": n, "batches_timed": k, "seconds_timed": round(dt, 1),
            "index_s": round(t_index, 2), "index_file": str(ds.index_file) if ds.index_file else None,
            "samples": len(ds), "scenarios": len(ds.scenario_ids), "shards": len(st.shard_names()),
            "peak_memory": peak, "peak_total_mb_during_run": rss_track, "numpy": np.__version__}


def substore(store: Path, out: Path, every: int) -> Path:
    """A store of every `every`-th shard of `store` (hard links; its own manifest)."""
    man = json.loads((store / "manifest.json").read_text())
    keep = sorted(man["shards"])[::every]
    if out.exists():
        shutil.rmtree(out)
    for rel in ["maps"] + [f"shards/{s}" for s in keep]:
        shutil.copytree(store / rel, out / rel, copy_function=os.link)
    man["shards"] = {s: man["shards"][s] for s in keep}
    (out / "manifest.json").write_text(json.dumps(man, indent=1, sort_keys=True) + "\n")
    return out


def _child(store: Path, sampler: str, workers: int, batches: int, seconds: float, group: int) -> dict:
    code = ("import json, sys; sys.path.insert(0, %r); from loader_store import run_one; "
            "print('RESULT ' + json.dumps(run_one(%r, %r, %d, %d, %f, %d)))"
            % (str(Path(__file__).parent), str(store), sampler, workers, batches, seconds, group))
    env = {**os.environ, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1",
           "NUMBA_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    if out.returncode:
        raise RuntimeError(f"{sampler}/{workers} workers failed:\n{out.stderr[-3000:]}")
    line = next(ln for ln in out.stdout.splitlines() if ln.startswith("RESULT "))
    result = json.loads(line[len("RESULT "):])
    print(json.dumps(result), flush=True)
    return result


def main_store(store: Path, out: Path, batches: int, plain_seconds: float, group: int, fraction: int,
               machine: dict, pairs: int = 1) -> dict:
    """Every configuration on `store` (module doc); writes and returns the JSON. The two-level
    loader with 0 and with 2 workers runs in `pairs` alternating pairs (2, 0 / 0, 2 / ...), since this
    machine's speed drifts by a third from minute to minute; `batches` 0 times whole epochs, so that
    both see the same samples but for the 20 warm-up batches (one stream's or two streams' first:
    their orders differ, and so does the cost of a partial run)."""
    store = store.resolve()
    index_dir = store / "index"
    if index_dir.exists():
        shutil.rmtree(index_dir)  # time the first build too
    first = _child(store, "two_level", 0, batches, 1e9, group)
    zero, two = [], []
    for p in range(max(1, pairs)):
        for w in ((2, 0) if p % 2 == 0 else (0, 2)):
            (two if w else zero).append(_child(store, "two_level", w, batches, 1e9, group))
    plain = _child(store, "plain", 0, 10**6, plain_seconds, group)
    small = None
    if fraction > 1:
        sub = substore(store, store.parent / f".{store.name}_every{fraction}", fraction)
        try:
            _child(sub, "two_level", 0, 5, 1e9, group)  # its index
            small = _child(sub, "two_level", 0, batches, 1e9, group)
        finally:
            shutil.rmtree(sub)
    rate0 = [r["samples_per_s"] for r in zero]
    rate2 = [r["samples_per_s"] for r in two]
    result = {
        "store": str(store), "samples": first["samples"], "scenarios": first["scenarios"], "shards": first["shards"],
        "index_build_s": first["index_s"], "index_read_s": zero[0]["index_s"],
        "two_level_0_workers_samples_per_s": rate0, "two_level_2_workers_samples_per_s": rate2,
        "two_level_0_workers_while_index_was_built_samples_per_s": first["samples_per_s"],
        "workers_2_over_0": round(statistics.median(rate2) / statistics.median(rate0), 3),
        "workers_2_over_0_per_pair": [round(b / a, 3) for a, b in zip(rate0, rate2)],
        "plain_shuffle_samples_per_s": plain["samples_per_s"],
        "peak_memory_mb": {"two_level_0_workers": max(r["peak_memory"]["total_mb"] for r in zero),
                           "two_level_2_workers": max(r["peak_memory"]["total_mb"] for r in two),
                           "two_level_2_workers_pss_at_end": max(r["peak_memory"]["pss_at_end_total_mb"] for r in two),
                           "plain_0_workers": plain["peak_memory"]["total_mb"],
                           f"two_level_0_workers_on_1/{fraction}_of_the_shards": small and small["peak_memory"]["total_mb"]},
        "targets": {"samples_per_s_0_workers": 5000, "workers_2_over_0": 1.6, "index_s": 10, "peak_memory_mb": 1024},
        "config": {"batch_size": BATCH, "radius_m": RADIUS, "max_neighbors": MAX_NEIGHBORS, "max_lanes": MAX_LANES,
                   "group_shards": group, "batches_timed": batches or "whole epoch", "pairs": max(1, pairs),
                   "plain_seconds": plain_seconds},
        "runs": [first, *zero, *two, plain] + ([small] if small else []), "machine": machine,
    }
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps({k: v for k, v in result.items() if k not in ("runs", "machine")}, indent=1))
    print(f"wrote {out}")
    return result
