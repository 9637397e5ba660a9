"""Predictor latency on CPU: one `predict` call for one scene of 21 agents (20 + the ego), p50 / p95.

    python bench/predictors.py [--models cv ca knn knn_exact sknn lstm slstm_features slstm hivt64 hivt128
                                         lanegcn]
                               [--repeats 200] [--stored 200000] [--threads 1] [--set model.KEY=VALUE ...]

Each model is built from its conf/model yaml at the demo time base (0.3 s, 20 + 30 frames): CV/CA
as they are, KNN/S-KNN fitted on `--stored` synthetic samples through fit_batch / fit_end (the
search cost depends on the index size, not on what it holds), the LSTMs with their initial weights
(same cost as trained ones). knn_exact is the KNN of the same fit with the brute-force search.
Scene-level models (HiVT, LaneGCN) time the whole call, map encoding included: the lane vectors of the map
are cached per map object (warm after the warm-up calls), the scene's query and its agent-lane
edges (LaneGCN: the lane-node crop and its dilated edges) are built in every call; the table reports
the scene's lane vectors and agent-lane edges, or lane nodes and node edges.
HOME rasterises every agent of the scene in each call (the table reports the rasters), DSP builds
the scene's drivable-area grid (the table reports its cells).
One torch thread, as a closed-loop worker runs, with the closed-loop worker's heap settings
(`wm_bench.heap.retain_freed_memory`; `--heap default` keeps glibc's, to measure what they save; the
table reports minor page faults per call). Prints a table beside the targets and the paper's
figures, and writes bench/results/predictors.json.

``--train-steps N`` also times N training steps of each learned model (loss, backward, Adam step;
after 2 warm-up steps) on training samples of synthetic scenes on the built-in four-way map
(`--train-scenes` scenes per batch, the sample extraction excluded) and reports samples/s, a
sample being one trained agent (a target with a future), and scenes/s.
"""

from __future__ import annotations

import argparse
import json
import platform
import resource
import sys
import time
from wm_bench.conf import CONF_DIR
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

# target p50 on CPU (ms) and the paper's per-call figure (s), by model
TARGET_MS = {"cv": 0.1, "ca": 0.1, "knn": 2.0, "sknn": 2.0, "lstm": 5.0, "slstm_features": 5.0, "slstm": 15.0,
             "hivt64": 40.0, "lanegcn": 60.0, "dsp": 150.0, "home": 300.0,
             "home_small": 300.0, "dsp_2m": 150.0, "lanegcn_50m": 60.0}
PAPER_S = {"cv": 0.001, "ca": 0.001, "knn": 0.224, "sknn": 0.248, "lstm": 0.010, "slstm_features": 0.014,
           "hivt64": 0.024, "hivt128": 0.024, "lanegcn": 0.024}
ROWS = 21


def model_config(name: str, overrides: tuple[str, ...] = ()) -> dict:
    """conf/model/<name>.yaml as train.py composes it, with Hydra `overrides` (``model.key=value``)."""
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    from wm_bench.models.registry import register_resolvers

    register_resolvers()
    with initialize_config_dir(version_base="1.3", config_dir=str(CONF_DIR)):
        return OmegaConf.to_container(compose("train", overrides=[f"model={name}", *overrides]).model, resolve=True)


def scene_size(model, obs) -> dict:
    """Lane vectors and agent-lane edges (or lane nodes and their edges) of the timed scene, for
    scene-graph models (else {})."""
    from wm_bench.data.scene_batch import SceneGraphConfig

    cfg = getattr(model, "sample_config", None)
    if not isinstance(cfg, SceneGraphConfig):
        return {}
    from wm_bench.models.scene_adapt import observation_scene_graphs

    batch, _ = observation_scene_graphs(obs, cfg, model.obs_len, model.fut_len)
    extra = {}
    if batch.rasters is not None:
        extra["rasters"] = int(batch.rasters.shape[0])
        extra["raster_px"] = int(batch.rasters.shape[-1])
    if batch.da is not None:
        extra["da_cells"] = int(batch.da.ctrs.shape[0])
    if batch.nodes is not None:
        n = batch.nodes
        edges = sum(int(e.shape[1]) for e in (*n.pre, *n.suc, n.left, n.right))
        return {"lane_nodes": int(n.ctrs.shape[0]), "node_edges": edges, **extra}
    return {"lane_vectors": int(batch.lanes.position.shape[0]),
            "agent_lane_edges": int(batch.lanes.edge_index.shape[1]), **extra}


