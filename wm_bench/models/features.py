"""The Argoverse-1 baseline features (spec predictors.md 3.3-3.4): numpy over tracks, with numba
passes for the social features, the edge fill and the frame changes (a DESPOT search calls these
hundreds of times a step on a hundred rows, where numpy's temporaries cost more than the arithmetic;
the passes compute numpy's float64 expressions in numpy's order, so the same bits, and trigonometry
stays in numpy).

Used by KNN / S-KNN (`wm_bench.models.knn`) and by the release's LSTM with social features
(`slstm_features`). R = tracks, M = neighbours per track, T = history frames, F = future frames.

Partially observed tracks are edge-padded ("REPEAT" padding of the Argoverse social code, and the
release's closed-loop server pads short histories by repeating points too): a frame before the
first valid one takes the first valid position, a missing frame afterwards the previous one.
With delta features a padded stretch is zero motion.

*Normalisation* (`normalize=True`): translate so that the first history point is the origin, rotate
so that the last history point lies on +x (angle 0 when it coincides with the first). *Delta*
(`use_delta=True`): positions become first differences, and the whole of step 0 is zeroed,
social columns included (the release zeroes ``data[:, 0, :]``). The KNN input is the per-step
features flattened column-major: all x, then all y, then each social feature.

*Social features* per step t (Argoverse `social_features_utils`, definitions unchanged):
MIN_DISTANCE_FRONT, MIN_DISTANCE_BACK (default 100 m) and NUM_NEIGHBORS, over the neighbours that
were observed at >= 15 history frames and are not stationary (the 14th-smallest speed between
consecutive observations, index 13 of the sorted list, is below 1 m/s). A neighbour counts at t if
it is nearer than 50 m (front/back: not farther than 50 m). The direction of travel at t is the
line through the track's point at t (at t = 0: at 1) and the nearest earlier point distinct from
it; a neighbour within 5 m of that line is *front* if it is nearer the end than the track's first
point and farther from the first point than the end is; otherwise *back*; a track that has not
moved has no direction, so nobody is front or back. One deliberate difference: the release's
velocity is ``x[i] - x[i-1] / dt`` (operator precedence), see docs/fidelity.md; here it is a speed.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import math

import numpy as np
import wm_bench.jitcache  # noqa: F401  (before any @njit: caches keyed on all numba sources)
from numba import njit

SOCIAL_FEATURES = ("min_distance_front", "min_distance_back", "num_neighbors")


@dataclass(frozen=True)
class SocialParams:
    """Thresholds of the Argoverse social features (its `baseline_config.py` values)."""

    radius: float = 50.0  # NEARBY_DISTANCE_THRESHOLD, m
    lateral: float = 5.0  # FRONT_OR_BACK_OFFSET_THRESHOLD, m
    default_distance: float = 100.0  # DEFAULT_MIN_DIST_FRONT_AND_BACK, m
    min_frames: int = 15  # EXIST_THRESHOLD, observed history frames
    stationary_rank: int = 13  # STATIONARY_THRESHOLD, index into the sorted speeds
    stationary_speed: float = 1.0  # VELOCITY_THRESHOLD, m/s


class NormFrame(NamedTuple):
    """Per-track normalisation: p_norm = Rot(-angle) @ (p - origin). origin [R, 2], cos/sin [R]."""

    origin: np.ndarray
    cos: np.ndarray
    sin: np.ndarray


def edge_fill(xy: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """[..., T, 2] positions with invalid frames replaced by the previous valid one (before the first
    valid frame: the first one); all-invalid tracks become zeros. valid [..., T] bool; xy's dtype."""
    xy = np.asarray(xy)
    T = valid.shape[-1]
    out = np.empty(xy.shape, xy.dtype if xy.dtype.kind == "f" else np.float64)
    _edge_fill_kernel(np.ascontiguousarray(xy.reshape(-1, T, 2), dtype=out.dtype),
                      np.ascontiguousarray(np.reshape(valid, (-1, T)), dtype=np.bool_), out.reshape(-1, T, 2))
    return out


def norm_frame(xy_filled: np.ndarray) -> NormFrame:
    """The Argoverse normalisation of edge-filled histories [R, T, 2]."""
    origin = xy_filled[:, 0]
    end = xy_filled[:, -1] - origin
    angle = np.arctan2(end[:, 1], end[:, 0])  # atan2(0, 0) = 0: no rotation for a still track
    return NormFrame(origin, np.cos(angle), np.sin(angle))


