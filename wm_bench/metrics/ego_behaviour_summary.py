"""The logging ego's behaviour (`wm_bench.metrics.ego_behaviour`) summed over a scenario store.

Aggregation (`EgoBehaviourAccumulator`, `ego_behaviour_stats`): running sums and fixed-bin
histograms (0.01 units; p5/p50/p95 linear inside a bin, exact to 0.01; means from exact sums), so
memory does not grow with the store's tracks; the one exception is the bootstrap, for which it
keeps one row of `ROW_COLUMNS` sums per scenario (126 float64, ~1 KB: 3 MB for 3,000 scenarios,
60 MB for 60,000). Frame means pool frames (a scenario weighs by its frames);
`..._per_scenario` values are means over scenarios. The bootstrap
(`bootstrap_ratios`) resamples *episodes* with replacement (the 2-3 windows a generated episode
yields share its seed and are not independent; a scenario without a seed is its own episode) and
recomputes each ratio of sums: a percentile interval, fixed seed.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

import numpy as np

from wm_bench.data.scenario import Scenario
from wm_bench.metrics.ego_behaviour import (_GROUP_NAMES, _REACTION_KEYS, REACTION_COLUMNS, EgoParams,
                                             EgoScenarioStats, ego_scenario_stats)


@dataclass
class Histogram:
    """Counts of values in fixed bins [lo, hi) of width `res`, plus under/overflow cells, and their
    exact sum (constant memory)."""

    lo: float
    hi: float
    res: float
    counts: np.ndarray = field(init=False)
    total: float = 0.0

    def __post_init__(self) -> None:
        self.counts = np.zeros(int(round((self.hi - self.lo) / self.res)) + 2, np.int64)

    def add(self, values: np.ndarray) -> None:
        v = np.asarray(values, np.float64).ravel()
        v = v[np.isfinite(v)]
        n = self.counts.size - 2
        k = np.clip(np.floor((v - self.lo) / self.res).astype(np.int64), -1, n) + 1
        self.counts += np.bincount(k, minlength=n + 2)
        self.total += float(v.sum())

    def quantile(self, q: float) -> float | None:
        """Linear inside the bin; the range's end when the rank falls in the under/overflow."""
        n = int(self.counts.sum())
        if not n:
            return None
        cum = np.cumsum(self.counts)
        k = int(np.searchsorted(cum, q * n))
        if k == 0 or k == self.counts.size - 1:
            return float(self.lo if k == 0 else self.hi)
        frac = (q * n - cum[k - 1]) / self.counts[k]
        return float(self.lo + (k - 1 + frac) * self.res)

    def summary(self) -> dict:
        n = int(self.counts.sum())
        return {"count": n, "mean": float(self.total / n) if n else None,
                **{f"p{round(q * 100)}": self.quantile(q) for q in (0.05, 0.5, 0.95)}}