def train_throughput(model, steps: int, scenes: int, seed: int = 0) -> dict:
    """Samples/s and scenes/s of `steps` training steps of a learned model (module doc)."""
    import numpy as np
    import torch

    from wm_bench.data.maps.builtin import builtin_map
    from wm_bench.data.scene_batch import SceneGraphConfig, collate_scene_graphs, extract_scene_graph
    from wm_bench.data.synthetic import synthetic_scenarios

    cfg = getattr(model, "sample_config", None)
    if not isinstance(cfg, SceneGraphConfig):  # agent-centric models: not timed here
        return {}
    graph = builtin_map("builtin_4way")
    scen = synthetic_scenarios(graph, scenes, seed, num_agents=ROWS, T=model.obs_len + model.fut_len,
                               obs_len=model.obs_len, frame_dt=model.frame_dt)
    batch = collate_scene_graphs([extract_scene_graph(s, graph, cfg, "train", scenario_index=i)
                                  for i, s in enumerate(scen)])
    if batch.rasters is not None:  # HOME trains one sample per raster (at most raster_max per scene)
        samples = int(batch.future_mask[batch.raster_agent, -1].sum())
    else:
        samples = int((batch.target & batch.future_mask.any(1)).sum())
    opt = model.configure_optimizers({"lr": 1e-4})
    opt = opt["optimizer"] if isinstance(opt, dict) else opt
    model.train()
    gen = torch.Generator().manual_seed(seed)
    times = []
    for i in range(steps + 2):
        t0 = time.perf_counter()
        opt.zero_grad()
        model.loss(batch, gen).backward()
        opt.step()
        if i >= 2:
            times.append(time.perf_counter() - t0)
    step = float(np.median(times))
    return {"train_step_s": step, "train_samples_per_step": samples, "train_samples_per_s": samples / step,
            "train_scenes_per_s": scenes / step}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--models", nargs="+",
                        default=["cv", "ca", "knn", "knn_exact", "sknn", "lstm", "slstm_features", "slstm", "hivt64",
                                 "hivt128", "lanegcn"])
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--warmup", type=int, default=10)
    parser.add_argument("--stored", type=int, default=200_000)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--train-steps", type=int, default=0)
    parser.add_argument("--train-scenes", type=int, default=4)
    parser.add_argument("--heap", choices=["retain", "default"], default="retain")
    parser.add_argument("--set", nargs="+", default=[], metavar="model.KEY=VALUE",
                        help="Hydra overrides applied to every model's config (a variant without its own yaml, "
                             "e.g. model.da_resolution=1.5); rows are labelled with them, targets are the model's")
    parser.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "predictors.json")
    args = parser.parse_args()
    bad = [o for o in args.set if not o.lstrip("+~").startswith("model.") or "=" not in o]
    if bad:
        parser.error(f"--set takes model.KEY=VALUE overrides, got {bad}")
    overrides = tuple(args.set)
    label = "" if not overrides else "[" + " ".join(overrides) + "]"

    import numpy as np
    import torch

    from wm_bench.heap import retain_freed_memory
    from wm_bench.models.profile import build_for_timing, scene_observation, time_calls

    torch.set_num_threads(args.threads)
    heap = retain_freed_memory() if args.heap == "retain" else None
    built: dict[str, tuple] = {}
    rows = []
    for name in args.models:
        base = "knn" if name == "knn_exact" else name
        t0 = time.perf_counter()
        if base not in built:
            built[base] = build_for_timing(model_config(base, overrides), ckpt=None, stored=args.stored)
        model, source = built[base]
        if hasattr(model, "knn_exact"):
            model.knn_exact = name == "knn_exact"  # same index, other search
        setup = time.perf_counter() - t0
        obs = scene_observation(ROWS, model.obs_len, model.fut_len, model.frame_dt, seed=0)
        faults0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        t = time_calls(model, obs, args.repeats, args.warmup) * 1e3
        scene_faults = (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - faults0) / (args.repeats + args.warmup)
        p50, p95 = float(np.percentile(t, 50)), float(np.percentile(t, 95))
        target = TARGET_MS.get(name)
        scene = {**scene_size(model, obs), "minor_faults_per_call": round(scene_faults, 1)}
        if args.train_steps and getattr(model, "kind", "") == "learned":
            scene.update(train_throughput(model, args.train_steps, args.train_scenes))
        rows.append({"model": name + label, "p50_ms": p50, "p95_ms": p95, "mean_ms": float(t.mean()),
                     "target_ms": target, "meets_target": None if target is None else p50 < target,
                     "paper_s": PAPER_S.get(name), "source": source, "setup_s": round(setup, 2), **scene})
        extra = "".join(f"; {k} {v}" for k, v in scene.items())
        print(f"{name}{label}: p50 {p50:.3f} ms, p95 {p95:.3f} ms ({source}; setup {setup:.1f} s{extra})", flush=True)
    print(f"\n| model | p50 ms | p95 ms | target ms | paper s |\n|---|---:|---:|---:|---:|")
    for r in rows:
        tgt = "" if r["target_ms"] is None else f"< {r['target_ms']:g} {'ok' if r['meets_target'] else 'MISSED'}"
        paper = "" if r["paper_s"] is None else f"{r['paper_s']:g}"
        print(f"| {r['model']} | {r['p50_ms']:.3f} | {r['p95_ms']:.3f} | {tgt} | {paper} |")
    res = {"scene_rows": ROWS, "overrides": list(overrides), "heap": args.heap, "heap_settings": heap, "repeats": args.repeats, "train_steps": args.train_steps,
           "train_scenes": args.train_scenes, "stored": args.stored, "threads": args.threads,
           "machine": platform.platform(), "processor": platform.processor(), "torch": torch.__version__,
           "results": rows}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=2))
    print(f"\nwritten {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
