"""ORCA (RVO2) velocity step in numba, on structure-of-arrays agent state.

Follows RVO2's Agent::computeNewVelocity for agent-agent constraints (no static obstacles): one
ORCA half-plane per neighbour from the velocity obstacle truncated at the time horizon (the
cut-off circle or a leg), the time step's cut-off circle when the discs already overlap, then the
incremental 2-D LP (`linear_program2`) and, when it is infeasible, the 3-D LP that minimises the
largest violation (`linear_program3`). Branches and RVO_EPSILON follow RVO2 so results agree with
pyrvo to float32 rounding; we compute in float64.

A line is a row [point_x, point_y, dir_x, dir_y] of a lines array [M, 4]; the admissible
half-plane lies to the left of the direction. GAMMA (gamma.py) builds more lines and reuses the
same solvers.
"""

from __future__ import annotations

import numpy as np
import wm_bench.jitcache  # noqa: F401  (before any @njit: caches keyed on all numba sources)
from numba import njit

from wm_bench.sim.neighbors import all_neighbors

RVO_EPSILON = 1e-5


@njit(cache=True, inline="always")
def _det(ax: float, ay: float, bx: float, by: float) -> float:
    return ax * by - ay * bx


@njit(cache=True, inline="always")
def linear_program1(
    lines: np.ndarray,
    line_no: int,
    radius: float,
    opt_x: float,
    opt_y: float,
    direction_opt: bool,
    result: np.ndarray,
) -> bool:
    """Best point on line `line_no` inside the speed disc and lines [0, line_no).

    Writes result [2] and returns True, or returns False (result untouched) when infeasible.
    """
    px, py, dx, dy = lines[line_no, 0], lines[line_no, 1], lines[line_no, 2], lines[line_no, 3]
    dot = px * dx + py * dy
    disc = dot * dot + radius * radius - (px * px + py * py)
    if disc < 0.0:
        return False  # the speed disc lies wholly outside this line's half-plane
    sq = np.sqrt(disc)
    t_left = -dot - sq
    t_right = -dot + sq
    for i in range(line_no):
        denom = _det(dx, dy, lines[i, 2], lines[i, 3])
        numer = _det(lines[i, 2], lines[i, 3], px - lines[i, 0], py - lines[i, 1])
        if abs(denom) <= RVO_EPSILON:
            if numer < 0.0:
                return False  # (almost) parallel and on the wrong side
            continue
        t = numer / denom
        if denom >= 0.0:
            t_right = min(t_right, t)
        else:
            t_left = max(t_left, t)
        if t_left > t_right:
            return False
    if direction_opt:
        t = t_right if opt_x * dx + opt_y * dy > 0.0 else t_left
    else:
        t = dx * (opt_x - px) + dy * (opt_y - py)
        if t < t_left:
            t = t_left
        elif t > t_right:
            t = t_right
    result[0] = px + t * dx
    result[1] = py + t * dy
    return True


@njit(cache=True, inline="always")
def linear_program2(
    lines: np.ndarray,
    n_lines: int,
    radius: float,
    opt_x: float,
    opt_y: float,
    direction_opt: bool,
    result: np.ndarray,
) -> int:
    """Point of the speed disc satisfying lines [0, n_lines) closest to opt (or furthest along it).

    Writes result [2]; returns n_lines on success, else the index of the first line that could
    not be satisfied (result then holds the optimum of the lines before it).
    """
    if direction_opt:
        result[0] = opt_x * radius  # opt is a unit direction here
        result[1] = opt_y * radius
    elif opt_x * opt_x + opt_y * opt_y > radius * radius:
        norm = np.sqrt(opt_x * opt_x + opt_y * opt_y)
        result[0] = opt_x / norm * radius
        result[1] = opt_y / norm * radius
    else:
        result[0] = opt_x
        result[1] = opt_y
    for i in range(n_lines):
        if _det(lines[i, 2], lines[i, 3], lines[i, 0] - result[0], lines[i, 1] - result[1]) > 0.0:
            rx, ry = result[0], result[1]
            if not linear_program1(lines, i, radius, opt_x, opt_y, direction_opt, result):
                result[0] = rx
                result[1] = ry
                return i
    return n_lines


