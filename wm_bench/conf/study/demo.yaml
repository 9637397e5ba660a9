# @package study
# The study at laptop size (make demo): the fast predictors on the demo store, RVO and DESPOT, fixed
# planning at 30 Hz and 1 Hz and fixed prediction, 5 scenarios per cell driven for 15 s each, in under
# 15 minutes from a fresh clone on 2 cores (docs/study.md has the measured times).
#
# What the demo leaves out, for time: DESPOT at 1 Hz gives a step 9 s of (virtual) time, so a
# predictor charged 10 ms a call (LSTM, profile=paper) makes ~900 calls a step, ~10 s of real time on
# this CPU: LSTM runs DESPOT at 30 Hz only. Fixed prediction gives 100 calls a step here (the paper:
# 1,000), and only to CV and CA. study=paper runs every cell.
name: demo
store: ${data_root}/demo
split: val
episodes: 5                  # per cell: the split's first N scenarios, the same for every cell
models: [cv, ca, knn, lstm]
train:                       # train.py overrides per model (models not listed: the model's defaults)
  lstm: ["trainer.max_epochs=4"]
planners: [rvo, despot]
regimes:                     # DESPOT's compute settings (RVO has no budget: one cell per model)
  - {experiment: fixed_planning, tick_rate: 30}
  - {experiment: fixed_planning, tick_rate: 1, models: [cv, ca, knn]}
  - {experiment: fixed_prediction, tick_rate: 30, models: [cv, ca], calls: 100}
profiles: [paper]            # virtual-clock latency profiles (measured: python -m wm_bench.models.profile first)
closedloop: ["rerun.enabled=true", "episode.time_limit=15.0"]   # closedloop.py overrides of every cell
out: outputs/study/${study.name}
