# @package study
# The study at laptop size (make demo): the fast predictors on the demo store, RVO and DESPOT, fixed
# planning at 30 Hz and 1 Hz and fixed prediction, 5 scenarios per cell driven for 15 s each, in under
# 15 minutes from a fresh clone on 2 cores (docs/study.md has the measured times).
#
# What the demo leaves out, for time (measured 2026-12-22, docs/study.md): LSTM drives with RVO only.
# Under DESPOT every planning step also rolls the predictor 30 times to log its prediction, so a
# DESPOT-LSTM cell of 5 episodes costs ~6 CPU-minutes even at 30 Hz, and at 1 Hz (9 s of virtual time
# a step, ~900 calls at LSTM's 10 ms) far more. KNN, charged the paper's 224 ms a call, is the slow
# predictor of DESPOT's cells. Fixed prediction gives 100 calls a step (the paper: 1,000), to CV and
# CA. study=paper runs every cell.
name: demo
store: ${data_root}/demo
split: val
episodes: 5                  # per cell: the split's first N scenarios, the same for every cell
models: [cv, ca, knn, lstm]
train:                       # train.py overrides per model (models not listed: the model's defaults)
  lstm: ["trainer.max_epochs=4"]
planners: [rvo, despot]
regimes:                     # DESPOT's compute settings (RVO has no budget: one cell per model)
  - {experiment: fixed_planning, tick_rate: 30, models: [cv, ca, knn]}
  - {experiment: fixed_planning, tick_rate: 1, models: [cv, ca, knn]}
  - {experiment: fixed_prediction, tick_rate: 30, models: [cv, ca], calls: 100}
profiles: [paper]            # virtual-clock latency profiles (measured: python -m wm_bench.models.profile first)
closedloop: ["rerun.enabled=true", "episode.time_limit=15.0"]   # closedloop.py overrides of every cell
out: outputs/study/${study.name}
