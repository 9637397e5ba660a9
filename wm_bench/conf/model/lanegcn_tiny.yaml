# A tiny LaneGCN for tests and smoke runs: the same network at width 16 (69,721 parameters; trains in seconds
# on a CPU).
defaults:
  - lanegcn
  - _self_
name: lanegcn_tiny
n_actor: 16
n_map: 16
actor_channels: [8, 16, 16]
batch_size: 4
node_radius: 50.0          # a smaller crop than the published 100 m: seconds per test
optim: {lr: 5.0e-3, weight_decay: 0.0, lr_epochs: [], gamma: 0.1}
