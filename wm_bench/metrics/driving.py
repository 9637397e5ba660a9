"""Driving performance of a closed-loop episode: safety, efficiency, comfort and the P_drive score
(spec/protocol.md 6.4-6.7).

Boxes are oriented rectangles of full size (length x width) about the logged centre, the ego's and
the exo agents' alike (the release used the exo agents' half-extents as full sizes). Every agent
alive in the world at a step is an exo agent there, not only the ego's observed set: a pedestrian
the planner did not see can still be hit. Overlap tests are shapely's ``intersects`` (touching
counts) of the ego box grown by ``buffer`` (round joins, as the release's ``polygon.buffer``).

Safety, over the *processed* steps: every step where the ego is logged, up to and including the
first collision step (the release stops there). Names with ``_release`` keep the release's
definition where the headline name now means what it says (docs/metrics.md):

- ``collision``: 1.0 if the ego box shrunk by 0.5 m intersects an exo box at a processed step, else
  0.0. ``collision_rate`` is the same 0/1 value, so its mean over episodes is the share of episodes
  with a collision (the release's, ``collision_rate_release`` = 1 / processed steps when there was
  one, else 0, makes a late collision count less than an early one); ``collision_count`` = agents
  hit at the collision step. Per distance or time: `RATE_METRICS` (collisions per km over
  ``distance_traveled``, per minute over ``processed_time_s`` = processed steps x frame_dt), ratios
  of sums over episodes (`wm_bench.metrics.summary.summarize`'s ``ratios``).
- ``near_miss_rate``: (agent, step) pairs hit by the ego box grown by 1 m, per processed step.
- ``near_distance_rate``: (agent, step) pairs with centre distance < ``near_distance`` (3 m, about
  a lane width: ours; the release counted every agent), per processed step.
- TTC / TTR: at each step, for tau in ``ttc_times`` the ego box moved by (tau + reaction) * v_ego and
  each exo box by tau * v_exo; an agent's time is the first tau with an overlap; the step's value
  is the minimum over agents, inf when no agent overlaps within the grid (a step without threat).
  ``mean_min_ttc`` = mean of the step values over the *threatened* processed steps (finite value),
  ``min_ttc`` = their minimum; both NaN when no step is threatened (no value, left out of a
  summary's mean and of its n); ``ttc_threat_steps`` = how many steps were threatened and
  ``ttc_step_rate`` = that share of the processed steps. ``mean_min_ttc_release`` = the release's
  sum of the finite step values / processed steps (a step without threat adds 0, so a safer
  episode can score lower). TTC uses reaction 0 (the release passed 1.0 to both); TTR (``*_ttr``,
  ``ttr_*``, same definitions) uses ``reaction_time``.

Efficiency and comfort use every step of ``steps``: ``avg_speed`` = mean |ego_speed|;
``tracking_error`` = mean over steps of the smallest non-zero distance to the first 5 points of the
reference path; ``distance_traveled``; ``efficiency_time`` = 6 / avg_speed (the release's
(dist / avg_speed) / (dist / 6)), inf for an ego that never moves (summaries count such episodes
apart, ``n_inf``, and average the finite ones); with v = speed * (cos h, sin h) and
dt = ``meta["frame_dt"]``: ``acceleration`` = mean |diff(v) / dt|, ``mean_jerk`` = mean |diff(diff(v) / dt) / dt|,
``lateral_acceleration`` = mean |diff(speed) * sin(diff(heading)) / dt| (the release's formula).

P_drive per episode = mean of safety 1 - n(near_miss_rate), efficiency n(avg_speed) and comfort
1 - n(mean_jerk), n(x) = (x - min) / (max - min + 1e-6). `pooled_bounds` gives the release's min and
max over every episode of every method compared, so a score depends on which methods are in the
set; `p_drive_fixed` uses fixed bounds (`FIXED_BOUNDS`, to be set in config) and clips n into
[0, 1], so a score is comparable across studies and stays in [0, 1].
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa
import shapely

from wm_bench.data.episode_log import DenseTracks, dense_tracks
from wm_bench.errors import ValidationError
from wm_bench.geometry import box_polygons as _polygons, ego_box_hits  # noqa: F401  (ego_box_hits: part of this module's API)
from wm_bench.metrics.collisions import DEFAULT_EXTENT

if TYPE_CHECKING:
    from wm_bench.data.episode_log import EpisodeLog

TTC_TIMES = (0.0, 0.5, 1.0, 1.5, 2.0, 2.5)
REFERENCE_SPEED = 6.0  # m/s, the release's efficiency_time reference
TRACK_POINTS = 5
P_DRIVE_METRICS = {"near_miss_rate": "lower", "avg_speed": "higher", "mean_jerk": "lower"}
P_DRIVE_PARTS = ("safety", "efficiency", "comfort")  # one per P_DRIVE_METRICS entry, in its order
# Fixed normalisation for `p_drive_fixed`, from the release's RVO table (protocol.md 7.2): method
# means of near-miss 0.012-0.028, avg speed 2.5-4.0 m/s (6 m/s = its reference speed), jerk 2.6-6.9.
FIXED_BOUNDS: dict[str, tuple[float, float]] = {"near_miss_rate": (0.0, 0.05), "avg_speed": (0.0, 6.0),
                                               "mean_jerk": (0.0, 10.0)}
_NORM_EPS = 1e-6
# Collisions per distance and per time, pooled over episodes: {name: (numerator, denominator, scale)}
# = scale * sum(numerator) / sum(denominator) (`wm_bench.metrics.summary.summarize`'s ``ratios``).
RATE_METRICS: dict[str, tuple[str, str, float]] = {
    "collisions_per_km": ("collision", "distance_traveled", 1000.0),
    "collisions_per_min": ("collision", "processed_time_s", 60.0),
}


def pair_hits(a: tuple[np.ndarray, ...], b: tuple[np.ndarray, ...], grow: float) -> np.ndarray:
    """[P] bool: box a[i] grown by `grow` intersects box b[i]; a, b = (xy [P, 2], heading, length,
    width [P]). A broad phase on the centre distance skips pairs that cannot touch (NaN included)."""
    half = (np.hypot(a[2], a[3]) + np.hypot(b[2], b[3])) / 2 + max(grow, 0.0)
    d = np.hypot(*(a[0] - b[0]).T)
    cand = np.flatnonzero(d < half)
    hit = np.zeros(d.shape, bool)
    if cand.size:
        grown = _polygons(*(v[cand] for v in a))
        if grow:
            grown = shapely.buffer(grown, grow)
        hit[cand] = shapely.intersects(grown, _polygons(*(v[cand] for v in b)))
    return hit


def _boxes(tracks: DenseTracks) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """[N, T] heading, length, width with fallbacks: heading from the velocity, then 0; extents
    from the type defaults (NaN for types without one, which then never hit)."""
    h = np.where(np.isfinite(tracks.heading), tracks.heading, np.arctan2(tracks.vy, tracks.vx))
    default = np.array([DEFAULT_EXTENT.get(int(o), (np.nan, np.nan)) for o in tracks.object_type],
                       np.float64).reshape(-1, 2)
    length = np.where(np.isfinite(tracks.length), tracks.length, default[:, :1])
    width = np.where(np.isfinite(tracks.width), tracks.width, default[:, 1:])
    return np.where(np.isfinite(h), h, 0.0), length, width


def ego_exo_pairs(tracks: DenseTracks) -> tuple[np.ndarray, np.ndarray, tuple, tuple]:
    """Every (exo row r, step s) alive together with the ego, as flat pairs [P], and the two boxes
    of each pair, (xy [P, 2], heading, length, width [P]) with `_boxes`' fallbacks: (r, s, ego, exo)."""
    e = tracks.ego
    if e < 0:
        raise ValueError("tracks without an ego row")
    heading, length, width = _boxes(tracks)
    alive = tracks.present & tracks.present[e][None]
    alive[e] = False
    r, s = np.nonzero(alive)
    exo = (np.stack([tracks.x[r, s], tracks.y[r, s]], -1), heading[r, s], length[r, s], width[r, s])
    ego = (np.stack([tracks.x[e, s], tracks.y[e, s]], -1), heading[e, s], length[e, s], width[e, s])
    return r, s, ego, exo


