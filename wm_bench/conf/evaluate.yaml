# python evaluate.py [model=<name>] [ckpt=auto|PATH|null] [split=test] [store=DIR] [data_root=DIR]
#                    [fut_len=N] [observed_only=true] [max_scenarios=N]
# Static metrics of one predictor on a split (ADE/FDE@1, minADE/minFDE/MR/brier-minFDE@6) for the
# focal agent and for all agents with a complete future, and its latency per predict call.
# Writes metrics.json + metrics.md into outputs/evaluate/<model>/<timestamp>/ and prints the table.
defaults:
  - model: cv
  - _self_

data_root: data
store: ${data_root}/demo     # the demo store is built on first use; any other store must exist
split: test
ckpt: auto                   # auto: newest train.py run of the model (analytic models: else the config) | PATH | null
runs_root: outputs/train
seed: 0                      # scenario i draws from default_rng([seed, i])
obs_len: null                # analytic models built from the config: history frames (null: the store's)
fut_len: null                # future frames asked (null: the split's); a model refuses other horizons
observed_only: false         # histories hold only what the ego observed (the closed loop's view)
ks: [1, 6]
miss_threshold: 2.0
max_scenarios: null
warmup: 3                    # untimed predict calls before timing
threads: 1                   # torch threads (one per worker, as in the closed loop; null: torch's default)
progress: true

hydra:
  run:
    dir: outputs/evaluate/${wm_run_name:${model.name},${oc.select:model._target_,''}}/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
