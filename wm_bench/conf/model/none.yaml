# No predictor (planner=logging only): the episode logs hold no predictions.
name: none
