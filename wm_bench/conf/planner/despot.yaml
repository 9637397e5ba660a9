# The release's Context-POMDP / DESPOT ego planner (spec/protocol.md 4, spec/simulation.md C;
# wm_bench/closedloop/planning/despot/). "release" = the WhatMatters code as loaded (controller.cpp,
# is_despot_param.yaml); "ours" = a value the release does not give or a bug it has that we fix.
name: despot
observe_radius: 50.0        # release: the crowd processor publishes agents within 50 m ...
observe_max: 20             # ... and a particle holds the 20 nearest (N_PED_IN)

# Solver (Controller::InitializeDefaultParameters)
num_scenarios: 5            # K sampled scenarios, each with its own fixed random stream
search_depth: 12            # tree depth in planner steps (12 x 0.3 s, about 4 s)
discount: 0.95
pruning_constant: 0.001     # lambda: every expanded action node pays it (regularised objective)
xi: 0.97                    # weighted excess uncertainty: WEU = gap - xi x (|scenarios| / K) x gap(root)
max_policy_sim_len: 20      # default-policy rollout steps (also bounded by search_depth - depth)
node_cap: 4000              # ours: belief nodes per step at most (memory ~2.7 kB x node_cap with 20 agents)
max_trials: null            # trials per step at most (null: none; the release's gamma_1threads logs ~20 per tree)
target_gap: 1.0e-6          # stop when the root's upper - lower bound is this small
exo_mode: top               # top: every scenario follows the most likely mode (release) | sample: a mode per
                            # row drawn from the scenario's stream with the predicted probabilities
exo_step: first_point       # first_point: each step the agents jump to the first predicted point, one call
                            # per node (release, autoregressive) | trajectory: one call at the root, then
                            # the agents follow the predicted trajectory
rollout_exo: predictor      # predictor: default-policy rollouts call the predictor every step (release) |
                            # hold_prediction: they follow the trajectory predicted at the expanded node
kernel: auto                # auto: use the predictor's fast path for the search when it has one and
                            # exo_mode=top: the numba rollout kernel (CV, CA) or the top-mode rows (LSTM,
                            # slstm_features: the same numbers, bit for bit) | on: require it | off: always
                            # the Predictor protocol
fused: auto                 # auto: the whole search in one numba call (despot/fused.py, the same numbers)
                            # where it applies: model=gamma with hold_prediction, or model=cv|ca with the
                            # release's rollouts (rollout_exo=predictor, kernel on); exo_mode=top, first_point,
                            # the virtual clock | on: require it | off: always the Python search

# Actions and ego model (ACC_SPEED, VEL_MAX, NOISE_ROBVEL; WorldSimulator::UpdateCmds)
acc: 3.0                    # m/s^2: actions {0, +acc, -acc}, steering by pure pursuit toward the path
vel_max: 6.0                # m/s
noise: 0.05                 # probability that a step drops the acceleration (NOISE_ROBVEL)
control_freq: 3.0           # Hz: the command is speed +- acc / control_freq (1 m/s), clipped to [0, vel_max]
pursuit_distance: 5.0       # m: look-ahead of the search's pure pursuit (GetSteerToPath)

# Reward (is_despot_param.yaml)
crash_penalty: -3000.0      # collision: crash_penalty x (v^2 + crash_base), terminal
crash_base: 0.5             # REWARD_BASE_CRASH_VEL
crash_min_speed: 0.001      # m/s: no collision is counted below this ego speed
decel_penalty: -0.1         # smoothness: a decelerating action
vel_factor: 4.0             # efficiency: vel_factor x (v - vel_max) / vel_max per step

# Search collision test (InCollision): margins around the ego box, m
margin_side: 0.8
margin_front: 3.0
margin_back: 0.8
ped_extra: 0.25             # pedestrians: a point inside the grown box plus this
infront_angle: 70.0         # deg, half-angle of the in-front cone (release loads 70 but uses 60: a bug)
exo_grow: 0.3               # m added to each exo half extent (the crowd processor's expanded box)
ped_min_half: 0.3           # m: pedestrians' half extents at least this

# Default policy (lower bound): gaps from the front of the search collision box, m
dp_brake: 2.0               # decelerate when an agent ahead is closer than this
dp_slow: 4.0                # keep the speed when closer than this, otherwise accelerate
dp_lateral: 1.0             # agents laterally within this of the ego's side count
dp_stopping_distance: true  # ours: subtract the braking distance v^2 / (2 acc) from the gap
