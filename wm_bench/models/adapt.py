"""Observation <-> AgentBatch: batch-trained models predict through the very features they trained on.

`observation_to_batch` builds, from a world-frame `Observation`, the agent-centric `AgentBatch`
that `wm_bench.data.dataset.AgentDataset` + `collate_agents` would build for the same tracks: the
same frames, gap filling, neighbour selection and lane vectors (it calls the functions of
`wm_bench.data.samples` on the observation's arrays), bit for bit in float32. `batch_to_prediction`
maps agent-frame outputs back to the world frame and sorts modes. `predict_via_batch` is the whole
`Predictor.predict` of a model that has `forward_batch`.

B = predicted rows (every agent row with at least one valid history frame), S/N/T as in
`wm_bench.models.protocol`.
"""

from __future__ import annotations

import itertools
from types import SimpleNamespace
from typing import Any, NamedTuple

import numpy as np
import torch

import wm_bench.jitcache  # noqa: F401  (before any @njit: caches keyed on all numba sources)
from numba import njit

from wm_bench.data.batch import AgentBatch
from wm_bench.data.lane_vectors import LanePieces, build_lane_pieces, lane_features_into
from wm_bench.data.maps.lane_graph import LaneGraph
from wm_bench.data.samples import (LANE_FEATURES, SampleConfig, agent_poses, state_features, track_states,
                                  world_from_agent)
from wm_bench.models.protocol import Observation, Prediction, check_compatible, sort_modes

_PIECES: dict[tuple[int, float, int], tuple[LaneGraph, LanePieces]] = {}
_PIECES_MAX = 8


def lane_pieces(graph: LaneGraph, spacing: float, points: int) -> LanePieces:
    """`build_lane_pieces` of a graph, cached by identity (a planner asks for the same map every call)."""
    key = (id(graph), float(spacing), int(points))
    hit = _PIECES.get(key)
    if hit is not None and hit[0] is graph:
        return hit[1]
    if len(_PIECES) >= _PIECES_MAX:
        _PIECES.pop(next(iter(_PIECES)))
    pieces = build_lane_pieces(graph, spacing, points)
    _PIECES[key] = (graph, pieces)
    return pieces


def _window(obs: Observation, obs_len: int | None) -> tuple[np.ndarray, ...]:
    """xy, valid, heading, velocity cropped (oldest frames dropped) or padded (invalid frames in
    front) to `obs_len` frames."""
    return _crop((obs.xy, obs.valid, obs.heading, obs.velocity), (0.0, False, np.nan, np.nan), obs_len)


def _crop(arrays: tuple[np.ndarray, ...], fills: tuple[Any, ...], obs_len: int | None) -> tuple[np.ndarray, ...]:
    """[S, N, T, ...] arrays cropped or front-padded (with `fills`) to `obs_len` frames."""
    T = arrays[0].shape[2]
    if obs_len is None or obs_len == T:
        return arrays
    if obs_len < T:
        return tuple(a[:, :, T - obs_len:] for a in arrays)
    pad = obs_len - T
    return tuple(np.concatenate([np.full(a.shape[:2] + (pad,) + a.shape[3:], f, a.dtype), a], axis=2)
                 for a, f in zip(arrays, fills))


def scene_neighbors(pos0: np.ndarray, present: np.ndarray, scene: np.ndarray, row: np.ndarray,
                    radius: float, k: int) -> tuple[np.ndarray, np.ndarray]:
    """`samples.nearest_neighbors` for rows of many scenes at once, neighbours from the same scene.

    pos0 [S, N, 2], present [S, N] at the last frame; scene, row [B]. Returns idx [B, M] rows of the
    scene (-1 padded) and count [B]; ties keep row order, as in training.
    """
    d = np.hypot(pos0[scene, :, 0] - pos0[scene, row, 0][:, None], pos0[scene, :, 1] - pos0[scene, row, 1][:, None])
    ok = present[scene] & (d <= radius)
    ok[np.arange(scene.shape[0]), row] = False
    d = np.where(ok, d, np.inf)
    count = np.minimum(ok.sum(axis=1), k)
    M = int(count.max()) if count.size else 0
    idx = np.argsort(d, axis=1, kind="stable")[:, :M]
    return np.where(np.arange(M)[None, :] < count[:, None], idx, -1), count


