# The Alignment dataset of the paper, regenerated: 60,000 scenarios on the SUMMIT maps.
# The release drew each episode's map uniformly from beijing, chandni_chowk, magic (left-hand traffic)
# and shi_men_er_lu (spec/protocol.md 1.3); ../shared/realdata/summit_maps holds all four.
defaults:
  - demo
  - _self_

name: alignment
maps: [beijing, chandni_chowk, magic, shi_men_er_lu]
seed: 0
num_episodes: 24200       # 2.48 windows per 60 s episode on the four maps (400 episodes measured 2026-12-22: 993 windows)
episodes_per_shard: 50
episode_s: 60.0
frame_dt: 0.3
