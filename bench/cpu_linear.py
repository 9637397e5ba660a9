"""float32 products on one CPU thread: torch's default (MKL) against oneDNN (`wm_bench.models.cpu_linear`).

    python bench/cpu_linear.py [--repeats 200] [--models lanegcn hivt64 dsp] [--blocks 6]

Part 1 times ``F.linear`` and the oneDNN op on the products the map-aware predictors run (LaneGCN's
stacked LaneConv product, its 128-wide layers, DSP's 32-wide cell layers, HiVT's 64-wide edge
layers), medians of `--repeats` calls, and on 300 products of 600-1,000 random rows (a closed
loop's scenes differ call to call): oneDNN unpadded, padded to `row_bucket`, and MKL.

Part 2, with `--models`, times whole `predict` calls of those models (the 21-agent scene of
bench/predictors.py, initial weights) with the routing on and off in alternating blocks of 10 calls
in one process, the same weights and scene, so both see the same machine; it reports p25 / p50 of
each and the largest difference of the predicted positions. Writes bench/results/cpu_linear.json.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import random
import sys
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))

import wm_bench.models.cpu_linear as cl  # noqa: E402

SHAPES = [  # rows, in, out: where they occur
    (800, 128, 1920, "LaneConv stacked (LaneGCN, 800 nodes)"),
    (800, 128, 128, "LaneGCN 128-wide layer"),
    (245, 1920, 128, "LaneConv rows-first (pruned M2M layer)"),
    (6892, 32, 32, "DSP cell layer (1 m cells)"),
    (7644, 64, 64, "HiVT agent-lane edges"),
    (64, 128, 128, "small: below MIN_WORK"),
]


def median_us(f, repeats: int) -> float:
    for _ in range(5):
        f()
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        f()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)) * 1e6


@contextlib.contextmanager
def routing(on: bool):
    """`cpu_linear`'s switch set to `on` inside the block: the bench times both ways, whatever the
    environment says."""
    was = cl.ENABLED
    cl.ENABLED = on
    try:
        yield
    finally:
        cl.ENABLED = was


def products(repeats: int) -> list[dict]:
    rows = []
    with torch.inference_mode():
        for m, k, n, what in SHAPES:
            x, w = torch.randn(m, k), torch.randn(n, k)
            mkl = median_us(lambda: F.linear(x, w), repeats)
            dnn = median_us(lambda: cl._OP(x, w, None, "none", [], ""), repeats)
            rows.append({"shape": [m, k, n], "what": what, "mkl_us": round(mkl, 1), "onednn_us": round(dnn, 1),
                         "ratio": round(mkl / dnn, 2), "routed": m * k * n >= cl.MIN_WORK})
            print(f"[{m}, {k}] x [{k}, {n}] ({what}): MKL {mkl:.1f} us, oneDNN {dnn:.1f} us, x{mkl / dnn:.2f}",
                  flush=True)
    return rows


def varying_rows(count: int = 300) -> dict:
    """Mean ms of [R, 128] x [128, 1920] over `count` random R in 600..1000, three ways."""
    rng = random.Random(0)
    sizes = [rng.randint(600, 1000) for _ in range(count)]
    w = torch.randn(1920, 128)
    out = {}
    with torch.inference_mode(), routing(True):
        for how in ("mkl", "onednn_unpadded", "onednn_padded"):
            ts = []
            for r in sizes:
                x = torch.randn(r, 128)
                t0 = time.perf_counter()
                if how == "mkl":
                    F.linear(x, w)
                elif how == "onednn_unpadded":
                    cl._OP(x, w, None, "none", [], "")
                else:
                    cl.linear(x, w)
                ts.append(time.perf_counter() - t0)
            out[how] = round(float(np.mean(ts)) * 1e3, 3)
    print(f"300 products of 600-1,000 random rows, mean ms: {out}", flush=True)
    return out


def whole_calls(names: list[str], blocks: int) -> list[dict]:
    from predictors import ROWS, model_config

    from wm_bench.models.profile import build_for_timing, scene_observation, time_calls

    rows = []
    for name in names:
        model, _ = build_for_timing(model_config(name, ()), ckpt=None, stored=1000)
        obs = scene_observation(ROWS, model.obs_len, model.fut_len, model.frame_dt, seed=0)
        times: dict[bool, list] = {True: [], False: []}
        preds = {}
        for b in range(blocks):
            for flag in ((True, False) if b % 2 == 0 else (False, True)):
                with routing(flag):
                    times[flag].append(time_calls(model, obs, 10, 2) * 1e3)
                    preds[flag] = np.asarray(model.predict(obs).trajectories)
        on, off = np.concatenate(times[True]), np.concatenate(times[False])
        row = {"model": name, "onednn_p25_ms": float(np.percentile(on, 25)), "onednn_p50_ms": float(np.median(on)),
               "torch_p25_ms": float(np.percentile(off, 25)), "torch_p50_ms": float(np.median(off)),
               "speedup_p50": float(np.median(off) / np.median(on)),
               "max_position_diff_m": float(np.abs(preds[True] - preds[False]).max()), "calls_each": int(on.size)}
        rows.append(row)
        print(f"{name}: oneDNN p25/p50 {row['onednn_p25_ms']:.1f}/{row['onednn_p50_ms']:.1f} ms, torch "
              f"{row['torch_p25_ms']:.1f}/{row['torch_p50_ms']:.1f} ms: x{row['speedup_p50']:.2f}; positions within "
              f"{row['max_position_diff_m']:.1e} m", flush=True)
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=200)
    parser.add_argument("--models", nargs="*", default=[])
    parser.add_argument("--blocks", type=int, default=6)
    parser.add_argument("--out", type=Path, default=REPO / "bench" / "results" / "cpu_linear.json")
    args = parser.parse_args()
    if cl._OP is None:
        print("this torch build has no oneDNN linear: nothing to compare")
        return 1
    from wm_bench.heap import retain_freed_memory

    torch.set_num_threads(1)
    retain_freed_memory()
    from _machine import machine

    res = {"machine": machine(torch=torch.__version__, cpu_capability=torch.backends.cpu.get_cpu_capability()),
           "min_work": cl.MIN_WORK, "products": products(args.repeats), "varying_rows_mean_ms": varying_rows(),
           "whole_calls": whole_calls(args.models, args.blocks) if args.models else []}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"written {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