def observation_to_batch(obs: Observation, config: SampleConfig = SampleConfig(), obs_len: int | None = None,
                         fut_len: int | None = None) -> tuple[AgentBatch, np.ndarray]:
    """The `AgentBatch` of every agent row of `obs`, and index [B, 2] int64 of (scene, row).

    obs_len: history frames the model consumes (None = the observation's). The future is zeros with
    future_mask False ([B, fut_len or obs.fut_len, 2]).
    """
    xy, valid, heading, vel = _window(obs, obs_len)
    S, N, T = valid.shape
    index = np.argwhere(obs.agent_mask & valid.any(axis=2)).astype(np.int64)
    scene, row = index[:, 0], index[:, 1]
    flat = SimpleNamespace(x=xy[..., 0].reshape(S * N, T), y=xy[..., 1].reshape(S * N, T),
                           vx=vel[..., 0].reshape(S * N, T), vy=vel[..., 1].reshape(S * N, T),
                           heading=heading.reshape(S * N, T), frame_dt=float(obs.frame_dt))
    mask = valid.reshape(S * N, T)
    st = track_states(flat, slice(None), mask)  # duck-typed: it reads only these arrays
    g = scene * N + row
    poses = agent_poses(st.pos[g], st.heading[g], mask[g])
    history = state_features(st, g, mask[g], poses, np.float32)
    nb, _ = scene_neighbors(np.nan_to_num(st.pos[:, -1]).reshape(S, N, 2), mask[:, -1].reshape(S, N), scene, row,
                            config.neighbor_radius, config.max_neighbors)
    gn = scene[:, None] * N + np.maximum(nb, 0)
    nb_mask = mask[gn] & (nb >= 0)[..., None]
    neighbors = state_features(st, gn, nb_mask, poses, np.float32)
    ntype = np.where(nb >= 0, obs.object_type[scene[:, None], np.maximum(nb, 0)], -1).astype(np.int64)
    F_lane = len(LANE_FEATURES)
    if obs.graph is None or config.max_lanes == 0:
        lanes = np.zeros((g.shape[0], 0, config.lane_points, F_lane), np.float32)
        lanes_mask = np.zeros(lanes.shape[:3], bool)
    else:
        pieces = lane_pieces(obs.graph, config.lane_spacing, config.lane_points)
        lanes, lanes_mask, _ = lane_features_into(pieces, poses, config.radius, config.max_lanes, F_lane, np.float32)
    F = obs.fut_len if fut_len is None else fut_len
    B = g.shape[0]
    t = torch.from_numpy
    batch = AgentBatch(
        history=t(history), history_mask=t(np.ascontiguousarray(mask[g])),
        future=torch.zeros((B, F, 2), dtype=torch.float32), future_mask=torch.zeros((B, F), dtype=torch.bool),
        neighbors=t(neighbors), neighbors_mask=t(np.ascontiguousarray(nb_mask)), neighbor_type=t(ntype),
        lanes=t(lanes), lanes_mask=t(lanes_mask),
        agent_type=t(obs.object_type[scene, row].astype(np.int64)), world_from_agent=t(world_from_agent(poses)),
        scenario_index=t(scene.copy()), agent_row=t(row.copy()),
        dt=torch.full((B,), float(obs.frame_dt), dtype=torch.float64),
        scenario_ids=("",) * B, track_ids=("",) * B)
    return batch, index


