"""Our ORCA against RVO2 (pyrvo 0.4.3, float32): neighbours, ORCA lines, velocities, positions.

Per-step checks start every step from pyrvo's state: we read its float32 positions and velocities,
compute our new velocities from exactly that state (and the float32-rounded parameters), and
compare with pyrvo's after its do_step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from wm_bench.sim.neighbors import all_neighbors
from wm_bench.sim.orca import agent_lines, linear_program2, orca_step, orca_velocities

pyrvo = pytest.importorskip("pyrvo")

VEL_TOL = 1e-4  # m/s, per step from pyrvo's state
POS_TOL = 1e-3  # m, free-running over 100 steps
# RVO2 runs in float32. Where its LP is ill-conditioned (LP3 through nearly parallel lines, a
# line nearly tangent to the speed circle) float32 rounding alone moves the answer by ~1e-4: a
# float32 re-run of RVO2's own LP on pyrvo's own lines differs from pyrvo by 8e-5 in the worst
# case here. Such agent-steps may exceed VEL_TOL, but at most ILL_SHARE of them and never ILL_TOL.
ILL_SHARE = 1e-3
ILL_TOL = 1e-3
# Legs of nearly touching discs: float32 leaves sqrt(|p|^2 - r^2) with few correct digits.
CONTACT = 1e-3  # m


def f32(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float32).astype(np.float64)


@dataclass
class Scene:
    positions: np.ndarray  # [N, 2]
    goals: np.ndarray  # [N, 2]
    radius: np.ndarray
    max_speed: np.ndarray
    neighbor_dist: np.ndarray
    max_neighbors: np.ndarray
    time_horizon: np.ndarray
    time_step: float


def sparse_scene() -> Scene:
    """12 agents over 40 x 40 m with mixed parameters, crossing paths now and then."""
    rng = np.random.default_rng(11)
    n = 12
    pos = rng.uniform(-20, 20, (n, 2))
    return Scene(pos, -pos[::-1] + rng.normal(0, 1, (n, 2)), rng.uniform(0.3, 1.0, n),
                 rng.uniform(1.0, 2.0, n), rng.uniform(6, 12, n),
                 rng.integers(3, 8, n).astype(np.int64), rng.uniform(2, 5, n), 0.1)


def crowded_scene() -> Scene:
    """80 agents in 16 x 16 m heading to the mirrored point: overlaps and infeasible LPs."""
    rng = np.random.default_rng(5)
    n = 80
    pos = rng.uniform(-8, 8, (n, 2))
    return Scene(pos, -pos + rng.normal(0, 0.3, (n, 2)), np.full(n, 0.4), np.full(n, 1.5),
                 np.full(n, 4.0), np.full(n, 6, np.int64), np.full(n, 2.0), 0.1)


def circle_scene() -> Scene:
    """24 agents on a 10 m circle swapping to the antipode, angles jittered (no ring deadlock)."""
    rng = np.random.default_rng(3)
    n = 24
    ang = np.arange(n) * 2 * np.pi / n + rng.normal(0, 0.05, n)
    pos = 10.0 * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    return Scene(pos, -pos, np.full(n, 0.5), np.full(n, 1.5), np.full(n, 6.0),
                 np.full(n, 8, np.int64), np.full(n, 3.0), 0.1)


def make_sim(s: Scene):
    sim = pyrvo.RVOSimulator()
    sim.set_time_step(s.time_step)
    sim.set_agent_defaults(10.0, 10, 2.0, 2.0, 0.5, 1.0)
    for i in range(len(s.radius)):
        sim.add_agent(tuple(s.positions[i]), float(s.neighbor_dist[i]), int(s.max_neighbors[i]),
                      float(s.time_horizon[i]), 2.0, float(s.radius[i]), float(s.max_speed[i]))
    return sim


def read_state(sim, n: int) -> tuple[np.ndarray, np.ndarray]:
    p = np.array([sim.get_agent_position(i).to_tuple() for i in range(n)])
    v = np.array([sim.get_agent_velocity(i).to_tuple() for i in range(n)])
    return p, v


def pref_velocities(p: np.ndarray, s: Scene) -> np.ndarray:
    """Towards the goal at max speed, slowing inside the last metre (float32-rounded)."""
    d = s.goals - p
    dist = np.linalg.norm(d, axis=1, keepdims=True)
    return f32(d / np.maximum(dist, 1.0) * s.max_speed[:, None])


def f32_params(s: Scene) -> tuple:
    return (f32(s.radius), f32(s.max_speed), f32(s.neighbor_dist), s.max_neighbors,
            f32(s.time_horizon), float(f32(s.time_step)))


def run_lockstep(s: Scene, steps: int = 100) -> dict[str, float]:
    """Per-step comparison from pyrvo's state; returns error and coverage figures."""
    n = len(s.radius)
    sim = make_sim(s)
    radius, max_speed, nd, mn, tau, dt = f32_params(s)
    errors = []
    worst_line = 0.0
    lp3 = overlaps = deflected = 0
    for _ in range(steps):
        p, v = read_state(sim, n)
        pref = pref_velocities(p, s)
        for i in range(n):
            sim.set_agent_pref_velocity(i, tuple(pref[i]))
        ours = orca_velocities(p, v, pref, radius, max_speed, nd, mn, tau, dt)
        sim.do_step()
        _, v_rvo = read_state(sim, n)
        errors.append(np.abs(ours - v_rvo).max(axis=1))
        deflected += int(np.sum(np.abs(ours - pref).max(axis=1) > 0.05))

        # Neighbours and ORCA lines of the step just taken (pyrvo keeps them after do_step).
        nbr, count = all_neighbors(p, nd, mn)
        lines = np.empty((max(int(mn.max()), 1), 4))
        res = np.empty(2)
        for i in range(n):
            theirs = [sim.get_agent_agent_neighbor(i, k)
                      for k in range(sim.get_agent_num_agent_neighbors(i))]
            assert list(nbr[i, :count[i]]) == theirs, f"agent {i} neighbours"
            agent_lines(i, p, v, radius, tau, 1.0 / dt, nbr[i], count[i], lines)
            for k in range(count[i]):
                direction, point = sim.get_agent_orca_line(i, k)
                j = nbr[i, k]
                gap = np.sqrt(np.sum((p[j] - p[i]) ** 2)) - (radius[i] + radius[j])
                overlaps += gap <= 0.0
                if abs(gap) > CONTACT:
                    err = float(np.abs(lines[k] - [*point, *direction]).max())
                    worst_line = max(worst_line, err)
            lp3 += linear_program2(lines, count[i], max_speed[i], pref[i, 0], pref[i, 1],
                                   False, res) < count[i]
    err = np.concatenate(errors)
    return {"vel": float(err.max()), "ill": int(np.sum(err > VEL_TOL)), "agent_steps": err.size,
            "line": worst_line, "lp3": int(lp3), "overlaps": int(overlaps),
            "deflected": deflected}


