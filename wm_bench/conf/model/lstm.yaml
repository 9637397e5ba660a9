# The release's multimodal LSTM encoder-decoder (spec/predictors.md 3.5): Gaussian noise in the
# decoder state gives K samples. `curriculum: [1, 10, 30]` restores the release's schedule (next stage after
# `patience` validations without improvement of val/loss).
name: lstm
_target_: wm_bench.models.lstm.LSTMPredictor
num_modes: 6
embed: 8
hidden: 16
noise_dim: 8
curriculum: []           # the release trained 1 -> 10 -> 30; full rollout trains better on small data
patience: 3
batch_size: 512
optim: {lr: 1.0e-3, weight_decay: 0.0}
sample: {max_neighbors: 0, max_lanes: 0}
