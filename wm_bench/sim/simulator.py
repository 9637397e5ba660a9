"""The reactive simulator: SUMMIT's GAMMA crowd around an ego, stepped at 1/30 s (protocol 2.1-2.6).

One step (`_step`, numba, no Python per agent): path upkeep of every agent (resize, cut, resize;
a crowd agent whose path cannot grow is removed), the ego's lane decision, lane-edge probes (a
4.3 m segment to each side of a car or bike against the sidewalk rings: SUMMIT's
`get_lane_constraints`), preferred velocities, one joint GAMMA step (`gamma.gamma_kernel`), low-
level control and kinematics, removal, and every `spawn_every` steps a spawn tick. `step(n)` runs n
of them in one call, with n x `uniforms_per_step` uniforms drawn beforehand from the simulator's
PCG64 generator, so a snapshot between steps captures all randomness in the generator's state.

Ego policies: ``gamma`` (the logging policy): the ego is one more GAMMA agent with its own preferred
velocity (6 m/s toward path point 5); its speed command is its GAMMA speed, its steering pure
pursuit along the path (``ego.steering``), and it changes lanes as the release does. ``constant_velocity``
(scripted scenes): the ego keeps its velocity, which GAMMA holds fixed while the crowd avoids it.
``external`` (the closed loop): a planner sets the ego's speed command (`set_ego_command`), held
until its next call; steering, lane changes and the crowd's view of the ego are as for ``gamma``.

The release runs GAMMA at ~40 Hz and control at ~20 Hz of sim-time on a 30 Hz tick; we run both on
every tick (1/30 s).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import wm_bench.jitcache  # noqa: F401  (before any @njit: caches keyed on all numba sources)
from numba import njit

from wm_bench.sim.consts import (K_ALLOW, K_G_CONE, K_G_MAX_NEIGHBORS, K_G_MAX_SPEED, K_G_NEIGHBOR_DIST,
                                        K_G_R_FRONT, K_G_R_REAR, K_G_RADIUS, K_G_RES_DEC_RATE, K_G_TIME_HORIZON,
                                        K_G_TRACKING_ANGLE, K_MAX_ACCEL, K_MAX_DECEL, K_MAX_STEER, K_SPEED_CAP,
                                        K_SPEED_DOWN, K_SPEED_KD, K_SPEED_KI, K_SPEED_KP, K_SPEED_UP, K_STEER_KP,
                                        K_TARGET,
                                        POLICY_CONSTANT, POLICY_EXTERNAL, make_consts)
from wm_bench.sim.control import (bicycle_step, crowd_steer, crowd_target_speed, ego_speed_pid, ego_steer,
                                         pedal, ped_velocity, pure_pursuit, speed_pid)
from wm_bench.sim.ego import ego_pref_velocity, spawn_ego, update_lane
from wm_bench.sim.gamma import gamma_kernel
from wm_bench.sim.mapdata import map_data
from wm_bench.sim.params import SimParams
from wm_bench.sim.paths import (crossing_segments, end_crossing, grow_path, refresh_path_xy, update_path,
                                       upkeep_fast)
from wm_bench.sim.raster import RAS_MARGIN, raster_at, segment_hits
from wm_bench.sim.spawn import remove_agents, spawn_tick
from wm_bench.sim.world import (EGO, F_HEADING, F_INTEG, F_LAST_ERR, F_LENGTH, F_PREF_SPEED, F_SPEED,
                                       F_STEER, F_VX, F_VY, F_WHEELBASE, F_WIDTH, F_X, F_Y, G_EGO_CMD, G_TIME, GI_AGENT_STEPS,
                                       GI_EGO_DONE, GI_EGO_OFFROAD, GI_MAX_DRAWS, GI_REM_PATH, GI_STEP, I_ACTIVE,
                                       I_CROSS, I_HAS_ERR, I_ID, I_KIND, I_PATH_LEN, I_PLAN_LEN, KIND_PED,
                                       OBJECT_TYPE, WorldState, from_sim_state, to_sim_state)
from wm_bench.data.maps.lane_graph import NO_LANE, LaneGraph
from wm_bench.data.scenario import SimState
from wm_bench.errors import MapError

EGO_SPAWN_TRIES = 200


@dataclass(frozen=True)
class WorldFrame:
    """What a recorder sees of the world at one instant; M agents including the ego ([M] arrays)."""

    time: float
    agent_id: np.ndarray    # int64, unique for the whole episode
    object_type: np.ndarray  # int8 ObjectType
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    length: np.ndarray      # actual extents (not GAMMA's grown boxes)
    width: np.ndarray
    ego_row: int
    lane: np.ndarray        # int32 lane of path point 0; NO_LANE for pedestrians
    # [M, 4] float64 (x0, y0, x1, y1): the mid-block road crossing a pedestrian is on, from the
    # decision to cross until it is off the road on the far side (`paths.crossing_segments`); NaN
    # for everyone else.
    crossing: np.ndarray | None = None


class RoutePlans(NamedTuple):
    """The agents' plans at one instant (`Simulator.route_plans`). M = agents of the frame."""

    lane_ids: np.ndarray  # [L] str, the graph's lane ids
    plan: np.ndarray      # [M, Q] int64 lane indices (a copy)
    n: np.ndarray         # [M] plan lengths; 0 for pedestrians (no lanes)

    def routes(self, rows: np.ndarray) -> tuple[tuple[str, ...], ...]:
        """Lane ids of the routes of the agents in `rows`."""
        return tuple(tuple(self.lane_ids[self.plan[r, :self.n[r]]].tolist()) for r in np.asarray(rows, np.int64))


