"""Simulator parameters: frozen dataclasses read from conf/sim/world.yaml and conf/sim/gamma.yaml.

`load_sim_params(overrides)` merges the two files with OmegaConf (struct mode, so a misspelt key
is an error) and applies overrides given as a nested dict or as dotted keys
(``{"num_cars": 5, "car.mean_speed": 3.0, "gamma.flags.polygon": False}``). Values live in the
yaml files, never here: the dataclasses have no defaults except the few the simulator API names.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from wm_bench.sim.gamma import GammaParams
from wm_bench.conf import CONF_DIR as PACKAGE_CONF
from wm_bench.errors import ValidationError

CONF_DIR = PACKAGE_CONF / "sim"
WORLD_CONFIG = CONF_DIR / "world.yaml"
GAMMA_CONFIG = CONF_DIR / "gamma.yaml"
PED_CROSSING_MODES = ("anywhere", "junctions")
EGO_STEERING = ("pure_pursuit", "gamma")


@dataclass(frozen=True)
class AgentTypeParams:
    """One crowd type (car, bicycle, pedestrian); angles in degrees, ranges as (low, high)."""

    mean_speed: float
    speed_jitter: float
    length: tuple[float, float]
    width: tuple[float, float]
    wheelbase_ratio: float
    max_accel: float
    max_decel: float
    max_steer: float
    speed_kp: float
    speed_ki: float
    speed_kd: float
    steer_kp: float
    clearance: float


@dataclass(frozen=True)
class LaneChangeParams:
    """The ego's lane decision (protocol 2.5, `update_gamma_lane_decision`)."""

    enabled: bool
    front_length: float
    box_width: float
    keep_if_clear: float
    lateral: float
    side_length: float
    side_back: float
    margin: float


@dataclass(frozen=True)
class EgoParams:
    """The ego vehicle, its reference path and its speed/steering controller (protocol 2.5)."""

    length: float
    width: float
    wheelbase: float
    max_speed: float
    route_points: int
    spawn_route_points: int
    max_accel: float
    max_decel: float
    speed_kp: float
    speed_ki: float
    speed_kd: float
    speed_gain: float
    integral_decay: float
    decay_period: float
    error_min: float
    error_max: float
    stop_speed: float
    steering: str
    pursuit_distance: float
    steer_kp: float
    steer_scale: float
    max_steer: float
    lane_change: LaneChangeParams


@dataclass(frozen=True)
class SimParams:
    """Everything the simulator reads; see conf/sim/world.yaml for the meaning of each field."""

    car: AgentTypeParams
    bicycle: AgentTypeParams
    pedestrian: AgentTypeParams
    ego: EgoParams
    gamma: GammaParams = field(repr=False)
    spawn_every: int
    spawn_attempts: int
    spawn_tries: int
    init_spawn_rounds: int
    uniforms_per_step: int
    path_min_points: int
    path_interval: float
    path_cut_radius: float
    vehicle_target_index: int
    route_ahead: float
    plan_capacity: int
    lane_change_probability: float
    cross_probability: float
    cross_max_distance: float
    junction_cross_probability: float
    junction_entry_radius: float
    stuck_speed: float
    stuck_duration: float
    offroad_margin: float
    raster_cell: float
    dt: float = 1 / 30
    num_cars: int = 20
    num_bikes: int = 20
    num_peds: int = 20
    spawn_radius: float = 50.0
    keepout_half: float = 20.0
    ped_crossing: str = "anywhere"

    def __post_init__(self) -> None:
        where = "SimParams"
        if self.ped_crossing not in PED_CROSSING_MODES:
            raise ValidationError(f"ped_crossing={self.ped_crossing!r}", file=where, field="ped_crossing",
                                  expected=" | ".join(PED_CROSSING_MODES))
        for name in ("num_cars", "num_bikes", "num_peds"):
            if getattr(self, name) < 0:
                raise ValidationError(f"{name}={getattr(self, name)}", file=where, field=name, expected=">= 0")
        positive = ("dt", "spawn_radius", "path_interval", "raster_cell", "spawn_every", "uniforms_per_step")
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValidationError(f"{name}={getattr(self, name)}", file=where, field=name, expected="> 0")
        if not 0 <= self.keepout_half < self.spawn_radius:
            raise ValidationError(f"keepout_half={self.keepout_half}", file=where, field="keepout_half",
                                  expected=f"0 <= keepout_half < spawn_radius ({self.spawn_radius})")
        if self.vehicle_target_index >= self.path_min_points:
            raise ValidationError(f"vehicle_target_index={self.vehicle_target_index}", file=where,
                                  field="vehicle_target_index", expected=f"< path_min_points ({self.path_min_points})")
        if self.ego.steering not in EGO_STEERING:
            raise ValidationError(f"ego.steering={self.ego.steering!r}", file=where, field="ego.steering",
                                  expected=" | ".join(EGO_STEERING))
        if self.lane_change_probability != 0.0:
            raise ValidationError("crowd lane changes are not implemented", file=where,
                                  field="lane_change_probability", expected="0.0 (as in the release)")

    @property
    def capacity(self) -> int:
        """Agent slots of the world: the ego plus the three target counts."""
        return 1 + self.num_cars + self.num_bikes + self.num_peds

    @property
    def path_capacity(self) -> int:
        """Points per agent path buffer (the longest path plus a crossing jump)."""
        return max(self.path_min_points, self.ego.route_points) + 2

    def as_dict(self) -> dict[str, Any]:
        """Plain nested dict of the world parameters (the GAMMA table is `gamma.yaml`'s own)."""
        return {f.name: dataclasses.asdict(getattr(self, f.name)) if dataclasses.is_dataclass(getattr(self, f.name))
                else getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "gamma"}


