# Constant velocity (spec/predictors.md 3.1): one mode per averaging window, uniform probabilities.
# Analytic: train.py only writes its checkpoint (with the data's frame_dt / horizon).
name: cv
_target_: wm_bench.models.cv.ConstantVelocity
num_modes: 6
windows: [20, 15, 10, 8, 6, 3]   # the release's static-evaluation windows; the closed loop used 20
sample: {max_neighbors: 0, max_lanes: 0}   # its batches (validation) need the track only