@njit(cache=True)
def _corners(x, y, h, length, width, ped, c, out) -> None:
    """GAMMA's box (`gamma.box_corners`): counter-clockwise from rear-right."""
    if ped:
        front = rear = side = 0.5 * c.ped_box
    else:
        front, rear, side = 0.5 * length + c.box_front, 0.5 * length + c.box_rear, 0.5 * width + c.box_side
    ch, sh = np.cos(h), np.sin(h)
    lx = (-rear, front, front, -rear)
    ly = (-side, -side, side, side)
    for k in range(4):
        out[k, 0] = x + ch * lx[k] - sh * ly[k]
        out[k, 1] = y + sh * lx[k] + ch * ly[k]


@njit(cache=True)
def _unit_to(px, py, qx, qy, scale) -> tuple[float, float]:
    dx, dy = qx - px, qy - py
    n = np.hypot(dx, dy)
    return (0.0, 0.0) if n == 0.0 else (scale * dx / n, scale * dy / n)


@njit(cache=True)
def gamma_inputs(w, m, c, rows):
    """The GAMMA inputs (`gamma.gamma_kernel`'s first 20 arguments) of the agents in slots `rows` [n]:
    boxes, preferred velocities and path directions as the crowd's step uses them, lane-edge probes."""
    f, ii, kt, wk = w.f, w.ii, c.kt, m.walks
    n = rows.shape[0]
    pos, vel, pref, fwd = np.empty((n, 2)), np.empty((n, 2)), np.empty((n, 2)), np.zeros((n, 2))
    heading, corners, kind = np.empty(n), np.empty((n, 4, 2)), np.empty(n, dtype=np.int64)
    fixed, lane_l, lane_r = np.zeros(n, dtype=np.bool_), np.zeros(n, dtype=np.bool_), np.zeros(n, dtype=np.bool_)
    radius, max_speed, ndist, tau = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    r_front, r_rear, rdec, track = np.empty(n), np.empty(n), np.empty(n), np.empty(n)
    maxn, cone = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.bool_)
    L = c.probe_length
    seg, seg_off, seg_items, seg_origin = wk.seg, wk.seg_off, wk.seg_items, wk.seg_origin
    seg_cell, seg_nx, seg_ny = wk.seg_cell, wk.seg_shape[0], wk.seg_shape[1]
    for r in range(n):
        a = rows[r]
        k = ii[I_KIND, a]
        x, y, h = f[F_X, a], f[F_Y, a], f[F_HEADING, a]
        pos[r, 0], pos[r, 1], vel[r, 0], vel[r, 1], heading[r], kind[r] = x, y, f[F_VX, a], f[F_VY, a], h, k
        _corners(x, y, h, f[F_LENGTH, a], f[F_WIDTH, a], k == KIND_PED, c, corners[r])
        radius[r], max_speed[r], ndist[r] = kt[K_G_RADIUS, k], kt[K_G_MAX_SPEED, k], kt[K_G_NEIGHBOR_DIST, k]
        tau[r], r_front[r], r_rear[r] = kt[K_G_TIME_HORIZON, k], kt[K_G_R_FRONT, k], kt[K_G_R_REAR, k]
        rdec[r], track[r] = kt[K_G_RES_DEC_RATE, k], kt[K_G_TRACKING_ANGLE, k]
        maxn[r], cone[r] = int(kt[K_G_MAX_NEIGHBORS, k]), kt[K_G_CONE, k] != 0.0
        p = w.path_xy[a]
        if k == KIND_PED:
            pref[r, 0], pref[r, 1] = _unit_to(x, y, p[0, 0], p[0, 1], f[F_PREF_SPEED, a])
            continue
        np_ = ii[I_PATH_LEN, a]
        if np_ >= 2:
            fwd[r, 0], fwd[r, 1] = _unit_to(p[0, 0], p[0, 1], p[1, 0], p[1, 1], 1.0)
        t = min(c.target_index, np_ - 1)
        if a == EGO:
            fixed[r] = c.ego_policy == POLICY_CONSTANT
            pref[r, 0], pref[r, 1] = ego_pref_velocity(w, c)
            px, py = -np.sin(h), np.cos(h)  # the ego probes across its own heading
        else:
            pref[r, 0], pref[r, 1] = _unit_to(x, y, p[t, 0], p[t, 1], f[F_PREF_SPEED, a])
            px, py = -fwd[r, 1], fwd[r, 0]
        lane_l[r] = segment_hits(x, y, x + L * px, y + L * py, seg, seg_off, seg_items, seg_origin, seg_cell,
                                 seg_nx, seg_ny)
        lane_r[r] = segment_hits(x, y, x - L * px, y - L * py, seg, seg_off, seg_items, seg_origin, seg_cell,
                                 seg_nx, seg_ny)
    return (pos, vel, pref, heading, corners, kind, fixed, lane_l, lane_r, fwd, radius, max_speed, ndist, maxn, tau,
            r_front, r_rear, rdec, track, cone)


