# GAMMA exo-agent model as SUMMIT runs it (spec/protocol.md 2.3 and 2.4; per-type defaults from the
# release's car_hyp_despot/src/gamma/AgentParams.h). Where spec/simulation.md B.1 gives another
# value the protocol wins and the alternative is noted. Lengths m, speeds m/s, times s, angles deg.

types:
  car:
    neighbor_dist: 11.0
    max_neighbors: 20         # ours (release AgentParams.h: 5): see the note below the table
    time_horizon: 4.0
    time_horizon_obst: 0.5     # simulation.md B.1 (SUMMIT's newest AgentParams.h): 0.01; unused without static obstacles
    radius: 2.5                # disc model only (polygon flag off)
    max_speed: 10.0            # crowd agents; their speed is bounded by the preferred speed and the clip below
    untracked_max_speed: 4.0   # actors the crowd does not track (the ego): max_speed = the type's mean speed
    max_tracking_angle: 45.0
    kinematic_cone: true       # GAMMA adds the tracking cone for tag Car/Scooter only
    r_front: 8.0
    r_rear: 4.0
    res_dec_rate: 0.3
  bicycle:
    neighbor_dist: 8.0
    max_neighbors: 20         # ours (release: 5)
    time_horizon: 5.0
    time_horizon_obst: 0.5     # simulation.md B.1: 0.01
    radius: 1.0
    max_speed: 5.0
    untracked_max_speed: 2.0
    max_tracking_angle: 45.0
    kinematic_cone: false      # tag Bicycle: no cone in the release
    r_front: 8.0
    r_rear: 3.0
    res_dec_rate: 0.3
  pedestrian:
    neighbor_dist: 8.0
    max_neighbors: 20         # ours (release: 5)
    time_horizon: 3.0
    time_horizon_obst: 0.5     # simulation.md B.1: 0.01
    radius: 0.25
    max_speed: 5.0
    untracked_max_speed: 1.0
    max_tracking_angle: 90.0
    kinematic_cone: false
    r_front: 6.0
    r_rear: 2.0
    res_dec_rate: 0.6

# max_neighbors: the release takes the 5 nearest centres and only then drops those outside the
# attention radii, so in a dense spot (a one-lane ring with pedestrians crossing) agents behind use
# up the slots and a long car whose side is near but whose centre is not is left out; with 5,
# 3.7% of the cars on builtin_roundabout overlap another agent at some step, with 20 2.3%
# (docs/fidelity.md). Agents within neighbor_dist rarely number more than 20.

# Behaviour switches of the `Gamma` behaviour (all on in SUMMIT's crowd). All off = plain ORCA.
# attention_to_box and hard_cone are ours (false = the release), see docs/fidelity.md.
flags:
  polygon: true
  kinematics: true
  responsibility: true
  attention: true
  attention_to_box: true       # attention radii measured to the nearest point of the other's box
  hard_cone: true              # the kinematic cone stays hard in the LP3 fallback

# Bounding boxes handed to GAMMA (get_vehicle_bounding_box_corners etc.).
bounding_box:
  vehicle_front_ext: 1.0
  vehicle_rear_ext: 0.1
  vehicle_side_ext: 0.3        # each side
  pedestrian_size: 0.5         # 0.5 x 0.5 m square

# Lane-edge constraint (cars/bikes): a side is blocked when a lateral probe from the agent hits the
# sidewalk polygon; GAMMA then allows at most max_sideward_speed toward that side.
lane_constraint:
  probe_length: 4.3            # 1.5 + 2.0 + 0.8
  max_sideward_speed: 0.05     # simulation.md B.1 says 0.1; the release's Agent.cpp uses 0.05

# Low-level control of crowd agents (do_control, protocol 2.4): target speed = |GAMMA velocity|
# clipped to [speed - speed_down, min(speed + speed_up, speed_cap)]; pedestrians always clip the
# velocity norm to their preferred speed (sim.control.ped_velocity: no setting). The controller's dt
# is capped at max_dt.
control:
  max_dt: 0.05
  car:
    speed_down: 2.0
    speed_up: 1.0
    speed_cap: 4.0
  bicycle:
    speed_down: 1.5
    speed_up: 1.0
    speed_cap: 2.0
