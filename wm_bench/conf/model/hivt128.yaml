# HiVT-128 at its published size (spec/predictors.md 3.7; the size WhatMatters ran on SUMMIT): D = 128.
# 2,561,657 parameters (2,559,993 = the official code's with the two departures of hivt.yaml off; paper 2,529K).
# python train.py model=hivt128; runs are filed under hivt128.
defaults:
  - hivt
  - _self_
name: hivt128
embed_dim: 128
