# HOME at a coarser raster and narrower widths, for the closed loop's budget: the same design as `home` (the
# paper's), 112 x 112 rasters at 1 m/px (the same 112 m around the agent), one conv per encoder stage, a heatmap
# at 2 m/px (decoder 7 -> 112 px). 718,189 parameters, against 3,056,781 for `home`. On this repo's CPU
# (bench/predictors.py, one thread, the 21-agent scene) about 0.1 s a scene against 2.1 s, and on the demo
# store it trained to a better validation minFDE@6 in 4 minutes than `home` in 68 (docs/models.md, "HOME small").
defaults:
  - home
  - _self_
name: home_small
raster_size: 112
raster_resolution: 1.0
encoder_channels: [16, 32, 64, 128]    # 112 -> 7 x 7
convs_per_stage: 1
decoder_channels: [128, 64, 32, 16]    # 7 -> 56: the heatmap at 2 m/px
