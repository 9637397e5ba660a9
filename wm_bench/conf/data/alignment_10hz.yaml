# The Alignment dataset at 10 Hz (frame_dt 0.1 s: 50 frames span 5 s instead of 15 s).
# GAMMA ego: at 10 Hz the DESPOT ego would plan three times as often.
defaults:
  - alignment_gamma
  - _self_
name: alignment_10hz
frame_dt: 0.1
num_episodes: 7600        # 7.92 windows per 60 s episode at 10 Hz on the four maps (100 episodes measured 2026-12-22)