def to_norm(points: np.ndarray, frame: NormFrame) -> np.ndarray:
    """Points [R, ..., 2] into the normalised frames (float64)."""
    return _framed(points, frame, _to_norm_kernel)


def from_norm(points: np.ndarray, frame: NormFrame) -> np.ndarray:
    """Normalised points [R, ..., 2] back to the frame the tracks came in (float64)."""
    return _framed(points, frame, _from_norm_kernel)


def _framed(points: np.ndarray, frame: NormFrame, kernel) -> np.ndarray:
    # One numba pass over [R, P, 2] instead of numpy's six temporaries: the same float64 expressions
    # in the same order, so the same bits.
    points = np.asarray(points)
    R = points.shape[0]
    out = np.empty(points.shape, np.float64)
    kernel(np.ascontiguousarray(points.reshape(R, -1, 2), dtype=np.float64), *_frame_arrays(frame),
           out.reshape(R, -1, 2))
    return out


def _frame_arrays(frame: NormFrame) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """origin [R, 2], cos [R], sin [R] as the kernels read them (contiguous float64)."""
    return tuple(np.ascontiguousarray(a, dtype=np.float64) for a in (frame.origin, frame.cos, frame.sin))


@njit(cache=True)
def _to_norm_kernel(p, origin, c, s, out):  # pragma: no cover - compiled
    for r in range(p.shape[0]):
        for i in range(p.shape[1]):
            x, y = p[r, i, 0] - origin[r, 0], p[r, i, 1] - origin[r, 1]
            out[r, i, 0] = c[r] * x + s[r] * y
            out[r, i, 1] = c[r] * y - s[r] * x


@njit(cache=True, inline="always")
def _from_norm_point(x, y, ox, oy, c, s):  # pragma: no cover - compiled
    """`from_norm`'s expressions for one point, in numpy's order."""
    return c * x - s * y + ox, s * x + c * y + oy


@njit(cache=True)
def _from_norm_kernel(p, origin, c, s, out):  # pragma: no cover - compiled
    for r in range(p.shape[0]):
        for i in range(p.shape[1]):
            out[r, i, 0], out[r, i, 1] = _from_norm_point(p[r, i, 0], p[r, i, 1], origin[r, 0], origin[r, 1],
                                                          c[r], s[r])


@njit(cache=True, inline="always")
def _length(dx, dy):  # pragma: no cover - compiled
    return math.sqrt(dx * dx + dy * dy)  # as the release computes it (np.hypot differs in the last bit)


@njit(cache=True)
def _qualifies(nb_xy, nb_valid, r, m, frame_dt, min_frames, rank, min_speed):  # pragma: no cover - compiled
    """Whether neighbour (r, m) was observed long enough and is not stationary: the rank-th smallest
    speed is below min_speed exactly when more than `rank` speeds are."""
    T = nb_valid.shape[2]
    n, prev, slow = 0, -1, 0
    for t in range(T):
        if nb_valid[r, m, t]:
            n += 1
            if prev >= 0:
                dx = nb_xy[r, m, t, 0] - nb_xy[r, m, prev, 0]
                dy = nb_xy[r, m, t, 1] - nb_xy[r, m, prev, 1]
                slow += _length(dx, dy) / ((t - prev) * frame_dt) < min_speed
            prev = t
    return n >= min_frames and rank < T and slow <= rank


@njit(cache=True)
def _qualify_kernel(nb_xy, nb_valid, frame_dt, min_frames, rank, min_speed, out):  # pragma: no cover
    R, M, T = nb_valid.shape
    for r in range(R):
        for m in range(M):
            out[r, m] = _qualifies(nb_xy, nb_valid, r, m, frame_dt, min_frames, rank, min_speed)


def qualifying_neighbors(nb_xy: np.ndarray, nb_valid: np.ndarray, frame_dt: float,
                         params: SocialParams = SocialParams()) -> np.ndarray:
    """[R, M] bool: neighbours long enough observed and not stationary. nb_xy [R, M, T, 2]."""
    out = np.empty(nb_valid.shape[:2], bool)
    _qualify_kernel(np.ascontiguousarray(nb_xy, dtype=np.float64), np.ascontiguousarray(nb_valid, dtype=np.bool_),
                    float(frame_dt), int(params.min_frames), int(params.stationary_rank),
                    float(params.stationary_speed), out)
    return out


