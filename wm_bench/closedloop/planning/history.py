"""What the ego remembers of the road users it observed: the history a predictor is given.

One entry per planner step (the dataset's frame spacing), the newest last, `length` entries at
most: the ids alive then, their states and whether each was in the ego's observed set. An
`Observation` for a set of agents holds the last `length` entries, right-aligned (the newest frame
at index T_obs - 1), valid where the agent was observed then (the ego always observes itself):
the view `evaluate.py observed_only=true` gives a predictor on static data.

An episode resumed from a scenario starts with the scenario's observed frames before the resume
frame, so the first prediction has a full history, as in the dataset.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from wm_bench.data.maps.lane_graph import LaneGraph
from wm_bench.data.scenario import Scenario
from wm_bench.models.protocol import Observation

_FIELDS = ("x", "y", "heading", "vx", "vy")


@dataclass(frozen=True, eq=False)
class _Entry:
    ids: np.ndarray       # [M] int64, sorted
    state: np.ndarray     # [5, M] float64: x, y, heading, vx, vy
    seen: np.ndarray      # [M] bool: observed (or the ego)


class History:
    """The last `length` planner frames of every agent, as the ego saw them."""

    def __init__(self, length: int) -> None:
        if length < 1:
            raise ValueError(f"history length {length} < 1")
        self.length = int(length)
        self._entries: deque[_Entry] = deque(maxlen=self.length)

    def __len__(self) -> int:
        return len(self._entries)

    def push(self, ids: np.ndarray, x: np.ndarray, y: np.ndarray, heading: np.ndarray, vx: np.ndarray,
             vy: np.ndarray, seen: np.ndarray) -> None:
        """Append one frame; arrays are [M] over the agents alive then (any order)."""
        ids = np.asarray(ids, np.int64)
        order = np.argsort(ids, kind="stable")
        state = np.stack([np.asarray(a, np.float64) for a in (x, y, heading, vx, vy)])[:, order]
        self._entries.append(_Entry(ids[order], state, np.asarray(seen, bool)[order]))

    def push_frame(self, wf: object, seen: np.ndarray) -> None:
        """Append a simulator `WorldFrame` with the ego's observed set `seen` [M] (the ego sees itself)."""
        own = np.arange(wf.agent_id.size) == wf.ego_row
        self.push(wf.agent_id, wf.x, wf.y, wf.heading, wf.vx, wf.vy, seen | own)

    @classmethod
    def from_scenario(cls, scenario: Scenario, length: int, upto: int) -> History:
        """The scenario's frames before frame `upto` (the last `length - 1` of them), observed flags as stored.

        Track ids must be integers (simulator agent ids, as in simulated stores)."""
        hist = cls(length)
        ids = np.array([int(t) for t in scenario.track_ids], np.int64)
        seen = scenario.observed.copy()
        seen[0] = scenario.valid[0]  # the ego's own row
        for f in range(max(0, upto - (length - 1)), upto):
            ok = scenario.valid[:, f]
            hist.push(ids[ok], *(getattr(scenario, n)[ok, f] for n in _FIELDS), seen=seen[ok, f])
        return hist

    def observation(self, ids: np.ndarray, object_type: np.ndarray, length: np.ndarray, width: np.ndarray,
                    ego_row: int, graph: LaneGraph | None, frame_dt: float, fut_len: int,
                    rng: np.random.Generator) -> Observation:
        """An S = 1 `Observation` of the agents `ids` [N] (types, extents [N]; the ego at `ego_row`)."""
        ids = np.asarray(ids, np.int64)
        N, T = ids.size, self.length
        xy = np.zeros((1, N, T, 2))  # as `observation_from_scenarios`: 0 where not valid
        heading = np.full((1, N, T), np.nan)
        vel = np.full((1, N, T, 2), np.nan)
        valid = np.zeros((1, N, T), bool)
        first = T - len(self._entries)
        for k, e in enumerate(self._entries):
            if e.ids.size == 0:
                continue
            r = np.minimum(np.searchsorted(e.ids, ids), e.ids.size - 1)
            hit = (e.ids[r] == ids) & e.seen[r]
            n, r = np.flatnonzero(hit), r[hit]
            t = first + k
            xy[0, n, t, 0], xy[0, n, t, 1] = e.state[0, r], e.state[1, r]
            heading[0, n, t] = e.state[2, r]
            vel[0, n, t, 0], vel[0, n, t, 1] = e.state[3, r], e.state[4, r]
            valid[0, n, t] = True
        return Observation(xy=xy, valid=valid, heading=heading, velocity=vel,
                           object_type=np.asarray(object_type, np.int8)[None], agent_mask=np.ones((1, N), bool),
                           ego_row=np.array([ego_row], np.int64), frame_dt=float(frame_dt), fut_len=int(fut_len),
                           graph=graph, rng=rng, length=np.asarray(length, np.float64)[None],
                           width=np.asarray(width, np.float64)[None])