@njit(cache=True, inline="always")
def linear_program3(
    lines: np.ndarray,
    n_lines: int,
    n_obst_lines: int,
    begin_line: int,
    radius: float,
    result: np.ndarray,
    proj: np.ndarray,
) -> None:
    """Minimise the largest violation of lines [n_obst_lines, n_lines), keeping [0, n_obst_lines) hard.

    Starts from the LP2 result left in `result` [2] at its failing line `begin_line`; `proj`
    [>= n_lines, 4] is scratch space.
    """
    distance = 0.0
    for i in range(begin_line, n_lines):
        pix, piy, dix, diy = lines[i, 0], lines[i, 1], lines[i, 2], lines[i, 3]
        if _det(dix, diy, pix - result[0], piy - result[1]) > distance:
            m = 0
            for j in range(n_obst_lines):
                proj[m, :] = lines[j, :]
                m += 1
            for j in range(n_obst_lines, i):
                pjx, pjy, djx, djy = lines[j, 0], lines[j, 1], lines[j, 2], lines[j, 3]
                determinant = _det(dix, diy, djx, djy)
                if abs(determinant) <= RVO_EPSILON:
                    if dix * djx + diy * djy > 0.0:
                        continue  # same direction: line j is implied
                    qx = 0.5 * (pix + pjx)
                    qy = 0.5 * (piy + pjy)
                else:
                    s = _det(djx, djy, pix - pjx, piy - pjy) / determinant
                    qx = pix + s * dix
                    qy = piy + s * diy
                ex = djx - dix
                ey = djy - diy
                norm = np.sqrt(ex * ex + ey * ey)
                proj[m, 0] = qx
                proj[m, 1] = qy
                proj[m, 2] = ex / norm
                proj[m, 3] = ey / norm
                m += 1
            rx, ry = result[0], result[1]
            if linear_program2(proj, m, radius, -diy, dix, True, result) < m:
                # Cannot happen in exact arithmetic (the old result is feasible): keep it.
                result[0] = rx
                result[1] = ry
            distance = _det(dix, diy, pix - result[0], piy - result[1])


@njit(cache=True, inline="always")
def solve_velocity(
    lines: np.ndarray,
    n_lines: int,
    n_obst_lines: int,
    max_speed: float,
    pref_x: float,
    pref_y: float,
    result: np.ndarray,
    proj: np.ndarray,
) -> bool:
    """RVO2's solve: LP2 towards the preferred velocity, LP3 from its failing line if infeasible.

    Writes result [2]; returns whether LP2 was infeasible (LP3 was used).
    """
    fail = linear_program2(lines, n_lines, max_speed, pref_x, pref_y, False, result)
    if fail < n_lines:
        linear_program3(lines, n_lines, n_obst_lines, fail, max_speed, result, proj)
        return True
    return False


@njit(cache=True, inline="always")
def disc_orca_line(
    rel_px: float,
    rel_py: float,
    rel_vx: float,
    rel_vy: float,
    combined_radius: float,
    inv_time_horizon: float,
    inv_time_step: float,
    vx: float,
    vy: float,
    resp: float,
    out: np.ndarray,
) -> None:
    """ORCA line of a disc neighbour (RVO2's construction), written into out [4].

    rel_p = p_other - p_self, rel_v = v_self - v_other; the line passes through v + resp * u.
    """
    dist_sq = rel_px * rel_px + rel_py * rel_py
    r_sq = combined_radius * combined_radius
    if dist_sq > r_sq:
        wx = rel_vx - inv_time_horizon * rel_px
        wy = rel_vy - inv_time_horizon * rel_py
        w_len_sq = wx * wx + wy * wy
        dot1 = wx * rel_px + wy * rel_py
        if dot1 < 0.0 and dot1 * dot1 > r_sq * w_len_sq:
            # Closest boundary point is on the cut-off circle.
            w_len = np.sqrt(w_len_sq)
            ux_, uy_ = wx / w_len, wy / w_len
            dx, dy = uy_, -ux_
            k = combined_radius * inv_time_horizon - w_len
            ux, uy = k * ux_, k * uy_
        else:
            leg = np.sqrt(dist_sq - r_sq)
            if _det(rel_px, rel_py, wx, wy) > 0.0:
                dx = (rel_px * leg - rel_py * combined_radius) / dist_sq
                dy = (rel_px * combined_radius + rel_py * leg) / dist_sq
            else:
                dx = -(rel_px * leg + rel_py * combined_radius) / dist_sq
                dy = -(-rel_px * combined_radius + rel_py * leg) / dist_sq
            dot2 = rel_vx * dx + rel_vy * dy
            ux = dot2 * dx - rel_vx
            uy = dot2 * dy - rel_vy
    else:
        # Already overlapping: leave the overlap within one time step.
        wx = rel_vx - inv_time_step * rel_px
        wy = rel_vy - inv_time_step * rel_py
        w_len = np.sqrt(wx * wx + wy * wy)
        ux_, uy_ = wx / w_len, wy / w_len
        dx, dy = uy_, -ux_
        k = combined_radius * inv_time_step - w_len
        ux, uy = k * ux_, k * uy_
    out[0] = vx + resp * ux
    out[1] = vy + resp * uy
    out[2] = dx
    out[3] = dy


