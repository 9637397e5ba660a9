# Alahi et al.'s Social LSTM at the paper's sizes (spec/predictors.md 3.6 b): embeddings 64, hidden 128,
# an 8 x 8 sum-pooling grid; 32 m square in the agent frame (the Argoverse adaptation of the spec).
# 657,285 parameters (the CPU default of slstm.yaml has 29,221). Runs are filed under slstm_paper.
defaults:
  - slstm
  - _self_
name: slstm_paper
embed: 64
hidden: 128
grid: 8
neighborhood: 32.0
