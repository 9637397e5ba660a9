# LaneGCN on the lane nodes within 50 m of the scene's centre instead of 100 m: the same network (3,701,161
# parameters) on about a third of the nodes, so that a 21-agent scene fits the 60 ms target on one CPU thread
# (bench/predictors.py: about 55-60 ms against 75-90 at 100 m). Agents near the crop's edge see less of the map
# ahead of them; docs/models.md, "LaneGCN at 50 m", has its accuracy beside the 100 m model's.
defaults:
  - lanegcn
  - _self_
name: lanegcn_50m
node_radius: 50.0