class RowPositions(NamedTuple):
    """What `observation_to_batch` gives a position-only model, without the rest of the batch:
    index [B, 2] (scene, row) and poses [B, 3] as there; history [B, T, 2] float32 =
    ``history[..., :2]``, history_mask [B, T]; neighbors [B, M, T, 2] float32 = ``neighbors[..., :2]``,
    neighbors_mask [B, M, T] (M = 0 without neighbours)."""

    index: np.ndarray
    poses: np.ndarray
    history: np.ndarray
    history_mask: np.ndarray
    neighbors: np.ndarray
    neighbors_mask: np.ndarray


@njit(cache=True)
def _frame_rows_kernel(pos, mask, rows, ox, oy, c, s, out, out_mask):  # pragma: no cover - compiled
    B, M = rows.shape
    T = pos.shape[1]
    for b in range(B):
        for m in range(M):
            g = rows[b, m]
            for t in range(T):
                ok = g >= 0 and mask[g, t]
                out_mask[b, m, t] = ok
                if ok:
                    x, y = pos[g, t, 0] - ox[b], pos[g, t, 1] - oy[b]
                    out[b, m, t, 0] = c[b] * x + s[b] * y  # the float64 expressions, rounded on the store
                    out[b, m, t, 1] = c[b] * y - s[b] * x
                else:
                    out[b, m, t, 0] = 0.0
                    out[b, m, t, 1] = 0.0


def _frames(poses: np.ndarray) -> tuple[np.ndarray, ...]:
    """(ox, oy, cos, sin) [B] of poses [B, 3], the cos / sin as `state_features` takes them."""
    h0 = poses[:, 2][:, None, None]
    return (np.ascontiguousarray(poses[:, 0]), np.ascontiguousarray(poses[:, 1]), np.cos(h0).ravel(),
            np.sin(h0).ravel())


def _frame_rows(pos: np.ndarray, mask: np.ndarray, rows: np.ndarray,
                frames: tuple[np.ndarray, ...]) -> tuple[np.ndarray, np.ndarray]:
    """`state_features`' first two columns in float32 (the same float64 expressions, zeros where the
    mask is False) of the rows pos[rows] in the frames `_frames(poses)` of poses [B, 3], and
    mask[rows] & (rows >= 0), without the gathered copies: pos [G, T, 2] float64, mask [G, T], rows
    [B, M] indices into G (-1: none). Returns [B, M, T, 2] float32 and [B, M, T] bool. (A search's
    neighbour block is [B, 32, T, 2]: numpy's temporaries of it were most of an S-LSTM call.)"""
    B, M = rows.shape
    out, out_mask = np.empty((B, M, pos.shape[1], 2), np.float32), np.empty((B, M, pos.shape[1]), bool)
    _frame_rows_kernel(np.ascontiguousarray(pos, dtype=np.float64), np.ascontiguousarray(mask, dtype=np.bool_),
                       np.ascontiguousarray(rows, dtype=np.int64), *frames, out, out_mask)
    return out, out_mask


def row_positions(xy: np.ndarray, valid: np.ndarray, heading: np.ndarray, obs_len: int | None,
                  max_neighbors: int = 0, neighbor_radius: float = 50.0) -> RowPositions:
    """The agent-frame positions of every row with a valid frame of scenes xy [S, N, T, 2], valid
    [S, N, T], heading [S, N, T] (every row an agent: the search's histories), bit for bit those of
    `observation_to_batch` with `max_neighbors` / `neighbor_radius` and no lanes; `RowPositions`.
    A DESPOT search calls its predictor hundreds of times a step, and the batch's other features,
    which a position-only model never reads, were a third of each call."""
    xy, valid, heading = _crop((xy, valid, heading), (0.0, False, np.nan), obs_len)
    S, N, T = valid.shape
    index = np.argwhere(valid.any(axis=2)).astype(np.int64)
    scene, row = index[:, 0], index[:, 1]
    pos, mask = xy.reshape(S * N, T, 2), valid.reshape(S * N, T)
    g = scene * N + row
    poses = agent_poses(pos[g], heading.reshape(S * N, T)[g], mask[g])
    frames = _frames(poses)
    history, history_mask = _frame_rows(pos, mask, g[:, None], frames)
    if max_neighbors == 0:
        return RowPositions(index, poses, history[:, 0], history_mask[:, 0], np.zeros((g.size, 0, T, 2), np.float32),
                            np.zeros((g.size, 0, T), bool))
    nb, _ = scene_neighbors(np.nan_to_num(pos[:, -1]).reshape(S, N, 2), mask[:, -1].reshape(S, N), scene, row,
                            neighbor_radius, max_neighbors)
    neighbors, nb_mask = _frame_rows(pos, mask, np.where(nb >= 0, scene[:, None] * N + nb, -1), frames)
    return RowPositions(index, poses, history[:, 0], history_mask[:, 0], neighbors, nb_mask)


