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


class GammaPredictor:
    """GAMMA forward simulation of every agent of a scene (see the module docstring)."""

    name = "gamma"
    kind = "analytic"
    num_modes = 1

    def __init__(self, frame_dt: float, obs_len: int = 20, fut_len: int = 30, substeps: int = 3,
                 params_path: str | Path | None = None) -> None:
        self.frame_dt, self.obs_len, self.fut_len, self.substeps = float(frame_dt), obs_len, fut_len, int(substeps)
        self.params = load_gamma_params(params_path) if params_path else load_gamma_params()

    def predict(self, obs: Observation) -> Prediction:
        return self.predict_steps(obs, obs.fut_len)

    def predict_steps(self, obs: Observation, steps: int) -> Prediction:
        """The first `steps` future frames only (a search that uses the first point asks for 1)."""
        S, N = obs.shape[:2]
        out = np.zeros((S, N, 1, steps, 2))
        for s in range(S):
            out[s, :, 0] = self._scene(obs, s, steps)
        return Prediction(out, np.ones((S, N, 1)))

    def _scene(self, obs: Observation, s: int, steps: int) -> np.ndarray:
        """[N, steps, 2] futures of scene s (agents never observed stay at the origin)."""
        valid = obs.valid[s] & obs.agent_mask[s][:, None]
        T = valid.shape[1]
        seen = valid.any(1)
        last = np.where(seen, T - 1 - np.argmax(valid[:, ::-1], axis=1), 0)
        rows = np.flatnonzero(seen)
        fut = np.zeros((obs.shape[1], steps, 2))
        if rows.size == 0:
            return fut
        pos = obs.xy[s, rows, last[rows]].copy()
        vel = obs.velocity[s, rows, last[rows]].copy()
        prev = np.maximum(last[rows] - 1, 0)
        has_prev = valid[rows, prev] & (prev < last[rows])
        diff = (pos - obs.xy[s, rows, prev]) / self.frame_dt
        vel = np.where(np.isfinite(vel).all(-1, keepdims=True), vel, np.where(has_prev[:, None], diff, 0.0))
        heading = obs.heading[s, rows, last[rows]].copy()
        heading = np.where(np.isfinite(heading), heading, np.arctan2(vel[:, 1], vel[:, 0]))
        kind = _KIND[obs.object_type[s, rows].astype(np.int64)]
        length, width = self._sizes(obs, s, rows, kind)
        a, p, f = self.params.for_agents(kind), self.params, self.params.flags
        out = np.empty((rows.size, steps, 2))
        _rollout(np.ascontiguousarray(pos), np.ascontiguousarray(vel), np.ascontiguousarray(heading), length, width,
                 kind, np.array([p.vehicle_front_ext, p.vehicle_rear_ext, p.vehicle_side_ext, p.pedestrian_size]),
                 a.radius, a.max_speed, a.neighbor_dist, np.ascontiguousarray(a.max_neighbors, dtype=np.int64),
                 a.time_horizon, a.r_front, a.r_rear, a.res_dec_rate, a.tracking_angle,
                 np.ascontiguousarray(a.cone, dtype=np.bool_), float(p.max_sideward_speed),
                 self.frame_dt / self.substeps, self.substeps, f.polygon, f.kinematics, f.responsibility, f.attention,
                 f.attention_to_box, f.hard_cone, out)
        fut[rows] = out
        return fut

    @staticmethod
    def _sizes(obs: Observation, s: int, rows: np.ndarray, kind: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        default = np.array([_SIZE[AgentKind(k)] for k in kind]).reshape(-1, 2)
        if obs.length is None or obs.width is None:
            return default[:, 0], default[:, 1]
        length, width = obs.length[s, rows], obs.width[s, rows]
        return (np.where(np.isfinite(length), length, default[:, 0]),
                np.where(np.isfinite(width), width, default[:, 1]))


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