@njit(cache=True)
def _fill(xy, valid, out):  # pragma: no cover - compiled
    """`edge_fill` of one track xy [T, 2], valid [T] into out [T, 2]."""
    T = valid.shape[0]
    first = -1
    for t in range(T):
        if valid[t]:
            first = t
            break
    px, py = (xy[first, 0], xy[first, 1]) if first >= 0 else (0.0, 0.0)
    for t in range(T):
        if valid[t]:
            px, py = xy[t, 0], xy[t, 1]
        out[t, 0], out[t, 1] = px, py


@njit(cache=True)
def _edge_fill_kernel(xy, valid, out):  # pragma: no cover - compiled
    for r in range(valid.shape[0]):
        _fill(xy[r], valid[r], out[r])


@njit(cache=True)
def _social_kernel(xy, valid, nb_xy, nb_valid, frame_dt, min_frames, rank, min_speed, radius, lateral, default,
                   out):  # pragma: no cover - compiled
    R, M, T = nb_valid.shape
    a, q = np.empty((T, 2)), np.empty((T, 2))
    e, j = np.empty(T, np.int64), np.empty(T, np.int64)
    dx, dy, norm, d_se = np.empty(T), np.empty(T), np.empty(T), np.empty(T)
    for r in range(R):
        _fill(xy[r], valid[r], a)
        for i in range(T):  # direction of travel per step
            e[i] = max(i, 1) if T > 1 else 0  # the release looks one step ahead at t = 0
            k = e[i] - 1
            while k >= 0 and a[k, 0] == a[e[i], 0] and a[k, 1] == a[e[i], 1]:
                k -= 1
            j[i] = k
            dx[i], dy[i] = a[e[i], 0] - a[max(k, 0), 0], a[e[i], 1] - a[max(k, 0), 1]
            norm[i] = _length(dx[i], dy[i])
            d_se[i] = _length(a[e[i], 0] - a[0, 0], a[e[i], 1] - a[0, 1])
            out[r, i, 0], out[r, i, 1], out[r, i, 2] = default, default, 0.0
        for m in range(M):
            if not _qualifies(nb_xy, nb_valid, r, m, frame_dt, min_frames, rank, min_speed):
                continue
            _fill(nb_xy[r, m], nb_valid[r, m], q)
            for i in range(T):
                qx, qy = q[i, 0], q[i, 1]
                dist = _length(a[i, 0] - qx, a[i, 1] - qy)
                if dist < radius:
                    out[r, i, 2] += 1.0
                if dist > radius or j[i] < 0:
                    continue
                k = j[i]
                if abs(dx[i] * (a[k, 1] - qy) - dy[i] * (a[k, 0] - qx)) / norm[i] >= lateral:
                    continue
                d_end = _length(a[e[i], 0] - qx, a[e[i], 1] - qy)
                d_start = _length(a[0, 0] - qx, a[0, 1] - qy)
                c = 0 if d_end < d_start and d_start > d_se[i] else 1  # front, else back
                out[r, i, c] = min(out[r, i, c], dist)


def social_features(xy: np.ndarray, valid: np.ndarray, nb_xy: np.ndarray, nb_valid: np.ndarray,
                    frame_dt: float, params: SocialParams = SocialParams()) -> np.ndarray:
    """[R, T, 3] (min distance front, min distance back, number of neighbours) per history step.

    xy [R, T, 2], valid [R, T] the tracks; nb_xy [R, M, T, 2], nb_valid [R, M, T] the candidate
    neighbours of each track (rows with no valid frame are ignored); any frame of reference.
    One numba pass per track: edge-fill, neighbour filter and features, no [R, M, T] temporaries.
    """
    out = np.empty(valid.shape + (3,))
    f64, b = np.float64, np.bool_
    _social_kernel(np.ascontiguousarray(xy, dtype=f64), np.ascontiguousarray(valid, dtype=b),
                   np.ascontiguousarray(nb_xy, dtype=f64), np.ascontiguousarray(nb_valid, dtype=b), float(frame_dt),
                   int(params.min_frames), int(params.stationary_rank), float(params.stationary_speed),
                   float(params.radius), float(params.lateral), float(params.default_distance), out)
    return out


