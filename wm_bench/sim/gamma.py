"""GAMMA velocity step for mixed cars, bicycles and pedestrians (spec/protocol.md 2.3).

Per agent: neighbours from the grid (nearest `max_neighbors` within `neighbor_dist`); attention
(a neighbour ahead along the heading counts within r_front, one behind within r_rear; distances
to the other's box with `attention_to_box`, centre to centre in the release); one ORCA
half-plane per attended neighbour from the velocity obstacle of the Minkowski difference of the
two bounding boxes (or of discs), shifted by the agent's responsibility share; lane-edge
half-planes (hard in the 3-D LP, like obstacle lines); the kinematic cone of +-max_tracking_angle
about the heading (cars; hard in the 3-D LP with `hard_cone`, soft in the release); then RVO2's LP
in the disc of max_speed closest to the preferred velocity. With every flag off and no lane flags
this is exactly `orca.orca_velocities`, bit for bit.

Parameters come from conf/sim/gamma.yaml (`load_gamma_params`); nothing here is a default value.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import yaml
import wm_bench.jitcache  # noqa: F401  (before any @njit: caches keyed on all numba sources)
from numba import njit

from wm_bench.sim.neighbors import all_neighbors
from wm_bench.sim.orca import disc_orca_line, solve_velocity
from wm_bench.sim.polygon_vo import minkowski_diff, polygon_dist_sq, polygon_orca_line
from wm_bench.conf import CONF_DIR
from wm_bench.errors import ValidationError

DEFAULT_CONFIG = CONF_DIR / "sim" / "gamma.yaml"


class AgentKind(IntEnum):
    """GAMMA's type tag; also the row of the per-type parameter table."""

    CAR = 0
    BICYCLE = 1
    PEDESTRIAN = 2


_TYPE_KEYS = ("car", "bicycle", "pedestrian")
_FLOAT_FIELDS = ("neighbor_dist", "time_horizon", "time_horizon_obst", "radius", "max_speed",
                 "untracked_max_speed", "max_tracking_angle", "r_front", "r_rear", "res_dec_rate")


@dataclass(frozen=True)
class GammaFlags:
    """GAMMA's behaviour switches (`Gamma` = all on; all off = ORCA on discs)."""

    polygon: bool = True
    kinematics: bool = True
    responsibility: bool = True
    attention: bool = True
    # Ours (docs/fidelity.md): attention radii measured to the nearest point of the other's box,
    # and the kinematic cone kept hard in the LP3 fallback. Both False = the release.
    attention_to_box: bool = True
    hard_cone: bool = True

    @classmethod
    def off(cls) -> GammaFlags:
        return cls(False, False, False, False, False, False)


@dataclass(frozen=True)
class AgentParams:
    """Per-agent GAMMA parameters, each [N] (float64 unless noted)."""

    radius: np.ndarray
    max_speed: np.ndarray
    neighbor_dist: np.ndarray
    max_neighbors: np.ndarray  # int64
    time_horizon: np.ndarray
    r_front: np.ndarray
    r_rear: np.ndarray
    res_dec_rate: np.ndarray
    tracking_angle: np.ndarray  # rad, half-width of the kinematic cone
    cone: np.ndarray  # bool, whether the kinematic cone applies (cars)