# Per-scenario sums kept for the bootstrap (one row per scenario).
ROW_COLUMNS: tuple[str, ...] = (
    "one", "ego_frames", "speed_sum", "abs_accel_frames", "abs_accel_sum", "stopped_frames", "stop_events",
    "distance_km", "minutes", "has_map", "lane_changes", "lead_frames", "gap_sum", "headway_frames",
    "headway_sum", "vehicle_lead_frames", "vehicle_gap_sum", "vehicle_headway_frames", "vehicle_headway_sum",
    "exo_eligible", "exo_hit", "ego_collision",
    *(f"{g}_{w}_{q}" for g in _REACTION_KEYS for w in ("near", "far") for q in REACTION_COLUMNS),
    *(f"{g}_frames" for g in _REACTION_KEYS),
)
# name -> (numerator, denominator) columns: the figures with a bootstrap interval.
RATIOS: dict[str, tuple[str, str]] = {
    "ego_speed_mean_mps": ("speed_sum", "ego_frames"),
    "ego_abs_accel_mean_mps2": ("abs_accel_sum", "abs_accel_frames"),
    "stop_frame_rate": ("stopped_frames", "ego_frames"),
    "stop_events_per_scenario": ("stop_events", "one"),
    "stop_events_per_min": ("stop_events", "minutes"),
    "lane_changes_per_scenario": ("lane_changes", "has_map"),
    "lane_changes_per_km": ("lane_changes", "distance_km"),
    "lead_frame_rate": ("lead_frames", "ego_frames"),
    "gap_mean_m": ("gap_sum", "lead_frames"),
    "headway_mean_s": ("headway_sum", "headway_frames"),
    "vehicle_lead_frame_rate": ("vehicle_lead_frames", "ego_frames"),
    "vehicle_gap_mean_m": ("vehicle_gap_sum", "vehicle_lead_frames"),
    "vehicle_headway_mean_s": ("vehicle_headway_sum", "vehicle_headway_frames"),
    "exo_collision_agent_rate": ("exo_hit", "exo_eligible"),
    "ego_collision_scenario_rate": ("ego_collision", "one"),
    **{f"{g}_{k}_{w}": (f"{g}_{w}_{col}", f"{g}_{w}_{den}") for g in _REACTION_KEYS
       for k, col, den in (("accel_mean_mps2", "accel_sum", "accel_frames"),
                           ("decel_mean_mps2", "decel_sum", "accel_frames"),
                           ("speed_mean_mps", "speed_sum", "speed_frames"))
       for w in ("near", "far")},
    **{f"{g}_near_frame_share": (f"{g}_near_frames", f"{g}_frames") for g in _REACTION_KEYS},
}
# name -> (ratio a, ratio b): differences a - b with a bootstrap interval.
DIFFERENCES: dict[str, tuple[str, str]] = {
    f"{g}_{k}_near_minus_far": (f"{g}_{k}_near", f"{g}_{k}_far")
    for g in _REACTION_KEYS for k in ("accel_mean_mps2", "decel_mean_mps2", "speed_mean_mps")
}


def scenario_row(st: EgoScenarioStats) -> np.ndarray:
    """[len(ROW_COLUMNS)] float64 sums of one scenario, in `ROW_COLUMNS` order."""
    acc = st.accel[np.isfinite(st.accel)]
    hw = st.headway[np.isfinite(st.headway)]
    gap = st.gap[np.isfinite(st.gap)]
    vgap = st.vehicle_gap[np.isfinite(st.vehicle_gap)]
    vhw = st.vehicle_headway[np.isfinite(st.vehicle_headway)]
    has_map = st.lane_changes is not None
    row = {
        "one": 1.0, "ego_frames": st.speed.size, "speed_sum": float(np.nansum(st.speed)),
        "abs_accel_frames": acc.size, "abs_accel_sum": float(np.abs(acc).sum()),
        "stopped_frames": int(st.stopped.sum()), "stop_events": st.stop_events,
        "distance_km": st.distance_m / 1000.0, "minutes": st.speed.size * st.frame_dt / 60.0,
        "has_map": float(has_map), "lane_changes": float(st.lane_changes or 0),
        "lead_frames": gap.size, "gap_sum": float(gap.sum()), "headway_frames": hw.size,
        "headway_sum": float(hw.sum()), "vehicle_lead_frames": vgap.size, "vehicle_gap_sum": float(vgap.sum()),
        "vehicle_headway_frames": vhw.size, "vehicle_headway_sum": float(vhw.sum()), "exo_eligible": st.exo_eligible, "exo_hit": st.exo_hit,
        "ego_collision": float(st.ego_collision),
    }
    cols = REACTION_COLUMNS
    G = len(_GROUP_NAMES)
    for ki, g in enumerate(_REACTION_KEYS):
        v, gi = divmod(ki, G + 1)
        sums = st.reaction[v].sum(axis=0) if gi == 0 else st.reaction[v, gi - 1]
        for wi, w in enumerate(("near", "far")):
            for ci, q in enumerate(cols):
                row[f"{g}_{w}_{q}"] = sums[wi, ci]
        row[f"{g}_frames"] = st.reaction_frames[v].sum() if gi == 0 else st.reaction_frames[v, gi - 1]
    return np.array([row[c] for c in ROW_COLUMNS], np.float64)