def _type_params(node: Mapping[str, Any]) -> AgentTypeParams:
    d = dict(node)
    d["length"], d["width"] = tuple(float(v) for v in d["length"]), tuple(float(v) for v in d["width"])
    return AgentTypeParams(**d)


def sim_params_from_dict(world: Mapping[str, Any], gamma: Mapping[str, Any], source: str = "<config>") -> SimParams:
    """Build `SimParams` from the plain mappings of world.yaml and gamma.yaml."""
    w = dict(world)
    try:
        ego = dict(w.pop("ego"))
        ego["lane_change"] = LaneChangeParams(**ego["lane_change"])
        return SimParams(
            car=_type_params(w.pop("car")), bicycle=_type_params(w.pop("bicycle")),
            pedestrian=_type_params(w.pop("pedestrian")), ego=EgoParams(**ego),
            gamma=GammaParams.from_dict(gamma, source=source), **w,
        )
    except (TypeError, KeyError) as exc:
        raise ValidationError(f"bad simulator config: {exc}", file=source, expected="the keys of conf/sim/world.yaml")


def load_sim_params(overrides: Mapping[str, Any] | None = None, world_path: str | Path = WORLD_CONFIG,
                    gamma_path: str | Path = GAMMA_CONFIG) -> SimParams:
    """Read world.yaml + gamma.yaml and apply overrides (nested or dotted keys; ``gamma.*`` goes to gamma.yaml)."""
    cfg = OmegaConf.create({"world": OmegaConf.load(world_path), "gamma": OmegaConf.load(gamma_path)})
    OmegaConf.set_struct(cfg, True)
    source = f"{world_path} + {gamma_path}"
    for key, value in _flatten(overrides or {}):
        target = key if key.startswith("gamma.") else f"world.{key}"
        try:
            OmegaConf.update(cfg, target, value, merge=True)
        except OmegaConfBaseException as exc:
            raise ValidationError(f"unknown or bad override {key!r}: {exc}", file=source, field=key,
                                  expected="a key of conf/sim/world.yaml or gamma.<key of conf/sim/gamma.yaml>")
    plain = OmegaConf.to_container(cfg, resolve=True)
    return sim_params_from_dict(plain["world"], plain["gamma"], source=source)


def _flatten(d: Mapping[str, Any] | DictConfig, prefix: str = "") -> list[tuple[str, Any]]:
    out = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, (Mapping, DictConfig)) and v:
            out += _flatten(v, key + ".")
        else:
            out.append((key, v))
    return out


def steps_per_frame(frame_dt: float, dt: float) -> int:
    """Simulator steps per recorded frame; ValueError unless `frame_dt` is a whole multiple of `dt`."""
    k = round(frame_dt / dt)
    if k < 1 or abs(k * dt - frame_dt) > 1e-9 * max(1.0, frame_dt):
        raise ValueError(f"frame_dt {frame_dt} s is not a whole multiple of the simulator step {dt} s")
    return int(k)
