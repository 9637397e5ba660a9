# The Alignment dataset of the paper, regenerated: 60,000 scenarios on the SUMMIT maps.
# The release drew each episode's map from beijing, chandni_chowk, magic and shi_men_er_lu;
# ../shared/realdata/summit_maps has only beijing and chandni_chowk of those, so those two are the
# default. Add the others by path when you have them:
#   python generate.py data=alignment 'data.maps=[beijing,chandni_chowk,/path/magic.net.xml,/path/shi_men_er_lu.net.xml]'
defaults:
  - demo
  - _self_

name: alignment
maps: [beijing, chandni_chowk]
seed: 0
num_episodes: 23000       # 2.5-2.8 windows per 60 s episode on these maps (measured 2026-12)
episodes_per_shard: 50
episode_s: 60.0
frame_dt: 0.3