def _ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    num, den = np.asarray(num, np.float64), np.asarray(den, np.float64)
    return np.divide(num, den, out=np.full(np.shape(num), np.nan), where=den != 0)


def ratio_values(sums: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Every figure of `RATIOS` and `DIFFERENCES` from column sums (arrays [B] or scalars)."""
    out = {k: _ratio(sums[n], sums[d]) for k, (n, d) in RATIOS.items()}
    out.update({k: out[a] - out[b] for k, (a, b) in DIFFERENCES.items()})
    return out


def episode_rows(rows: np.ndarray, keys: list) -> np.ndarray:
    """[K, C] the per-scenario rows [N, C] summed per episode (K distinct `keys` [N], in order of
    first appearance). Every figure is a ratio of sums, so it is the same from either."""
    rows = np.asarray(rows, np.float64).reshape(-1, len(ROW_COLUMNS))
    first: dict = {}
    inverse = np.array([first.setdefault(k, len(first)) for k in keys], np.int64)
    out = np.zeros((len(first), rows.shape[1]))
    np.add.at(out, inverse, rows)
    return out


def _resampled_figures(rows: np.ndarray, n_boot: int, rng: np.random.Generator,
                       chunk: int = 100) -> dict[str, np.ndarray]:
    """[n_boot] values of every `ratio_values` figure, each from N units (scenarios or episodes)
    of `rows` [N, C] drawn with replacement (N > 0)."""
    N = rows.shape[0]
    draws: list[dict[str, np.ndarray]] = []
    done = 0
    while done < n_boot:
        b = min(chunk, n_boot - done)
        sums = rows[rng.integers(0, N, size=(b, N))].sum(axis=1)  # [b, C]
        draws.append(ratio_values({c: sums[:, i] for i, c in enumerate(ROW_COLUMNS)}))
        done += b
    return {k: np.concatenate([d[k] for d in draws]) for k in draws[0]}


def _percentiles(values: np.ndarray, level: float) -> tuple[float | None, float | None]:
    v = values[np.isfinite(values)]
    alpha = (1.0 - level) / 2
    return (float(np.quantile(v, alpha)), float(np.quantile(v, 1 - alpha))) if v.size else (None, None)


def _figure_names() -> list[str]:
    return list(RATIOS) + list(DIFFERENCES)


def bootstrap_ratios(rows: np.ndarray, n_boot: int = 2000, level: float = 0.95, seed: int = 0,
                     chunk: int = 100) -> dict[str, tuple[float | None, float | None]]:
    """Percentile bootstrap intervals of every `ratio_values` figure over the units of `rows`.

    Args:
        rows: [N, C] sums per unit: per scenario (`scenario_row`) or per episode (`episode_rows`).
        n_boot: resamples; each draws N units with replacement (numpy Generator, `seed`).
        level: coverage of the interval.
        chunk: resamples drawn at a time (memory chunk x N indices).
    Returns:
        name -> (lo, hi); (None, None) when N is 0 or no resample defines the figure. Resamples whose
        denominator is 0 are left out of that figure's percentiles.
    """
    rows = np.asarray(rows, np.float64)
    if rows.shape[0] == 0 or n_boot <= 0:
        return {k: (None, None) for k in _figure_names()}
    draws = _resampled_figures(rows, n_boot, np.random.default_rng(seed), chunk)
    return {k: _percentiles(v, level) for k, v in draws.items()}


def bootstrap_differences(rows_a: np.ndarray, rows_b: np.ndarray, n_boot: int = 2000, level: float = 0.95,
                          seed: int = 0, chunk: int = 100) -> dict[str, dict]:
    """Every `ratio_values` figure of b minus a, with a percentile bootstrap interval: the two sets
    of units (rows_a [N_a, C], rows_b [N_b, C]; scenarios or episodes) are resampled independently.

    Returns:
        name -> {"value": b - a or None, "ci": [lo, hi]}.
    """
    rows_a, rows_b = np.asarray(rows_a, np.float64), np.asarray(rows_b, np.float64)
    pa = ratio_values(dict(zip(ROW_COLUMNS, rows_a.sum(axis=0))))
    pb = ratio_values(dict(zip(ROW_COLUMNS, rows_b.sum(axis=0))))
    out = {}
    if rows_a.shape[0] and rows_b.shape[0] and n_boot > 0:
        rng = np.random.default_rng(seed)
        da = _resampled_figures(rows_a, n_boot, rng, chunk)
        db = _resampled_figures(rows_b, n_boot, rng, chunk)
    for k in _figure_names():
        diff = float(pb[k] - pa[k])
        ci = _percentiles(db[k] - da[k], level) if rows_a.shape[0] and rows_b.shape[0] and n_boot > 0 else (None, None)
        out[k] = {"value": diff if np.isfinite(diff) else None, "ci": list(ci)}
    return out


@dataclass
class EgoBehaviourAccumulator:
    """Running sums of one scope (all maps, or one map): histograms and per-scenario rows."""

    num_scenarios: int = 0
    scenarios_without_ego: int = 0
    speed: Histogram = field(default_factory=lambda: Histogram(0.0, 60.0, 0.01))
    accel: Histogram = field(default_factory=lambda: Histogram(-30.0, 30.0, 0.01))
    gap: Histogram = field(default_factory=lambda: Histogram(0.0, 60.0, 0.01))
    headway: Histogram = field(default_factory=lambda: Histogram(0.0, 120.0, 0.01))
    vehicle_gap: Histogram = field(default_factory=lambda: Histogram(0.0, 60.0, 0.01))
    vehicle_headway: Histogram = field(default_factory=lambda: Histogram(0.0, 120.0, 0.01))
    lane_changes_left: int = 0
    lane_changes_right: int = 0
    lane_frames: int = 0
    rows: list[np.ndarray] = field(default_factory=list)
    episodes: list = field(default_factory=list)  # the episode key of each row

    def add(self, st: EgoScenarioStats | None, episode=None) -> None:
        """Add one scenario (None: it has no ego); `episode` (any hashable, e.g. the scenario's
        seed) groups the windows of one episode for the bootstrap (None: its own episode)."""
        self.num_scenarios += 1
        if st is None:
            self.scenarios_without_ego += 1
            return
        self.speed.add(st.speed)
        self.accel.add(st.accel)
        self.gap.add(st.gap)
        self.headway.add(st.headway)
        self.vehicle_gap.add(st.vehicle_gap)
        self.vehicle_headway.add(st.vehicle_headway)
        if st.lane_changes is not None:
            self.lane_changes_left += st.lane_changes_left
            self.lane_changes_right += st.lane_changes_right
            self.lane_frames += st.lane_frames
        self.rows.append(scenario_row(st))
        self.episodes.append(("scenario", len(self.rows)) if episode is None else episode)

    def episode_rows(self) -> np.ndarray:
        """[K, C] sums per episode of the scenarios with an ego."""
        return episode_rows(np.stack(self.rows) if self.rows else np.zeros((0, len(ROW_COLUMNS))), self.episodes)

    def summary(self, n_boot: int = 2000, seed: int = 0, level: float = 0.95) -> dict:
        rows = np.stack(self.rows) if self.rows else np.zeros((0, len(ROW_COLUMNS)))
        sums = dict(zip(ROW_COLUMNS, rows.sum(axis=0)))
        point = ratio_values(sums)
        by_episode = self.episode_rows()
        ci = bootstrap_ratios(by_episode, n_boot, level, seed)
        figures = {k: {"value": None if not np.isfinite(v) else float(v), "ci": list(ci.get(k, (None, None)))}
                   for k, v in point.items()}
        ego_frames = int(sums.get("ego_frames", 0))
        return {
            "num_scenarios": self.num_scenarios, "scenarios_with_ego": self.num_scenarios - self.scenarios_without_ego,
            "ego_frames": ego_frames, "ego_distance_km": float(sums.get("distance_km", 0.0)),
            "scenarios_with_map": int(sums.get("has_map", 0)),
            "ego_lane_frame_rate": float(self.lane_frames / ego_frames) if ego_frames else None,
            "lane_changes": {"left": self.lane_changes_left, "right": self.lane_changes_right},
            "exo_road_users": int(sums.get("exo_eligible", 0)), "exo_frames": int(sums.get("all_frames", 0)),
            "ego_speed_mps": self.speed.summary(), "ego_accel_mps2": self.accel.summary(),
            "gap_m": self.gap.summary(), "headway_s": self.headway.summary(),
            "vehicle_gap_m": self.vehicle_gap.summary(), "vehicle_headway_s": self.vehicle_headway.summary(),
            "figures": figures, "ci_level": level, "bootstrap_resamples": n_boot,
            "bootstrap_episodes": int(by_episode.shape[0]),
        }


DEFINITIONS = {
    "ego_speed_mps": "ego speed at its valid frames (pooled); p50/p95 from 0.01 m/s bins",
    "ego_accel_mps2": "ego signed acceleration (finite differences of speed); ego_abs_accel_mean its |.|",
    "stop_frame_rate": "ego frames with speed < stop_speed / ego frames",
    "stop_events": "moving (>= resume_speed) -> stopped (< stop_speed) switches; a window that starts "
                   "stopped does not count that stop",
    "lane_changes": "switches between runs of the ego's lane (nearest heading-agreeing driving lane within "
                    "width/2 + lane_slack) to its left/right neighbour, or across an edge boundary to a "
                    "neighbour of a successor / successor of a neighbour; flicker runs shorter than "
                    "min_lane_frames that return are merged; lane_changes_per_scenario over scenarios with "
                    "their map, per_km over the ego's path length",
    "gap_m": "ego front to the nearest point, inside the straight corridor of +-corridor_half_width about "
             "the ego's heading line, of the nearest road-user box whose part in the corridor starts at or "
             "beyond the ego's front, within max_range; frames with a lead",
    "headway_s": "gap / ego speed at frames with a lead where the ego moves (speed >= stop_speed)",
    "vehicle_gap_m / vehicle_headway_s": "the same with only vehicles, buses, trucks and motorcyclists as leads",
    "exo_collision_agent_rate": "non-ego road users overlapping another non-ego road user at least once / "
                                "non-ego road users (metrics.collisions)",
    "ego_collision_scenario_rate": "scenarios where the ego's box overlaps another road user's box",
    "<group>_accel_mean_mps2_near/far": "mean signed acceleration of the group's frames at centre distance "
                                        "<= near / > far from the ego",
    "<group>_decel_mean_mps2_near/far": "mean of max(-acceleration, 0) over the same frames",
    "<group>_near_frame_share": "group frames within near of the ego / group frames with the ego valid",
    "settled_<group>_*": "the same leaving out each exo track's first settle_frames valid frames in the window "
                         "(agents that just entered accelerate, and most enter far from the ego)",
    "ci": "percentile bootstrap over episodes (the windows cut from one episode, i.e. sharing a seed, are "
          "resampled together; imported scenarios without a seed each on their own); ratios of sums "
          "recomputed per resample; fixed seed",
}


def _scenarios(store, ids: list[str], progress: bool | None) -> Iterable[Scenario]:
    try:
        from tqdm import tqdm
    except ImportError:  # the progress bar is a nicety
        return (store.load(sid) for sid in ids)
    return (store.load(sid) for sid in tqdm(ids, desc="ego behaviour", unit="scenario",
                                             disable=(None if progress is None else not progress)))


@dataclass
class EgoBehaviourRun:
    """The accumulated statistics of one pass over a store: overall and per map."""

    store: str
    split: str | None
    params: EgoParams
    overall: EgoBehaviourAccumulator = field(default_factory=EgoBehaviourAccumulator)
    per_map: dict[str, EgoBehaviourAccumulator] = field(default_factory=dict)
    maps_missing: set[str] = field(default_factory=set)
    logging_policies: dict[str, int] = field(default_factory=dict)

    def rows(self, map_id: str | None = None) -> np.ndarray:
        """[N, C] per-scenario sums (`ROW_COLUMNS`) of the scenarios with an ego (of one map)."""
        acc = self.overall if map_id is None else self.per_map[map_id]
        return np.stack(acc.rows) if acc.rows else np.zeros((0, len(ROW_COLUMNS)))

    def episode_rows(self, map_id: str | None = None) -> np.ndarray:
        """[K, C] the same summed per episode (the bootstrap's unit)."""
        return (self.overall if map_id is None else self.per_map[map_id]).episode_rows()

    def summary(self, n_boot: int = 2000, seed: int = 0, level: float = 0.95) -> dict:
        """JSON-able dict (undefined figures are None); `n_boot` 0 skips the bootstrap."""
        return {
            "store": self.store, "split": self.split, "num_scenarios": self.overall.num_scenarios,
            "logging_policies": dict(sorted(self.logging_policies.items())),
            "params": {k: float(v) for k, v in self.params.__dict__.items()},
            "maps_missing": sorted(self.maps_missing), "definitions": DEFINITIONS,
            "overall": self.overall.summary(n_boot, seed, level),
            "per_map": {m: acc.summary(n_boot, seed, level) for m, acc in sorted(self.per_map.items())},
        }


def ego_behaviour_accumulate(store, split: str | None = None, params: EgoParams = EgoParams(),
                             progress: bool | None = None) -> EgoBehaviourRun:
    """One streaming pass over the scenarios of `store` (a `ScenarioStore`; all splits when `split`
    is None); `progress` None shows a bar only on a terminal."""
    run = EgoBehaviourRun(store=str(getattr(store, "root", "")), split=split, params=params)
    have_maps = set(store.map_ids())
    for sc in _scenarios(store, store.scenario_ids(split), progress):
        graph = store.map(sc.map_id) if sc.map_id in have_maps else None
        if graph is None:
            run.maps_missing.add(sc.map_id)
        st = ego_scenario_stats(sc, graph, params)
        episode = ("seed", sc.seed) if sc.seed is not None else ("scenario", sc.scenario_id)
        run.overall.add(st, episode)
        run.per_map.setdefault(sc.map_id, EgoBehaviourAccumulator()).add(st, episode)
        key = str(sc.logging_policy)
        run.logging_policies[key] = run.logging_policies.get(key, 0) + 1
    return run


def ego_behaviour_stats(store, split: str | None = None, params: EgoParams = EgoParams(),
                        progress: bool | None = None, n_boot: int = 2000, seed: int = 0,
                        level: float = 0.95) -> dict:
    """Ego-behaviour statistics of the scenarios of `store` (a `ScenarioStore`; all splits when
    `split` is None), overall and per map, as a JSON-able dict (undefined figures are None).
    Streams the store one scenario at a time; `progress` None shows a bar only on a terminal;
    `n_boot` 0 skips the bootstrap. See the module doc for every definition."""
    return ego_behaviour_accumulate(store, split, params, progress).summary(n_boot, seed, level)
