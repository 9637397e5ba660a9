# DSP with 2 m drivable-area cells instead of 1 m: the same network (3,252,829 parameters), a quarter of the
# grid's cells (about 1,700 instead of 6,892 in the bench's scene), so that a 21-agent scene fits the 150 ms
# target on one CPU thread (bench/predictors.py: about 125-140 ms against 185-200 at 1 m). The official DSP
# uses 1 m cells (spec/predictors.md 3.10); docs/models.md, "DSP at 2 m".
defaults:
  - dsp
  - _self_
name: dsp_2m
da_resolution: 2.0
