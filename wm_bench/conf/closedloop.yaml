# python closedloop.py [planner=rvo|despot|logging] [model=<name>|none] [ckpt=auto|PATH] [split=val] [store=DIR]
#                      [experiment=none|fixed_prediction|fixed_planning] [tick_rate=30|3|1] [clock=virtual|wall]
#                      [profile=paper|measured] [max_episodes=N] [resume=true] [exec=local|ray] [exec.workers=N]
#                      [rerun.enabled=false]
# Hydra multirun over predictors and planners: python closedloop.py -m model=cv,lstm planner=rvo,logging
# Runs the closed loop on the split's scenarios (the same ones for every method) and writes, into `out`:
# episodes/<id>/ (the episode logs, Parquet), recordings/<id>.rrd (Rerun), summary.json and summary.md.
defaults:
  - planner: rvo
  - model: cv
  - exec: local
  - experiment: none
  - _self_

data_root: data
store: ${data_root}/demo     # the demo store is built on first use; any other store must exist
split: val
max_episodes: null           # the first N scenarios of the split (null: all)
ckpt: auto                   # as evaluate.py: newest train.py run of the model | PATH | null (analytic models)
runs_root: outputs/train
seed: 0                      # predictor randomness per episode: default_rng([seed, hash(scenario id)])
threads: 1                   # torch threads per worker
resume: false                # true: skip episodes already in `out` (the run's config must match)
progress: true
# One folder per setting that changes results: planner / model / compute setting / store / split, e.g.
# outputs/closedloop/despot/lstm/fixed_planning-30hz-virtual-paper/demo/val. Other settings (seed, episode,
# metrics) are in run.json, and resume=true refuses a folder whose run differs in any of them.
out: outputs/closedloop/${planner.name}/${wm_run_name:${model.name},${oc.select:model._target_,''}}/${wm_setting:${planner.name},${oc.select:budget,null},${tick_rate},${profile}}/${wm_basename:${store}}/${split}

# Compute budget per planning step (conf/experiment sets `budget`; wm_bench/closedloop/planning/budget.py).
tick_rate: 30                # fixed_planning: time per step = 0.3 s x 30 / tick_rate
clock: virtual               # virtual: charge profiled costs (reproducible) | wall: measure real time
profile: paper               # virtual clock costs: paper (Table 4 per-call latencies) | measured (outputs/profile)

episode:
  time_limit: 60.0           # simulated seconds
  planner_period: null       # s (null: the data's frame_dt, the prediction step)
  end_on_collision: true
  collision_grow: -0.5       # m: the ego box is shrunk by 0.5 m for the collision test (the release)
  predictor_timeout_s: 10.0  # a predict call slower than this fails the episode (checked after it returns) ...
  predictor_timeout_clock: ${clock}  # ... charged by the latency profile (virtual: the same episodes fail on
                             # every machine) or measured (wall)
  fut_len: null              # predicted steps asked (null: the data's)

metrics:
  pair_with: world           # dynamic ADE/FDE pairs a prediction with the agent's true positions while it
                             # exists (world) or only while the ego observes it (observed: the release)
  driving:
    near_miss_grow: 1.0      # m added to the ego box for near misses (exo boxes at full size)
  p_drive_bounds:            # p_drive_fixed: the paper's score with these normalisation bounds [lo, hi]
    near_miss_rate: [0.0, 0.05]
    avg_speed: [0.0, 6.0]
    mean_jerk: [0.0, 10.0]

rerun:
  enabled: true              # one .rrd per episode under out/recordings

hydra:
  run:
    dir: ${out}/hydra/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/closedloop/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
