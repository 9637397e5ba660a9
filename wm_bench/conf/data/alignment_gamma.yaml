# The Alignment preset with the ego as one more GAMMA agent (logging/gamma.yaml) instead of the release's
# DESPOT: about a tenth of the CPU time (docs/closedloop.md), and the policy close to the closed loop's
# RVO planner, itself a GAMMA solve. Windows per episode measured with this ego: 2.48 (400 episodes).
defaults:
  - alignment
  - /logging/gamma
  - _self_

name: alignment_gamma
num_episodes: 24200
