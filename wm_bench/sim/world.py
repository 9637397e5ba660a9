"""The simulator's world: a fixed-capacity structure of arrays, and its `SimState` form.

C = agent slots (the ego is always slot 0), P = path points per agent, Q = lanes per agent plan.
Per-agent scalars are rows of two field-major tables, so every field is one contiguous [C] array:
``f[F_X]`` are the x positions, ``ii[I_ACTIVE]`` the live flags. Paths are the agents' route
points (1 m apart along lanes for vehicles, along walk lines for pedestrians): point k of agent a
is ``path_xy[a, k]`` with its lane (or walk line) ``path_ref[a, k]`` and arc length (or point
index) ``path_s[a, k]``, k < ``ii[I_PATH_LEN, a]``. A vehicle's plan is the lanes it will follow,
``plan[a, :ii[I_PLAN_LEN, a]]``, from the lane of its path point 0; its last path point lies on
``plan[a, ii[I_PLAN_TAIL, a]]``. Slots are reused, cleared first (`spawn.clear_slot`: a snapshot
carries live slots only, so nothing of a slot's last agent may stay); agent ids never are.

`to_sim_state` writes the live slots in slot order; the columns of `SimState` carry the kinematic
state exactly, its controller rows the controller state, and `extra` (JSON) the rest: slot
numbers, integer fields, path references and arc lengths, plans, counters. Path positions are not
stored: `paths.refresh_path_xy` recomputes them bit for bit from (lane, s).
"""

from __future__ import annotations

import base64
import json
import zlib
from typing import NamedTuple

import numpy as np

from wm_bench.data.scenario import SimState
from wm_bench.data.types import ObjectType
from wm_bench.errors import ValidationError

# Float fields (rows of `f`).
F_X, F_Y, F_HEADING, F_SPEED, F_VX, F_VY, F_LENGTH, F_WIDTH, F_WHEELBASE, F_PREF_SPEED = range(10)
F_INTEG, F_LAST_ERR, F_STEER, F_STUCK = range(10, 14)
NF = 14
# Integer fields (rows of `ii`).
I_ACTIVE, I_KIND, I_ID, I_PATH_LEN, I_PLAN_LEN, I_PLAN_TAIL, I_PED_DIR, I_PED_MODE, I_HAS_ERR, I_PLAN_DEAD = range(10)
# A pedestrian's mid-block road crossing (``ped_crossing=anywhere``), from the decision to cross
# until it is off the road on the far side (`paths.end_crossing`): a flag and the (walk line, point)
# of its departure and landing. Motion never reads them; the flag only keeps a walker from deciding
# another crossing before this one is over (`paths._may_cross`). They feed `WorldFrame.crossing`.
I_CROSS, I_DEP_LINE, I_DEP_K, I_LAND_LINE, I_LAND_K = range(10, 15)
NI = 15
NI_V1 = 10  # integer rows of a version-1 state (written before the crossing annotation)
# Global counters (`gi`) and floats (`g`).
G_TIME, G_EGO_CMD = 0, 1  # sim time; the ego's speed command under the external policy
NG = 2
(GI_STEP, GI_NEXT_ID, GI_EGO_DONE, GI_LANE_DECISION, GI_REM_BOUNDS, GI_REM_OFFROAD, GI_REM_PATH,
 GI_REM_STUCK, GI_SPAWN_CAR, GI_SPAWN_BIKE, GI_SPAWN_PED, GI_LANE_CHANGES, GI_AGENT_STEPS, GI_MAX_DRAWS,
 GI_EGO_OFFROAD) = range(15)
NGI = 15
GI_NAMES = ("step", "next_id", "ego_done", "lane_decision", "removed_bounds", "removed_offroad", "removed_path",
            "removed_stuck", "spawned_cars", "spawned_bikes", "spawned_peds", "ego_lane_changes", "agent_steps",
            "max_draws_per_step", "ego_offroad")

# Agent kinds: GAMMA's type tags (`gamma.AgentKind`), and the schema's object types for each.
KIND_CAR, KIND_BIKE, KIND_PED = 0, 1, 2
OBJECT_TYPE = np.array([ObjectType.VEHICLE, ObjectType.CYCLIST, ObjectType.PEDESTRIAN], dtype=np.int8)
EGO = 0
PED_RING, PED_CROSSING = 0, 1
# Controller columns of `SimState.controller`.
CONTROLLER_FIELDS = ("speed", "steer", "speed_integral", "speed_last_error", "has_last_error", "stuck_time")
_CTRL_F = (F_SPEED, F_STEER, F_INTEG, F_LAST_ERR)
STATE_VERSION = 2  # 2: the crossing rows of `ii`; version 1 is read with no crossing pending