@dataclass(frozen=True)
class GammaParams:
    """The per-type table ([3] arrays indexed by AgentKind) and the shared constants."""

    table: dict[str, np.ndarray]
    kinematic_cone: np.ndarray  # [3] bool
    max_neighbors: np.ndarray  # [3] int64
    flags: GammaFlags
    vehicle_front_ext: float
    vehicle_rear_ext: float
    vehicle_side_ext: float
    pedestrian_size: float
    lane_probe_length: float
    max_sideward_speed: float
    control: Mapping[str, Any]

    @classmethod
    def from_dict(cls, cfg: Mapping[str, Any], source: str = "<config>") -> GammaParams:
        """Build from the mapping of conf/sim/gamma.yaml; missing keys raise ValidationError."""

        def get(node: Mapping[str, Any], key: str, where: str) -> Any:
            if not isinstance(node, Mapping) or key not in node:
                raise ValidationError("missing key", file=source, field=f"{where}{key}",
                                      expected="see conf/sim/gamma.yaml")
            return node[key]

        types = get(cfg, "types", "")
        rows = [get(types, k, "types.") for k in _TYPE_KEYS]
        table = {f: np.array([float(get(r, f, f"types.{k}.")) for r, k in zip(rows, _TYPE_KEYS)])
                 for f in _FLOAT_FIELDS}
        table["max_tracking_angle"] = np.deg2rad(table["max_tracking_angle"])
        flags, box, lane = get(cfg, "flags", ""), get(cfg, "bounding_box", ""), get(cfg, "lane_constraint", "")
        return cls(
            table=table,
            kinematic_cone=np.array([bool(get(r, "kinematic_cone", f"types.{k}."))
                                     for r, k in zip(rows, _TYPE_KEYS)]),
            max_neighbors=np.array([int(get(r, "max_neighbors", f"types.{k}."))
                                    for r, k in zip(rows, _TYPE_KEYS)], dtype=np.int64),
            flags=GammaFlags(*(bool(get(flags, f, "flags.")) for f in
                               ("polygon", "kinematics", "responsibility", "attention", "attention_to_box",
                                "hard_cone"))),
            vehicle_front_ext=float(get(box, "vehicle_front_ext", "bounding_box.")),
            vehicle_rear_ext=float(get(box, "vehicle_rear_ext", "bounding_box.")),
            vehicle_side_ext=float(get(box, "vehicle_side_ext", "bounding_box.")),
            pedestrian_size=float(get(box, "pedestrian_size", "bounding_box.")),
            lane_probe_length=float(get(lane, "probe_length", "lane_constraint.")),
            max_sideward_speed=float(get(lane, "max_sideward_speed", "lane_constraint.")),
            control=dict(get(cfg, "control", "")),
        )

    def for_agents(self, kind: np.ndarray, untracked: np.ndarray | None = None) -> AgentParams:
        """Per-agent parameters for kinds [N]; `untracked` [N] bool agents (the ego) get the
        type's untracked_max_speed, as SUMMIT adds actors the crowd does not control."""
        k = np.asarray(kind, dtype=np.int64)
        t = self.table
        max_speed = t["max_speed"][k]
        if untracked is not None:
            max_speed = np.where(untracked, t["untracked_max_speed"][k], max_speed)
        return AgentParams(
            radius=t["radius"][k], max_speed=max_speed, neighbor_dist=t["neighbor_dist"][k],
            max_neighbors=self.max_neighbors[k], time_horizon=t["time_horizon"][k],
            r_front=t["r_front"][k], r_rear=t["r_rear"][k], res_dec_rate=t["res_dec_rate"][k],
            tracking_angle=t["max_tracking_angle"][k], cone=self.kinematic_cone[k],
        )


def load_gamma_params(path: str | Path = DEFAULT_CONFIG) -> GammaParams:
    """Read conf/sim/gamma.yaml (or another file of the same shape)."""
    with open(path) as f:
        return GammaParams.from_dict(yaml.safe_load(f), source=str(path))


def box_corners(
    positions: np.ndarray,
    headings: np.ndarray,
    length: np.ndarray,
    width: np.ndarray,
    kind: np.ndarray,
    params: GammaParams,
) -> np.ndarray:
    """GAMMA's bounding boxes, counter-clockwise, [N, 4, 2] float64.

    Vehicles: the actual box grown by vehicle_front_ext ahead, vehicle_rear_ext behind and
    vehicle_side_ext on each side; pedestrians: a pedestrian_size square. positions [N, 2],
    headings / length / width [N] (length along the heading).
    """
    ped = np.asarray(kind) == AgentKind.PEDESTRIAN
    half = 0.5 * params.pedestrian_size
    front = np.where(ped, half, 0.5 * length + params.vehicle_front_ext)
    rear = np.where(ped, half, 0.5 * length + params.vehicle_rear_ext)
    side = np.where(ped, half, 0.5 * width + params.vehicle_side_ext)
    # Local corners: rear-right, front-right, front-left, rear-left (counter-clockwise).
    lx = np.stack([-rear, front, front, -rear], axis=1)
    ly = np.stack([-side, -side, side, side], axis=1)
    c, s = np.cos(headings)[:, None], np.sin(headings)[:, None]
    return np.stack([positions[:, :1] + c * lx - s * ly, positions[:, 1:] + s * lx + c * ly], axis=2)


