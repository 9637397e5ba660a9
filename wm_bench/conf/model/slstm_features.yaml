# The release's "S-LSTM" (spec/predictors.md 3.6 a): the LSTM of lstm.yaml fed the three Argoverse
# social features per step (5-d input). Its batches carry the neighbours.
defaults:
  - lstm
  - _self_
name: slstm_features
_target_: wm_bench.models.slstm.SocialFeaturesLSTM
sample: {max_neighbors: 32, neighbor_radius: 50.0, max_lanes: 0}