class WorldState(NamedTuple):
    """All mutable simulator state (numba reads and writes it in place)."""

    f: np.ndarray         # [NF, C] float64
    ii: np.ndarray        # [NI, C] int64
    path_xy: np.ndarray   # [C, P, 2] float64
    path_ref: np.ndarray  # [C, P] int64
    path_s: np.ndarray    # [C, P] float64
    plan: np.ndarray      # [C, Q] int64
    g: np.ndarray         # [NG] float64
    gi: np.ndarray        # [NGI] int64

    @classmethod
    def empty(cls, capacity: int, path_capacity: int, plan_capacity: int) -> WorldState:
        return cls(
            f=np.zeros((NF, capacity)), ii=np.zeros((NI, capacity), dtype=np.int64),
            path_xy=np.zeros((capacity, path_capacity, 2)),
            path_ref=np.zeros((capacity, path_capacity), dtype=np.int64), path_s=np.zeros((capacity, path_capacity)),
            plan=np.zeros((capacity, plan_capacity), dtype=np.int64),
            g=np.zeros(NG), gi=np.zeros(NGI, dtype=np.int64),
        )

    @property
    def capacity(self) -> int:
        return int(self.f.shape[1])

    @property
    def time(self) -> float:
        return float(self.g[G_TIME])

    def slots(self) -> np.ndarray:
        """[M] int64 live slots in slot order (the ego, slot 0, first)."""
        return np.flatnonzero(self.ii[I_ACTIVE] != 0)

    def counts(self) -> dict[str, int]:
        live = self.ii[I_ACTIVE] != 0
        live[EGO] = False
        kind = self.ii[I_KIND]
        return {"cars": int((live & (kind == KIND_CAR)).sum()), "bikes": int((live & (kind == KIND_BIKE)).sum()),
                "peds": int((live & (kind == KIND_PED)).sum())}

    def stats(self) -> dict[str, int]:
        return {name: int(v) for name, v in zip(GI_NAMES, self.gi)}


def _pack(a: np.ndarray) -> dict:
    a = np.ascontiguousarray(a)
    data = base64.b64encode(zlib.compress(a.tobytes(), 1)).decode()  # level 1: several times faster than 6
    return {"dtype": a.dtype.str, "shape": list(a.shape), "data": data}


def _unpack(d: dict) -> np.ndarray:
    raw = zlib.decompress(base64.b64decode(d["data"]))
    return np.frombuffer(raw, dtype=np.dtype(d["dtype"])).reshape(d["shape"]).copy()


def to_sim_state(w: WorldState, lane_ids: np.ndarray, scenario_id: str, frame: int, rng_state: str,
                 info: dict) -> SimState:
    """The live agents of `w` as a `SimState`; `info` (JSON-able) is stored in `extra` beside the world."""
    s = w.slots()
    M = len(s)
    ii = w.ii[:, s]
    n_path, n_plan = ii[I_PATH_LEN], ii[I_PLAN_LEN]
    path_ref = np.concatenate([w.path_ref[a, :n] for a, n in zip(s, n_path)]) if M else np.zeros(0, np.int64)
    path_s = np.concatenate([w.path_s[a, :n] for a, n in zip(s, n_path)]) if M else np.zeros(0)
    plan = np.concatenate([w.plan[a, :n] for a, n in zip(s, n_plan)]) if M else np.zeros(0, np.int64)
    routes = tuple(tuple(lane_ids[w.plan[a, :n]].tolist()) for a, n in zip(s, n_plan))
    veh = ii[I_KIND] != KIND_PED
    progress = np.where(veh & (n_path > 0), w.path_s[s, 0], 0.0)
    controller = np.stack([w.f[F_SPEED, s], w.f[F_STEER, s], w.f[F_INTEG, s], w.f[F_LAST_ERR, s],
                           ii[I_HAS_ERR].astype(np.float64), w.f[F_STUCK, s]], axis=1)
    controller = controller.reshape(M, len(CONTROLLER_FIELDS))
    extra = {
        "version": STATE_VERSION, "capacity": w.capacity, "path_capacity": int(w.path_xy.shape[1]),
        "plan_capacity": int(w.plan.shape[1]), "slot": s.tolist(), "ii": _pack(ii.astype(np.int32)),
        "wheelbase": _pack(w.f[F_WHEELBASE, s]), "path_ref": _pack(path_ref.astype(np.int32)),
        "path_s": _pack(path_s), "plan": _pack(plan.astype(np.int32)), "gi": w.gi.tolist(),
        "ego_cmd": float(w.g[G_EGO_CMD]), "info": info,
    }
    return SimState(
        scenario_id=scenario_id, frame=int(frame), sim_time=float(w.g[G_TIME]), agent_id=ii[I_ID].astype(np.int64),
        object_type=OBJECT_TYPE[ii[I_KIND]], x=w.f[F_X, s].copy(), y=w.f[F_Y, s].copy(),
        heading=w.f[F_HEADING, s].copy(), vx=w.f[F_VX, s].copy(), vy=w.f[F_VY, s].copy(),
        length=w.f[F_LENGTH, s].copy(), width=w.f[F_WIDTH, s].copy(), pref_speed=w.f[F_PREF_SPEED, s].copy(),
        routes=routes, route_progress=progress.astype(np.float64), controller=controller,
        rng_state=rng_state, extra=json.dumps(extra),
    )


