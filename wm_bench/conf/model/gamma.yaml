# The simulator's GAMMA model as a predictor (the release's Gamma row): agents keep their current velocity
# as intention and GAMMA resolves their interactions (wm_bench/closedloop/gamma_predictor.py). Analytic.
name: gamma
_target_: wm_bench.closedloop.gamma_predictor.GammaPredictor
substeps: 3            # GAMMA steps per frame (0.1 s at frame_dt 0.3)
sample: {max_neighbors: 0, max_lanes: 0}
