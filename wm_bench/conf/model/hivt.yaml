# HiVT (Zhou et al., CVPR 2022; spec/predictors.md 3.7): local encoder (agent-agent attention per step and
# agent-lane attention in each agent's rotation-invariant frame, temporal transformer), global interactor,
# Laplace mixture decoder; every agent of a scene in one forward pass, on scene-graph batches
# (wm_bench/data/scene_batch.py). The shared base of hivt64 / hivt128 / hivt_tiny; as it stands it is HiVT-64
# with its runs filed under "hivt". 654,201 parameters at D = 64 (653,369, the official code's count, with
# agent_type_embed and lane_kind_embed off; the paper quotes 662K).
name: hivt
_target_: wm_bench.models.hivt.HiVT
num_modes: 6
embed_dim: 64
num_heads: 8
dropout: 0.1
num_temporal_layers: 4
num_global_layers: 3
local_radius: 50.0          # agent-agent and agent-lane edges (m)
min_scale: 1.0e-3
agent_type_embed: true      # departures from the official code (docs/models.md): ObjectType and LaneKind
lane_kind_embed: true       #   embeddings; Argoverse has neither
batch_size: 32              # scenes per batch (the official hparams)
# The official recipe: AdamW lr 5e-4, weight decay 1e-4 on weights only, cosine annealing over the run's epochs
# (T_max: null keeps the lr constant).
optim: {lr: 5.0e-4, weight_decay: 1.0e-4, T_max: '${oc.select:trainer.max_epochs,64}'}
sample: {lane_radius: '${..local_radius}', max_agents: null, observed_only: false, include_ego: false}
