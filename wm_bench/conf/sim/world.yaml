# The reactive world around the ego (spec/protocol.md 2.1-2.6): population, spawn and removal,
# agent paths, sizes, low-level control and the ego. GAMMA itself is in conf/sim/gamma.yaml.
# Lengths m, speeds m/s, accelerations m/s^2, times s (sim-time), angles deg.
# "release" = the WhatMatters code (gamma_crowd_gammaplanner.py, ego_vehicle.py); "ours" marks a
# value the release does not give (CARLA physics we do not have) and that we chose.

dt: 0.03333333333333333     # 1/30 s: SUMMIT fixed_delta_seconds; GAMMA and control run every step
num_cars: 20                # run_data_collection.py defaults 20/20/20 (experiment_summit.sh: 75/25/10)
num_bikes: 20
num_peds: 20
spawn_radius: 50.0          # half-size of the box around the ego where agents spawn and live
                            # (crowd_range of ego_vehicle.py; the RVO launch file uses 120)
keepout_half: 20.0          # exclude_crowd_range: no spawn in the +-20 m box around the ego
ped_crossing: anywhere      # anywhere: mid-block straight across (release) | junctions: crossings only

spawn_every: 3              # steps between spawn ticks: 15 Hz wall spawn loop / 5 Hz wall tick
spawn_attempts: 3           # SPAWN_DESTROY_REPETITIONS, per type per spawn tick
spawn_tries: 16             # ours: rejection samples per attempt (uniform over the free spawn space)
init_spawn_rounds: 20       # ours: spawn ticks run before the first step to fill the population
uniforms_per_step: 512      # ours: uniforms pre-drawn per step for the numba kernels (a busy step uses ~150)

path_min_points: 20         # PATH_MIN_POINTS
path_interval: 1.0          # PATH_INTERVAL
path_cut_radius: 1.0        # cut: drop points within this of the agent (first half of the path)
vehicle_target_index: 5     # preferred velocity toward path point 5 (cars, bikes, ego)
route_ahead: 100.0          # ours: lanes decided this far ahead of an agent (route_lane_ids)
plan_capacity: 64           # ours: lanes per agent plan buffer
lane_change_probability: 0.0  # crowd lane changes: never in the release (not implemented otherwise)

cross_probability: 0.1      # pedestrians: chance per path extension to cross to the facing sidewalk
cross_max_distance: 50.0    # get_adjacent_route_point(..., 50.0)
junction_cross_probability: 0.5   # ours (ped_crossing=junctions): chance to take a crossing at its entry
junction_entry_radius: 1.5  # ours: walk-line points this near a crossing line's end are its entry

stuck_speed: 0.2
stuck_duration: 5.0         # release: 25 s wall at its slow-motion tick (comment: "5 s real time")
offroad_margin: 0.5         # ours: a car/bike is removed when its centre is this far off the road
raster_cell: 0.25           # ours: cell of the drivable-area raster the kernels test against

car:
  mean_speed: 4.0           # summit_simulator.py speed_car; preferred speed = mean + U(-jitter, jitter)
  speed_jitter: 0.5
  length: [3.7, 5.0]        # ours: uniform range over CARLA's 4-wheel blueprints
  width: [1.7, 2.1]
  wheelbase_ratio: 0.6      # ours: wheelbase / length (AgentParams.h car: 2.7 m)
  max_accel: 3.0            # ours: acceleration at full throttle
  max_decel: 6.0            # ours: deceleration at full brake
  max_steer: 45.0           # do_control clips the steering command to +-45 deg
  speed_kp: 0.96            # gamma_crowd: 1.2 * 0.8 (protocol: PD from Ziegler-Nichols tables)
  speed_ki: 0.0
  speed_kd: 0.16            # 0.2 * 0.8
  steer_kp: 1.5             # deg of wheel per deg of heading error
  clearance: 7.0            # spawn clearance around every actor's AABB
bicycle:
  mean_speed: 2.0           # speed_bike
  speed_jitter: 0.5
  length: [1.6, 2.3]        # ours: CARLA 2-wheel blueprints (bicycles and motorbikes)
  width: [0.6, 1.0]
  wheelbase_ratio: 0.55     # ours (AgentParams.h bicycle: 1.0 m)
  max_accel: 2.0
  max_decel: 5.0
  max_steer: 45.0
  speed_kp: 0.96
  speed_ki: 0.0
  speed_kd: 0.0             # protocol: bike speed is P only
  steer_kp: 1.5
  clearance: 7.0
pedestrian:
  mean_speed: 1.0           # speed_pedestrian
  speed_jitter: 0.5
  length: [0.35, 0.5]       # ours: a walker footprint inside the fixed 0.5 m square GAMMA avoids with
  width: [0.35, 0.5]        # (larger recorded boxes than the avoided one would make neighbours "collide")
  wheelbase_ratio: 0.0      # unused: pedestrians take the GAMMA velocity directly
  max_accel: 0.0
  max_decel: 0.0
  max_steer: 0.0
  speed_kp: 0.0
  speed_ki: 0.0
  speed_kd: 0.0
  steer_kp: 0.0
  clearance: 1.0

ego:
  length: 3.8               # vehicle.mini.cooperst (ours: its CARLA box, rounded)
  width: 1.95
  wheelbase: 2.45
  max_speed: 6.0            # gamma_max_speed; the command is capped at it
  route_points: 50          # the reference path: 50 points at path_interval
  spawn_route_points: 100   # min_safe_points: a spawn point needs 100 m of route ahead
  max_accel: 3.0            # ours
  max_decel: 6.0            # ours
  speed_kp: 1.2             # send_control_from_vel
  speed_ki: 0.5
  speed_kd: 0.2
  speed_gain: 0.8
  integral_decay: 0.99      # per controller update of decay_period seconds
  decay_period: 0.05        # ego update at 20 Hz sim-time
  error_min: -6.0
  error_max: 2.0
  stop_speed: 0.5           # full brake when the command is ~0 and the speed below this
  steering: pure_pursuit    # pure_pursuit (the release's planners, protocol 3) | gamma (ego_vehicle.py's gamma mode)
  pursuit_distance: 5.0     # PURSUIT_DIST, from the rear axle
  steer_kp: 1.5             # gamma steering: VEHICLE_STEER_KP, deg of wheel per deg of heading error
  steer_scale: 0.643        # 45 / steer_angle_range (70 deg): the release normalises the steering twice
  max_steer: 70.0           # the mini's wheel angle range
  lane_change:              # update_gamma_lane_decision
    enabled: true
    front_length: 30.0      # vehicles (no pedestrians) in a 30 x 4 m box ahead
    box_width: 4.0
    keep_if_clear: 15.0     # keep the lane while the nearest one in that box is >= 15 m away
    lateral: 4.0            # the neighbour lane's box is shifted 4 m sideways
    side_length: 35.0       # 35 x 4 m, starting 12 m behind, pedestrians included
    side_back: 12.0
    margin: 3.0             # change when the neighbour's free distance is larger by > 3 m
