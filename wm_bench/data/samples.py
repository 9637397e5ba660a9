"""Training samples from one `Scenario`, in numpy: agent-centric and scene-centric extraction.

Everything is vectorised over the agents of a scenario (lane vectors use the numba kernels of
`wm_bench.data.lane_vectors`); torch never appears here, so the simulator may use these functions. R = sample rows, A = tracks, T_obs/T_fut = history/future frames,
N = neighbours, L = lane pieces, P = vectors per piece (see `wm_bench.data.lane_vectors`).

Frames. The *agent frame* of a track has its origin at the track's position at the last observed
frame ``t0 = obs_len - 1`` and its +x axis along the track's heading there. The heading comes from
the data; when it is NaN, from the displacement between the last two valid history positions; when
that is undefined too (one valid point, or no motion), it is 0 (the map's +x). `world_from_agent`
maps agent-frame points to the map frame: ``p_world = W @ [x, y, 1]``.

Feature order is declared once, below (like trajdata's format strings); models index features by
`HISTORY_FEATURES.index(...)`. Invalid frames are all zeros, ``valid = 0``. Missing velocities at
valid frames are filled by backward (else forward) finite differences of the history positions,
never reaching into the future; missing headings by the velocity direction when faster than
0.5 m/s, else the agent-frame heading.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import math

import numpy as np
import wm_bench.jitcache  # noqa: F401  (before any @njit: caches keyed on all numba sources)
from numba import njit

from wm_bench.data.lane_vectors import LanePieces, lane_features_into, select_lanes
from wm_bench.data.scenario import Scenario
from wm_bench.data.types import Category

HISTORY_FEATURES = ("x", "y", "vx", "vy", "sin_heading", "cos_heading", "valid")
FUTURE_FEATURES = ("x", "y")
LANE_FEATURES = ("x", "y", "dx", "dy", "kind", "is_intersection", "valid")
MODES = ("train", "eval_focal", "eval_all")
_MIN_HEADING_SPEED = 0.5


@dataclass(frozen=True)
class SampleConfig:
    """What one sample holds.

    Attributes:
        radius: lane vectors within this distance (m) of the agent (scene centre).
        neighbor_radius: neighbours within this distance (m) at the last observed frame.
        max_neighbors, max_lanes: the nearest ones are kept.
        lane_spacing, lane_points: lane piece geometry (`build_lane_pieces`).
        observed_only: history and neighbour masks are ``valid & observed`` (what the ego saw)
            instead of ``valid``; futures always use ``valid``.
        include_ego: the ego track may be a training / eval_all sample (it never predicts itself in
            the closed loop, and its motion is the logging policy's, so it is off by default).
        max_agents: scene-centric only, at most this many agents (nearest to the centre first).
    """

    radius: float = 50.0
    neighbor_radius: float = 50.0
    max_neighbors: int = 32
    max_lanes: int = 128
    lane_spacing: float = 2.0
    lane_points: int = 10
    observed_only: bool = False
    include_ego: bool = False
    max_agents: int = 64


class AgentSamples(NamedTuple):
    """Agent-centric samples of one scenario (one row per sample agent); features in the extraction
    dtype (float64 unless asked otherwise), `world_from_agent` always float64.

    history [R, T_obs, F], history_mask [R, T_obs]; future [R, T_fut, 2], future_mask [R, T_fut];
    neighbors [R, N, T_obs, F], neighbors_mask [R, N, T_obs], neighbor_rows [R, N] (-1 = padding),
    neighbor_type [R, N], num_neighbors [R]; lanes [R, L, P, F_lane], lanes_mask [R, L, P],
    num_lanes [R]; agent_type [R]; world_from_agent [R, 3, 3]; rows [R] track rows.
    """

    rows: np.ndarray
    history: np.ndarray
    history_mask: np.ndarray
    future: np.ndarray
    future_mask: np.ndarray
    neighbors: np.ndarray
    neighbors_mask: np.ndarray
    neighbor_rows: np.ndarray
    neighbor_type: np.ndarray
    num_neighbors: np.ndarray
    lanes: np.ndarray
    lanes_mask: np.ndarray
    num_lanes: np.ndarray
    agent_type: np.ndarray
    world_from_agent: np.ndarray


class SceneSample(NamedTuple):
    """All agents of one scenario in one frame centred on `rows[0]` (the ego or focal agent).

    history [A, T_obs, F], history_mask [A, T_obs]; future [A, T_fut, 2], future_mask [A, T_fut];
    lanes [L, P, F_lane], lanes_mask [L, P]; agent_type [A]; category [A]; rows [A];
    world_from_scene [3, 3].
    """

    rows: np.ndarray
    history: np.ndarray
    history_mask: np.ndarray
    future: np.ndarray
    future_mask: np.ndarray
    lanes: np.ndarray
    lanes_mask: np.ndarray
    agent_type: np.ndarray
    category: np.ndarray
    world_from_scene: np.ndarray


def windows(s: Scenario, obs_len: int | None = None, fut_len: int | None = None) -> tuple[slice, slice]:
    """History and future frame slices; `obs_len`/`fut_len` crop the scenario's own (None = all)."""
    o = s.obs_len if obs_len is None else obs_len
    f = s.fut_len if fut_len is None else fut_len
    if not (1 <= o <= s.obs_len and 0 <= f <= s.fut_len):
        raise ValueError(f"scenario {s.scenario_id!r}: obs_len {o} / fut_len {f} exceed {s.obs_len}/{s.fut_len}")
    return slice(s.obs_len - o, s.obs_len), slice(s.obs_len, s.obs_len + f)


def history_mask(s: Scenario, hist: slice, observed_only: bool = False) -> np.ndarray:
    """[A, T_obs] bool: which history states a sample may use."""
    m = s.valid[:, hist]
    return m & s.observed[:, hist] if observed_only else m


def sample_rows(s: Scenario, mode: str = "train", config: SampleConfig = SampleConfig(),
                obs_len: int | None = None, fut_len: int | None = None) -> np.ndarray:
    """[R] int64 track rows that are samples of `s`.

    train: present at the last observed frame and valid at every future frame. eval_focal: the
    focal track, if present at the last observed frame. eval_all: every track present at the last
    observed frame with at least one valid future frame. The ego only with `config.include_ego`.
    """
    if mode not in MODES:
        raise ValueError(f"mode {mode!r} is not one of {MODES}")
    hist, fut = windows(s, obs_len, fut_len)
    ok = history_mask(s, hist, config.observed_only)[:, -1].copy()  # a view of s.valid otherwise
    fv = s.valid[:, fut]
    if mode == "train":
        ok &= fv.all(axis=1) & (fv.shape[1] > 0)
    elif mode == "eval_all":
        ok &= fv.any(axis=1)
    else:
        ok &= s.category == Category.FOCAL
    if not config.include_ego and mode != "eval_focal":
        ok &= s.category != Category.EGO
    return np.flatnonzero(ok).astype(np.int64)


def agent_poses(pos: np.ndarray, heading: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """[R, 3] (x, y, heading) at the last masked frame of each row (see module doc for fallbacks).

    pos [R, T, 2], heading [R, T], mask [R, T]; rows with no masked frame get (0, 0, 0).
    """
    R = mask.shape[0]
    out, d, need = np.empty((R, 3)), np.empty((R, 2)), np.empty(R, np.bool_)
    f64 = np.float64
    _poses_kernel(np.ascontiguousarray(pos, dtype=f64), np.ascontiguousarray(heading, dtype=f64),
                  np.ascontiguousarray(mask, dtype=np.bool_), out, d, need)
    if need.any():  # numpy's arctan2, not numba's libm call: the same bits as every other heading here
        out[need, 2] = np.arctan2(d[need, 1], d[need, 0])
    return out


@njit(cache=True)
def _poses_kernel(pos, heading, mask, out, d, need):  # pragma: no cover - compiled
    """out [R, 3] = the position at the last masked frame (nan_to_num'd; 0 with none) and its finite
    heading, else 0; need [R]: the heading is to come from the displacement d [R, 2] from the
    previous masked frame instead (finite heading missing, and the displacement nonzero)."""
    R, T = mask.shape
    big = 1.7976931348623157e308  # np.nan_to_num's stand-in for infinity
    for r in range(R):
        i0, i1 = -1, -1
        for t in range(T):
            if mask[r, t]:
                i0, i1 = i1, t
        x1, y1 = (pos[r, i1, 0], pos[r, i1, 1]) if i1 >= 0 else (0.0, 0.0)
        dx, dy = x1 - pos[r, max(i0, 0), 0], y1 - pos[r, max(i0, 0), 1]
        d[r, 0], d[r, 1] = dx, dy
        # hypot(dx, dy) > 0, as C's hypot has it (infinite wins over NaN)
        moved = (math.isinf(dx) or math.isinf(dy)
                 or ((dx != 0.0 or dy != 0.0) and not math.isnan(dx) and not math.isnan(dy)))
        h = heading[r, max(i1, 0)]
        ok = i1 >= 0 and math.isfinite(h)
        need[r] = not ok and i0 >= 0 and moved
        out[r, 2] = h if ok else 0.0
        out[r, 0], out[r, 1] = _nan_to_num(x1, big), _nan_to_num(y1, big)


@njit(cache=True, inline="always")
def _nan_to_num(v, big):  # pragma: no cover - compiled
    return 0.0 if math.isnan(v) else (big if v == math.inf else (-big if v == -math.inf else v))


def world_from_agent(poses: np.ndarray) -> np.ndarray:
    """[R, 3] poses -> [R, 3, 3] SE(2) transforms agent frame -> map frame."""
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    W = np.zeros((poses.shape[0], 3, 3))
    W[:, 0, 0], W[:, 0, 1], W[:, 0, 2] = c, -s, poses[:, 0]
    W[:, 1, 0], W[:, 1, 1], W[:, 1, 2] = s, c, poses[:, 1]
    W[:, 2, 2] = 1.0
    return W


def to_agent_frame(points: np.ndarray, poses: np.ndarray, translate: bool = True) -> np.ndarray:
    """Map-frame points [R, ..., 2] into the frames of poses [R, 3]; vectors with translate=False."""
    extra = (slice(None),) + (None,) * (points.ndim - 2)
    c, s = np.cos(poses[:, 2])[extra], np.sin(poses[:, 2])[extra]
    x, y = points[..., 0], points[..., 1]
    if translate:
        x, y = x - poses[:, 0][extra], y - poses[:, 1][extra]
    return np.stack([c * x + s * y, -s * x + c * y], axis=-1)


class TrackStates(NamedTuple):
    """Map-frame history of every track, gaps filled (see the module doc). [A, T, 2] / [A, T]."""

    pos: np.ndarray
    vel: np.ndarray
    heading: np.ndarray  # as in the data (NaN where unknown), for the frame fallback
    sin_h: np.ndarray
    cos_h: np.ndarray
    h_unknown: np.ndarray  # heading NaN and too slow for the velocity direction: frame heading used
    mask: np.ndarray


def track_states(s: Scenario, hist: slice, mask: np.ndarray) -> TrackStates:
    """The history window of every track, with velocities and headings filled; trig computed once
    per track state so that per-sample frames cost only multiply-adds."""
    pos = np.stack([s.x[:, hist], s.y[:, hist]], axis=-1)
    vel = np.stack([s.vx[:, hist], s.vy[:, hist]], axis=-1)
    missing = mask & ~np.isfinite(vel).all(axis=-1)
    if missing.any():
        dt = s.frame_dt
        back = np.full_like(vel, np.nan)
        back[:, 1:] = np.where((mask[:, 1:] & mask[:, :-1])[..., None], (pos[:, 1:] - pos[:, :-1]) / dt, np.nan)
        fwd = np.full_like(vel, np.nan)
        fwd[:, :-1] = back[:, 1:]
        fill = np.where(np.isfinite(back), back, np.where(np.isfinite(fwd), fwd, 0.0))
        vel = np.where(missing[..., None], fill, vel)
    heading = s.heading[:, hist]
    h, unknown = heading, np.zeros(mask.shape, bool)
    bad = mask & ~np.isfinite(heading)
    if bad.any():
        vx, vy = vel[..., 0], vel[..., 1]
        fast = vx * vx + vy * vy > _MIN_HEADING_SPEED**2
        h = np.where(bad & fast, np.arctan2(vy, vx), heading)
        unknown = bad & ~fast
        h = np.where(unknown, 0.0, h)
    return TrackStates(pos, vel, heading, np.sin(h), np.cos(h), unknown, mask)


def state_features(st: TrackStates, index: np.ndarray, mask: np.ndarray, poses: np.ndarray,
                   dtype: type = np.float64) -> np.ndarray:
    """HISTORY_FEATURES [R, ..., T, F] of tracks st[index] (index [R] or [R, N]) in the frames of
    poses [R, 3]; zeros where mask [R, ..., T] is False."""
    extra = (slice(None),) + (None,) * index.ndim
    ox, oy, h0 = poses[:, 0][extra], poses[:, 1][extra], poses[:, 2][extra]
    c, s = np.cos(h0), np.sin(h0)
    pos, vel, sh, ch = st.pos[index], st.vel[index], st.sin_h[index], st.cos_h[index]
    x, y = pos[..., 0] - ox, pos[..., 1] - oy
    vx, vy = vel[..., 0], vel[..., 1]
    f = np.empty(mask.shape + (len(HISTORY_FEATURES),), dtype=dtype)
    f[..., 0], f[..., 1] = c * x + s * y, c * y - s * x
    f[..., 2], f[..., 3] = c * vx + s * vy, c * vy - s * vx
    f[..., 4], f[..., 5], f[..., 6] = sh * c - ch * s, ch * c + sh * s, 1.0  # sin, cos of (h - h0)
    unknown = st.h_unknown[index]
    if unknown.any():
        f[..., 4][unknown], f[..., 5][unknown] = 0.0, 1.0
    f[~mask] = 0.0
    return f


def future_features(s: Scenario, rows: np.ndarray, fut: slice, poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """future [R, T_fut, 2] in the pose frames (0 where invalid), future_mask [R, T_fut]."""
    m = s.valid[rows, fut]
    p = np.stack([s.x[rows, fut], s.y[rows, fut]], axis=-1)
    return np.where(m[..., None], to_agent_frame(np.nan_to_num(p), poses), 0.0), m


def nearest_neighbors(pos0: np.ndarray, present: np.ndarray, rows: np.ndarray, radius: float,
                      k: int) -> tuple[np.ndarray, np.ndarray]:
    """The k nearest other tracks of each sample row: idx [R, N] (-1 padded), count [R].

    pos0 [A, 2] positions at the last observed frame, present [A] bool; ties keep track order.
    """
    d = np.hypot(pos0[rows, None, 0] - pos0[None, :, 0], pos0[rows, None, 1] - pos0[None, :, 1])
    ok = present[None, :] & (d <= radius)
    ok[np.arange(rows.shape[0]), rows] = False
    d = np.where(ok, d, np.inf)
    count = np.minimum(ok.sum(axis=1), k)
    N = int(count.max()) if count.size else 0
    idx = np.argsort(d, axis=1, kind="stable")[:, :N]
    return np.where(np.arange(N)[None, :] < count[:, None], idx, -1), count


def extract_agents(s: Scenario, pieces: LanePieces, rows: np.ndarray, config: SampleConfig = SampleConfig(),
                   obs_len: int | None = None, fut_len: int | None = None, dtype: type = np.float64,
                   lanes: bool = True) -> AgentSamples:
    """Agent-centric samples for the track rows `rows` of `s` (see `sample_rows`).

    Features come in `dtype` (float32 for batches); `world_from_agent` is always float64. With
    lanes=False the lane features are left for later: `lanes` holds the selected pieces [R, L]
    (int32, -1 padded), `lanes_mask` is None, and `lane_vectors.fill_lanes` gives the features
    (a twentieth of the memory while samples wait in a cache).
    """
    hist, fut = windows(s, obs_len, fut_len)
    rows = np.asarray(rows, dtype=np.int64)
    mask = history_mask(s, hist, config.observed_only)
    st = track_states(s, hist, mask)
    poses = agent_poses(st.pos[rows], st.heading[rows], mask[rows])
    history = state_features(st, rows, mask[rows], poses, dtype)
    future, future_mask = future_features(s, rows, fut, poses)
    nb, nn = nearest_neighbors(np.nan_to_num(st.pos[:, -1]), mask[:, -1], rows, config.neighbor_radius,
                               config.max_neighbors)
    g = np.maximum(nb, 0)
    nb_mask = mask[g] & (nb >= 0)[..., None]
    neighbors = state_features(st, g, nb_mask, poses, dtype)
    if lanes:
        lane_f, lanes_mask, num_lanes = lane_features_into(pieces, poses, config.radius, config.max_lanes,
                                                           len(LANE_FEATURES), dtype)
    else:
        sel, num_lanes = select_lanes(pieces, poses, config.radius, config.max_lanes)
        lane_f, lanes_mask = sel[:, : int(num_lanes.max(initial=0))].astype(np.int32), None
    return AgentSamples(
        rows=rows, history=history, history_mask=mask[rows], future=future.astype(dtype, copy=False),
        future_mask=future_mask, neighbors=neighbors, neighbors_mask=nb_mask, neighbor_rows=nb,
        neighbor_type=np.where(nb >= 0, s.object_type[g], -1).astype(np.int8), num_neighbors=nn,
        lanes=lane_f, lanes_mask=lanes_mask, num_lanes=num_lanes,
        agent_type=s.object_type[rows], world_from_agent=world_from_agent(poses))


def scene_center(s: Scenario, center: str, present: np.ndarray) -> int:
    """Row the scene frame is centred on: the ego or the focal track, else the other, else the first present."""
    order = (s.ego_index, s.focal_index) if center == "ego" else (s.focal_index, s.ego_index)
    for r in order:
        if r is not None and present[r]:
            return r
    idx = np.flatnonzero(present)
    if not idx.size:
        raise ValueError(f"scenario {s.scenario_id!r} has no track at its last observed frame")
    return int(idx[0])


def extract_scene(s: Scenario, pieces: LanePieces, config: SampleConfig = SampleConfig(), center: str = "ego",
                  obs_len: int | None = None, fut_len: int | None = None, dtype: type = np.float64) -> SceneSample:
    """Scene-centric sample: the tracks present at the last observed frame, nearest the centre first,
    at most `config.max_agents`, in the centre track's agent frame; lanes around the centre."""
    hist, fut = windows(s, obs_len, fut_len)
    mask = history_mask(s, hist, config.observed_only)
    st = track_states(s, hist, mask)
    present = mask[:, -1]
    c = scene_center(s, center, present)
    pose = agent_poses(st.pos[c : c + 1], st.heading[c : c + 1], mask[c : c + 1])
    d = np.hypot(*(np.nan_to_num(st.pos[:, -1]) - pose[0, :2]).T)
    d = np.where(present, d, np.inf)
    d[c] = -1.0
    rows = np.argsort(d, kind="stable")[: min(int(present.sum()), config.max_agents)]
    history = state_features(st, rows[None], mask[rows][None], pose, dtype)[0]
    future, future_mask = future_features(s, rows, fut, np.repeat(pose, rows.shape[0], axis=0))
    lanes, lanes_mask, _ = lane_features_into(pieces, pose, config.radius, config.max_lanes, len(LANE_FEATURES), dtype)
    return SceneSample(rows=rows.astype(np.int64), history=history, history_mask=mask[rows],
                       future=future.astype(dtype, copy=False),
                       future_mask=future_mask, lanes=lanes[0], lanes_mask=lanes_mask[0],
                       agent_type=s.object_type[rows], category=s.category[rows],
                       world_from_scene=world_from_agent(pose)[0])
