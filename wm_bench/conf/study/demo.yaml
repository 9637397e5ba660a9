# @package study
# The study at laptop size (make demo): the fast predictors on the demo store, RVO and DESPOT, fixed
# planning at 30 Hz and 1 Hz and fixed prediction, a few scenarios per cell. docs/study.md.
name: demo
store: ${data_root}/demo
split: val
episodes: 5                  # per cell: the split's first N scenarios, the same for every cell
models: [cv, ca, knn, lstm]
train:                       # train.py overrides per model (models not listed: the model's defaults)
  lstm: ["trainer.max_epochs=3"]
planners: [rvo, despot]
regimes:                     # DESPOT's compute settings (RVO has no budget: one cell per model)
  - {experiment: fixed_planning, tick_rate: 30}
  - {experiment: fixed_planning, tick_rate: 1}
  - {experiment: fixed_prediction, tick_rate: 30}
profiles: [paper]            # virtual-clock latency profiles (measured: python -m wm_bench.models.profile first)
closedloop: ["rerun.enabled=true"]   # closedloop.py overrides of every cell
out: outputs/study/${study.name}
