# For tests: a few short episodes on the built-in maps (about 50 scenarios). Windows may overlap
# (a new one every >= 10 frames) so that short episodes give several.
defaults:
  - demo
  - _self_

name: tiny
maps: [builtin_4way, builtin_roundabout, builtin_straight]
seed: 0
num_episodes: 16
episodes_per_shard: 4
episode_s: 30.0
frame_dt: 0.3
window:
  min_separation: 10
