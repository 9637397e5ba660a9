# Constant acceleration (spec/predictors.md 3.2). ca_release_quirk: true reproduces the release's
# flipped, never-integrated acceleration (docs/fidelity.md).
name: ca
_target_: wm_bench.models.ca.ConstantAcceleration
num_modes: 6
windows: [20, 15, 10, 8, 6, 3]
ca_release_quirk: false
sample: {max_neighbors: 0, max_lanes: 0}
