# @package data
# The default logging policy: the ego as one more GAMMA agent on its rolling 50 m route (up to 6 m/s).
ego_policy: gamma
ego_planner: null
