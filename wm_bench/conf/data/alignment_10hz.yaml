# The Alignment dataset at 10 Hz (frame_dt 0.1 s: 50 frames span 5 s instead of 15 s).
defaults:
  - alignment
  - _self_
name: alignment_10hz
frame_dt: 0.1
num_episodes: 6500        # ~9.2 windows per 60 s episode at 10 Hz
