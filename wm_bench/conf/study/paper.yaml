# @package study
# The paper's study (spec/protocol.md 8): every trained predictor x RVO and DESPOT x fixed prediction
# and fixed planning at 30/3/1 Hz x 50 scenarios per cell, with both latency profiles. Run the
# predictors' training and `python -m wm_bench.models.profile model=<name>` first, or let the study
# train them with the model defaults. docs/study.md.
name: paper
store: ${data_root}/demo
split: val
episodes: 50
models: [cv, ca, knn, sknn, lstm, slstm_features, hivt64, lanegcn]
train: {}
planners: [rvo, despot]
regimes:
  - {experiment: fixed_prediction, tick_rate: 30}
  - {experiment: fixed_planning, tick_rate: 30}
  - {experiment: fixed_planning, tick_rate: 3}
  - {experiment: fixed_planning, tick_rate: 1}
profiles: [paper, measured]  # fixed planning runs under each; fixed prediction, whose calls budget the
                             # profile does not move, under the first (wm_bench/study/cells.py)
closedloop: ["rerun.enabled=false"]
out: outputs/study/${study.name}
