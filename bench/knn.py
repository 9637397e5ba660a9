"""KNN / S-KNN benchmark: `predict` latency for one scene of 21 agents against 200,000 stored samples,
exact brute force (`knn_exact=True`, as the release) vs the default fast index, on one core.

Fixed configuration: two SYNTHETIC data sets (never read prediction metrics from them), frame_dt
0.3 s, 20 + 30 frames, 0.03 m position noise, scenes of 20 (training) or 21 (query) agents that are
within 50 m of each other at the last history frame, so S-KNN has neighbours:
- kinematic: random speed, acceleration, turn rate and heading per agent (neighbours cross in every
  direction, so the social features jump: the hard case for an index);
- lanes: agents on the straight lanes of a crossing (4 along, 2 across), one speed per lane.
Training: 10,000 scenes = 200,000 samples; queries: 100 held-out scenes. The process is pinned to
one CPU with one BLAS / torch / numba thread; the machine's load average is recorded (other jobs
share it: p95 and p50 include their interference, min does least).

Reported per data set and model: fit time (features, rotation, k-means cells, held-out choice of
nprobe), cells, nprobe and its held-out recall, `predict` latency p50 / p95 / min over the query
scenes for both search modes (after a warm-up call; the fast one with the index's default scan
backend, "faiss" when importable, and again with "numba"), and the recall of the exact 6 nearest
neighbours (full feature space) by the fast index over all 2,100 query agents. The models take
their class defaults (shortlist 8, target recall 0.9, no standardisation); `--shortlist` and
`--target-recall` set the first two (the shipped configs use 64 and 0.95).

Index comparison (issue: faiss-cpu), on the same stored features and the same 2,100 query agents,
one thread (faiss.omp_set_num_threads(1) besides the pinning above):
- ours: `knn_index.IVFIndex(backend="numba")` (nprobe swept, the fitted nprobe marked); its query
  includes the float64 re-rank of the shortlist (exact distances, ties by index: what `predict`
  needs);
- faiss IndexIVFFlat, nlist = the same number of cells, trained with faiss's defaults (k-means on
  all D dims), nprobe swept: raw (k = 6, faiss's float32 distances) and "+rerank" (the shortlist
  re-ranked as ours, so the same output contract);
- faiss_ivf_our_cells: `IVFIndex(backend="faiss")`, ours' rotation, cells and probe order with
  faiss IndexIVFFlat scanning those cells (search_preassigned), then the same re-rank: the same
  neighbours as ours, faiss's scan;
- faiss IndexHNSWFlat (M = 32, efConstruction 40, efSearch swept), raw and "+rerank".
Each setting searches one scene's 21 agents per call (the batch `predict` makes); its latency is
the median per call over every scene and `--index-repeats` passes (all settings timed in each
pass, the order reversed every other pass, so drift of the shared machine hits them alike);
recall@6 is against the exact 6-NN (`exact_knn`); build is the index's own time from the stored
features (ours: rotation, cells and the held-out choice of nprobe; faiss: train + add).
`matched` gives, at the fitted nprobe's recall, the fastest setting of each faiss variant that
reaches it (speedup = ours' ms / its ms). faiss is optional: without it only ours is measured and
the JSON says so.

Usage: ``python bench/knn.py [--samples 200000] [--calls 200] [--data kinematic lanes] [--models knn sknn]
[--index-repeats 5] [--shortlist 8] [--target-recall 0.9] [--out bench/results/knn.json]``
(``--index-repeats 0`` skips the index comparison; one data set and model per run keeps a run
under ~2 minutes on a shared 2-core machine)
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from _machine import machine  # noqa: E402  (bench/ is on sys.path when run as a script)
from wm_bench.models.knn import KNearestNeighbors, SocialKNN  # noqa: E402
from wm_bench.models.knn_index import IVFIndex, _rerank, choose_nprobe, exact_knn, principal_axes, recall  # noqa: E402
from wm_bench.models.protocol import Observation  # noqa: E402

try:
    import faiss  # noqa: E402
except ImportError as _err:  # optional: the comparison then measures ours only
    faiss, FAISS_MISSING = None, f"faiss is not importable ({_err}); pip install faiss-cpu to compare"
else:
    FAISS_MISSING = None

DT, T_OBS, T_FUT = 0.3, 20, 30


def kinematic_scenes(rng: np.random.Generator, S: int, N: int) -> np.ndarray:
    """[S, N, 50, 2] tracks with random speed, acceleration, turn rate and heading, placed within
    +-15 m of each other at the last history frame (every direction: hard for the social features)."""
    T = T_OBS + T_FUT
    t = np.arange(T) * DT
    M = S * N
    v = np.clip(rng.uniform(0, 14, (M, 1)) + rng.normal(0, 0.7, (M, 1)) * t, 0, None)
    h = rng.uniform(-np.pi, np.pi, (M, 1)) + rng.normal(0, 0.12, (M, 1)) * t
    xy = np.stack([np.cumsum(v * DT * np.cos(h), 1), np.cumsum(v * DT * np.sin(h), 1)], -1)
    xy = (xy + rng.normal(0, 0.03, xy.shape)).reshape(S, N, T, 2)
    return xy - xy[:, :, T_OBS - 1 : T_OBS] + rng.uniform(-15, 15, (S, N, 1, 2)) + rng.uniform(-2e3, 2e3, (S, 1, 1, 2))


def lane_scenes(rng: np.random.Generator, S: int, N: int) -> np.ndarray:
    """[S, N, 50, 2] tracks on the lanes of a crossing: 4 lanes along the scene's axis (2 each way,
    3.5 m apart, one speed per lane), 2 across; straight, with small lateral drift and noise."""
    T = T_OBS + T_FUT
    offset = np.array([-5.25, -1.75, 1.75, 5.25, -1.75, 1.75])
    turn = np.array([np.pi, np.pi, 0.0, 0.0, np.pi / 2, -np.pi / 2])
    lane = rng.choice(6, (S, N), p=[0.2, 0.2, 0.2, 0.2, 0.1, 0.1])
    h = rng.uniform(-np.pi, np.pi, (S, 1)) + turn[lane]
    v0 = np.take_along_axis(rng.uniform(2, 12, (S, 6)), lane, 1) + rng.normal(0, 1.0, (S, N))
    t = np.arange(T) * DT
    speed = np.clip(v0[..., None] + rng.normal(0, 0.4, (S, N, 1)) * t, 0, None)
    along = np.cumsum(speed * DT, -1)
    along += rng.uniform(-40, 40, (S, N, 1)) - along[..., T_OBS - 1 : T_OBS]
    lat = offset[lane][..., None] + rng.normal(0, 0.15, (S, N, 1)) + np.cumsum(rng.normal(0, 0.02, (S, N, T)), -1)
    c, s = np.cos(h)[..., None], np.sin(h)[..., None]
    xy = np.stack([c * along - s * lat, s * along + c * lat], -1)
    return xy + rng.normal(0, 0.03, xy.shape) + rng.uniform(-2e3, 2e3, (S, 1, 1, 2))


DATA = {"kinematic": kinematic_scenes, "lanes": lane_scenes}


def fit(model: KNearestNeighbors, xy: np.ndarray, chunk: int = 500) -> float:
    """Fit on every track of the scenes (S-KNN neighbours: the scene's other tracks); seconds."""
    S, N = xy.shape[:2]
    others = np.array([[m for m in range(N) if m != n] for n in range(N)])
    t0 = time.perf_counter()
    for a in range(0, S, chunk):
        part = xy[a : a + chunk]
        s = part.shape[0]
        hist = part[:, :, :T_OBS].reshape(s * N, T_OBS, 2)
        nb = part[:, others, :T_OBS].reshape(s * N, N - 1, T_OBS, 2) if model.social else None
        model.fit_arrays(hist, np.ones((s * N, T_OBS), bool), part[:, :, T_OBS:].reshape(s * N, T_FUT, 2), nb,
                         None if nb is None else np.ones(nb.shape[:3], bool))
    model.fit_end()
    return time.perf_counter() - t0


def observation(xy: np.ndarray) -> Observation:
    S, N = xy.shape[:2]
    return Observation(xy=np.ascontiguousarray(xy), valid=np.ones((S, N, T_OBS), bool),
                       heading=np.full((S, N, T_OBS), np.nan), velocity=np.full((S, N, T_OBS, 2), np.nan),
                       object_type=np.zeros((S, N), np.int8), agent_mask=np.ones((S, N), bool),
                       ego_row=np.zeros(S, np.int64), frame_dt=DT, fut_len=T_FUT, graph=None,
                       rng=np.random.default_rng(0))


def latency(model: KNearestNeighbors, queries: list[Observation], calls: int) -> dict[str, float]:
    model.predict(queries[0])  # warm-up: numba, kd-tree build
    times = []
    for i in range(calls):
        t0 = time.perf_counter()
        model.predict(queries[i % len(queries)])
        times.append(time.perf_counter() - t0)
    ms = np.array(times) * 1e3
    return {"p50_ms": round(float(np.percentile(ms, 50)), 4), "p95_ms": round(float(np.percentile(ms, 95)), 4),
            "min_ms": round(float(ms.min()), 4), "calls": calls}


def query_features(model: KNearestNeighbors, q: np.ndarray) -> np.ndarray:
    """Search-space features [S * N, D] of every agent of the query scenes q [S, N, 20, 2]."""
    S, N = q.shape[:2]
    xy, valid = q.reshape(S * N, T_OBS, 2), np.ones((S * N, T_OBS), bool)
    nb = nbv = None
    if model.social:
        others = np.array([[m for m in range(N) if m != n] for n in range(N)])
        nb = q[:, others].reshape(S * N, N - 1, T_OBS, 2)
        nbv = np.ones(nb.shape[:3], bool)
    return model.inputs(xy, valid, nb, nbv)[0]


def full_space_recall(model: KNearestNeighbors, q: np.ndarray) -> float:
    """Recall of the exact 6-NN by the fast index over every agent of the query scenes q [S, N, 20, 2]."""
    x = query_features(model, q)
    exact, _ = model.search(x, exact=True)
    fast, _ = model.search(x, exact=False)
    return recall(fast, exact)


OUR_PROBES = (1, 2, 3, 4, 6, 8)
IVF_PROBES = (1, 2, 3, 4, 6, 8, 12)
HNSW_M, HNSW_EF_CONSTRUCTION = 32, 40
HNSW_EF = (6, 8, 12, 16, 24, 32)
FAISS_KINDS = ("ivf", "our_cells", "hnsw")
FAISS_VARIANTS = ("faiss_ivf_flat", "faiss_ivf_flat+rerank", "faiss_ivf_our_cells", "faiss_hnsw_flat",
                  "faiss_hnsw_flat+rerank")


def _full_shortlist(search, b: np.ndarray, value: int, cap: int) -> np.ndarray:
    """search(b, value) -> idx [Q, m]; rows that come back with -1 (probed cells or beam smaller than
    m) are searched again with value doubled, as `IVFIndex.query` does."""
    idx = search(b, value)
    short = np.flatnonzero((idx < 0).any(1))
    while short.size and value < cap:
        value = min(2 * value, cap)
        idx[short] = search(b[short], value)
        short = short[(idx[short] < 0).any(1)]
    return idx


def compare_indexes(model: KNearestNeighbors, q: np.ndarray, repeats: int, k: int = 6,
                    kinds: tuple = FAISS_KINDS) -> dict:
    """Ours vs faiss IVFFlat / HNSWFlat on the model's stored features and the agents of q (module doc)."""
    base = np.ascontiguousarray(model.train_inputs.numpy(), dtype=np.float32)
    M, D = base.shape
    N = q.shape[1]
    x = np.ascontiguousarray(query_features(model, q), dtype=np.float32)
    truth, _ = exact_knn(base, x, k)
    batches = [x[a : a + N] for a in range(0, x.shape[0], N)]  # one scene's agents per call
    cells = int(model.ivf_centroids.shape[0])
    m = max(k, model.shortlist)

    # ours, built again from the stored features exactly as fit_end does (the build time)
    t0 = time.perf_counter()
    pmean, axes = principal_axes(base, seed=model.seed)
    centroids, assigned = IVFIndex.coarse(base, pmean, axes, cells, model.coarse_dims, model.seed)
    ours = IVFIndex(base, pmean, axes, centroids, assigned, 1, m, backend="numba")
    fitted, _ = choose_nprobe(ours, model.num_modes, model.target_recall, seed=model.seed)
    builds = {"ours": time.perf_counter() - t0}
    ours.nprobe = fitted
    settings: list[tuple[str, str, int, object]] = []  # (index, parameter, value, search(batch) -> idx)
    for p in sorted(set(OUR_PROBES) | {fitted}):
        settings.append(("ours", "nprobe", p, lambda b, p=p: ours.query(b, k, nprobe=p)[0]))
    out: dict = {"stored": M, "dims": D, "queries": int(x.shape[0]), "per_call": N, "k": k, "cells": cells,
                 "shortlist": m, "ours_fitted_nprobe": int(fitted),
                 "faiss": None if faiss is None else faiss.__version__}
    if faiss is None:
        out["faiss_missing"] = FAISS_MISSING
    else:
        faiss.omp_set_num_threads(1)
        if "ivf" in kinds:
            t0 = time.perf_counter()
            ivf = faiss.IndexIVFFlat(faiss.IndexFlatL2(D), D, cells)
            ivf.train(base)
            ivf.add(base)
            builds["faiss_ivf_flat"] = builds["faiss_ivf_flat+rerank"] = time.perf_counter() - t0
        if "hnsw" in kinds:
            t0 = time.perf_counter()
            hnsw = faiss.IndexHNSWFlat(D, HNSW_M)
            hnsw.hnsw.efConstruction = HNSW_EF_CONSTRUCTION
            hnsw.add(base)
            builds["faiss_hnsw_flat"] = builds["faiss_hnsw_flat+rerank"] = time.perf_counter() - t0
        # the same index with the faiss scan backend: ours' rotation, cells and probe order, faiss
        # IndexIVFFlat scanning the cells (search_preassigned), the same re-rank
        t0 = time.perf_counter()
        own = IVFIndex(base, pmean, axes, centroids, assigned, fitted, m, backend="faiss")
        builds["faiss_ivf_our_cells"] = builds["ours"] + time.perf_counter() - t0

        def ivf_search(b: np.ndarray, p: int, kk: int = k) -> np.ndarray:
            ivf.nprobe = p
            return ivf.search(b, kk)[1]

        def hnsw_search(b: np.ndarray, ef: int, kk: int = k) -> np.ndarray:
            hnsw.hnsw.efSearch = ef
            return hnsw.search(b, kk)[1]

        def rerank(search, b: np.ndarray, value: int, cap: int) -> np.ndarray:
            return _rerank(base, b, _full_shortlist(search, b, value, cap), k)[0]

        big = 1 << 16
        if "ivf" in kinds:
            settings += [("faiss_ivf_flat", "nprobe", p, lambda b, p=p: ivf_search(b, p)) for p in IVF_PROBES]
            settings += [("faiss_ivf_flat+rerank", "nprobe", p,
                          lambda b, p=p: rerank(lambda bb, v: ivf_search(bb, v, m), b, p, cells)) for p in IVF_PROBES]
        if "our_cells" in kinds:
            settings += [("faiss_ivf_our_cells", "nprobe", p, lambda b, p=p: own.query(b, k, nprobe=p)[0])
                         for p in sorted(set(OUR_PROBES) | {fitted})]
        if "hnsw" in kinds:
            settings += [("faiss_hnsw_flat", "efSearch", e, lambda b, e=e: hnsw_search(b, e)) for e in HNSW_EF]
            settings += [("faiss_hnsw_flat+rerank", "efSearch", e,
                          lambda b, e=e: rerank(lambda bb, v: hnsw_search(bb, v, m), b, e, big)) for e in HNSW_EF]
        out["faiss_ivf"] = {"nlist": cells, "train": "all stored rows, faiss defaults (k-means on all D dims)"}
        out["faiss_hnsw"] = {"M": HNSW_M, "efConstruction": HNSW_EF_CONSTRUCTION}
        out["variants"] = {
            "faiss_ivf_flat": "raw faiss search, k = 6, faiss's float32 distances",
            "faiss_ivf_flat+rerank": f"faiss search of the shortlist ({m}), exact float64 re-rank as ours (same "
                                     "output contract: exact distances, ties by index)",
            "faiss_ivf_our_cells": "knn_index.IVFIndex(backend='faiss'): ours' rotation, cells and probe; faiss "
                                   f"IndexIVFFlat scans the cells (search_preassigned), shortlist {m}, float64 "
                                   "re-rank: the same neighbours as ours",
            "faiss_hnsw_flat": "raw faiss search, k = 6", "faiss_hnsw_flat+rerank": f"shortlist {m}, float64 re-rank"}
        out["variants"] = {key: v for key, v in out["variants"].items()
                           if any(key == name for name, *_ in settings)}
    found = {}
    for s in settings:  # results (and the warm-up: numba, caches)
        found[s[:3]] = np.concatenate([s[3](b) for b in batches])
    times: dict = {s[:3]: [[] for _ in range(repeats)] for s in settings}  # [pass][call]
    for rep in range(repeats):
        for s in settings if rep % 2 == 0 else settings[::-1]:
            search, t = s[3], times[s[:3]][rep]
            for b in batches:
                t0 = time.perf_counter()
                search(b)
                t.append(time.perf_counter() - t0)
    rows = []
    for name, param, value, _ in settings:
        ms = np.array(times[name, param, value]) * 1e3
        rows.append({"index": name, param: value, "recall_at_6": round(recall(found[name, param, value], truth), 4),
                     "ms_per_call_p50": round(float(np.median(ms)), 4),
                     "ms_per_call_best_pass_p50": round(float(np.median(ms, axis=1).min()), 4),
                     "ms_per_call_min": round(float(ms.min()), 4),
                     "us_per_query_p50": round(float(np.median(ms)) * 1e3 / N, 2),
                     "build_s": round(builds[name], 2), "fitted": name == "ours" and value == fitted})
        if name == "faiss_ivf_our_cells":
            rows[-1]["same_neighbours_as_ours"] = round(float((found[name, param, value]
                                                               == found["ours", param, value]).mean()), 4)
    out["settings"] = rows
    mine = next(r for r in rows if r["fitted"])
    matched = {"ours": mine}
    for name in FAISS_VARIANTS:
        ok = [r for r in rows if r["index"] == name and r["recall_at_6"] >= mine["recall_at_6"]]
        if not any(r["index"] == name for r in rows):
            continue
        best = min(ok, key=lambda r: r["ms_per_call_p50"]) if ok else None
        matched[name] = best
        if best is not None:
            matched[name + "_speedup_over_ours"] = round(mine["ms_per_call_p50"] / best["ms_per_call_p50"], 2)
            matched[name + "_speedup_best_pass"] = round(mine["ms_per_call_best_pass_p50"]
                                                         / best["ms_per_call_best_pass_p50"], 2)
    out["matched"] = matched
    return out


def print_comparison(label: str, c: dict) -> None:
    print(f"  index comparison {label}: {c['stored']} x {c['dims']}, {c['queries']} queries in calls of "
          f"{c['per_call']}, {c['cells']} cells" + (f"; {c['faiss_missing']}" if c.get("faiss_missing") else ""))
    for r in c["settings"]:
        param = "nprobe" if "nprobe" in r else "efSearch"
        print(f"    {r['index']:22s} {param} {r[param]:4d}: recall {r['recall_at_6']:.4f}  "
              f"{r['ms_per_call_p50']:.4f} ms/call (best pass {r['ms_per_call_best_pass_p50']:.4f}, min "
              f"{r['ms_per_call_min']:.4f})  build {r['build_s']:.2f} s"
              + ("  <- fitted" if r["fitted"] else "")
              + (f"  same as ours {r['same_neighbours_as_ours']:.4f}" if "same_neighbours_as_ours" in r else ""))
    m = c["matched"]
    for name in FAISS_VARIANTS:
        if name in m:
            b = m[name]
            print(f"    at ours' recall {m['ours']['recall_at_6']:.4f}: {name} "
                  + ("never reaches it" if b is None else
                     f"{b['ms_per_call_p50']:.4f} ms/call (recall {b['recall_at_6']:.4f}), "
                     f"ours {m['ours']['ms_per_call_p50']:.4f}: {name} x{m[name + '_speedup_over_ours']} faster "
                     f"(best pass x{m[name + '_speedup_best_pass']})"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--samples", type=int, default=200_000)
    ap.add_argument("--calls", type=int, default=200)
    ap.add_argument("--exact-calls", type=int, default=40)
    ap.add_argument("--data", nargs="+", default=list(DATA), choices=list(DATA))
    ap.add_argument("--models", nargs="+", default=["knn", "sknn"], choices=["knn", "sknn"])
    ap.add_argument("--index-repeats", type=int, default=5)
    ap.add_argument("--faiss-indexes", nargs="+", default=list(FAISS_KINDS), choices=list(FAISS_KINDS),
                    help="faiss variants to compare (hnsw builds slowest)")
    ap.add_argument("--shortlist", type=int, default=8, help="the models' shortlist (the class default)")
    ap.add_argument("--target-recall", type=float, default=0.9, help="the models' held-out recall target")
    ap.add_argument("--out", default="bench/results/knn.json")
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    torch.set_num_threads(1)
    if faiss is not None:
        faiss.omp_set_num_threads(1)
    elif args.index_repeats > 0:
        print(FAISS_MISSING)
    out: dict = {"config": {"stored_samples": args.samples // 20 * 20, "agents_per_call": 21, "frame_dt": DT,
                            "query_scenes": 100, "cpu_cores": 1, "machine": platform.platform(),
                            "processor": platform.processor(), "numpy": np.__version__,
                            "load_average_at_start": os.getloadavg() if hasattr(os, "getloadavg") else None,
                            "machine_info": machine(numpy=np.__version__, torch=torch.__version__,
                                                    faiss=faiss.__version__ if faiss is not None else "missing")},
                 "data": {}}
    for data in args.data:
        gen = DATA[data]
        train = gen(np.random.default_rng(0), args.samples // 20, 20)
        q = gen(np.random.default_rng(1), 100, 21)[:, :, :T_OBS]
        queries = [observation(q[s : s + 1]) for s in range(q.shape[0])]
        out["data"][data] = {"doc": (gen.__doc__ or "").split("\n")[0]}
        for name, cls in (("knn", KNearestNeighbors), ("sknn", SocialKNN)):
            if name not in args.models:
                continue
            model = cls(DT, shortlist=args.shortlist, target_recall=args.target_recall)
            fit_s = fit(model, train)
            rec = full_space_recall(model, q)
            backend = model._state()[4].backend
            fast = latency(model, queries, args.calls)
            fast_numba = None
            if backend != "numba":  # the same model with the numba scan (the same neighbours)
                model.index_backend = "numba"
                fast_numba = latency(model, queries, args.calls)
                model.index_backend = "auto"
            model.knn_exact = True
            exact = latency(model, queries, args.exact_calls)
            model.knn_exact = False
            r = {"input_dims": model.input_dim, "shortlist": model.shortlist, "target_recall": model.target_recall,
                 "fit_s": round(fit_s, 3), "cells": int(model.ivf_centroids.shape[0]),
                 "nprobe": int(model.ivf_nprobe), "heldout_recall_at_fit": round(float(model.index_recall), 4),
                 "recall_of_exact_6nn": round(rec, 4), "index_backend": backend, "fast": fast, "exact": exact,
                 "speedup_p50": round(exact["p50_ms"] / fast["p50_ms"], 1)}
            if fast_numba is not None:
                r["fast_numba"] = fast_numba
            out["data"][data][name] = r
            print(f"{data} {name}: D={r['input_dims']} fit {fit_s:.2f} s, {r['cells']} cells, nprobe {r['nprobe']}, "
                  f"recall {rec:.3f}; fast p50 {fast['p50_ms']:.3f} p95 {fast['p95_ms']:.3f} ms; "
                  f"exact p50 {exact['p50_ms']:.1f} p95 {exact['p95_ms']:.1f} ms; backend {backend}"
                  + ("" if fast_numba is None else
                     f" (numba scan: p50 {fast_numba['p50_ms']:.3f} p95 {fast_numba['p95_ms']:.3f} ms)"))
            if args.index_repeats > 0:
                r["indexes"] = compare_indexes(model, q, args.index_repeats, kinds=tuple(args.faiss_indexes))
                print_comparison(f"{data} {name}", r["indexes"])
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(out, indent=2) + "\n")
    tmp.replace(path)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
