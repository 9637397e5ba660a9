"""A data-collection run: episodes in fixed shards on an executor, written to a scenario store.

Episode e belongs to shard ``e // episodes_per_shard``; a shard is one executor task that simulates
its episodes and writes them with `StoreWriter.write_shard` (safe across processes). Its files are a
pure function of (config, shard index), so any executor, worker count or schedule gives the same
bytes, and a killed run continued skips the shards the manifest already lists and ends with the
same store as an uninterrupted one. The maps are written to the store first and the workers
simulate on the stored maps, the very graphs the closed loop later resumes on. The run's config is
kept in ``generation.json`` beside the manifest, with a digest of the simulator parameters it
resolves to; continuing with a different config or changed parameters is an error, except a
larger `num_episodes`: the store then grows. Episode e's content and split do not depend on the
run's size, so growing only adds shards, after rewriting the old last shard when it was partial
(its episodes then fill up to `episodes_per_shard`); the shards, the manifest and generation.json
end as a store generated at the larger size from the start would have them (bytes; only the
caches beside them, `index/` and stats written later, may differ).
"""

from __future__ import annotations

import dataclasses
import json
import sys
import time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

from wm_bench.closedloop.collection.collect import CollectConfig, collect_episode, steps_per_frame
from wm_bench.closedloop.collection.store_config import CONFIG_FILE, check_generation, params_digest
from wm_bench.closedloop.collection.windows import WindowPolicy
from wm_bench.data.maps.lane_graph import LaneGraph
from wm_bench.data.parquet_io import write_bytes_atomic
from wm_bench.data.store import ScenarioStore, StoreWriter, read_manifest
from wm_bench.sim.registry import DEFAULT, params_loader_named, simulator_named

# The one exception to "relative paths resolve against the working directory": map folders are
# also looked for beside a source checkout (where ../shared/realdata lies), so `python generate.py`
# finds the SUMMIT maps from any folder of the checkout. An installed package has no such folder.
CHECKOUT_ROOT = Path(__file__).resolve().parents[3]


