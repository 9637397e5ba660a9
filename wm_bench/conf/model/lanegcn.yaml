# LaneGCN (Liang et al., ECCV 2020; spec/predictors.md 3.8) at its published size: ActorNet (1-D CNN + FPN),
# MapNet (LaneConv over the lane-node graph dilated 1..32 hops, left/right), fusion A2M / M2M / M2A / A2A,
# K regression heads and the AttDest scoring head; every agent of a scene in one forward pass, on scene-graph
# batches with the lane-node crop (wm_bench/data/scene_batch.py). 3,701,161 parameters, the released model's.
name: lanegcn
_target_: wm_bench.models.lanegcn.LaneGCN
num_modes: 6
n_actor: 128
n_map: 128
actor_channels: [32, 64, 128]
num_scales: 6               # dilations 1, 2, 4, ..., 32 node steps
map_layers: 4               # LaneConv layers of MapNet and of M2M
actor2map_dist: 7.0         # fusion radii (m)
map2actor_dist: 6.0
actor2actor_dist: 100.0
node_radius: 100.0          # lane nodes within this distance of the scene's centre (LaneGCN: a +-100 m box)
cls_th: 2.0                 # the official PredLoss
cls_ignore: 0.2
mgn: 0.2
cls_coef: 1.0
reg_coef: 1.0
batch_size: 32              # scenes per batch (the official 32 per GPU, on 4 GPUs)
# The official recipe: Adam, lr 1e-3, x0.1 from epoch 32 (of 36).
optim: {lr: 1.0e-3, weight_decay: 0.0, lr_epochs: [32], gamma: 0.1}
# Vehicle lanes only (LaneKind driving, bike, bus: Argoverse's map has no sidewalks or crossings); lane_radius 0:
# no HiVT lane vectors.
sample: {node_radius: '${..node_radius}', num_scales: '${..num_scales}', lane_kinds: [0, 1, 2], lane_radius: 0.0,
         max_agents: null, observed_only: false, include_ego: false}
