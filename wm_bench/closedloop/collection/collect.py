"""Data collection for one episode: run the simulator, record frames, cut windows into scenarios.

An episode is a pure function of (collection config, run seed, episode index): its generator is
``default_rng(SeedSequence([run_seed, episode]))``; it draws the map (uniform over the run's maps),
the simulator seed, the window choice (``release`` policy) and the interested agents, in that order.

Recording: a frame every `frame_dt` (a whole number of simulator steps) for `episode_s` seconds,
from time `warmup_s` on, or until the ego's route ends. At each frame the ego's observed set is the
release's observation model: the `observe_max` agents nearest the ego within `observe_radius` m.

Per chosen window (see `windows`), with id ``<run_name>-e<episode:06d>-w<k>`` (k in start order):
the tracks are the ego (row 0), the interested agent (row 1), then every other agent observed at
least once in the window, by agent id; track ids are the simulator's agent ids. ``valid`` = the agent exists in the world at that frame (its true state is stored even
where it is not observed); ``observed`` = it is in the observed set (for the ego: always). Routes:
the lanes the track is on from the last observed frame to the window's end, in order, followed by
the lanes of the simulator's route of the agent at the window's end (which reaches >= 50 m ahead);
pedestrians off lanes contribute none. `crossing`: each pedestrian's mid-block road crossing while
it is on one (`WorldFrame.crossing`). The `SimState` is the simulator snapshot at the last
observed frame.

A window's state is needed at its last observed frame, known only once the whole episode is
recorded. The first pass therefore keeps a snapshot every `checkpoint_every` frames (and every
agent's route at every frame that can end a window: cheap); then each state is made by restoring
the latest checkpoint (`Simulator.from_state`) and stepping to the frame, which must reproduce the
recording exactly (checked). checkpoint_every=1 snapshots every frame; a value above the episode
length replays from the start. All give the same scenarios and states. Measured on beijing (61
agents, 2026-12): 9 steps 1.05 ms, snapshot 0.95 ms, from_state 0.85 ms; with checkpoints every
10 frames the states cost ~40 ms per 60 s episode against ~190 ms for a snapshot at every frame.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from wm_bench.closedloop.planning.driver import PlannerDriver
from wm_bench.closedloop.planning.registry import build_planner
from wm_bench.closedloop.collection.windows import WindowPolicy, choose_focal, choose_windows, track_categories
from wm_bench.data.maps.lane_graph import NO_LANE, LaneGraph
from wm_bench.data.scenario import Scenario, SimState
from wm_bench.data.types import Category, ObjectType
from wm_bench.sim.observe import observed_set
from wm_bench.sim.params import steps_per_frame

SPLITS = (("train", 0.8), ("val", 0.1), ("test", 0.1))
FRAME_FIELDS = ("x", "y", "heading", "vx", "vy", "length", "width")
SOURCE_TYPE = {ObjectType.VEHICLE: "car", ObjectType.CYCLIST: "bicycle", ObjectType.PEDESTRIAN: "pedestrian"}


@dataclass(frozen=True)
class CollectConfig:
    """What one episode records and how it is cut (the run-level part of the generation config)."""

    run_name: str = "run"
    run_seed: int = 0
    episode_s: float = 60.0
    warmup_s: float = 0.0
    frame_dt: float = 0.3
    obs_len: int = 20
    window: WindowPolicy = field(default_factory=WindowPolicy)
    observe_radius: float = 50.0
    observe_max: int = 20
    ego_policy: str = "gamma"   # the logging policy's name (recorded in every scenario)
    ego_planner: Mapping[str, Any] | None = None  # a planner drives the ego instead (`driver.PlannerDriver`)
    checkpoint_every: int = 10  # frames between the first pass's snapshots (see the module docstring)
    splits: tuple[tuple[str, float], ...] = SPLITS

    def __post_init__(self) -> None:
        if not 0 < self.obs_len < self.window.length:
            raise ValueError(f"obs_len {self.obs_len} must be in 1..{self.window.length - 1}")
        if self.checkpoint_every < 1:
            raise ValueError(f"checkpoint_every {self.checkpoint_every} < 1")
        if abs(sum(f for _, f in self.splits) - 1.0) > 1e-9:
            raise ValueError(f"split fractions {self.splits} do not sum to 1")


@dataclass(frozen=True, eq=False)
class Recording:
    """Every agent of an episode over its recorded frames. N = agents ever alive, F = frames.

    Attributes:
        agent_id: [N] int64 sorted simulator ids. object_type: [N] int8. ego: row of the ego.
        frames: [F] int64 simulator step index of each frame.
        x, y, heading, vx, vy, length, width: [N, F] float64, NaN where the agent is absent.
        lane: [N, F] int32 lane index, NO_LANE where absent or off lanes.
        present: [N, F] bool, the agent exists. observed: [N, F] bool, in the ego's observed set
            (False for the ego's own row).
        crossing: [N, F, 4] float64 mid-block crossing segments (`WorldFrame.crossing`), or None
            when the simulator's frames carry none.
    """

    agent_id: np.ndarray
    object_type: np.ndarray
    ego: int
    frames: np.ndarray
    x: np.ndarray
    y: np.ndarray
    heading: np.ndarray
    vx: np.ndarray
    vy: np.ndarray
    length: np.ndarray
    width: np.ndarray
    lane: np.ndarray
    present: np.ndarray
    observed: np.ndarray
    crossing: np.ndarray | None = None

    @property
    def num_frames(self) -> int:
        return int(self.frames.size)


def episode_rng(run_seed: int, episode: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([run_seed, episode]))


def episode_split(run_seed: int, episode: int, splits: Sequence[tuple[str, float]] = SPLITS) -> str:
    """Split of an episode from a hash of (run seed, episode): stable under resume and sharding."""
    digest = hashlib.blake2b(f"wm_bench.split/{run_seed}/{episode}".encode(), digest_size=8).digest()
    u = int.from_bytes(digest, "little") / 2.0**64
    acc = 0.0
    for name, frac in splits:
        acc += frac
        if u < acc:
            return name
    return splits[-1][0]


def build_recording(frames: Sequence[Any], steps: np.ndarray, radius: float, max_agents: int) -> Recording:
    """Pack a list of `WorldFrame`s into dense [N, F] arrays keyed by agent id."""
    ids = np.concatenate([f.agent_id for f in frames]).astype(np.int64)
    col = np.repeat(np.arange(len(frames)), [f.agent_id.size for f in frames])
    agent_id, row = np.unique(ids, return_inverse=True)
    N, F = agent_id.size, len(frames)
    out: dict[str, np.ndarray] = {}
    for name in FRAME_FIELDS:
        arr = np.full((N, F), np.nan)
        arr[row, col] = np.concatenate([getattr(f, name) for f in frames])
        out[name] = arr
    lane = np.full((N, F), NO_LANE, np.int32)
    lane[row, col] = np.concatenate([f.lane for f in frames])
    present = np.zeros((N, F), bool)
    present[row, col] = True
    observed = np.zeros((N, F), bool)
    observed[row, col] = np.concatenate([observed_set(f.x, f.y, f.ego_row, radius, max_agents) for f in frames])
    object_type = np.zeros(N, np.int8)
    object_type[row] = np.concatenate([f.object_type for f in frames])
    crossing = None
    if all(getattr(f, "crossing", None) is not None for f in frames):
        crossing = np.full((N, F, 4), np.nan)
        crossing[row, col] = np.concatenate([f.crossing for f in frames])
    ego = int(np.searchsorted(agent_id, frames[0].agent_id[frames[0].ego_row]))
    return Recording(agent_id=agent_id, object_type=object_type, ego=ego, frames=np.asarray(steps, np.int64),
                     lane=lane, present=present, observed=observed, crossing=crossing, **out)


def _lane_route(graph: LaneGraph, lanes: np.ndarray, tail: Sequence[str]) -> tuple[str, ...]:
    """Lane ids visited (in order, each once), then `tail` minus those already listed."""
    lanes = lanes[lanes != NO_LANE]
    seen = dict.fromkeys(graph.lane_ids[lanes].tolist())
    return tuple([*seen, *(t for t in tail if t not in seen)])


class _Replay:
    """A simulator restored from the latest checkpoint at or before a frame and stepped to it,
    checking on the way that it reproduces the recording."""

    def __init__(self, simulator: Any, graph: LaneGraph, params: Any, rec: Recording, k: int,
                 checkpoints: dict[int, SimState]) -> None:
        self.simulator, self.graph, self.params, self.rec, self.k = simulator, graph, params, rec, k
        self.checkpoints = checkpoints
        self.sim: Any = None
        self.frame_index = -1

    def goto(self, f: int) -> Any:
        c = max(x for x in self.checkpoints if x <= f)
        if self.sim is None or not c <= self.frame_index <= f:
            self.sim = self.simulator.from_state(self.graph, self.params, self.checkpoints[c])
            self.frame_index = c
        if f > self.frame_index:
            self.sim.step(self.k * (f - self.frame_index))
        self.frame_index = f
        wf = self.sim.frame()
        rec = self.rec
        rows = np.searchsorted(rec.agent_id, wf.agent_id)
        if (not np.array_equal(np.sort(wf.agent_id), rec.agent_id[rec.present[:, f]])
                or not np.array_equal(wf.x, rec.x[rows, f]) or not np.array_equal(wf.y, rec.y[rows, f])):
            raise RuntimeError(f"the simulator resumed from frame {c} did not reproduce frame {f} of its "
                               "own recording: from_state/step are not exact")
        return self.sim


def max_frames(cfg: CollectConfig) -> int:
    """Frames of an episode that runs its full `episode_s` (frame 0 at the start included)."""
    return int(round(cfg.episode_s / cfg.frame_dt)) + 1


def record_episode(sim: Any, cfg: CollectConfig, dt: float,
                   on_frame: Callable[[int, Any], None] | None = None, driver: Any = None) -> Recording:
    """Step `sim` (step `dt`) and record its frames (calls ``on_frame(frame_index, frame)`` after each;
    a `driver` then sets the ego's command for the frame's period)."""
    k = steps_per_frame(cfg.frame_dt, dt)
    warm = steps_per_frame(cfg.warmup_s, dt) if cfg.warmup_s > 0 else 0
    if warm:
        sim.step(warm)
    n_frames = max_frames(cfg)
    frames, steps = [sim.frame()], [warm]
    if on_frame:
        on_frame(0, frames[0])
    while len(frames) < n_frames and not sim.ego_done:
        if driver is not None:
            driver.drive(sim, len(frames) - 1)
        sim.step(k)
        frames.append(sim.frame())
        steps.append(steps[-1] + k)
        if on_frame:
            on_frame(len(frames) - 1, frames[-1])
    return build_recording(frames, np.asarray(steps), cfg.observe_radius, cfg.observe_max)


def collect_episode(graphs: Sequence[LaneGraph], params: Any, cfg: CollectConfig, episode: int,
                    simulator: Callable[..., Any] | None = None) -> tuple[list[Scenario], list[SimState]]:
    """Simulate one episode and return its scenarios and their simulator states (same order).

    Args:
        graphs: the run's maps; the episode draws one uniformly.
        params: `SimParams` (its ``dt`` is the simulator step).
        simulator: the Simulator class (default `wm_bench.sim.simulator.Simulator`).
    """
    if simulator is None:
        from wm_bench.sim.simulator import Simulator as simulator
    k = steps_per_frame(cfg.frame_dt, params.dt)
    rng = episode_rng(cfg.run_seed, episode)
    graph = graphs[int(rng.integers(len(graphs)))]
    seed = int(rng.integers(2**63 - 1))

    L, H, K = cfg.window.length, cfg.obs_len, cfg.checkpoint_every
    driver = None
    if cfg.ego_planner:
        driver = PlannerDriver(cfg.ego_planner, graph, cfg.frame_dt, H, L - H, seed, cfg.observe_radius,
                               cfg.observe_max, build_planner)
        K = 1  # replaying a frame would re-run the planner: keep every frame's state instead
    last_state = max_frames(cfg) - 1 - (L - H)  # the last frame that can be a window's state frame
    checkpoints: dict[int, SimState] = {}
    routes: dict[int, tuple[np.ndarray, Any]] = {}
    sim = simulator(graph, params, seed, ego_policy="external" if driver else cfg.ego_policy)

    def keep(f: int, wf: Any) -> None:
        if f % K == 0 and f <= max(last_state, 0):
            checkpoints[f] = sim.snapshot("", H - 1)
        if f >= L - 1:  # plans are cheap next to a snapshot: keep every possible window end's
            routes[f] = (wf.agent_id, sim.route_plans())

    rec = record_episode(sim, cfg, params.dt, keep, driver)
    starts = choose_windows(rec.observed, cfg.window, rng)  # the ego's row is never observed
    if starts.size == 0:
        return [], []
    split = episode_split(cfg.run_seed, episode, cfg.splits)
    plans = [_plan_window(rec, s, L, rng) for s in starts]
    ids = [f"{cfg.run_name}-e{episode:06d}-w{w}" for w in range(len(starts))]
    replay = _Replay(simulator, graph, params, rec, k, checkpoints)
    scenarios, states = [], []
    for w, s in enumerate(starts):
        # A driver's seed and frame: what `planners.logging` needs to re-run it.
        info = {"driver_seed": seed, "episode_frame": int(s) + H - 1} if driver else None
        states.append(replay.goto(int(s) + H - 1).snapshot(ids[w], H - 1, info))
        ids_f, plans_f = routes[int(s) + L - 1]
        tails = _route_tails(ids_f, plans_f, rec.agent_id[plans[w][0]])
        scenarios.append(_scenario(rec, graph, cfg, ids[w], int(s), *plans[w], tails, split, seed, episode))
    return scenarios, states


def _plan_window(rec: Recording, s: int, L: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Rows of the window's tracks (ego, focal, then the rest by agent id) and their categories."""
    obs = rec.observed[:, s:s + L]
    kept = np.flatnonzero(obs.any(1))
    kept = kept[kept != rec.ego]
    full = obs[kept].all(1)
    ex, ey = rec.x[rec.ego, s:s + L], rec.y[rec.ego, s:s + L]
    focal = choose_focal(rec.x[kept, s:s + L], rec.y[kept, s:s + L], full, ex, ey, rng)
    cat = track_categories(obs[kept], focal)
    order = np.concatenate([[focal], np.delete(np.arange(kept.size), focal)])
    rows = np.concatenate([[rec.ego], kept[order]])
    return rows, np.concatenate([[np.int8(Category.EGO)], cat[order]]).astype(np.int8)


def _route_tails(frame_ids: np.ndarray, plans: Any, agent_ids: np.ndarray) -> dict[int, tuple[str, ...]]:
    """Simulator routes, by agent id, of those of `agent_ids` alive in a frame.

    Args:
        frame_ids: [M] int64 agent ids of the frame's rows; plans: their `sim.RoutePlans` (anything
            with ``routes(rows)``).
    """
    ids = agent_ids[np.isin(agent_ids, frame_ids)]
    order = np.argsort(frame_ids)
    rows = order[np.searchsorted(frame_ids, ids, sorter=order)]
    return {int(a): r for a, r in zip(ids, plans.routes(rows))}


def _scenario(rec: Recording, graph: LaneGraph, cfg: CollectConfig, sid: str, s: int, rows: np.ndarray,
              category: np.ndarray, tails: dict[int, tuple[str, ...]], split: str, seed: int,
              episode: int) -> Scenario:
    L, H = cfg.window.length, cfg.obs_len
    sl = (rows[:, None], np.arange(s, s + L)[None, :])
    valid = rec.present[sl]
    observed = rec.observed[sl]
    observed[0] = valid[0]  # the ego observes itself
    frame_ns = int(round(cfg.frame_dt * 1e9))
    warm_ns = int(round(cfg.warmup_s * 1e9))
    otype = rec.object_type[rows]
    routes = tuple(_lane_route(graph, rec.lane[r, s + H - 1:s + L], tails.get(int(rec.agent_id[r]), ()))
                   for r in rows)
    return Scenario(
        scenario_id=sid, map_id=graph.map_id, frame_dt=float(cfg.frame_dt), obs_len=H,
        timestamps_ns=warm_ns + frame_ns * np.arange(s, s + L, dtype=np.int64),
        track_ids=np.array([str(a) for a in rec.agent_id[rows]], dtype=object),
        object_type=otype.astype(np.int8),
        source_type=np.array([SOURCE_TYPE.get(int(t), ObjectType(int(t)).name.lower()) for t in otype], dtype=object),
        category=category, valid=valid, observed=observed, routes=routes,
        crossing=None if rec.crossing is None else rec.crossing[sl],
        split=split, source="sim", seed=seed, logging_policy=cfg.ego_policy,
        source_id=f"{cfg.run_name}-e{episode:06d}@{s}",
        **{name: getattr(rec, name)[sl] for name in FRAME_FIELDS},
    )
