"""`SimParams` flattened into the constants the numba kernels read (`Consts`, a NamedTuple).

Per-type values are rows of one table ``kt`` [NKT, 3] (columns: car, bicycle, pedestrian; angles in
radians; counts and bit masks stored as floats): a NamedTuple of many small arrays would cost an
atomic reference-count update per array at every kernel call that receives it.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from wm_bench.sim.mapdata import BIKE_ALLOW, CAR_ALLOW
from wm_bench.sim.params import SimParams
from wm_bench.errors import ValidationError

# gamma: the logging policy; constant_velocity: scripted scenes; external: a planner sets the speed command
# (`Simulator.set_ego_command`), the simulator steers by pure pursuit and changes lanes as for gamma.
EGO_POLICIES = ("gamma", "constant_velocity", "external")
POLICY_GAMMA, POLICY_CONSTANT, POLICY_EXTERNAL = 0, 1, 2

# Rows of Consts.kt.
KT_ROWS = ("target", "mean_speed", "speed_jitter", "len_lo", "len_hi", "wid_lo", "wid_hi", "wheelbase_ratio",
           "max_accel", "max_decel", "max_steer", "speed_kp", "speed_ki", "speed_kd", "steer_kp", "clearance",
           "allow", "speed_down", "speed_up", "speed_cap", "g_radius", "g_max_speed", "g_neighbor_dist",
           "g_max_neighbors", "g_time_horizon", "g_r_front", "g_r_rear", "g_res_dec_rate", "g_tracking_angle",
           "g_cone")
(K_TARGET, K_MEAN_SPEED, K_SPEED_JITTER, K_LEN_LO, K_LEN_HI, K_WID_LO, K_WID_HI, K_WHEELBASE_RATIO, K_MAX_ACCEL,
 K_MAX_DECEL, K_MAX_STEER, K_SPEED_KP, K_SPEED_KI, K_SPEED_KD, K_STEER_KP, K_CLEARANCE, K_ALLOW, K_SPEED_DOWN,
 K_SPEED_UP, K_SPEED_CAP, K_G_RADIUS, K_G_MAX_SPEED, K_G_NEIGHBOR_DIST, K_G_MAX_NEIGHBORS, K_G_TIME_HORIZON,
 K_G_R_FRONT, K_G_R_REAR, K_G_RES_DEC_RATE, K_G_TRACKING_ANGLE, K_G_CONE) = range(len(KT_ROWS))


class Consts(NamedTuple):
    dt: float
    control_max_dt: float
    kt: np.ndarray              # [NKT, 3] per-type table (rows KT_ROWS)
    use_polygon: bool
    use_kinematics: bool
    use_responsibility: bool
    use_attention: bool
    attention_to_box: bool
    hard_cone: bool
    box_front: float
    box_rear: float
    box_side: float
    ped_box: float
    probe_length: float
    max_sideward_speed: float
    # paths
    path_min_points: int
    path_interval: float
    cut_radius: float
    target_index: int
    route_ahead: float
    ped_mode: int                # 0 anywhere, 1 junctions
    cross_p: float
    cross_max: float
    junction_p: float
    # spawn and removal
    spawn_radius: float
    keepout: float
    spawn_every: int
    spawn_attempts: int
    spawn_tries: int
    stuck_speed: float
    stuck_duration: float
    # ego
    ego_policy: int
    ego_length: float
    ego_width: float
    ego_wheelbase: float
    ego_max_speed: float
    ego_route_points: int
    ego_spawn_points: int
    ego_accel: float
    ego_decel: float
    ego_kp: float
    ego_ki: float
    ego_kd: float
    ego_gain: float
    ego_decay: float             # integral decay per step
    ego_err_min: float
    ego_err_max: float
    ego_stop_speed: float
    ego_pure_pursuit: bool
    ego_pursuit_distance: float
    ego_steer_kp: float
    ego_steer_scale: float
    ego_max_steer: float         # rad
    lc_enabled: bool
    lc_front: float
    lc_width: float
    lc_keep: float
    lc_lateral: float
    lc_side: float
    lc_back: float
    lc_margin: float


def make_consts(p: SimParams, ego_policy: str) -> Consts:
    if ego_policy not in EGO_POLICIES:
        raise ValidationError(f"ego_policy={ego_policy!r}", file="Simulator", field="ego_policy",
                              expected=" | ".join(EGO_POLICIES))
    types = (p.car, p.bicycle, p.pedestrian)

    def arr(name: str) -> np.ndarray:
        return np.array([float(getattr(t, name)) for t in types])

    g = p.gamma
    ctl = g.control
    lc = p.ego.lane_change
    rows = {
        "target": np.array([p.num_cars, p.num_bikes, p.num_peds], dtype=np.float64),
        "len_lo": np.array([t.length[0] for t in types]), "len_hi": np.array([t.length[1] for t in types]),
        "wid_lo": np.array([t.width[0] for t in types]), "wid_hi": np.array([t.width[1] for t in types]),
        "max_steer": np.deg2rad(arr("max_steer")),
        "allow": np.array([CAR_ALLOW, BIKE_ALLOW, 0], dtype=np.float64),
        "speed_down": np.array([float(ctl["car"]["speed_down"]), float(ctl["bicycle"]["speed_down"]), 0.0]),
        "speed_up": np.array([float(ctl["car"]["speed_up"]), float(ctl["bicycle"]["speed_up"]), 0.0]),
        "speed_cap": np.array([float(ctl["car"]["speed_cap"]), float(ctl["bicycle"]["speed_cap"]), 0.0]),
        "g_max_neighbors": g.max_neighbors.astype(np.float64), "g_cone": g.kinematic_cone.astype(np.float64),
        "g_tracking_angle": g.table["max_tracking_angle"],
    }
    for name in ("mean_speed", "speed_jitter", "wheelbase_ratio", "max_accel", "max_decel", "speed_kp", "speed_ki",
                 "speed_kd", "steer_kp", "clearance"):
        rows[name] = arr(name)
    for name in ("radius", "max_speed", "neighbor_dist", "time_horizon", "r_front", "r_rear", "res_dec_rate"):
        rows["g_" + name] = g.table[name]
    return Consts(
        dt=float(p.dt), control_max_dt=float(ctl["max_dt"]),
        kt=np.ascontiguousarray(np.stack([np.asarray(rows[r], dtype=np.float64) for r in KT_ROWS])),
        use_polygon=bool(g.flags.polygon), use_kinematics=bool(g.flags.kinematics),
        use_responsibility=bool(g.flags.responsibility), use_attention=bool(g.flags.attention),
        attention_to_box=bool(g.flags.attention_to_box), hard_cone=bool(g.flags.hard_cone),
        box_front=g.vehicle_front_ext, box_rear=g.vehicle_rear_ext, box_side=g.vehicle_side_ext,
        ped_box=g.pedestrian_size, probe_length=g.lane_probe_length, max_sideward_speed=g.max_sideward_speed,
        path_min_points=int(p.path_min_points), path_interval=float(p.path_interval),
        cut_radius=float(p.path_cut_radius), target_index=int(p.vehicle_target_index),
        route_ahead=float(p.route_ahead), ped_mode=0 if p.ped_crossing == "anywhere" else 1,
        cross_p=float(p.cross_probability), cross_max=float(p.cross_max_distance),
        junction_p=float(p.junction_cross_probability),
        spawn_radius=float(p.spawn_radius), keepout=float(p.keepout_half), spawn_every=int(p.spawn_every),
        spawn_attempts=int(p.spawn_attempts), spawn_tries=int(p.spawn_tries),
        stuck_speed=float(p.stuck_speed), stuck_duration=float(p.stuck_duration),
        ego_policy=EGO_POLICIES.index(ego_policy), ego_length=float(p.ego.length), ego_width=float(p.ego.width),
        ego_wheelbase=float(p.ego.wheelbase), ego_max_speed=float(p.ego.max_speed),
        ego_route_points=int(p.ego.route_points), ego_spawn_points=int(p.ego.spawn_route_points),
        ego_accel=float(p.ego.max_accel), ego_decel=float(p.ego.max_decel), ego_kp=float(p.ego.speed_kp),
        ego_ki=float(p.ego.speed_ki), ego_kd=float(p.ego.speed_kd), ego_gain=float(p.ego.speed_gain),
        # The release decays the integral once per ego update (decay_period s of sim-time).
        ego_decay=float(p.ego.integral_decay ** (p.dt / p.ego.decay_period)),
        ego_err_min=float(p.ego.error_min), ego_err_max=float(p.ego.error_max),
        ego_stop_speed=float(p.ego.stop_speed), ego_pure_pursuit=p.ego.steering == "pure_pursuit",
        ego_pursuit_distance=float(p.ego.pursuit_distance), ego_steer_kp=float(p.ego.steer_kp),
        ego_steer_scale=float(p.ego.steer_scale), ego_max_steer=float(np.deg2rad(p.ego.max_steer)),
        lc_enabled=bool(lc.enabled), lc_front=float(lc.front_length), lc_width=float(lc.box_width),
        lc_keep=float(lc.keep_if_clear), lc_lateral=float(lc.lateral), lc_side=float(lc.side_length),
        lc_back=float(lc.side_back), lc_margin=float(lc.margin),
    )
