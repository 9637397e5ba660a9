# The Alignment dataset of the paper, regenerated: 60,000 scenarios on the SUMMIT maps.
# The release drew each episode's map uniformly from beijing, chandni_chowk, magic (left-hand traffic)
# and shi_men_er_lu (spec/protocol.md 1.3); ../shared/realdata/summit_maps holds all four.
# The ego is the release's data-collection planner, DESPOT with GAMMA as its model
# (logging/despot_gamma.yaml); data=alignment_gamma is the same dataset with the GAMMA ego.
defaults:
  - demo
  - /logging/despot_gamma
  - _self_

name: alignment
maps: [beijing, chandni_chowk, magic, shi_men_er_lu]
seed: 0
num_episodes: 23400       # DESPOT ego: 2.56 windows per 60 s episode on the four maps (1,200 episodes, 2026-12-22:
                          # 3,077 windows; the GAMMA ego: 2.54 over 1,250, data=alignment_gamma)
episodes_per_shard: 50
episode_s: 60.0
frame_dt: 0.3