@njit(cache=True, inline="always")
def responsibility_share(rate_self: float, rate_other: float, dist: float) -> float:
    """GAMMA's share of the avoidance taken by self for agents of different types.

    Each side's weight is max(0.1, 1 + 2.5 k - k d) for its res_dec_rate k at distance d.
    """
    r_self = max(0.1, 1.0 + 2.5 * rate_self - rate_self * dist)
    r_other = max(0.1, 1.0 + 2.5 * rate_other - rate_other * dist)
    return r_self / (r_self + r_other)


@njit(cache=True, inline="always")
def _cone_lines(heading: float, angle: float, lines: np.ndarray, m: int) -> None:
    """Rows m, m+1 of lines: two lines through 0 (admissible side on their left) bounding the
    velocity direction to heading +- angle."""
    lines[m, 0], lines[m, 1] = 0.0, 0.0
    lines[m, 2], lines[m, 3] = np.cos(heading - angle), np.sin(heading - angle)
    lines[m + 1, 0], lines[m + 1, 1] = 0.0, 0.0
    lines[m + 1, 2], lines[m + 1, 3] = np.cos(heading - (np.pi - angle)), np.sin(heading - (np.pi - angle))


@njit(cache=True)
def gamma_kernel(
    positions, velocities, pref_velocities, headings, corners, kind, fixed,
    lane_left, lane_right, path_forward,
    radius, max_speed, neighbor_dist, max_neighbors, time_horizon,
    r_front, r_rear, res_dec_rate, tracking_angle, cone,
    max_sideward_speed, time_step, use_polygon, use_kinematics, use_responsibility, use_attention,
    attention_to_box, hard_cone,
):
    """The GAMMA step on arrays; see `gamma_velocities`. Returns ([N, 2] velocities,
    [N] bool whether the agent's program was infeasible and LP3 minimised the violation)."""
    n = positions.shape[0]
    nbr, count = all_neighbors(positions, neighbor_dist, max_neighbors)
    m_max = nbr.shape[1] + 4
    lines = np.empty((m_max, 4))
    proj = np.empty((m_max, 4))
    poly = np.empty((corners.shape[1] * 2, 2))
    out = np.empty((n, 2))
    infeasible = np.zeros(n, dtype=np.bool_)
    res = np.empty(2)
    inv_dt = 1.0 / time_step
    for i in range(n):
        vx, vy = velocities[i, 0], velocities[i, 1]
        if fixed[i]:
            out[i, 0] = vx
            out[i, 1] = vy
            continue
        m = 0
        fx, fy = path_forward[i, 0], path_forward[i, 1]
        f_len = np.sqrt(fx * fx + fy * fy)
        if f_len > 0.0:
            fx, fy = fx / f_len, fy / f_len
            s = max_sideward_speed
            if lane_left[i]:  # at most s toward the left of path_forward
                lines[m, 0], lines[m, 1], lines[m, 2], lines[m, 3] = -fy * s, fx * s, -fx, -fy
                m += 1
            if lane_right[i]:
                lines[m, 0], lines[m, 1], lines[m, 2], lines[m, 3] = fy * s, -fx * s, fx, fy
                m += 1
        with_cone = use_kinematics and cone[i]
        if with_cone and hard_cone:
            # Ours: among the hard lines of LP3, so an infeasible car is never sent backwards or
            # sideways (it cannot reverse, and its speed controller follows |v| whatever the direction).
            _cone_lines(headings[i], tracking_angle[i], lines, m)
            m += 2
        n_obst = m
        hx, hy = np.cos(headings[i]), np.sin(headings[i])
        inv_tau = 1.0 / time_horizon[i]
        for k in range(count[i]):
            j = nbr[i, k]
            rpx = positions[j, 0] - positions[i, 0]
            rpy = positions[j, 1] - positions[i, 1]
            if use_attention:
                reach = r_front[i] if hx * rpx + hy * rpy >= 0.0 else r_rear[i]
                # Ours: to the other's box, so that a long vehicle beside a pedestrian (its centre
                # beyond r_rear while its side is within reach) is not ignored.
                d2 = polygon_dist_sq(corners[j], positions[i, 0], positions[i, 1]) if attention_to_box \
                    else rpx * rpx + rpy * rpy
                if d2 > reach * reach:
                    continue
            resp = 0.5
            if use_responsibility and kind[i] != kind[j]:
                resp = responsibility_share(res_dec_rate[i], res_dec_rate[j],
                                            np.sqrt(rpx * rpx + rpy * rpy))
            if use_polygon:
                k_poly = minkowski_diff(corners[j], corners[i], poly)
                polygon_orca_line(poly, k_poly, vx - velocities[j, 0], vy - velocities[j, 1],
                                  inv_tau, vx, vy, resp, lines[m])
            else:
                disc_orca_line(rpx, rpy, vx - velocities[j, 0], vy - velocities[j, 1],
                               radius[i] + radius[j], inv_tau, inv_dt, vx, vy, resp, lines[m])
            m += 1
        if with_cone and not hard_cone:  # the release: soft in LP3, after the ORCA lines
            _cone_lines(headings[i], tracking_angle[i], lines, m)
            m += 2
        infeasible[i] = solve_velocity(lines, m, n_obst, max_speed[i], pref_velocities[i, 0],
                                       pref_velocities[i, 1], res, proj)
        out[i, 0] = res[0]
        out[i, 1] = res[1]
    return out, infeasible