def batch_to_prediction(traj: torch.Tensor | np.ndarray, prob: torch.Tensor | np.ndarray, batch: AgentBatch,
                        index: np.ndarray, obs: Observation) -> Prediction:
    """Agent-frame outputs traj [B, K, T_fut, 2] and prob [B, K] -> a sorted world-frame `Prediction`.

    Padding rows and rows without history get zeros with uniform probabilities.
    """
    traj = traj.detach().cpu().numpy() if isinstance(traj, torch.Tensor) else np.asarray(traj)
    prob = prob.detach().cpu().numpy() if isinstance(prob, torch.Tensor) else np.asarray(prob)
    return world_prediction(traj, prob, batch.world_from_agent.numpy(), index, obs)


def world_prediction(traj: np.ndarray, prob: np.ndarray, world_from_row: np.ndarray, index: np.ndarray,
                     obs: Observation) -> Prediction:
    """Per-row outputs traj [B, K, T_fut, 2] / prob [B, K] in each row's own frame, world_from_row
    [B, 3, 3], index [B, 2] (scene, row) -> the sorted world-frame `Prediction` of `obs`; rows not
    in `index` get zeros with uniform probabilities."""
    W = world_from_row
    world = np.einsum("bij,bktj->bkti", W[:, :2, :2], traj.astype(np.float64)) + W[:, None, None, :2, 2]
    S, N = obs.agent_mask.shape
    B, K, F = traj.shape[:3]
    out = np.zeros((S, N, K, F, 2))
    p = np.zeros((S, N, K))
    out[index[:, 0], index[:, 1]] = world
    p[index[:, 0], index[:, 1]] = prob
    return sort_modes(out, p)


def torch_generator(rng: np.random.Generator, device: torch.device | str = "cpu") -> torch.Generator:
    """A torch generator seeded by one draw of `rng` (same numpy state -> same torch draws)."""
    return torch.Generator(device=device).manual_seed(int(rng.integers(2**63)))


def model_device(model: Any) -> torch.device:
    """Where a module's parameters (else buffers) live; CPU for anything else."""
    if isinstance(model, torch.nn.Module):
        for t in itertools.chain(model.parameters(), model.buffers()):
            return t.device
    return torch.device("cpu")


def predict_via_batch(model: Any, obs: Observation, config: SampleConfig | None = None) -> Prediction:
    """`Predictor.predict` for a model with `forward_batch(batch, generator)`: check the frame rate
    and horizon, build the batch with the model's `sample_config`, run without gradients, map back."""
    check_compatible(model, obs)
    if config is None:
        config = getattr(model, "sample_config", None) or SampleConfig()
    batch, index = observation_to_batch(obs, config, obs_len=model.obs_len, fut_len=model.fut_len)
    device = model_device(model)
    with torch.no_grad():
        traj, prob = model.forward_batch(batch.to(device), torch_generator(obs.rng, device))
    return batch_to_prediction(traj, prob, batch, index, obs)
