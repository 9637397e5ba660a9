# Social KNN (spec/predictors.md 3.4): KNN on the history plus MIN_DISTANCE_FRONT/BACK and
# NUM_NEIGHBORS per step. Its batches carry the neighbours it computes them from.
defaults:
  - knn
  - _self_
name: sknn
_target_: wm_bench.models.knn.SocialKNN
social: true
sample: {max_neighbors: '${..max_neighbors}', neighbor_radius: '${..neighbor_radius}', max_lanes: 0}
# The social features live on a 0-100 m scale against ~1 m per-frame deltas: unscaled, they decide
# the neighbours alone (demo val minFDE@6 4.21 vs 2.35 standardised). The release grid-searched the
# scaler; standardising is the choice that works here.
standardize: true
