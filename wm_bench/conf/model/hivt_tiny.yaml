# A tiny HiVT for tests and smoke runs: the same network at D = 16 (trains in seconds on a CPU).
defaults:
  - hivt
  - _self_
name: hivt_tiny
embed_dim: 16
num_heads: 2
num_temporal_layers: 1
num_global_layers: 1
dropout: 0.0
batch_size: 4
optim: {lr: 1.0e-2, weight_decay: 0.0, T_max: null}
