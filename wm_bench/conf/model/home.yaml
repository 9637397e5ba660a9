# HOME (Gilles et al., ITSC 2021; spec/predictors.md 3.9) as its paper describes it, not the WhatMatters
# copy: a CNN over one 224 x 224 raster at 0.5 m/px per target agent (wm_bench/data/rasters.py: drivable, lanes
# with their direction, sidewalks, crossings, the agent's and the others' histories), the target's and its
# nearest neighbours' histories (1-D conv + GRU) with attention across agents, a transposed-conv decoder to a
# 224 x 224 heatmap of the endpoint (pixel focal loss vs a Gaussian), K endpoints sampled from it (MR-optimised
# greedy, or FDE-optimised iterative) and an MLP that completes each trajectory. 3,056,781 parameters (the paper
# gives no count; the widths are ours, the WM copy has 4.36M). About 2.5-2.8 s per 21-agent scene on one CPU
# thread (rasters included), against a 300 ms target. model=home_small is the same design at 112 px, 1 m/px and
# narrower widths (718,189 parameters, heatmap at 2 m/px): about 0.11 s a scene, and on the demo store more
# accurate after 4 minutes of training than this one after 68 (docs/models.md, "HOME small").
name: home
_target_: wm_bench.models.home.HOME
num_modes: 6
raster_size: 224            # px
raster_resolution: 0.5      # m/px: 112 m x 112 m around the agent
raster_ahead: 0.0           # the agent at the centre
raster_max: 2               # rasters per scene in training (the targets nearest the centre)
encoder_channels: [32, 64, 128, 256]   # 224 -> 14 x 14
convs_per_stage: 2
decoder_channels: [256, 128, 64, 32, 16]   # 14 -> 224: the heatmap at the raster's resolution
history_channels: 32
history_hidden: 64
heads: 4
interaction_dim: 128
completion_hidden: [128, 128]
scale: 10.0                 # m, positions / scale into the networks
max_neighbours: 20
target_sigma: 1.0           # m, the Gaussian around the ground-truth endpoint
focal_alpha: 2.0
focal_beta: 4.0
sampler: mr                 # mr: greedy, MR-optimised | fde: MR then iterative, FDE-optimised
mr_radius: 2.0              # m, the miss threshold
fde_iters: 5
completion_weight: 1.0
batch_size: 16              # scenes per batch (x raster_max rasters)
# Adam, lr 1e-3 halved every 4 epochs (the paper's schedule is not known here; the WM copy's heatmap one).
optim: {lr: 1.0e-3, weight_decay: 0.0, step_size: 4, gamma: 0.5}
# Rasters only: no HiVT lane vectors (lane_radius 0), no lane nodes.
sample: {raster_size: '${..raster_size}', raster_resolution: '${..raster_resolution}',
         raster_ahead: '${..raster_ahead}', raster_max: '${..raster_max}', lane_radius: 0.0, max_agents: null,
         observed_only: false, include_ego: false}
