# python -m wm_bench.models.profile [model=<name>] [ckpt=auto|PATH|null] [rows=[1,5,21,50]] [threads=1]
# Latency of predict() vs agent rows on a synthetic scene, the fit a + b x rows, JSON written to `out`
# (default outputs/profile/<model>.json). Without a checkpoint: analytic models from the config, fitted
# ones on `stored` synthetic samples, learned ones with their initial weights.
defaults:
  - model: cv
  - _self_

ckpt: auto
runs_root: outputs/train
frame_dt: 0.3          # time base of a model built from the config (a checkpoint brings its own)
obs_len: 20
fut_len: 30
stored: 200000         # synthetic samples a fitted model holds when built from the config
rows: [1, 2, 5, 10, 21, 50, 100]
repeats: 50
warmup: 5
seed: 0
threads: 1             # torch threads (one per worker, as in the closed loop; null: torch's default)
out: null