@njit(cache=True, inline="always")
def agent_lines(
    i: int,
    positions: np.ndarray,
    velocities: np.ndarray,
    radius: np.ndarray,
    time_horizon: np.ndarray,
    inv_time_step: float,
    neighbors: np.ndarray,
    count: int,
    lines: np.ndarray,
) -> None:
    """ORCA lines of agent i against its neighbours [count] (equal shares), into lines[:count]."""
    inv_tau = 1.0 / time_horizon[i]
    vx, vy = velocities[i, 0], velocities[i, 1]
    for k in range(count):
        j = neighbors[k]
        disc_orca_line(
            positions[j, 0] - positions[i, 0], positions[j, 1] - positions[i, 1],
            vx - velocities[j, 0], vy - velocities[j, 1],
            radius[i] + radius[j], inv_tau, inv_time_step, vx, vy, 0.5, lines[k],
        )


@njit(cache=True)
def orca_velocities(
    positions: np.ndarray,
    velocities: np.ndarray,
    pref_velocities: np.ndarray,
    radius: np.ndarray,
    max_speed: np.ndarray,
    neighbor_dist: np.ndarray,
    max_neighbors: np.ndarray,
    time_horizon: np.ndarray,
    time_step: float,
) -> np.ndarray:
    """New velocities of all agents for one step, all computed from the same old state.

    Args:
        positions, velocities, pref_velocities: [N, 2] float64.
        radius, max_speed, neighbor_dist, time_horizon: [N] float64.
        max_neighbors: [N] int64.
        time_step: s, used for the cut-off circle of overlapping agents.

    Returns:
        [N, 2] float64 new velocities.
    """
    n = positions.shape[0]
    nbr, count = all_neighbors(positions, neighbor_dist, max_neighbors)
    m_max = max(nbr.shape[1], 1)
    lines = np.empty((m_max, 4))
    proj = np.empty((m_max, 4))
    out = np.empty((n, 2))
    res = np.empty(2)
    inv_dt = 1.0 / time_step
    for i in range(n):
        agent_lines(i, positions, velocities, radius, time_horizon, inv_dt, nbr[i], count[i], lines)
        solve_velocity(lines, count[i], 0, max_speed[i], pref_velocities[i, 0],
                       pref_velocities[i, 1], res, proj)
        out[i, 0] = res[0]
        out[i, 1] = res[1]
    return out


@njit(cache=True)
def orca_step(
    positions: np.ndarray,
    velocities: np.ndarray,
    pref_velocities: np.ndarray,
    radius: np.ndarray,
    max_speed: np.ndarray,
    neighbor_dist: np.ndarray,
    max_neighbors: np.ndarray,
    time_horizon: np.ndarray,
    time_step: float,
):
    """One RVO2 doStep: new velocities for all, then pos += v * dt.

    Returns:
        (positions [N, 2], velocities [N, 2]) after the step; the inputs are not modified.
    """
    v = orca_velocities(positions, velocities, pref_velocities, radius, max_speed,
                        neighbor_dist, max_neighbors, time_horizon, time_step)
    p = positions + v * time_step
    return p, v
