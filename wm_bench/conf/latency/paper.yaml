# profile=paper: the paper's per-call predictor latencies in seconds (Table 4, as the release measured
# them on its machines; a + 0 x rows), so the accuracy/compute trade-off can be re-run on any machine even
# though wm_bench's predictors are much faster. `gamma` is ours (the release gave no figure).
predictor_s:
  cv: 0.001
  ca: 0.001
  knn: 0.224
  sknn: 0.248
  lstm: 0.010
  slstm: 0.014
  slstm_features: 0.014
  hivt: &hivt 0.024     # HiVT at any size (the paper gives one figure): the run names of conf/model/hivt*.yaml
  hivt64: *hivt
  hivt128: *hivt
  hivt_tiny: *hivt
  lanegcn: &lanegcn 0.024  # LaneGCN at any size: the run names of conf/model/lanegcn*.yaml
  lanegcn_tiny: *lanegcn
  gamma: 0.001
# One simulated scenario step inside a search (ego bicycle step, reward, collision test): the release's
# C++ took microseconds; ours, measured by `python -m wm_bench.closedloop.planning.profile`, is of the same order.
sim_step_s: 1.0e-5