def gamma_velocities(
    positions: np.ndarray,
    velocities: np.ndarray,
    pref_velocities: np.ndarray,
    headings: np.ndarray,
    corners: np.ndarray,
    kind: np.ndarray,
    params: AgentParams,
    time_step: float,
    *,
    max_sideward_speed: float,
    flags: GammaFlags = GammaFlags(),
    fixed: np.ndarray | None = None,
    lane_left: np.ndarray | None = None,
    lane_right: np.ndarray | None = None,
    path_forward: np.ndarray | None = None,
    return_infeasible: bool = False,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """New velocities of all agents for one GAMMA step, all from the same old state.

    Args:
        positions, velocities, pref_velocities: [N, 2] float64.
        headings: [N] float64 rad (attention and the kinematic cone use it).
        corners: [N, P, 2] float64 counter-clockwise bounding polygons (`box_corners`).
        kind: [N] AgentKind codes; equal codes share responsibility 0.5.
        params: per-agent parameters (`GammaParams.for_agents`).
        time_step: s; the disc model's overlap case leaves the overlap within it.
        max_sideward_speed: m/s allowed toward a blocked lane side (GammaParams field).
        flags: which GAMMA components are on.
        fixed: [N] bool agents whose velocity is kept (the ego); others still avoid them.
        lane_left, lane_right: [N] bool blocked sides; path_forward: [N, 2] route direction
            (a zero vector disables the lane lines of that agent).
        return_infeasible: also return [N] bool, the agents whose constraints could not all be
            met (LP3 then keeps the lane lines, and the kinematic cone with `flags.hard_cone`,
            and minimises the largest violation of the others).

    Returns:
        [N, 2] float64 new velocities (and the infeasible mask if asked).
    """
    n = positions.shape[0]
    no = np.zeros(n, dtype=bool)
    out, infeasible = gamma_kernel(
        np.ascontiguousarray(positions, dtype=np.float64),
        np.ascontiguousarray(velocities, dtype=np.float64),
        np.ascontiguousarray(pref_velocities, dtype=np.float64),
        np.ascontiguousarray(headings, dtype=np.float64),
        np.ascontiguousarray(corners, dtype=np.float64),
        np.ascontiguousarray(kind, dtype=np.int64),
        no if fixed is None else np.ascontiguousarray(fixed, dtype=bool),
        no if lane_left is None else np.ascontiguousarray(lane_left, dtype=bool),
        no if lane_right is None else np.ascontiguousarray(lane_right, dtype=bool),
        np.zeros((n, 2)) if path_forward is None else np.ascontiguousarray(path_forward, dtype=np.float64),
        params.radius, params.max_speed, params.neighbor_dist,
        np.ascontiguousarray(params.max_neighbors, dtype=np.int64), params.time_horizon,
        params.r_front, params.r_rear, params.res_dec_rate, params.tracking_angle,
        np.ascontiguousarray(params.cone, dtype=bool),
        float(max_sideward_speed), float(time_step),
        bool(flags.polygon), bool(flags.kinematics), bool(flags.responsibility), bool(flags.attention),
        bool(flags.attention_to_box), bool(flags.hard_cone),
    )
    return (out, infeasible) if return_infeasible else out