def _steps_sorted(log: EpisodeLog) -> dict[str, np.ndarray]:
    s = log.steps.sort_values("step", kind="stable")
    return {c: s[c].to_numpy() for c in s.columns}


def _tracking_error(steps: dict[str, np.ndarray]) -> float:
    """Mean over steps of the smallest non-zero distance from the ego to the first 5 path points."""
    if "ref_x" not in steps or steps["step"].size == 0:
        return np.nan
    rx = pa.array(list(steps["ref_x"]), type=pa.list_(pa.float64()))
    ry = pa.array(list(steps["ref_y"]), type=pa.list_(pa.float64()))
    off = rx.offsets.to_numpy()
    fx, fy = rx.flatten().to_numpy(zero_copy_only=False), ry.flatten().to_numpy(zero_copy_only=False)
    if fx.size == 0:
        return np.nan
    idx = off[:-1, None] + np.arange(TRACK_POINTS)[None]
    ok = idx < off[1:, None]
    idx = np.minimum(idx, fx.size - 1)
    d = np.hypot(fx[idx] - steps["ego_x"][:, None], fy[idx] - steps["ego_y"][:, None])
    d = np.where(ok & (d > 0), d, np.inf).min(axis=1)
    d = d[np.isfinite(d)]
    return float(d.mean()) if d.size else np.nan


