# HiVT-64 at its published size (spec/predictors.md 3.7): D = 64, 8 heads, 4 temporal and 3 global layers.
# 654,201 parameters (653,369 = the official code's with the two departures of hivt.yaml off; paper 662K).
# python train.py model=hivt64; runs are filed under hivt64.
defaults:
  - hivt
  - _self_
name: hivt64
embed_dim: 64
