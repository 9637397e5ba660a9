# Alahi et al.'s Social LSTM (spec/predictors.md 3.6 b): per-agent LSTMs with social pooling of the
# neighbours' hidden states on a grid in the agent frame; bivariate Gaussian output (NLL), K samples.
name: slstm
_target_: wm_bench.models.slstm.SocialLSTM
num_modes: 6
embed: 32
hidden: 32
grid: 4
neighborhood: 32.0        # side of the pooling grid (m)
max_neighbors: 16         # neighbours of a training sample that join its local scene
mean_first: true          # mode 0 is the mean rollout
batch_size: 256
optim: {lr: 3.0e-3, weight_decay: 0.0}
sample: {max_neighbors: '${..max_neighbors}', neighbor_radius: 50.0, max_lanes: 0}
