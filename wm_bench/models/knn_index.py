"""Nearest-neighbour search for KNN / S-KNN: exact brute force, and a fast inverted-file index.

M = stored samples, D = feature dims, Q = queries, C = cells, m = shortlist length.

Exact (`exact_knn`, the release's brute force): squared distances by the BLAS expansion
|q|^2 - 2 q.x + |x|^2 in float32, the best max(4k, 32) kept, then recomputed in float64 from the
differences and sorted, so round-off in the expansion cannot reorder near ties.

Fast (`IVFIndex`, a coarse quantiser + exact re-rank): the features are rotated onto their
principal axes (a rotation: distances are unchanged) and split into C k-means cells over the
first 24 rotated coordinates. A query visits its `nprobe` nearest cells, nearest first, and
computes float32 distances to their members, abandoning a member as soon as its partial distance
exceeds the current m-th best (the high-variance axes come first, so most stop after a few
coordinates); the m = 8 best are re-ranked by exact float64 distance in the original space.
The result is the exact k-NN among the probed cells (float32 rounding could only matter for a
member within ~1e-6 of the 8th). Why not a kd-tree on a PCA projection (tried
first): trajectory deltas carry per-point noise and the S-KNN social features jump, so the data
are not low-dimensional; a kd-tree needs >= 12-16 dims there to find the true neighbours, where it
is slower than brute force, while the cells prune by the dominant axes and still compare every
candidate in all D dims. `choose_nprobe` picks nprobe on held-out stored samples (leave-one-out
queries) for a target recall, deterministically. Ties everywhere break by stored index, so the
order is reproducible and nearest-first.

Scan backends (`IVFIndex(backend=...)`, a query-time choice: the cells, nprobe and checkpoint are
the same): "numba" is the early-abandoning kernel above; "faiss" hands the scan of the probed
cells to a faiss `IndexIVFFlat` holding the same rotated members in the same cells
(`search_preassigned` with this index's probe order), then the same float64 re-rank. Both return
the exact k-NN among the probed cells, so their neighbours agree up to the float32 rounding noted
above (bench/knn.py, docs/benchmarks.md: the faiss scan was x1.02-1.34 as fast in most runs at
D = 40 and 100, a tie where many cells are probed at D = 100). "auto" (the default) is faiss when
`import faiss` works (pip install faiss-cpu), numba otherwise. faiss runs its OpenMP threads as
configured (OMP_NUM_THREADS / faiss.omp_set_num_threads; each query's result is the same for any
thread count); the index does not change them.
"""

from __future__ import annotations

import numpy as np
import wm_bench.jitcache  # noqa: F401  (before any @njit: caches keyed on all numba sources)
from numba import njit

PROBES = (1, 2, 3, 4, 6, 8, 12, 16, 24, 32, 48, 64, 96, 128, 192, 256, 384, 512, 768, 1024, 1536, 2048)
BACKENDS = ("auto", "faiss", "numba")
_FAISS: list = []  # [module or None], filled by the first `faiss_module` call


def faiss_module():
    """The faiss module, or None when it is not importable (imported once, on first use)."""
    if not _FAISS:
        try:
            import faiss
        except ImportError:
            faiss = None
        _FAISS.append(faiss)
    return _FAISS[0]


def resolve_backend(backend: str) -> str:
    """"faiss" or "numba" for a `BACKENDS` name ("auto": faiss when importable)."""
    if backend not in BACKENDS:
        raise ValueError(f"index backend {backend!r} is not one of {', '.join(BACKENDS)}")
    if backend == "auto":
        return "faiss" if faiss_module() is not None else "numba"
    if backend == "faiss" and faiss_module() is None:
        raise ImportError("index backend 'faiss' needs faiss (pip install faiss-cpu); 'auto' falls back to numba")
    return backend