def _efficiency_comfort(steps: dict[str, np.ndarray], dt: float) -> dict[str, float]:
    speed, h = steps["ego_speed"].astype(np.float64), steps["ego_heading"].astype(np.float64)
    x, y = steps["ego_x"].astype(np.float64), steps["ego_y"].astype(np.float64)

    def mean(a: np.ndarray) -> float:
        a = a[np.isfinite(a)]
        return float(a.mean()) if a.size else np.nan

    avg_speed = mean(np.abs(speed))
    v = speed[:, None] * np.stack([np.cos(h), np.sin(h)], -1)
    acc = np.diff(v, axis=0) / dt
    return {
        "avg_speed": avg_speed,
        "tracking_error": _tracking_error(steps),
        "distance_traveled": float(np.nansum(np.hypot(np.diff(x), np.diff(y)))),
        # A standing ego never arrives: inf (NaN only when there is no speed at all).
        "efficiency_time": REFERENCE_SPEED / avg_speed if avg_speed > 0 else avg_speed + np.inf,
        "acceleration": mean(np.linalg.norm(acc, axis=-1)),
        "mean_jerk": mean(np.linalg.norm(np.diff(acc, axis=0) / dt, axis=-1)),
        "lateral_acceleration": mean(np.abs(np.diff(speed) * np.sin(np.diff(h)) / dt)),
    }


def _first_hit_time(ego: tuple[np.ndarray, ...], exo: tuple[np.ndarray, ...], v_ego: np.ndarray,
                    v_exo: np.ndarray, times: tuple[float, ...], reaction: float) -> np.ndarray:
    """[P] the first tau of `times` at which the ego box moved by (tau + reaction) v_ego overlaps
    the exo box moved by tau v_exo (inf if never)."""
    first = np.full(v_ego.shape[0], np.inf)
    for tau in sorted(times, reverse=True):  # the earliest hit is written last
        hit = pair_hits((ego[0] + (tau + reaction) * v_ego, *ego[1:]), (exo[0] + tau * v_exo, *exo[1:]), 0.0)
        first[hit] = tau
    return first


def safety_metrics(tracks: DenseTracks, ego_speed: np.ndarray, *, collision_grow: float = -0.5,
                   near_miss_grow: float = 1.0, near_distance: float = 3.0,
                   ttc_times: tuple[float, ...] = TTC_TIMES, reaction_time: float = 1.0) -> dict[str, float]:
    """Collision, near-miss, near-distance, TTC and TTR of an episode (module docstring).

    Args:
        tracks: the episode's frames; ego_speed: [T] ego speed per step (NaN = unknown, taken as 0).
    """
    e, n_steps = tracks.ego, tracks.present.shape[1]
    r, s, ego, exo = ego_exo_pairs(tracks)
    hit = pair_hits(ego, exo, collision_grow)
    first = int(s[hit].min()) if hit.any() else n_steps
    collided = first < n_steps
    n_proc = int(tracks.present[e, : first + 1].sum())
    proc = s <= first

    def rate(count: float) -> float:
        return count / n_proc if n_proc else np.nan

    near = pair_hits(ego, exo, near_miss_grow) & proc
    close = (np.hypot(*(ego[0] - exo[0]).T) < near_distance) & proc
    out = {"collision": float(collided), "collision_rate": float(collided),
           "collision_rate_release": rate(1.0) if collided else 0.0,
           "collision_step": float(first) if collided else np.nan, "collision_count": float((hit & (s == first)).sum()),
           "processed_steps": float(n_proc), "near_miss_count": float(near.sum()), "near_miss_rate": rate(near.sum()),
           "near_distance_count": float(close.sum()), "near_distance_rate": rate(close.sum())}
    # The ego moves with its speed along its heading (the release); an exo agent with its logged
    # velocity (NaN = at rest).
    v_ego = np.nan_to_num(ego_speed[s])[:, None] * np.stack([np.cos(ego[1]), np.sin(ego[1])], -1)
    v_exo = np.nan_to_num(np.stack([tracks.vx[r, s], tracks.vy[r, s]], -1))
    for name, reaction in (("ttc", 0.0), ("ttr", reaction_time)):
        t_hit = _first_hit_time(ego, exo, v_ego, v_exo, ttc_times, reaction)
        step_min = np.full(n_steps, np.inf)
        np.minimum.at(step_min, s[proc], t_hit[proc])
        threat = step_min[np.isfinite(step_min)]  # the threatened processed steps' values
        out[f"mean_min_{name}"] = threat.mean() if threat.size else np.nan
        out[f"min_{name}"] = threat.min() if threat.size else np.nan
        out[f"{name}_threat_steps"] = float(threat.size)
        out[f"{name}_step_rate"] = rate(threat.size)
        out[f"mean_min_{name}_release"] = rate(threat.sum())  # no threat adds 0 (the release)
    return {k: float(v) for k, v in out.items()}


