# python study.py [study=demo|paper] [dry_run=true] [probe=true] [exec.workers=N] [study.episodes=N] ...
# The whole study: train and evaluate each predictor, run every closed-loop cell (resumable: a killed
# study started again redoes nothing it finished), then write the report. dry_run prints the cells,
# the episode count and the projected time from the measured per-episode costs (costs.json).
defaults:
  - study: demo
  - exec: local
  - _self_

data_root: data
dry_run: false
probe: false                 # first one episode of every cell without a measured cost (kept as part of it)
max_cells: null              # stop after N closed-loop cells (null: all)
costs: outputs/study/costs.json   # measured seconds per episode by cell, shared by every study on this machine
cluster_workers: [8, 32]     # the dry run's projection on a cluster of N workers (exec=ray)
