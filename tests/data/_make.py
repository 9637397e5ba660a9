"""Small hand-built scenarios and simulator states for store tests."""

from __future__ import annotations

import numpy as np

from wm_bench.data.scenario import Scenario, SimState
from wm_bench.data.types import Category, ObjectType


def make_scenario(sid: str = "s0", A: int = 4, T: int = 50, obs_len: int = 20, seed: int = 0,
                  split: str = "train", map_id: str = "m") -> Scenario:
    """A scenario with gaps, a track with no valid frame, NaN-able optional fields and odd floats."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(A, T)) * 1e3 + 1e-9 * rng.normal(size=(A, T))  # bits below 1e-12 matter
    y = rng.normal(size=(A, T)) * 1e3
    valid = np.ones((A, T), bool)
    valid[1, :5] = False          # starts late
    valid[1, 30:33] = False       # gap inside the span
    valid[2, 40:] = False         # ends early
    valid[A - 1] = False          # never valid (kept as a track with all-invalid rows)
    observed = valid & (rng.random((A, T)) < 0.8)
    x[~valid] = np.nan
    y[~valid] = np.nan
    heading = np.where(valid, rng.uniform(-np.pi, np.pi, (A, T)), np.nan)
    heading[2, 10] = np.nan       # valid but heading unknown
    vx = np.where(valid, rng.normal(size=(A, T)), np.nan)
    vy = np.where(valid, rng.normal(size=(A, T)), np.nan)
    length = np.where(valid, 4.5, np.nan)
    width = np.full((A, T), np.nan)  # the source has no widths
    category = np.full(A, Category.UNSCORED, np.int8)
    category[0] = Category.EGO
    category[1] = Category.FOCAL
    return Scenario(
        scenario_id=sid, map_id=map_id, frame_dt=0.3, obs_len=obs_len,
        timestamps_ns=(np.arange(T, dtype=np.int64) * 300_000_000 + 1_700_000_000_000_000_000),
        track_ids=np.array([f"t{i}" for i in range(A)], dtype=object),
        object_type=np.array([ObjectType.VEHICLE, ObjectType.PEDESTRIAN, ObjectType.CYCLIST,
                              ObjectType.UNKNOWN][:A] + [ObjectType.VEHICLE] * max(0, A - 4), np.int8),
        source_type=np.array(["AV", "AGENT", "bike ü", ""][:A] + ["OTHERS"] * max(0, A - 4), dtype=object),
        category=category, x=x, y=y, heading=heading, vx=vx, vy=vy, length=length, width=width,
        valid=valid, observed=observed,
        routes=tuple(() if i % 2 else (f"lane_{i}", ":J1_0_0") for i in range(A)),
        split=split, source="test", seed=seed if seed % 2 == 0 else None, logging_policy="gamma",
        source_id=None if seed % 3 else f"src{seed}",
    )


def make_sim_state(sid: str, M: int = 5, C: int = 3, seed: int = 0) -> SimState:
    rng = np.random.default_rng(seed)
    f = {name: rng.normal(size=M) for name in SimState.FLOAT_FIELDS}
    return SimState(
        scenario_id=sid, frame=19, sim_time=12.3, agent_id=np.arange(M, dtype=np.int64) * 7,
        object_type=np.full(M, ObjectType.VEHICLE, np.int8), **f,
        routes=tuple((f"l{i}", f"l{i + 1}") for i in range(M)), controller=rng.normal(size=(M, C)),
        rng_state=rng.bit_generator.state.__repr__(), extra='{"k": 1}',
    )


def write_sharded_store(root, shards: int, per_shard: int, seed: int, num_agents: int):
    """A store of `shards` train shards ``s<k>`` of `per_shard` synthetic scenarios each on the toy
    lane graph (shard k seeded seed + k); returns its `StoreWriter`."""
    from wm_bench.data.store import StoreWriter
    from wm_bench.data.synthetic import synthetic_scenarios, toy_lane_graph

    graph = toy_lane_graph()
    w = StoreWriter(root)
    w.write_map(graph)
    for k in range(shards):
        w.write_shard(f"s{k}", synthetic_scenarios(graph, per_shard, seed + k, num_agents=num_agents, split="train",
                                                    id_prefix=f"s{k}"))
    return w