@dataclass(frozen=True)
class GenerateConfig:
    """One generation run (the ``data`` group of conf/generate.yaml).

    Attributes:
        name: run name, prefix of the scenario ids and default store folder name.
        maps: built-in map names, .net.xml paths, Argoverse 2 map archives (.json), Lanelet2 maps
            (.osm), or names looked up as <name>.net.xml in `map_dirs`.
        map_origins: {<file stem>: [lat, lon]}, the projection origin of each Lanelet2 map.
        map_dirs: folders searched for map names (relative: to the working directory, then the repo).
        num_episodes / episodes_per_shard: the run's size and its unit of work and of resumption.
        collect: per-episode recording and windowing (seed, durations, window policy, ...).
        sim: overrides of the simulator parameters (conf/sim), e.g. ``{num_cars: 10}``.
        simulator / params_loader: names in `wm_bench.sim.registry` of the Simulator class and the
            SimParams loader (stored in generation.json, so names, never import paths).
    """

    name: str = "demo"
    maps: tuple[str, ...] = ("builtin_4way", "builtin_roundabout", "builtin_straight")
    map_dirs: tuple[str, ...] = ("../shared/realdata/summit_maps",)
    map_origins: Mapping[str, Any] = field(default_factory=dict)
    num_episodes: int = 8
    episodes_per_shard: int = 4
    collect: CollectConfig = field(default_factory=CollectConfig)
    sim: Mapping[str, Any] = field(default_factory=dict)
    simulator: str = DEFAULT
    params_loader: str = DEFAULT

    def __post_init__(self) -> None:
        if self.num_episodes < 0 or self.episodes_per_shard < 1:
            raise ValueError(f"num_episodes {self.num_episodes} / episodes_per_shard {self.episodes_per_shard}")
        if not self.maps:
            raise ValueError("a generation run needs at least one map")
        if self.collect.run_name != self.name:
            raise ValueError(f"collect.run_name {self.collect.run_name!r} differs from name {self.name!r}")

    @property
    def num_shards(self) -> int:
        return -(-self.num_episodes // self.episodes_per_shard)

    def shard_name(self, shard: int) -> str:
        return f"{self.name}-{shard:05d}"

    def shard_episodes(self, shard: int) -> range:
        lo = shard * self.episodes_per_shard
        return range(lo, min(lo + self.episodes_per_shard, self.num_episodes))

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["sim"] = dict(self.sim)
        d["map_origins"] = {str(k): [float(x) for x in v] for k, v in dict(self.map_origins).items()}
        return json.loads(json.dumps(d))  # tuples -> lists: the JSON form is what is compared

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "GenerateConfig":
        """Build from the flat ``data`` config: collection keys sit beside the run keys."""
        d = dict(d)
        run_keys = {f.name for f in dataclasses.fields(cls)} - {"collect"}
        col_keys = {f.name for f in dataclasses.fields(CollectConfig)} - {"run_name", "run_seed", "window"}
        unknown = set(d) - run_keys - col_keys - {"seed", "window", "splits"}
        if unknown:
            raise ValueError(f"unknown generation keys {sorted(unknown)}; known: "
                             f"{sorted(run_keys | col_keys | {'seed', 'window', 'splits'})}")
        window = WindowPolicy(**dict(d.pop("window", None) or {}))
        splits = d.pop("splits", None)
        col = {k: d.pop(k) for k in list(d) if k in col_keys}
        if splits is not None:
            col["splits"] = tuple((str(k), float(v)) for k, v in dict(splits).items())
        name = str(d.get("name", cls.name))
        collect = CollectConfig(run_name=name, run_seed=int(d.pop("seed", 0)), window=window, **col)
        for key in ("maps", "map_dirs"):
            if key in d:
                d[key] = tuple(str(m) for m in d[key])
        origins = {str(k): tuple(float(x) for x in v) for k, v in dict(d.get("map_origins") or {}).items()}
        return cls(collect=collect, **{**d, "sim": dict(d.get("sim") or {}), "map_origins": origins})


@dataclass(frozen=True)
class ShardResult:
    shard: int
    name: str
    episodes: int
    scenarios: int
    skipped: bool
    seconds: float


@dataclass(frozen=True)
class GenerateSummary:
    root: Path
    num_shards: int
    written: int
    skipped: int
    remaining: int
    scenarios_written: int
    seconds: float


def locate_map(spec: str, map_dirs: Sequence[str]) -> tuple[str, Path | None]:
    """(map id, file) of a map spec: a built-in name (file None), a path (a SUMO ``.net.xml``, or an
    Argoverse 2 map archive ``log_map_archive_*.json``), or a name in `map_dirs`.

    Raises FileNotFoundError listing the places searched.
    """
    from wm_bench.data.maps.builtin import BUILTIN

    if spec in BUILTIN:
        return spec, None
    if spec.endswith(".json"):
        from wm_bench.data.importers.av2_map import av2_archive_map_id

        path = Path(spec)
        if not path.is_file():
            raise FileNotFoundError(f"map {spec!r}: no such Argoverse 2 map archive")
        return av2_archive_map_id(path), path.resolve()
    if spec.endswith(".osm"):
        path = Path(spec)
        if not path.is_file():
            raise FileNotFoundError(f"map {spec!r}: no such Lanelet2 map")
        return path.name.removesuffix(".osm"), path.resolve()
    cands = [Path(spec)] if spec.endswith((".xml", ".xml.gz")) else []
    for d in map_dirs:
        for base in (Path.cwd(), *([CHECKOUT_ROOT] if (CHECKOUT_ROOT / "pyproject.toml").is_file() else [])):
            cands.append(base / d / f"{spec}.net.xml")
    for path in cands:
        if path.is_file():
            return path.name.removesuffix(".gz").removesuffix(".xml").removesuffix(".net"), path.resolve()
    raise FileNotFoundError(f"map {spec!r}: not a built-in map ({sorted(BUILTIN)}) and none of "
                            f"{[str(c) for c in cands]} exists")


def load_map(spec: str, map_dirs: Sequence[str], map_origins: Mapping[str, Any] | None = None) -> LaneGraph:
    """The `LaneGraph` of a map spec (see `locate_map`); a Lanelet2 map needs its origin in
    `map_origins` (by file stem)."""
    from wm_bench.data.maps.builtin import builtin_map
    from wm_bench.data.maps.sumo import read_sumo_net

    map_id, path = locate_map(spec, map_dirs)
    if path is None:
        return builtin_map(spec)
    if path.suffix == ".json":
        from wm_bench.data.importers.av2_map import read_av2_map

        return read_av2_map(path, map_id)
    if path.suffix == ".osm":
        from wm_bench.data.importers.lanelet2_map import read_lanelet2_map

        origin = (map_origins or {}).get(map_id)
        if origin is None:
            raise ValueError(f"map {spec!r} is a Lanelet2 map: give the origin its x/y are projected about, "
                             f"'data.map_origins={{{map_id}: [lat, lon]}}' (the one its dataset names)")
        return read_lanelet2_map(path, tuple(origin), map_id)
    return read_sumo_net(path, map_id)


def _with_defaults(have: dict, default: Mapping[str, Any]) -> dict:
    """`have` with the keys it lacks taken from `default` (nested mappings too)."""
    out = dict(have)
    for k, v in default.items():
        if k not in out:
            out[k] = v
        elif isinstance(v, Mapping) and isinstance(out[k], Mapping):
            out[k] = _with_defaults(out[k], v)
    return out


def check_config(root: Path, cfg: GenerateConfig, sim_params_sha256: str) -> int | None:
    """Record the run's config (and a digest of the simulator parameters it resolves to) in the
    store, or check that they match the ones recorded there. Returns the recorded `num_episodes`
    when this run grows the store (the only difference allowed), else None."""
    path = root / CONFIG_FILE
    want = {**cfg.to_dict(), "sim_params_sha256": sim_params_sha256}
    grown = None
    if path.exists():
        # Keys added to the config since the store was written compare as their defaults.
        defaults = json.loads(json.dumps({"collect": dataclasses.asdict(CollectConfig()), "map_origins": {}}))
        have = _with_defaults(check_generation(json.loads(path.read_text()), str(path)), defaults)
        if have == want:
            return None
        diff = sorted(k for k in set(have) | set(want) if have.get(k) != want.get(k))
        if diff != ["num_episodes"] or int(have["num_episodes"]) > cfg.num_episodes:
            fewer = diff == ["num_episodes"]
            raise ValueError(f"{root} was generated with another config (differs in {diff}); "
                             + (f"a store grows but does not shrink (it has {have['num_episodes']} episodes); "
                                if fewer else "")
                             + "use another data_root/store, or delete it to start over"
                             + ("; the simulator parameters (conf/sim) changed" if "sim_params_sha256" in diff else ""))
        grown = int(have["num_episodes"])
    write_bytes_atomic(path, (json.dumps(want, indent=1, sort_keys=True) + "\n").encode())
    return grown


@lru_cache(maxsize=8)
def _world(root: str, cfg_json: str, map_ids: tuple[str, ...]) -> tuple[list[LaneGraph], Any, Any]:
    """Per worker process: the stored maps, the simulator parameters and class (built once)."""
    cfg = json.loads(cfg_json)
    store = ScenarioStore(root)
    graphs = [store.map(m) for m in map_ids]
    params = params_loader_named(cfg["params_loader"])(cfg["sim"] or None)
    return graphs, params, simulator_named(cfg["simulator"])


@dataclass(frozen=True)
class ShardTask:
    """Everything a worker needs for one shard (picklable, small)."""

    cfg: GenerateConfig
    root: str
    shard: int
    map_ids: tuple[str, ...]


def run_shard(task: ShardTask) -> ShardResult:
    """Simulate a shard's episodes and write the shard (a no-op if the store already has it)."""
    t0 = time.perf_counter()
    cfg, root = task.cfg, Path(task.root)
    name = cfg.shard_name(task.shard)
    episodes = cfg.shard_episodes(task.shard)
    if name in read_manifest(root)["shards"]:
        return ShardResult(task.shard, name, len(episodes), 0, True, 0.0)
    graphs, params, simulator = _world(task.root, json.dumps(cfg.to_dict(), sort_keys=True), task.map_ids)
    scenarios, states = [], []
    for e in episodes:
        sc, st = collect_episode(graphs, params, cfg.collect, e, simulator=simulator)
        scenarios += sc
        states += st
    # A shard whose episodes gave no window is written too (empty), so a resumed run skips it.
    StoreWriter(root).write_shard(name, scenarios, states)
    return ShardResult(task.shard, name, len(episodes), len(scenarios), False, time.perf_counter() - t0)


def warm_simulator(graph: LaneGraph, params: Any, simulator: Any, frame_dt: float) -> None:
    """Compile (and cache) the simulator's numba kernels here, once, before workers start."""
    import numpy as np

    sim = simulator(graph, params, 0)
    sim.step(2 * steps_per_frame(frame_dt, params.dt))
    wf = sim.frame()
    sim.snapshot("warm", 0)
    sim.route_lane_ids(np.array([wf.ego_row], np.int64))


def generate(cfg: GenerateConfig, root: str | Path, executor: Any = None, *, max_shards: int | None = None,
             progress: bool = True, on_shard: Callable[[ShardResult], None] | None = None) -> GenerateSummary:
    """Run (or continue) a generation into the store at `root`.

    Args:
        executor: a `wm_bench.exec` executor (default: in this process).
        max_shards: run at most this many of the missing shards (the rest stay for a later call).
        on_shard: called in this process after each shard finishes.
    """
    from tqdm import tqdm

    from wm_bench.exec import make_executor

    t0 = time.perf_counter()
    root = Path(root)
    map_ids = [locate_map(spec, cfg.map_dirs)[0] for spec in cfg.maps]
    if len(set(map_ids)) != len(map_ids):
        raise ValueError(f"maps {list(cfg.maps)} name the same map twice ({map_ids})")
    params = params_loader_named(cfg.params_loader)(dict(cfg.sim) or None)
    steps_per_frame(cfg.collect.frame_dt, params.dt)  # fail here, before anything is written
    if cfg.collect.warmup_s > 0:
        steps_per_frame(cfg.collect.warmup_s, params.dt)
    writer = StoreWriter(root)
    grown_from = check_config(root, cfg, params_digest(params))
    if grown_from is not None and grown_from % cfg.episodes_per_shard:
        # The old last shard was cut short by the old size: it is regenerated at its full length.
        writer.drop_shard(cfg.shard_name(grown_from // cfg.episodes_per_shard))
    man = read_manifest(root)
    for spec, map_id in zip(cfg.maps, map_ids):
        if map_id not in man["maps"]:
            writer.write_map(load_map(spec, cfg.map_dirs, cfg.map_origins))
    man = read_manifest(root)
    todo = [s for s in range(cfg.num_shards) if cfg.shard_name(s) not in man["shards"]]
    skipped = cfg.num_shards - len(todo)
    run = todo if max_shards is None else todo[:max_shards]
    tasks = [ShardTask(cfg, str(root), s, tuple(map_ids)) for s in run]
    own = executor is None
    executor = make_executor("local", 0) if own else executor
    if run and executor.workers > 0:
        graphs, params, simulator = _world(str(root), json.dumps(cfg.to_dict(), sort_keys=True), tuple(map_ids))
        warm_simulator(graphs[0], params, simulator, cfg.collect.frame_dt)
    written = scenarios = 0
    bar = tqdm(total=sum(len(cfg.shard_episodes(s)) for s in run), unit="episode", desc=f"generate {cfg.name}",
               disable=not progress, file=sys.stderr, dynamic_ncols=True)
    try:
        for _, res in executor.map_unordered(run_shard, tasks):
            written += not res.skipped
            scenarios += res.scenarios
            bar.update(res.episodes)
            bar.set_postfix(scenarios=scenarios, shards=f"{skipped + written}/{cfg.num_shards}")
            if on_shard is not None:
                on_shard(res)
    finally:
        bar.close()
        if own:
            executor.close()
    return GenerateSummary(root=root, num_shards=cfg.num_shards, written=written, skipped=skipped,
                           remaining=len(todo) - len(run), scenarios_written=scenarios,
                           seconds=time.perf_counter() - t0)