class ArgoInputs(NamedTuple):
    """features [R, T, F] (delta x, delta y[, social]); frame: the normalisation; last [R, 2] the
    normalised last history point (futures are predicted relative to it)."""

    features: np.ndarray
    frame: NormFrame
    last: np.ndarray


def argoverse_inputs(xy: np.ndarray, valid: np.ndarray, nb_xy: np.ndarray | None = None,
                     nb_valid: np.ndarray | None = None, frame_dt: float | None = None,
                     params: SocialParams = SocialParams(), use_delta: bool = True) -> ArgoInputs:
    """The per-step inputs of the Argoverse no-map baselines for histories xy [R, T, 2], valid [R, T].

    With neighbours (nb_xy [R, M, T, 2], nb_valid [R, M, T], frame_dt) the 3 social features are
    appended (F = 5), else F = 2.
    """
    filled = edge_fill(np.asarray(xy, np.float64), valid)
    frame = norm_frame(filled)
    norm = to_norm(filled, frame)
    cols = [norm]
    if nb_xy is not None:
        if frame_dt is None:
            raise ValueError("social features need frame_dt")
        cols.append(social_features(np.asarray(xy, np.float64), valid, np.asarray(nb_xy, np.float64),
                                    nb_valid, frame_dt, params))
    feat = np.concatenate(cols, axis=-1) if len(cols) > 1 else norm.copy()
    if use_delta:
        feat[:, 1:, :2] = norm[:, 1:] - norm[:, :-1]
        feat[:, 0] = 0.0
    return ArgoInputs(feat, frame, norm[:, -1])


def flatten_column_major(features: np.ndarray) -> np.ndarray:
    """[R, T, F] -> [R, T * F]: all of feature 0 over time, then feature 1, ... (numpy order="F")."""
    return np.ascontiguousarray(features.transpose(0, 2, 1)).reshape(features.shape[0], -1)


def future_offsets(fut_xy: np.ndarray, inputs: ArgoInputs) -> np.ndarray:
    """[R, F, 2] futures (same frame as the histories) as normalised displacements from the last
    history point: the cumulative sum of the release's future deltas."""
    return to_norm(np.asarray(fut_xy, np.float64), inputs.frame) - inputs.last[:, None]


def future_deltas(fut_xy: np.ndarray, inputs: ArgoInputs) -> np.ndarray:
    """[R, F, 2] the release's output features: normalised first differences, starting from the last
    history point."""
    off = future_offsets(fut_xy, inputs)
    return np.diff(off, axis=1, prepend=np.zeros_like(off[:, :1]))


def offsets_to_positions(offsets: np.ndarray, inputs: ArgoInputs) -> np.ndarray:
    """Normalised displacements [R, ..., F, 2] (e.g. [R, K, F, 2]) back to the histories' frame."""
    ex = (slice(None),) + (None,) * (offsets.ndim - 2)
    return from_norm(offsets + inputs.last[ex], inputs.frame)


def deltas_to_positions(deltas: np.ndarray, inputs: ArgoInputs) -> np.ndarray:
    """Normalised future deltas [R, ..., F, 2] back to positions in the histories' frame (float64):
    `offsets_to_positions` of their cumulative sum (in the deltas' dtype, as np.cumsum), in one pass."""
    deltas = np.asarray(deltas)
    if deltas.dtype.kind != "f":
        deltas = deltas.astype(np.float64)
    R, F = deltas.shape[0], deltas.shape[-2]
    out = np.empty(deltas.shape, np.float64)
    last = np.ascontiguousarray(inputs.last, dtype=np.float64)
    _deltas_kernel(np.ascontiguousarray(deltas.reshape(R, -1, F, 2)), last, *_frame_arrays(inputs.frame),
                   out.reshape(R, -1, F, 2))
    return out


@njit(cache=True)
def _deltas_kernel(d, last, origin, c, s, out):  # pragma: no cover - compiled
    for r in range(d.shape[0]):
        for k in range(d.shape[1]):
            ax, ay = d[r, k, 0, 0], d[r, k, 0, 1]  # the sum in the deltas' dtype, as np.cumsum keeps it
            for t in range(d.shape[2]):
                if t > 0:
                    ax, ay = ax + d[r, k, t, 0], ay + d[r, k, t, 1]
                x, y = np.float64(ax) + last[r, 0], np.float64(ay) + last[r, 1]
                out[r, k, t, 0], out[r, k, t, 1] = _from_norm_point(x, y, origin[r, 0], origin[r, 1], c[r], s[r])