def driving_metrics(log: EpisodeLog, *, collision_grow: float = -0.5, near_miss_grow: float = 1.0,
                    near_distance: float = 3.0, ttc_times: tuple[float, ...] = TTC_TIMES,
                    reaction_time: float = 1.0) -> dict[str, float]:
    """Safety, efficiency and comfort of one episode (module docstring for the definitions)."""
    steps = _steps_sorted(log)
    n_steps = int(max(log.frames["step"].max() + 1 if len(log.frames) else 0,
                      steps["step"].max() + 1 if steps["step"].size else 0))
    tracks = dense_tracks(log.frames, n_steps=n_steps)
    if tracks.ego < 0:
        raise ValidationError("no ego row", file=f"{log.episode_id}/frames", field="is_ego",
                              expected="the ego's row at every step")
    speed = np.full(n_steps, np.nan)
    speed[steps["step"].astype(np.int64)] = steps["ego_speed"]
    out = safety_metrics(tracks, speed, collision_grow=collision_grow,
                         near_miss_grow=near_miss_grow, near_distance=near_distance, ttc_times=ttc_times,
                         reaction_time=reaction_time)
    dt = float(log.meta["frame_dt"])
    out["processed_time_s"] = out["processed_steps"] * dt
    out.update(_efficiency_comfort(steps, dt))
    return out


def normalise(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """The release's n(x) = (x - min) / (max - min + 1e-6)."""
    return (np.asarray(x, np.float64) - lo) / (hi - lo + _NORM_EPS)


def p_drive_parts(values: Mapping[str, np.ndarray], bounds: Mapping[str, tuple[float, float]],
                  clip: bool = False) -> dict[str, np.ndarray]:
    """{safety, efficiency, comfort}: [E] per episode, 1 - n(near_miss_rate), n(avg_speed) and
    1 - n(mean_jerk), with n by `bounds` (``{metric: (min, max)}``); `clip` puts every n into
    [0, 1]. `values` maps each metric of `P_DRIVE_METRICS` to [E] per-episode values."""
    parts = {}
    for (name, better), part in zip(P_DRIVE_METRICS.items(), P_DRIVE_PARTS):
        n = normalise(values[name], *bounds[name])
        if clip:
            n = np.clip(n, 0.0, 1.0)
        parts[part] = n if better == "higher" else 1.0 - n
    return parts


def p_drive_of(parts: Mapping[str, np.ndarray]) -> np.ndarray:
    """[E] P_drive per episode from its `p_drive_parts`: their mean."""
    return np.mean(np.stack(list(parts.values())), axis=0)


def p_drive(values: Mapping[str, np.ndarray], bounds: Mapping[str, tuple[float, float]],
            clip: bool = False) -> np.ndarray:
    """[E] P_drive per episode: the mean of `p_drive_parts`."""
    return p_drive_of(p_drive_parts(values, bounds, clip))


def pooled_bounds(values_per_method: Mapping[str, Mapping[str, np.ndarray]],
                  metrics: tuple[str, ...] = tuple(P_DRIVE_METRICS)) -> dict[str, tuple[float, float]]:
    """``{metric: (nanmin, nanmax)}`` over all episodes of all methods (the release's find_max_min)."""
    out = {}
    for m in metrics:
        allv = np.concatenate([np.asarray(v[m], np.float64).ravel() for v in values_per_method.values()])
        allv = allv[~np.isnan(allv)]
        out[m] = (float(allv.min()), float(allv.max())) if allv.size else (np.nan, np.nan)
    return out


def p_drive_fixed(values: Mapping[str, np.ndarray],
                  bounds: Mapping[str, tuple[float, float]] = FIXED_BOUNDS) -> np.ndarray:
    """[E] P_drive with fixed bounds (config), each n clipped into [0, 1] so that scores of different
    studies stay comparable and in [0, 1] (an episode beyond a bound scores as at the bound)."""
    return p_drive(values, bounds, clip=True)
