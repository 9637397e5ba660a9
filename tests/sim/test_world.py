"""The world's `SimState` round trip: a simulator resumed from a snapshot is the original, field for field.

Frames alone can hide a difference: a field that only matters later (a walker's direction, a plan
lane, a controller integral) or never (a stale value left in a reused slot) still makes two
snapshots of the same instant differ. So these tests compare every array of `WorldState` over the
live slots and the valid path and plan lengths, and the generator's state.
"""

from __future__ import annotations

import numpy as np
import pytest

from wm_bench.sim.params import load_sim_params
from wm_bench.sim.simulator import Simulator
from wm_bench.sim.world import I_ACTIVE, I_KIND, I_PATH_LEN, I_PED_DIR, I_PLAN_LEN, KIND_PED, WorldState

pytestmark = pytest.mark.usefixtures("warm_sim")


def _live(w: WorldState) -> dict[str, bytes]:
    """Everything of `w` that a snapshot must carry: per live slot its fields, its path points
    (k < path length) and plan lanes (k < plan length); the globals."""
    s = w.slots()
    out = {"slots": s.tobytes(), "f": w.f[:, s].tobytes(), "ii": w.ii[:, s].tobytes(), "g": w.g.tobytes(),
           "gi": w.gi.tobytes()}
    for a in s:
        n, q = w.ii[I_PATH_LEN, a], w.ii[I_PLAN_LEN, a]
        out[f"path {a}"] = w.path_xy[a, :n].tobytes() + w.path_ref[a, :n].tobytes() + w.path_s[a, :n].tobytes()
        out[f"plan {a}"] = w.plan[a, :q].tobytes()
    return out


def _assert_same(a: Simulator, b: Simulator, where: str) -> None:
    la, lb = _live(a.world), _live(b.world)
    assert la.keys() == lb.keys(), where
    bad = [k for k in la if la[k] != lb[k]]
    assert not bad, f"{where}: {bad}"
    assert a._rng.bit_generator.state == b._rng.bit_generator.state, where


@pytest.mark.parametrize("ped_crossing", ["anywhere", "junctions"])
def test_resume_anywhere_is_the_same_world_later(four_way, ped_crossing):
    """Resume at 20 points of a 40 s run (walkers crossing, agents dying, slots being reused) and
    compare the whole live state at once and after 3 s more with the run that went straight on."""
    p = load_sim_params({"ped_crossing": ped_crossing, "cross_probability": 0.3})
    sim = Simulator(four_way, p, seed=11)
    stride, ahead = 60, 90
    pending: list[tuple[int, Simulator]] = []
    reused = 0
    for t in range(0, 20 * stride + ahead, stride // 2):
        for start, r in [x for x in pending if x[0] + ahead == t]:
            r.step(ahead)
            _assert_same(sim, r, f"{ped_crossing}: resumed at step {start}, compared at {t}")
            pending.remove((start, r))
        if t % stride == 0 and t < 20 * stride:
            r = Simulator.from_state(four_way, p, sim.snapshot("s", 0))
            _assert_same(sim, r, f"{ped_crossing}: right after from_state at step {t}")
            pending.append((t, r))
        before = sim.world.ii[I_KIND].copy(), sim.world.ii[I_ACTIVE].copy()
        sim.step(stride // 2)
        reused += int(((before[0] != sim.world.ii[I_KIND]) & (before[1] == 0)).sum())
    assert not pending
    assert reused > 0  # slots changed kind between a death and a spawn: the case that needs clean slots
    assert sim.stats["removed_path"] + sim.stats["removed_bounds"] + sim.stats["removed_stuck"] > 10


def _soil(w: WorldState) -> None:
    """Write junk into every part of `w` that is not live state (dead slots, path and plan buffers
    past their lengths), as a long history leaves it; a resumed world has zeros there instead."""
    dead = w.ii[I_ACTIVE] == 0
    w.f[:, dead] = 1e6
    w.ii[:, dead] = 1  # a walker on a crossing, going forward, with a dead plan...
    w.ii[I_ACTIVE, dead] = 0
    for a in range(w.capacity):
        n, q = (w.ii[I_PATH_LEN, a], w.ii[I_PLAN_LEN, a]) if not dead[a] else (0, 0)
        w.path_xy[a, n:], w.path_ref[a, n:], w.path_s[a, n:], w.plan[a, q:] = 1e6, 1, 1.0, 1


def test_the_future_does_not_depend_on_what_is_not_live(four_way, sim_params):
    """Agents killed, their slots soiled, then refilled by the spawn ticks of 2 s: the original and
    a world resumed before the refill (clean slots) stay the same, field for field."""
    sim = Simulator(four_way, sim_params, seed=3)
    sim.step(30)
    w = sim.world
    kind = w.ii[I_KIND].copy()
    w.ii[I_ACTIVE, 1:] = 0  # every crowd agent dies: slots of every kind are refilled in slot order
    _soil(w)
    resumed = Simulator.from_state(four_way, sim_params, sim.snapshot("s", 0))
    _assert_same(sim, resumed, "right after from_state")
    for t in range(20):
        sim.step(3)
        resumed.step(3)
        _assert_same(sim, resumed, f"after {3 * (t + 1)} steps")
    live = w.ii[I_ACTIVE] != 0
    assert (live & (w.ii[I_KIND] != kind)).sum() >= 5  # slots did change kind
    assert (live[1:] & (w.ii[I_KIND, 1:] != KIND_PED) & (kind[1:] == KIND_PED)).any()
    assert not (w.ii[I_PED_DIR, live & (w.ii[I_KIND] != KIND_PED)]).any()  # no walker's direction left behind


def test_a_version_1_state_resumes_with_no_crossing_pending(four_way, sim_params):
    import dataclasses
    import json

    from wm_bench.sim.world import I_CROSS, NI_V1, _pack, _unpack

    sim = Simulator(four_way, sim_params, seed=3)
    sim.step(30 * 40)  # long enough for walkers to be on mid-block crossings
    state = sim.snapshot("v1", 0)
    extra = json.loads(state.extra)
    assert _unpack(extra["ii"])[I_CROSS].any()
    extra.update(version=1, ii=_pack(_unpack(extra["ii"])[:NI_V1]))
    old = Simulator.from_state(four_way, sim_params, dataclasses.replace(state, extra=json.dumps(extra)))
    assert not old.world.ii[I_CROSS].any() and np.isnan(old.frame().crossing).all()
    now = Simulator.from_state(four_way, sim_params, state)
    np.testing.assert_array_equal(old.frame().x, now.frame().x)
    with pytest.raises(Exception, match="version 1 or 2"):
        Simulator.from_state(four_way, sim_params, dataclasses.replace(state, extra=json.dumps({**extra, "version": 9})))
