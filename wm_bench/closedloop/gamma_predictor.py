"""``model=gamma``: the simulator's own GAMMA model used as a predictor (the release's Gamma row).

Every agent of a scene starts from its last observed state (position, velocity, heading; velocity
from the last two observed positions where the data has none) and prefers to keep its current
velocity; GAMMA (conf/sim/gamma.yaml, every behaviour on) then resolves their interactions, all
agents of the scene jointly, in `substeps` steps per frame, positions integrated from the new
velocities and vehicles turning toward them. One mode, probability 1.

Ours: the release's GAMMA-in-DESPOT knew each agent's sampled path intention; here no route is
known (an Observation carries histories only), so the intention is "keep going", and GAMMA adds the
reactive part (yielding, queueing) that constant velocity lacks. It lives in `closedloop` because it
runs the simulator's kernel; the registry names it by its dotted path.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

import wm_bench.jitcache  # noqa: F401  (before any @njit: caches keyed on all numba sources)
from numba import njit

from wm_bench.sim.gamma import AgentKind, gamma_kernel, load_gamma_params
from wm_bench.data.types import ObjectType
from wm_bench.metrics.collisions import DEFAULT_EXTENT
from wm_bench.models.protocol import Observation, Prediction

_KIND = np.full(256, AgentKind.CAR, np.int64)
_KIND[[ObjectType.CYCLIST, ObjectType.MOTORCYCLIST]] = AgentKind.BICYCLE
_KIND[ObjectType.PEDESTRIAN] = AgentKind.PEDESTRIAN
_PED = int(AgentKind.PEDESTRIAN)
# Extents where the data has none: the metrics' defaults of each GAMMA kind's type.
_SIZE = {k: DEFAULT_EXTENT[t] for k, t in ((AgentKind.CAR, ObjectType.VEHICLE), (AgentKind.BICYCLE, ObjectType.CYCLIST),
                                          (AgentKind.PEDESTRIAN, ObjectType.PEDESTRIAN))}
_DEFAULT_LENGTH = np.zeros(max(_SIZE) + 1)
_DEFAULT_WIDTH = np.zeros(max(_SIZE) + 1)
for _k, (_l, _w) in _SIZE.items():
    _DEFAULT_LENGTH[_k], _DEFAULT_WIDTH[_k] = _l, _w


class GammaPredictor:
    """GAMMA forward simulation of every agent of a scene (see the module docstring)."""

    name = "gamma"
    kind = "analytic"
    num_modes = 1

    def __init__(self, frame_dt: float, obs_len: int = 20, fut_len: int = 30, substeps: int = 3,
                 params_path: str | Path | None = None) -> None:
        self.frame_dt, self.obs_len, self.fut_len, self.substeps = float(frame_dt), obs_len, fut_len, int(substeps)
        self.params = load_gamma_params(params_path) if params_path else load_gamma_params()
        # The per-kind parameters (index: AgentKind) that `GammaParams.for_agents` picks from, picked in numba.
        a, p = self.params.for_agents(np.arange(len(AgentKind))), self.params
        self._kind_tables = tuple(np.ascontiguousarray(x) for x in (
            a.radius, a.max_speed, a.neighbor_dist, a.max_neighbors.astype(np.int64), a.time_horizon, a.r_front,
            a.r_rear, a.res_dec_rate, a.tracking_angle, a.cone.astype(np.bool_)))
        self._box = np.array([p.vehicle_front_ext, p.vehicle_rear_ext, p.vehicle_side_ext, p.pedestrian_size])

    def predict(self, obs: Observation) -> Prediction:
        return self.predict_steps(obs, obs.fut_len)

    def predict_steps(self, obs: Observation, steps: int) -> Prediction:
        """The first `steps` future frames only (a search that uses the first point asks for 1).
        Agents never observed stay at the origin."""
        S, N = obs.shape[:2]
        nan = np.full((S, N), np.nan)
        no_size = obs.length is None or obs.width is None
        fut = self._simulate(obs.xy, obs.valid, obs.agent_mask, obs.velocity, obs.heading, obs.object_type,
                             nan if no_size else obs.length, nan if no_size else obs.width, steps)
        return Prediction(fut[:, :, None], np.ones((S, N, 1)))

    def predict_rows(self, xy: np.ndarray, valid: np.ndarray, heading: np.ndarray, velocity: np.ndarray,
                     object_type: np.ndarray, length: np.ndarray, width: np.ndarray, steps: int) -> np.ndarray:
        """[B, R, steps, 2]: `predict_steps` of B scenes that share their R rows' agents (a DESPOT
        search's histories of one step), without building an Observation: xy [B, R, T, 2], valid /
        heading [B, R, T], velocity [B, R, T, 2]; object_type, length, width [R]."""
        ones = np.ones((1, xy.shape[1]), np.bool_)
        return self._simulate(xy, valid, ones, velocity, heading, object_type[None], length[None], width[None], steps)

    def kernel_constants(self) -> tuple:
        """Everything `simulate_scenes` takes after the scenes' arrays and before `out`: the kind tables
        and the GAMMA settings (a numba caller, e.g. the fused DESPOT search, passes them through)."""
        p, f = self.params, self.params.flags
        return (_KIND, _DEFAULT_LENGTH, _DEFAULT_WIDTH, float(self.frame_dt), *self._kind_tables, self._box,
                float(p.max_sideward_speed), self.frame_dt / self.substeps, self.substeps, f.polygon, f.kinematics,
                f.responsibility, f.attention, f.attention_to_box, f.hard_cone)

    def _simulate(self, xy, valid, mask, velocity, heading, object_type, length, width, steps: int) -> np.ndarray:
        """[S, N, steps, 2] of scenes [S, N, T]; mask, object_type, length, width [S or 1, N].

        One numba call for all scenes: a DESPOT search asks for K scenes per expanded node, tens of
        thousands of times an episode, so nothing here may cost Python time per scene or per agent."""
        out = np.zeros((xy.shape[0], xy.shape[1], int(steps), 2))
        c = np.ascontiguousarray
        simulate_scenes(c(xy, dtype=np.float64), c(valid, dtype=np.bool_), c(mask, dtype=np.bool_),
                        c(velocity, dtype=np.float64), c(heading, dtype=np.float64), c(object_type, dtype=np.int64),
                        c(length, dtype=np.float64), c(width, dtype=np.float64), *self.kernel_constants(), out)
        return out


@njit(cache=True)
def simulate_scenes(xy, valid, mask, velocity, heading, object_type, length, width, kind_of, default_length,
                     default_width, frame_dt, k_radius, k_max_speed, k_ndist, k_maxn, k_tau, k_r_front, k_r_rear,
                     k_rdec, k_track, k_cone, box, max_side, dt, substeps, polygon, kinematics, responsibility,
                     attention, to_box, hard_cone, out) -> None:
    """`_prepare`, then `_rollout_scenes` with each agent's kind parameters, into out [S, N, steps, 2]
    (rows never observed untouched)."""
    scene, row, pos, vel, head, kind, ln, wd = _prepare(xy, valid, mask, velocity, heading, object_type, length,
                                                        width, kind_of, default_length, default_width, frame_dt)
    n = scene.size
    if n == 0:
        return
    starts = np.searchsorted(scene, np.arange(xy.shape[0] + 1)).astype(np.int64)
    fut = np.empty((n, out.shape[2], 2))
    _rollout_scenes(starts, row, pos, vel, head, ln, wd, kind, box, k_radius[kind], k_max_speed[kind], k_ndist[kind],
                    k_maxn[kind], k_tau[kind], k_r_front[kind], k_r_rear[kind], k_rdec[kind], k_track[kind],
                    k_cone[kind], max_side, dt, substeps, polygon, kinematics, responsibility, attention, to_box,
                    hard_cone, fut)
    for i in range(n):
        out[scene[i], row[i]] = fut[i]


@njit(cache=True)
def _prepare(xy, valid, mask, velocity, heading, object_type, length, width, kind_of, default_length, default_width,
             frame_dt):
    """Every observed row of every scene (mask, object_type, length, width [S or 1, N]), scene-major: (scene, row) [n] int64 and its last observed
    state: position [n, 2], velocity [n, 2] (the data's, else from the last two observed positions,
    else 0), heading [n] (the data's, else the velocity's), GAMMA kind [n], length, width [n] (the
    data's, else the kind's default)."""
    S, N, T = valid.shape
    one = mask.shape[0] == 1  # mask, object_type, length, width shared by every scene ([1, N])
    n = 0
    for s in range(S):
        for r in range(N):
            if mask[0 if one else s, r]:
                for t in range(T):
                    if valid[s, r, t]:
                        n += 1
                        break
    scene, row, kind = np.empty(n, np.int64), np.empty(n, np.int64), np.empty(n, np.int64)
    pos, vel = np.empty((n, 2)), np.empty((n, 2))
    head, ln, wd = np.empty(n), np.empty(n), np.empty(n)
    i = 0
    for s in range(S):
        o = 0 if one else s
        for r in range(N):
            if not mask[o, r]:
                continue
            last = -1
            for t in range(T - 1, -1, -1):
                if valid[s, r, t]:
                    last = t
                    break
            if last < 0:
                continue
            scene[i], row[i] = s, r
            pos[i, 0], pos[i, 1] = xy[s, r, last, 0], xy[s, r, last, 1]
            vx, vy = velocity[s, r, last, 0], velocity[s, r, last, 1]
            if not (np.isfinite(vx) and np.isfinite(vy)):
                prev = max(last - 1, 0)
                if prev < last and valid[s, r, prev]:
                    vx = (pos[i, 0] - xy[s, r, prev, 0]) / frame_dt
                    vy = (pos[i, 1] - xy[s, r, prev, 1]) / frame_dt
                else:
                    vx, vy = 0.0, 0.0
            vel[i, 0], vel[i, 1] = vx, vy
            h = heading[s, r, last]
            head[i] = h if np.isfinite(h) else np.arctan2(vy, vx)
            k = kind_of[object_type[o, r]]
            kind[i] = k
            ln[i] = length[o, r] if np.isfinite(length[o, r]) else default_length[k]
            wd[i] = width[o, r] if np.isfinite(width[o, r]) else default_width[k]
            i += 1
    return scene, row, pos, vel, head, kind, ln, wd


@njit(cache=True)
def _same_scene(a: int, b: int, n: int, row, pos, vel, heading, length, width, kind) -> bool:
    """Scenes starting at flat rows a and b (n rows each) hold the same agents in the same states."""
    for i in range(n):
        x, y = a + i, b + i
        if (row[x] != row[y] or kind[x] != kind[y] or pos[x, 0] != pos[y, 0] or pos[x, 1] != pos[y, 1]
                or vel[x, 0] != vel[y, 0] or vel[x, 1] != vel[y, 1] or heading[x] != heading[y]
                or length[x] != length[y] or width[x] != width[y]):
            return False
    return True


@njit(cache=True)
def _rollout_scenes(starts, row, pos, vel, heading, length, width, kind, box, radius, max_speed, ndist, maxn, tau,
                    r_front, r_rear, rdec, track, cone, max_side, dt, substeps, polygon, kinematics, responsibility,
                    attention, to_box, hard_cone, out) -> None:
    """`_rollout` of each scene, rows starts[s]:starts[s + 1] of the flat per-agent arrays (in place).

    GAMMA reads only each agent's last state, so scenes whose states are equal (a DESPOT node's K
    scenarios mostly are: they differ only where the ego's noise fired) get the same future: each is
    simulated once and copied, which gives the same numbers as simulating it again."""
    S = starts.size - 1
    same_as = np.full(S, -1, np.int64)
    for s in range(S):  # before any rollout: `_rollout` moves the states in place
        a, n = starts[s], starts[s + 1] - starts[s]
        for u in range(s):
            if same_as[u] < 0 and starts[u + 1] - starts[u] == n and _same_scene(starts[u], a, n, row, pos, vel,
                                                                                heading, length, width, kind):
                same_as[s] = u
                break
    for s in range(S):
        a, b = starts[s], starts[s + 1]
        if a == b or same_as[s] >= 0:
            continue
        _rollout(pos[a:b], vel[a:b], heading[a:b], length[a:b], width[a:b], kind[a:b], box, radius[a:b],
                 max_speed[a:b], ndist[a:b], maxn[a:b], tau[a:b], r_front[a:b], r_rear[a:b], rdec[a:b], track[a:b],
                 cone[a:b], max_side, dt, substeps, polygon, kinematics, responsibility, attention, to_box, hard_cone,
                 out[a:b])
    for s in range(S):
        if same_as[s] >= 0:
            a, u = starts[s], starts[same_as[s]]
            out[a:starts[s + 1]] = out[u:u + starts[s + 1] - a]


@njit(cache=True)
def _rollout(pos, vel, heading, length, width, kind, box, radius, max_speed, ndist, maxn, tau, r_front, r_rear, rdec,
             track, cone, max_side, dt, substeps, polygon, kinematics, responsibility, attention, to_box, hard_cone,
             out) -> None:
    """GAMMA steps of one scene, in place: out [n, steps, 2] positions at each frame. Preferred
    velocity = the initial one; boxes as `gamma.box_corners` (box = front, rear, side, pedestrian)."""
    n = pos.shape[0]
    pref = vel.copy()
    corners = np.empty((n, 4, 2))
    no = np.zeros(n, dtype=np.bool_)
    fwd = np.zeros((n, 2))
    for t in range(out.shape[1]):
        for _ in range(substeps):
            for i in range(n):
                if kind[i] == _PED:
                    fr = re = sd = 0.5 * box[3]
                else:
                    fr, re, sd = 0.5 * length[i] + box[0], 0.5 * length[i] + box[1], 0.5 * width[i] + box[2]
                c, s = np.cos(heading[i]), np.sin(heading[i])
                lx = (-re, fr, fr, -re)
                ly = (-sd, -sd, sd, sd)
                for k in range(4):
                    corners[i, k, 0] = pos[i, 0] + c * lx[k] - s * ly[k]
                    corners[i, k, 1] = pos[i, 1] + s * lx[k] + c * ly[k]
            v, _ = gamma_kernel(pos, vel, pref, heading, corners, kind, no, no, no, fwd, radius, max_speed, ndist, maxn,
                                tau, r_front, r_rear, rdec, track, cone, max_side, dt, polygon, kinematics,
                                responsibility, attention, to_box, hard_cone)
            for i in range(n):
                pos[i, 0] += v[i, 0] * dt
                pos[i, 1] += v[i, 1] * dt
                vel[i, 0], vel[i, 1] = v[i, 0], v[i, 1]
                if np.hypot(v[i, 0], v[i, 1]) > 0.1:
                    heading[i] = np.arctan2(v[i, 1], v[i, 0])
        for i in range(n):
            out[i, t, 0], out[i, t, 1] = pos[i, 0], pos[i, 1]