@njit(cache=True)
def _project32(x: np.ndarray, mean: np.ndarray, w: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover
    """out [Q, E] = (x - mean) @ w in float32 (x [Q, D], mean [D], w [D, E]), every row summed over d in
    the same order. A BLAS product's bits for a row depend on where the row falls in its blocking, i.e.
    on the batch; here they do not."""
    Q, D = x.shape
    E = w.shape[1]
    row = np.empty(D, np.float32)
    for q in range(Q):
        for d in range(D):
            row[d] = x[q, d] - mean[d]
        for e in range(E):
            out[q, e] = np.float32(0.0)
        for d in range(D):
            xd = row[d]
            for e in range(E):
                out[q, e] += xd * w[d, e]


@njit(cache=True)
def _rerank_kernel(base: np.ndarray, queries: np.ndarray, cand: np.ndarray, k: int, idx: np.ndarray,
                   dist: np.ndarray) -> None:
    Q, c = cand.shape
    D = base.shape[1]
    for q in range(Q):
        row = np.sort(cand[q])  # by stored index, so that the strict comparison keeps the lower on ties
        n = 0
        for j in range(c):
            m = row[j]
            d2 = 0.0
            for f in range(D):
                e = np.float64(base[m, f]) - np.float64(queries[q, f])
                d2 += e * e
            if n < k:
                n += 1
            elif d2 >= dist[q, k - 1]:
                continue
            p = n - 1
            while p > 0 and dist[q, p - 1] > d2:
                dist[q, p] = dist[q, p - 1]
                idx[q, p] = idx[q, p - 1]
                p -= 1
            dist[q, p] = d2
            idx[q, p] = m
        for p in range(k):
            dist[q, p] = np.sqrt(dist[q, p])


def _rerank(base: np.ndarray, queries: np.ndarray, cand: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The k of candidate indices cand [Q, c] (c >= k) nearest each query in exact float64 distance.

    Returns idx [Q, k] int64 and distances [Q, k] float64, ties by index.
    """
    idx = np.empty((cand.shape[0], k), np.int64)
    dist = np.empty((cand.shape[0], k))
    _rerank_kernel(base, np.ascontiguousarray(queries, dtype=np.float32), np.ascontiguousarray(cand, dtype=np.int64),
                   k, idx, dist)
    return idx, dist


def exact_knn(base: np.ndarray, queries: np.ndarray, k: int, base_sq: np.ndarray | None = None,
              chunk: int = 64) -> tuple[np.ndarray, np.ndarray]:
    """Brute-force k nearest of queries [Q, D] among base [M, D] (both float32): idx, distances [Q, k]."""
    M = base.shape[0]
    k = min(k, M)
    c = min(M, max(4 * k, 32))
    if base_sq is None:
        base_sq = np.einsum("md,md->m", base, base)
    idx, dist = [], []
    for a in range(0, queries.shape[0], chunk):
        q = np.ascontiguousarray(queries[a : a + chunk], dtype=np.float32)
        d2 = base_sq[None, :] - 2.0 * (q @ base.T)  # |q|^2 is the same for every row: left out
        cand = np.argpartition(d2, c - 1, axis=1)[:, :c] if c < M else np.broadcast_to(np.arange(M), d2.shape)
        i, d = _rerank(base, q, cand, k)
        idx.append(i)
        dist.append(d)
    if not idx:
        return np.zeros((0, k), np.int64), np.zeros((0, k))
    return np.concatenate(idx), np.concatenate(dist)


def principal_axes(base: np.ndarray, max_rows: int = 100_000, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Mean [D] and principal axes [D, D] (columns, by decreasing variance) of base [M, D]."""
    rows = base
    if base.shape[0] > max_rows:
        rows = base[np.sort(np.random.default_rng(seed).choice(base.shape[0], max_rows, replace=False))]
    x = rows.astype(np.float64)
    mean = x.mean(0)
    x -= mean
    val, vec = np.linalg.eigh(x.T @ x)
    vec = vec[:, ::-1]
    # eigh's sign is arbitrary: make each axis's largest component positive, for reproducible files
    vec *= np.where(vec[np.abs(vec).argmax(0), np.arange(vec.shape[1])] < 0, -1.0, 1.0)
    return mean, np.ascontiguousarray(vec)


def kmeans(x: np.ndarray, n: int, iters: int = 8, seed: int = 0) -> np.ndarray:
    """Lloyd's k-means of x [P, d] float64 from n distinct seeded rows: centroids [n, d]
    (an emptied cell keeps its previous centroid)."""
    c = x[np.sort(np.random.default_rng(seed).choice(x.shape[0], n, replace=False))].copy()
    for _ in range(iters):
        a = assign_cells(x, c)
        count = np.bincount(a, minlength=n)
        sums = np.stack([np.bincount(a, weights=x[:, f], minlength=n) for f in range(x.shape[1])], axis=1)
        c = np.where(count[:, None] > 0, sums / np.maximum(count, 1)[:, None], c)
    return c


def assign_cells(x: np.ndarray, centroids: np.ndarray, chunk: int = 1024) -> np.ndarray:
    """[P] int64 nearest centroid of each row of x [P, d] (ties: the lower cell). The distances are
    float32 (three times faster, and only the cell choice depends on them)."""
    c = centroids.astype(np.float32)
    csq = np.einsum("cd,cd->c", c, c)
    out = np.empty(x.shape[0], np.int64)
    for a in range(0, x.shape[0], chunk):
        xa = x[a : a + chunk].astype(np.float32)
        out[a : a + chunk] = np.argmin(csq[None, :] - 2.0 * (xa @ c.T), axis=1)
    return out


@njit(cache=True)
def _scan_kernel(zh, zt, starts, perm, zq, cells, m, idx, dist):  # pragma: no cover - compiled
    """The m nearest of each query among the members of its cells, in rotated float32 coordinates
    (the shortlist; `IVFIndex.query` re-ranks it in float64).

    zh [M, H] holds the first H (a multiple of 4) coordinates of the members, zt [M, D - H] the rest:
    the head is summed without a branch (one cache line per member for H = 16), the tail four
    coordinates at a time until the partial distance exceeds the current m-th best (the axes come
    by decreasing variance, so most members stop there). Ties keep the lower stored index."""
    Q, H, DT = zq.shape[0], zh.shape[1], zt.shape[1]
    DT4 = DT - DT % 4
    for q in range(Q):
        for p in range(m):
            dist[q, p] = np.inf
            idx[q, p] = -1
        a = zq[q]
        for c in cells[q]:
            for j in range(starts[c], starts[c + 1]):
                lim = dist[q, m - 1]
                r = zh[j]
                d2 = np.float32(0.0)
                for f in range(0, H, 4):
                    d2 += ((r[f] - a[f]) ** 2 + (r[f + 1] - a[f + 1]) ** 2) + \
                          ((r[f + 2] - a[f + 2]) ** 2 + (r[f + 3] - a[f + 3]) ** 2)
                t = zt[j]
                f = 0
                while f < DT4 and d2 <= lim:
                    d2 += ((t[f] - a[H + f]) ** 2 + (t[f + 1] - a[H + f + 1]) ** 2) + \
                          ((t[f + 2] - a[H + f + 2]) ** 2 + (t[f + 3] - a[H + f + 3]) ** 2)
                    f += 4
                while f < DT and d2 <= lim:
                    d2 += (t[f] - a[H + f]) ** 2
                    f += 1
                g = perm[j]
                if d2 > lim or (d2 == lim and idx[q, m - 1] >= 0 and g > idx[q, m - 1]):
                    continue
                p = m - 1
                while p > 0 and (dist[q, p - 1] > d2 or (dist[q, p - 1] == d2 and idx[q, p - 1] > g)):
                    dist[q, p] = dist[q, p - 1]
                    idx[q, p] = idx[q, p - 1]
                    p -= 1
                dist[q, p] = d2
                idx[q, p] = g


class IVFIndex:
    """Coarse quantiser + exact search in the probed cells + exact re-rank (see the module doc).

    Args:
        base: [M, D] float32 stored features; mean [D], axes [D, D]: `principal_axes` of base.
        centroids: [C, c] cell centres in the first c rotated coordinates; cells: [M] cell of each row.
        nprobe: cells searched per query (the nearest centres first).
        backend: the scan of the probed cells, one of `BACKENDS` (module doc): the same neighbours.
    """

    def __init__(self, base: np.ndarray, mean: np.ndarray, axes: np.ndarray, centroids: np.ndarray,
                 cells: np.ndarray, nprobe: int, shortlist: int = 8, backend: str = "auto") -> None:
        self.base, self.mean, self.axes, self.centroids = base, mean, axes, centroids
        self.nprobe = max(1, min(int(nprobe), centroids.shape[0]))
        self.shortlist = int(shortlist)
        self.backend = resolve_backend(backend)
        self.cells = np.ascontiguousarray(cells, dtype=np.int64)
        perm = np.argsort(self.cells, kind="stable")
        self.perm = perm.astype(np.int64)
        self.starts = np.searchsorted(self.cells[perm], np.arange(centroids.shape[0] + 1)).astype(np.int64)
        self._mean32, self._axes32 = mean.astype(np.float32), axes.astype(np.float32)
        self._c32 = np.ascontiguousarray(centroids.T, dtype=np.float32)  # [c, C]
        self._zero32 = np.zeros(self._c32.shape[0], np.float32)
        self._csq = np.einsum("cd,cd->c", centroids, centroids).astype(np.float32)
        self._build_scan()

    def _build_scan(self) -> None:
        """The scan's copy of the rotated members: numba's head/tail arrays in cell order, or a faiss
        IndexIVFFlat with the same cells (not picklable: rebuilt by __setstate__)."""
        self.zh = self.zt = self._ivf = None
        z = self.rotate32(self.base)
        if self.backend == "faiss":
            faiss = faiss_module()
            M, D = z.shape
            ivf = faiss.IndexIVFFlat(faiss.IndexFlatL2(D), D, self.centroids.shape[0])
            ivf.is_trained = True  # its quantiser is never asked: the cells come from `probe`
            z, ids = np.ascontiguousarray(z), np.arange(M, dtype=np.int64)
            ivf.add_core(M, faiss.swig_ptr(z), faiss.swig_ptr(ids), faiss.swig_ptr(self.cells))  # copies
            self._ivf = ivf
            return
        z = z[self.perm]
        head = min(16, z.shape[1] - z.shape[1] % 4)
        self.zh, self.zt = np.ascontiguousarray(z[:, :head]), np.ascontiguousarray(z[:, head:])

    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_ivf"] = None  # a SWIG object: rebuilt from base and cells
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        if self.backend == "faiss":
            self._build_scan()

    @staticmethod
    def coarse(base: np.ndarray, mean: np.ndarray, axes: np.ndarray, cells: int, dims: int = 24,
               seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """k-means cells of base in its first `dims` rotated coordinates: centroids [C, c], cells [M]."""
        z = (base.astype(np.float64) - mean) @ axes[:, : min(dims, base.shape[1])]
        cells = max(1, min(int(cells), base.shape[0]))
        rows = np.random.default_rng(seed).choice(base.shape[0], min(base.shape[0], 24 * cells), replace=False)
        centroids = kmeans(z[np.sort(rows)], cells, seed=seed)
        return centroids, assign_cells(z, centroids)

    def rotate(self, x: np.ndarray) -> np.ndarray:
        """[Q, D] -> [Q, D] float64 coordinates on the principal axes (distances unchanged)."""
        return (x.astype(np.float64) - self.mean) @ self.axes

    def rotate32(self, x: np.ndarray) -> np.ndarray:
        """`rotate` in float32: what the scan compares (a shortlist, re-ranked in float64). Row by row
        in one fixed order (`_project32`), so that a query's coordinates, hence its neighbours among
        exactly tied stored samples, do not depend on the queries beside it."""
        out = np.empty((x.shape[0], self._axes32.shape[1]), np.float32)
        _project32(np.ascontiguousarray(x, dtype=np.float32), self._mean32, self._axes32, out)
        return out

    def probe(self, zq: np.ndarray, nprobe: int) -> np.ndarray:
        """[Q, nprobe] the cells nearest each rotated query, nearest first (float32 distances)."""
        C, c = self.centroids.shape
        dot = np.empty((zq.shape[0], C), np.float32)
        _project32(np.ascontiguousarray(zq[:, :c], dtype=np.float32), self._zero32, self._c32, dot)
        d = self._csq[None, :] - 2.0 * dot
        if nprobe >= C:
            return np.ascontiguousarray(np.argsort(d, axis=1, kind="stable"))
        sel = np.argpartition(d, nprobe - 1, axis=1)[:, :nprobe]
        return np.ascontiguousarray(np.take_along_axis(sel, np.argsort(np.take_along_axis(d, sel, 1), 1), 1))

    def _scan(self, zq: np.ndarray, cells: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
        """The m nearest of rotated float32 queries zq [Q, D] among the members of cells [Q, p]:
        idx [Q, m] (-1 padded), squared float32 distances [Q, m]; by the index's backend."""
        cells = np.ascontiguousarray(cells, dtype=np.int64)
        if self._ivf is not None:
            self._ivf.nprobe = cells.shape[1]
            dist, idx = self._ivf.search_preassigned(zq, m, cells, None)
            return idx, dist
        idx = np.empty((zq.shape[0], m), np.int64)
        dist = np.empty((zq.shape[0], m), np.float32)
        _scan_kernel(self.zh, self.zt, self.starts, self.perm, zq, cells, m, idx, dist)
        return idx, dist

    def query_cells(self, queries: np.ndarray, cells: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
        """The m nearest among the members of cells [Q, p]: idx [Q, m] (-1 padded), squared float32
        distances [Q, m] in rotated coordinates."""
        return self._scan(np.ascontiguousarray(self.rotate32(queries)), cells, m)

    def query(self, queries: np.ndarray, k: int, nprobe: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """k nearest (exact float64 distances, ties by index) among the `nprobe` nearest cells; a query
        whose cells hold fewer than the shortlist gets more cells."""
        M, C = self.base.shape[0], self.centroids.shape[0]
        k = min(k, M)
        m = min(max(k, self.shortlist), M)
        p = self.nprobe if nprobe is None else max(1, min(int(nprobe), C))
        zq = np.ascontiguousarray(self.rotate32(queries))
        idx, _ = self._scan(zq, self.probe(zq, p), m)
        short = np.flatnonzero((idx < 0).any(1))
        while short.size:
            p = min(2 * p, C)
            i, _ = self._scan(zq[short], self.probe(zq[short], p), m)
            idx[short] = i
            short = short[(i < 0).any(1)]
        return _rerank(self.base, queries, idx, k)


def recall(found: np.ndarray, truth: np.ndarray) -> float:
    """Mean fraction of each row of truth [Q, k] present in the same row of found [Q, k]."""
    if truth.size == 0:
        return 1.0
    hit = (found[:, :, None] == truth[:, None, :]).any(1)
    return float(hit.mean())


def choose_nprobe(index: IVFIndex, k: int, target_recall: float = 0.9, queries: int = 256,
                  seed: int = 0) -> tuple[int, dict[int, float]]:
    """The smallest nprobe of `PROBES` whose held-out k-NN recall reaches target_recall.

    Queries are `queries` stored samples, each searched among the others (its own entry removed).
    Returns nprobe and the recall of every value tried.
    """
    base = index.base
    M = base.shape[0]
    q_idx = np.sort(np.random.default_rng(seed).choice(M, min(queries, M), replace=False))
    q = base[q_idx]
    kk = min(k + 1, M)
    truth = _drop_self(*exact_knn(base, q, kk), q_idx, kk - 1)
    C = index.centroids.shape[0]
    recalls: dict[int, float] = {}
    for nprobe in PROBES:
        nprobe = min(nprobe, C)
        got = _drop_self(*index.query(q, kk, nprobe=nprobe), q_idx, kk - 1)
        recalls[nprobe] = recall(got, truth)
        if recalls[nprobe] >= target_recall or nprobe >= C:
            return nprobe, recalls
    return C, recalls


def _drop_self(idx: np.ndarray, dist: np.ndarray, self_idx: np.ndarray, k: int) -> np.ndarray:
    """idx [Q, k+1] without each query's own index (or the last one when it is absent): [Q, k]."""
    is_self = idx == self_idx[:, None]
    drop = np.where(is_self.any(1), is_self.argmax(1), idx.shape[1] - 1)
    keep = np.ones(idx.shape, bool)
    keep[np.arange(idx.shape[0]), drop] = False
    return idx[keep].reshape(idx.shape[0], k)
