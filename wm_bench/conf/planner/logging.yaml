# The data-collection policy in the ego's seat (wm_bench/closedloop/planning/logging.py): the world replays
# the scenario's logged future exactly. The predictor (model=...) is asked every step and only logged.
name: logging
observe_radius: 50.0   # the dataset's observation model (conf/data/*.yaml observe_radius / observe_max)
observe_max: 20