@njit(cache=True)
def _step(w, m, c, pool) -> None:
    cur = np.zeros(1, dtype=np.int64)
    C = w.ii.shape[1]
    f, ii, kt = w.f, w.ii, c.kt
    ln, wk, rs = m.lanes, m.walks, m.raster
    # 1. Paths (the common case without a map lookup first: see `paths.upkeep_fast`).
    path_xy, path_ref, path_s, plan, length = w.path_xy, w.path_ref, w.path_s, w.plan, ln.length
    for a in range(C):
        if ii[I_ACTIVE, a] == 0:
            continue
        if ii[I_CROSS, a] != 0:
            end_crossing(w, rs, c, a)
        n_min = c.ego_route_points if a == EGO else c.path_min_points
        state = upkeep_fast(path_xy, path_ref, path_s, plan, ii, length, a, f[F_X, a], f[F_Y, a], n_min,
                            c.cut_radius, c.route_ahead)
        if state == 0:
            continue
        allow = int(kt[K_ALLOW, ii[I_KIND, a]])
        if state == 1:
            ok = grow_path(w, ln, wk, rs, c, a, n_min, allow, pool, cur)
        else:
            ok = update_path(w, ln, wk, rs, c, a, f[F_X, a], f[F_Y, a], n_min, allow, pool, cur)
        if not ok and a == EGO:
            w.gi[GI_EGO_DONE] = 1
        elif not ok:
            ii[I_ACTIVE, a] = 0
            w.gi[GI_REM_PATH] += 1
    if c.ego_policy != POLICY_CONSTANT and c.lc_enabled and w.gi[GI_EGO_DONE] == 0:
        update_lane(w, m, c, pool, cur)
    # 2. One joint GAMMA step of the live agents (rows in slot order).
    n = 0
    for a in range(C):
        n += ii[I_ACTIVE, a] != 0
    rows = np.empty(n, dtype=np.int64)
    n = 0
    for a in range(C):
        if ii[I_ACTIVE, a] != 0:
            rows[n] = a
            n += 1
    (pos, vel, pref, heading, corners, kind, fixed, lane_l, lane_r, fwd, radius, max_speed, ndist, maxn, tau,
     r_front, r_rear, rdec, track, cone) = gamma_inputs(w, m, c, rows)
    v_new, _ = gamma_kernel(pos, vel, pref, heading, corners, kind, fixed, lane_l, lane_r, fwd, radius, max_speed,
                            ndist, maxn, tau, r_front, r_rear, rdec, track, cone, c.max_sideward_speed, c.dt,
                            c.use_polygon, c.use_kinematics, c.use_responsibility, c.use_attention,
                            c.attention_to_box, c.hard_cone)
    # 3. Control and kinematics.
    dt = c.dt
    dtc = min(dt, c.control_max_dt)
    for r in range(n):
        a = rows[r]
        k = ii[I_KIND, a]
        gx, gy = v_new[r, 0], v_new[r, 1]
        x, y, h, v = f[F_X, a], f[F_Y, a], f[F_HEADING, a], f[F_SPEED, a]
        if k == KIND_PED:
            vx, vy = ped_velocity(gx, gy, f[F_PREF_SPEED, a])
            f[F_X, a], f[F_Y, a], f[F_VX, a], f[F_VY, a] = x + vx * dt, y + vy * dt, vx, vy
            f[F_SPEED, a] = np.hypot(vx, vy)
            if f[F_SPEED, a] > 1e-3:
                f[F_HEADING, a] = np.arctan2(vy, vx)
            continue
        if a == EGO:
            if c.ego_policy == POLICY_CONSTANT:
                f[F_X, a], f[F_Y, a] = x + f[F_VX, a] * dt, y + f[F_VY, a] * dt
                continue
            # A finished ego (its route ends) stops: the release ends the episode there.
            own = w.g[G_EGO_CMD] if c.ego_policy == POLICY_EXTERNAL else np.hypot(gx, gy)
            cmd = 0.0 if w.gi[GI_EGO_DONE] else min(own, c.ego_max_speed)
            u, integ, err, has, stop = ego_speed_pid(cmd, v, f[F_INTEG, a], f[F_LAST_ERR, a], ii[I_HAS_ERR, a] != 0,
                                                     c.ego_kp, c.ego_ki, c.ego_kd, c.ego_gain, c.ego_decay,
                                                     c.ego_err_min, c.ego_err_max, c.ego_stop_speed, dtc)
            accel = -c.ego_decel if stop else pedal(u, c.ego_accel, c.ego_decel)
            if c.ego_pure_pursuit:
                steer = pure_pursuit(x, y, h, f[F_WHEELBASE, a], w.path_xy[a], ii[I_PATH_LEN, a],
                                     c.ego_pursuit_distance, c.ego_steer_scale, c.ego_max_steer)
            else:
                steer = ego_steer(gx, gy, h, c.ego_steer_kp, c.ego_steer_scale, c.ego_max_steer)
        else:
            target = crowd_target_speed(np.hypot(gx, gy), v, kt[K_SPEED_DOWN, k], kt[K_SPEED_UP, k],
                                        kt[K_SPEED_CAP, k])
            u, integ, err = speed_pid(target, v, f[F_INTEG, a], f[F_LAST_ERR, a], ii[I_HAS_ERR, a] != 0,
                                      kt[K_SPEED_KP, k], kt[K_SPEED_KI, k], kt[K_SPEED_KD, k], dtc)
            has = True
            accel = pedal(u, kt[K_MAX_ACCEL, k], kt[K_MAX_DECEL, k])
            steer = crowd_steer(gx, gy, h, kt[K_STEER_KP, k], kt[K_MAX_STEER, k])
        f[F_INTEG, a], f[F_LAST_ERR, a], ii[I_HAS_ERR, a], f[F_STEER, a] = integ, err, 1 if has else 0, steer
        x, y, h, v, vx, vy = bicycle_step(x, y, h, v, steer, accel, f[F_WHEELBASE, a], dt)
        f[F_X, a], f[F_Y, a], f[F_HEADING, a], f[F_SPEED, a], f[F_VX, a], f[F_VY, a] = x, y, h, v, vx, vy
    w.g[G_TIME] += dt
    w.gi[GI_STEP] += 1
    w.gi[GI_AGENT_STEPS] += n
    ex, ey = f[F_X, EGO], f[F_Y, EGO]
    if not (m.bounds[0] <= ex <= m.bounds[2] and m.bounds[1] <= ey <= m.bounds[3]):
        w.gi[GI_EGO_DONE] = 1
    elif not raster_at(rs.ras, rs.origin[0], rs.origin[1], rs.cell, ex, ey, RAS_MARGIN):
        # Ours: an ego off the road (a hairpin taken too fast) ends the episode, like leaving the map.
        w.gi[GI_EGO_DONE] = 1
        w.gi[GI_EGO_OFFROAD] = 1
    # 4. Removal every step, spawn every spawn_every steps.
    remove_agents(w, m, c)
    if w.gi[GI_STEP] % c.spawn_every == 0:
        spawn_tick(w, m, c, c.spawn_attempts, pool, cur)
    w.gi[GI_MAX_DRAWS] = max(w.gi[GI_MAX_DRAWS], cur[0])  # must stay below uniforms_per_step