@pytest.mark.parametrize("scene", [sparse_scene, crowded_scene, circle_scene])
def test_velocities_match_rvo2_each_step(scene) -> None:
    s = scene()
    figures = run_lockstep(s)
    assert figures["ill"] <= ILL_SHARE * figures["agent_steps"], figures
    assert figures["vel"] <= ILL_TOL, figures
    assert figures["line"] <= VEL_TOL, figures
    assert figures["deflected"] > 0, figures  # some agents really avoid others
    if scene is crowded_scene:
        # The comparison covers the branches that matter: infeasible LP2 (LP3 fallback) and
        # already-overlapping discs (time-step cut-off circle).
        assert figures["lp3"] > 0 and figures["overlaps"] > 0, figures


def test_free_running_positions_match_rvo2() -> None:
    s = sparse_scene()
    n = len(s.radius)
    sim = make_sim(s)
    radius, max_speed, nd, mn, tau, dt = f32_params(s)
    p, v = f32(s.positions), np.zeros((n, 2))
    worst = moved = 0.0
    for _ in range(100):
        p_rvo, _ = read_state(sim, n)
        for i, pv in enumerate(pref_velocities(p_rvo, s)):
            sim.set_agent_pref_velocity(i, tuple(pv))
        p_new, v = orca_step(p, v, pref_velocities(p, s), radius, max_speed, nd, mn, tau, dt)
        moved = max(moved, float(np.abs(p_new - p).max()))
        p = p_new
        sim.do_step()
        worst = max(worst, float(np.abs(p - read_state(sim, n)[0]).max()))
    assert moved > 0.05  # the agents really move
    assert worst <= POS_TOL, worst


def test_orca_step_integrates_like_do_step() -> None:
    s = sparse_scene()
    params = f32_params(s)
    p0 = f32(s.positions)
    v0 = np.zeros_like(p0)
    pref = pref_velocities(p0, s)
    p1, v1 = orca_step(p0, v0, pref, *params)
    np.testing.assert_array_equal(v1, orca_velocities(p0, v0, pref, *params))
    np.testing.assert_array_equal(p1, p0 + v1 * params[-1])
