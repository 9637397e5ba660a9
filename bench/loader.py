"""Loader benchmark: agent-centric samples per second from a Parquet store into collated batches.

Fixed configuration: 200 SYNTHETIC scenarios (`wm_bench.data.synthetic`) round-robin on the
built-in maps, training samples (every non-ego agent with a complete future), lane vectors within
50 m, batch 64, num_workers=0, one core (process pinned to one CPU, one torch/BLAS thread).

Two loaders run in the same process over the same store:
- ours: `AgentDataset(ScenarioStore)` + `ScenarioGroupedSampler` + `collate_agents`, over a few
  epochs; the first epoch is warm-up (map pieces, shard decoding) and is not timed.
  Also reported: the same dataset under a plain random shuffle (the LRU cache then misses).
- naive: the tracks Parquet read once with pandas, then per sample boolean-mask filtering by
  scenario and track, neighbours by a per-track filter, and lane vectors by the same geometry
  (`lane_pieces_of`, `segment_sq_distance`) in a Python loop over lanes and pieces; timed on a
  subset of samples (it is slow). Missing-field fills are not reproduced: synthetic data has none.
Both must give equal batches on a spot check before anything is timed.

Usage: ``python bench/loader.py [--scenarios 200] [--epochs 3] [--out bench/results/loader.json]``

With ``--store DIR`` it measures a real store instead (`loader_store.py`): index build and read
time, the plain and the two-level shuffle with 0 and 2 workers (``--pairs`` alternating pairs;
``--batches 0`` times whole epochs), and peak memory, also on a sub-store of every
``--fraction``-th shard (``--out`` defaults to bench/results/loader_store.json).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402

import json  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import torch  # noqa: E402
from torch.utils.data import DataLoader, RandomSampler  # noqa: E402

from wm_bench.data.batch import AgentItem, collate_agents  # noqa: E402
from wm_bench.data.dataset import AgentDataset, ScenarioGroupedSampler  # noqa: E402
from wm_bench.data.lane_vectors import LANE_POINTS, LANE_SPACING, lane_pieces_of, segment_sq_distance  # noqa: E402
from wm_bench.data.maps.builtin import builtin_maps  # noqa: E402
from wm_bench.data.samples import HISTORY_FEATURES, LANE_FEATURES  # noqa: E402
from wm_bench.data.store import ScenarioStore, StoreWriter  # noqa: E402
from wm_bench.data.synthetic import synthetic_scenarios  # noqa: E402
from wm_bench.data.types import Category  # noqa: E402
from _machine import machine  # noqa: E402  (bench/ is on sys.path when run as a script)

RADIUS, MAX_NEIGHBORS, MAX_LANES, BATCH = 50.0, 32, 128, 64


def build_store(root: Path, n: int, seed: int = 0) -> None:
    maps = builtin_maps()
    w = StoreWriter(root)
    for i, (name, graph) in enumerate(maps.items()):
        w.write_map(graph)
        k = len(range(i, n, len(maps)))
        w.write_shard(name, synthetic_scenarios(graph, k, seed + i, split="train"))


class NaiveLoader:
    """The per-item pandas loader that trajdata-style code amounts to (see the module doc)."""

    def __init__(self, store: ScenarioStore) -> None:
        shards = store.shard_names()
        files = store.manifest["shards"]
        self.tracks = pd.concat([pd.read_parquet(store.root / files[s]["files"]["tracks"]["path"]) for s in shards],
                                ignore_index=True)
        self.scen = pd.concat([pd.read_parquet(store.root / files[s]["files"]["scenarios"]["path"]) for s in shards],
                              ignore_index=True).set_index("scenario_id")
        self.lanes = {m: [lane_pieces_of(store.map(m).lane_points(i), LANE_SPACING, LANE_POINTS)
                          for i in range(store.map(m).num_lanes)] for m in store.map_ids()}
        self.info = {m: (store.map(m).kind, store.map(m).is_intersection) for m in store.map_ids()}
        self.index: list[tuple[str, str]] = []
        for sid in store.scenario_ids("train"):
            obs, T = int(self.scen.at[sid, "obs_len"]), int(self.scen.at[sid, "num_frames"])
            sdf = self.tracks[self.tracks.scenario_id == sid]
            for tid, tdf in sdf.groupby("track_index", sort=True):
                v = dict(zip(tdf.frame, tdf.valid))
                if tdf.category.iloc[0] != Category.EGO and all(v.get(t, False) for t in range(obs - 1, T)):
                    self.index.append((sid, str(tdf.track_id.iloc[0])))

    def _dense(self, tdf: pd.DataFrame, frames: range) -> pd.DataFrame:
        return tdf.set_index("frame").reindex(list(frames))

    def _features(self, d: pd.DataFrame, o: np.ndarray) -> np.ndarray:
        valid = d.valid.fillna(False).to_numpy(bool)
        c, s = np.cos(o[2]), np.sin(o[2])
        x, y = d.x.to_numpy() - o[0], d.y.to_numpy() - o[1]
        vx, vy = d.vx.to_numpy(), d.vy.to_numpy()
        h = d.heading.to_numpy() - o[2]
        f = np.stack([c * x + s * y, c * y - s * x, c * vx + s * vy, c * vy - s * vx, np.sin(h), np.cos(h),
                      np.ones_like(h)], axis=-1)
        f[~valid] = 0.0
        return f

    def __getitem__(self, i: int) -> AgentItem:
        sid, tid = self.index[i]
        meta = self.scen.loc[sid]
        obs, T, map_id = int(meta.obs_len), int(meta.num_frames), meta.map_id
        sdf = self.tracks[self.tracks.scenario_id == sid]
        a = sdf[sdf.track_id == tid]
        ha = self._dense(a, range(0, obs))
        o = np.array([ha.x.iloc[-1], ha.y.iloc[-1], ha.heading.iloc[-1]])
        hist = self._features(ha, o)
        fa = self._dense(a, range(obs, T))
        c, s = np.cos(o[2]), np.sin(o[2])
        fx, fy = fa.x.to_numpy() - o[0], fa.y.to_numpy() - o[1]
        future = np.stack([c * fx + s * fy, c * fy - s * fx], -1)
        # neighbours: everyone else present at t0, nearest first (ties by track order), within radius
        at0 = sdf[(sdf.frame == obs - 1) & sdf.valid & (sdf.track_id != tid)].sort_values("track_index")
        d = np.hypot(at0.x.to_numpy() - o[0], at0.y.to_numpy() - o[1])
        order = np.argsort(d, kind="stable")
        order = order[d[order] <= RADIUS][:MAX_NEIGHBORS]
        nb, nbm, nbt = [], [], []
        for r in order:
            nd = self._dense(sdf[sdf.track_id == at0.track_id.iloc[r]], range(0, obs))
            nb.append(self._features(nd, o))
            nbm.append(nd.valid.fillna(False).to_numpy(bool))
            nbt.append(int(at0.object_type.iloc[r]))
        # lanes: every piece of every lane, one at a time
        kind, inter = self.info[map_id]
        found, g = [], 0
        for lane, (st, de, ma) in enumerate(self.lanes[map_id]):
            for m in range(st.shape[0]):
                d2 = segment_sq_distance(o[:2], st[m], de[m])
                vm = (d2 <= RADIUS * RADIUS) & ma[m]
                if vm.any():
                    found.append((np.where(vm, d2, np.inf).min(), g, lane, st[m], de[m], vm))
                g += 1
        found.sort(key=lambda t: (t[0], t[1]))
        lanes = np.zeros((min(len(found), MAX_LANES), LANE_POINTS, len(LANE_FEATURES)))
        lmask = np.zeros(lanes.shape[:2], bool)
        for k, (_, _, lane, st, de, vm) in enumerate(found[:MAX_LANES]):
            x, y = st[:, 0] - o[0], st[:, 1] - o[1]
            f = np.stack([c * x + s * y, c * y - s * x, c * de[:, 0] + s * de[:, 1], c * de[:, 1] - s * de[:, 0],
                          np.full(LANE_POINTS, float(kind[lane])), np.full(LANE_POINTS, float(inter[lane])),
                          np.ones(LANE_POINTS)], -1)
            f[~vm] = 0.0
            lanes[k], lmask[k] = f, vm
        F = len(HISTORY_FEATURES)
        W = np.array([[c, -s, o[0]], [s, c, o[1]], [0.0, 0.0, 1.0]])
        return AgentItem(
            history=hist.astype(np.float32), history_mask=ha.valid.fillna(False).to_numpy(bool),
            future=future.astype(np.float32), future_mask=fa.valid.fillna(False).to_numpy(bool),
            neighbors=np.array(nb, np.float32).reshape(-1, obs, F), neighbors_mask=np.array(nbm, bool).reshape(-1, obs),
            neighbor_type=np.array(nbt, np.int8), lanes=lanes.astype(np.float32), lanes_mask=lmask,
            agent_type=int(a.object_type.iloc[0]), world_from_agent=W, scenario_index=-1,
            agent_row=int(a.track_index.iloc[0]), scenario_id=sid, track_id=tid, dt=float(meta.frame_dt))


def spot_check(ours: AgentDataset, naive: NaiveLoader, idx: list[int]) -> dict:
    a = collate_agents([ours[i] for i in idx])
    b = collate_agents([naive[i] for i in idx])
    assert a.scenario_ids == b.scenario_ids and a.track_ids == b.track_ids, "sample order differs"
    worst = 0.0
    for name in ("history", "history_mask", "future", "future_mask", "neighbors", "neighbors_mask", "neighbor_type",
                 "lanes", "lanes_mask", "agent_type", "world_from_agent", "agent_row", "dt"):
        x, y = getattr(a, name), getattr(b, name)
        assert x.shape == y.shape, f"{name}: shapes {tuple(x.shape)} vs {tuple(y.shape)}"
        if x.dtype == torch.bool or not x.is_floating_point():
            assert torch.equal(x, y), f"{name} differs"
        else:
            err = float((x.double() - y.double()).abs().max()) if x.numel() else 0.0
            assert err <= 1e-4, f"{name}: max difference {err}"
            worst = max(worst, err)
    return {"samples": len(idx), "max_abs_difference": worst, "equal": True}


def rate(loader, epochs: int) -> tuple[float, int]:
    for _ in loader:  # warm-up epoch
        pass
    n, t0 = 0, time.perf_counter()
    for e in range(epochs):
        if hasattr(loader.sampler, "set_epoch"):
            loader.sampler.set_epoch(e + 1)
        for b in loader:
            n += b.batch_size
    return n / (time.perf_counter() - t0), n



def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenarios", type=int, default=200)
    p.add_argument("--epochs", type=int, default=3)
    p.add_argument("--naive-samples", type=int, default=256)
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--store", type=Path, default=None, help="measure this store instead (loader_store.py)")
    p.add_argument("--batches", type=int, default=2000, help="--store: batches timed per two-level run (0: an epoch)")
    p.add_argument("--pairs", type=int, default=1, help="--store: alternating pairs of 0 and 2 workers")
    p.add_argument("--plain-seconds", type=float, default=60.0, help="--store: seconds of the plain shuffle")
    p.add_argument("--group-shards", type=int, default=4)
    p.add_argument("--fraction", type=int, default=8, help="--store: sub-store of every k-th shard (1: none)")
    args = p.parse_args()
    if args.store is not None:
        from loader_store import main_store

        main_store(args.store, args.out or Path(__file__).parent / "results" / "loader_store.json", args.batches,
                   args.plain_seconds, args.group_shards, args.fraction,
                   machine(numpy=np.__version__, torch=torch.__version__), pairs=args.pairs)
        return
    args.out = args.out or Path(__file__).parent / "results" / "loader.json"
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp) / "store"
        t = time.perf_counter()
        build_store(root, args.scenarios)
        t_build = time.perf_counter() - t
        store = ScenarioStore(root)
        t = time.perf_counter()
        ds = AgentDataset(store, "train", radius=RADIUS, max_neighbors=MAX_NEIGHBORS, max_lanes=MAX_LANES)
        t_index = time.perf_counter() - t
        naive = NaiveLoader(store)
        assert len(naive.index) == len(ds), f"naive index {len(naive.index)} vs ours {len(ds)}"
        check = spot_check(ds, naive, list(range(0, len(ds), max(1, len(ds) // BATCH)))[:BATCH])
        grouped = DataLoader(ds, batch_size=BATCH, sampler=ScenarioGroupedSampler(ds.sample_scenario, seed=0),
                             num_workers=0, collate_fn=collate_agents)
        ours, n_ours = rate(grouped, args.epochs)
        shuffled = DataLoader(ds, batch_size=BATCH, sampler=RandomSampler(ds, generator=torch.Generator().manual_seed(0)),
                              num_workers=0, collate_fn=collate_agents)
        ours_random, _ = rate(shuffled, 1)
        rng = np.random.default_rng(0)
        idx = rng.permutation(len(naive.index))[: args.naive_samples]
        t = time.perf_counter()
        for k in range(0, idx.size, BATCH):
            collate_agents([naive[int(i)] for i in idx[k : k + BATCH]])
        naive_rate = idx.size / (time.perf_counter() - t)
    result = {
        "ours_samples_per_s": round(ours, 1), "ours_random_shuffle_samples_per_s": round(ours_random, 1),
        "naive_samples_per_s": round(naive_rate, 1), "ratio": round(ours / naive_rate, 1),
        "target_samples_per_s": 5000, "meets_target": ours >= 5000,
        "config": {"scenarios": args.scenarios, "samples": len(ds), "maps": sorted(builtin_maps()),
                   "mode": "train", "radius_m": RADIUS, "max_neighbors": MAX_NEIGHBORS, "max_lanes": MAX_LANES,
                   "lane_spacing_m": LANE_SPACING, "lane_points": LANE_POINTS, "batch_size": BATCH,
                   "num_workers": 0, "torch_threads": torch.get_num_threads(), "timed_epochs": args.epochs,
                   "ours_samples_timed": n_ours, "naive_samples_timed": int(idx.size),
                   "sampler": "ScenarioGroupedSampler(window=16), cache 32 scenarios"},
        "setup_s": {"build_store": round(t_build, 2), "index": round(t_index, 3)},
        "spot_check": check, "machine": machine(numpy=np.__version__, pandas=pd.__version__, torch=torch.__version__),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