@njit(cache=True)
def run_steps(w, m, c, pools) -> None:
    """`_step` once per row of pools [n, K]."""
    for t in range(pools.shape[0]):
        _step(w, m, c, pools[t])


@njit(cache=True)
def _init_ego(w, m, c, pool, tries) -> bool:
    cur = np.zeros(1, dtype=np.int64)
    return spawn_ego(w, m, c, pool, cur, tries)


@njit(cache=True)
def _init_spawn(w, m, c, pool) -> None:
    cur = np.zeros(1, dtype=np.int64)
    spawn_tick(w, m, c, c.spawn_attempts, pool, cur)


class Simulator:
    """SUMMIT's GAMMA crowd around an ego on a `LaneGraph` (see the module docstring)."""

    def __init__(self, graph: LaneGraph, params: SimParams, seed: int, ego_policy: str = "gamma") -> None:
        self._setup(graph, params, ego_policy)
        self._rng = np.random.default_rng(seed)
        self.world = WorldState.empty(params.capacity, params.path_capacity, params.plan_capacity)
        pool = self._rng.random(EGO_SPAWN_TRIES * 64)  # ample for every try's route draws: no reuse
        if not _init_ego(self.world, self._m, self._c, pool, EGO_SPAWN_TRIES):
            raise MapError(f"no vehicle lane with {params.ego.spawn_route_points} m of route ahead found in "
                           f"{EGO_SPAWN_TRIES} draws", file=f"map {graph.map_id!r}", field="lanes",
                           expected="a connected network of driving lanes")
        target = self._c.kt[K_TARGET].astype(int).tolist()
        for _ in range(params.init_spawn_rounds):
            if all(n >= t for n, t in zip(self.world.counts().values(), target)):
                break
            _init_spawn(self.world, self._m, self._c, self._rng.random(params.uniforms_per_step))

    def _setup(self, graph: LaneGraph, params: SimParams, ego_policy: str) -> None:
        self.graph, self.params, self.ego_policy = graph, params, ego_policy
        self._c = make_consts(params, ego_policy)
        self._m = map_data(graph, params.raster_cell, params.offroad_margin, params.junction_entry_radius)

    @classmethod
    def empty(cls, graph: LaneGraph, params: SimParams, seed: int, ego_policy: str = "gamma") -> Simulator:
        """A simulator with no agent at all, for scripted scenes (`scene.place_ego`, `scene.place_agent`)."""
        sim = cls.__new__(cls)
        sim._setup(graph, params, ego_policy)
        sim._rng = np.random.default_rng(seed)
        sim.world = WorldState.empty(params.capacity, params.path_capacity, params.plan_capacity)
        return sim

    @classmethod
    def from_state(cls, graph: LaneGraph, params: SimParams, state: SimState, ego_policy: str | None = None
                   ) -> Simulator:
        """Resume exactly from a `snapshot` (the ego policy is the snapshot's unless given)."""
        world, info = from_sim_state(state)
        sim = cls.__new__(cls)
        sim._setup(graph, params, ego_policy or info["ego_policy"])
        sim.world = world
        refresh_path_xy(world, sim._m)
        sim._rng = np.random.default_rng()
        sim._rng.bit_generator.state = json.loads(state.rng_state)
        return sim

    @property
    def time(self) -> float:
        return self.world.time

    @property
    def ego_done(self) -> bool:
        """The ego's route cannot be extended, or it left the map or the road: the episode must end."""
        return bool(self.world.gi[GI_EGO_DONE])

    @property
    def stats(self) -> dict[str, int]:
        """Counters since the start: steps, spawned and removed agents by type and cause, lane changes."""
        return self.world.stats()

    def step(self, n: int = 1) -> None:
        """Advance n steps of params.dt."""
        if n > 0:
            run_steps(self.world, self._m, self._c, self._rng.random((int(n), self.params.uniforms_per_step)))

    def set_ego_command(self, speed: float) -> None:
        """The ego's speed command (m/s, capped at its max speed) under ego_policy="external"; it holds
        until the next call (a planner's command between planning steps)."""
        if self.ego_policy != "external":
            raise ValueError(f"set_ego_command needs ego_policy='external', not {self.ego_policy!r}")
        if not np.isfinite(speed) or speed < 0:
            raise ValueError(f"ego speed command {speed!r}: expected a finite speed >= 0")
        self.world.g[G_EGO_CMD] = float(speed)

    def gamma_inputs(self, slots: np.ndarray) -> tuple:
        """GAMMA's per-agent inputs (see `gamma_inputs`) for the agents in `slots` [n] int64: what a planner
        copies and edits (preferred velocities, path directions) for its own GAMMA solve."""
        return gamma_inputs(self.world, self._m, self._c, np.ascontiguousarray(slots, dtype=np.int64))

    def gamma_velocities(self, inputs: tuple) -> tuple[np.ndarray, np.ndarray]:
        """One GAMMA solve on (edited) `gamma_inputs` with this simulator's step and behaviour flags:
        ([n, 2] new velocities, [n] bool infeasible programs)."""
        c = self._c
        return gamma_kernel(*inputs, c.max_sideward_speed, c.dt, c.use_polygon, c.use_kinematics,
                            c.use_responsibility, c.use_attention, c.attention_to_box, c.hard_cone)

    @property
    def frame_slots(self) -> np.ndarray:
        """[M] int64 simulator slots of the rows of `frame()` (the ego, slot 0, first)."""
        return self.world.slots()

    def frame(self) -> WorldFrame:
        w = self.world
        s = w.slots()
        kind = w.ii[I_KIND, s]
        lane = np.where(kind == KIND_PED, NO_LANE, w.path_ref[s, 0]).astype(np.int32)
        f = w.f[:, s]
        return WorldFrame(time=w.time, agent_id=w.ii[I_ID, s].copy(), object_type=OBJECT_TYPE[kind],
                          x=f[F_X], y=f[F_Y], heading=f[F_HEADING], vx=f[F_VX], vy=f[F_VY], length=f[F_LENGTH],
                          width=f[F_WIDTH], ego_row=0, lane=lane,
                          crossing=crossing_segments(w.ii, w.path_xy, self._m.walks.pts, self._m.walks.off, s,
                                                     self.params.path_interval))

    def snapshot(self, scenario_id: str, frame: int, info: dict | None = None) -> SimState:
        """The complete state (every agent, paths, plans, controllers, RNG) as a `SimState`; `info`
        (JSON-able) is stored beside it (a logging planner's seed and frame, say)."""
        return to_sim_state(self.world, self.graph.lane_ids, scenario_id, frame,
                            json.dumps(self._rng.bit_generator.state), {"ego_policy": self.ego_policy, **(info or {})})

    def route_lane_ids(self, agent_rows: np.ndarray) -> tuple[tuple[str, ...], ...]:
        """Lane ids of each agent's route from its current lane (rows of `frame()`; pedestrians: ())."""
        return self.route_plans().routes(agent_rows)

    def route_plans(self) -> RoutePlans:
        """Every agent's plan now (rows of `frame()`), as arrays: a recorder keeps these at every
        frame and turns only the few it needs into lane ids (`RoutePlans.routes`)."""
        w = self.world
        s = w.slots()
        n = np.where(w.ii[I_KIND, s] == KIND_PED, 0, w.ii[I_PLAN_LEN, s])
        return RoutePlans(self.graph.lane_ids, w.plan[s, :int(n.max(initial=0))], n)