def from_sim_state(state: SimState) -> tuple[WorldState, dict]:
    """A `WorldState` (path positions left at zero) and the stored `info` from a `SimState` of `to_sim_state`."""
    where = f"sim state of {state.scenario_id!r}"
    try:
        extra = json.loads(state.extra)
    except json.JSONDecodeError as exc:
        raise ValidationError(f"extra is not JSON: {exc}", file=where, field="extra", expected="JSON text")
    if extra.get("version") not in (1, STATE_VERSION):
        raise ValidationError(f"extra version {extra.get('version')!r}", file=where, field="extra",
                              expected=f"a wm_bench simulator state, version 1 or {STATE_VERSION}")
    if state.controller.shape[1] != len(CONTROLLER_FIELDS):
        raise ValidationError(f"controller width {state.controller.shape[1]}", file=where, field="controller",
                              expected=f"{len(CONTROLLER_FIELDS)} columns {CONTROLLER_FIELDS}")
    w = WorldState.empty(extra["capacity"], extra["path_capacity"], extra["plan_capacity"])
    s = np.asarray(extra["slot"], dtype=np.int64)
    ii = _unpack(extra["ii"]).astype(np.int64)
    if extra["version"] == 1 and ii.shape[0] == NI_V1:
        ii = np.concatenate([ii, np.zeros((NI - NI_V1, ii.shape[1]), np.int64)])
    if ii.shape != (NI, len(s)) or len(s) != state.agent_id.shape[0] or (len(s) and s[0] != EGO):
        raise ValidationError("slots do not match the agents", file=where, field="extra.slot",
                              expected=f"{state.agent_id.shape[0]} slots, the ego first")
    w.ii[:, s] = ii
    for name, row in (("x", F_X), ("y", F_Y), ("heading", F_HEADING), ("vx", F_VX), ("vy", F_VY),
                      ("length", F_LENGTH), ("width", F_WIDTH), ("pref_speed", F_PREF_SPEED)):
        w.f[row, s] = getattr(state, name)
    for col, row in enumerate(_CTRL_F):
        w.f[row, s] = state.controller[:, col]
    w.f[F_STUCK, s] = state.controller[:, 5]
    w.f[F_WHEELBASE, s] = _unpack(extra["wheelbase"])
    path_ref, path_s, plan = _unpack(extra["path_ref"]), _unpack(extra["path_s"]), _unpack(extra["plan"])
    p0 = q0 = 0
    for a, n, q in zip(s, ii[I_PATH_LEN], ii[I_PLAN_LEN]):
        w.path_ref[a, :n], w.path_s[a, :n] = path_ref[p0:p0 + n], path_s[p0:p0 + n]
        w.plan[a, :q] = plan[q0:q0 + q]
        p0, q0 = p0 + n, q0 + q
    w.g[G_TIME] = state.sim_time
    w.g[G_EGO_CMD] = extra.get("ego_cmd", 0.0)  # absent in states written before the external policy
    w.gi[:] = extra["gi"]
    return w, extra["info"]
