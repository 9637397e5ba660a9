"""The DESPOT anytime search of one planning step (spec/simulation.md C.1, protocol.md 4.5).

K scenarios share the root state; each owns a fixed random stream `u` [K, D_max, N + 2] (the
acceleration noise at column 0, the mode draws of the N + 1 predicted rows after it), indexed by
the step's depth: a scenario meets the same numbers whatever path led it there, which makes the
tree a determinised sparse tree (the release drew a fresh true random number instead).

A trial descends from the root: expand a leaf (one predictor call for the node's live scenarios,
then each action steps them; scenarios whose next states differ fall into different children),
take the action with the highest upper bound, go to its child with the largest weighted excess
uncertainty, stop at the depth limit or when no child's WEU is positive; then back the bounds up.
New children get their lower bound from default-policy rollouts of all their scenarios, run in
lockstep (one predictor call per rollout step for the whole expansion, `rollout_exo=predictor`, the
release's choice) or along the prediction made at the node (`hold_prediction`), for
min(max_policy_sim_len, depth limit - depth) steps. Trials repeat until the budget is exhausted,
the node cap would be passed, the root's gap closes, or a trial finds nothing to expand. The
action is the root's best by lower bound; without an expanded root, the default policy's.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from wm_bench.closedloop.planning.base import PredictorFailure
from wm_bench.closedloop.planning.despot import fused
from wm_bench.closedloop.planning.despot.exo import ExoPredictor
from wm_bench.closedloop.planning.despot.model import (NUM_ACTIONS, P_GAMMA, default_action, exo_headings, step_batch,
                                                       upper_bounds)
from wm_bench.closedloop.planning.despot.tree import (Tree, backup, bounds_along, choose_child, expand_children,
                                                      gather_history)

EXO_MODES = ("top", "sample")
EXO_STEPS = ("first_point", "trajectory")
ROLLOUT_EXO = ("predictor", "hold_prediction")
FUSED = ("auto", "on", "off")
# Why a search ended (`stats()["stop"]` is the index): the trial cap, the budget, the root's gap closed,
# the node cap left no room for an expansion, or a trial descended to a leaf it could not expand.
STOP_REASONS = ("max_trials", "budget", "gap", "node_cap", "no_expansion")


@dataclass(frozen=True)
class SearchConfig:
    num_scenarios: int = 5
    search_depth: int = 12
    discount: float = 0.95
    pruning_constant: float = 0.001
    xi: float = 0.97
    max_policy_sim_len: int = 20
    node_cap: int = 4000
    max_trials: int | None = None  # trials per planning step at most (None: until the cap, budget or gap)
    target_gap: float = 1e-6
    exo_mode: str = "top"
    exo_step: str = "first_point"
    rollout_exo: str = "predictor"
    # The whole search in one numba call (`fused.py`) where it applies (GAMMA's row kernel with hold_prediction,
    # or CV / CA's rollout kernel with the release's rollouts; the virtual clock): the same numbers, without
    # Python per expansion. on: fail where it does not apply.
    fused: str = "auto"

    def __post_init__(self) -> None:
        for name, value, allowed in (("exo_mode", self.exo_mode, EXO_MODES), ("exo_step", self.exo_step, EXO_STEPS),
                                     ("rollout_exo", self.rollout_exo, ROLLOUT_EXO), ("fused", self.fused, FUSED)):
            if value not in allowed:
                raise ValueError(f"despot {name}={value!r}: expected one of {allowed}")
        if self.num_scenarios < 1 or self.search_depth < 1:
            raise ValueError("despot num_scenarios and search_depth must be >= 1")
        if self.max_trials is not None and self.max_trials < 1:
            raise ValueError(f"despot max_trials={self.max_trials}: expected >= 1 or null")


@dataclass(frozen=True, eq=False)
class Root:
    """What the search starts from (N exo agents; rows of the predictor's input: exo, then the ego).

    ego: [4] x, y, heading, speed; exo: [N, 2]; exo_h: [N]; hx, hy: [N] half extents (grown); is_ped:
    [N] bool; path: [P, 2] the ego's reference path; hist_*: [N + 1, T] the real history (xy [.., 2],
    valid, heading, velocity [.., 2]); params: the model's `P_*` array.
    """

    ego: np.ndarray
    exo: np.ndarray
    exo_h: np.ndarray
    hx: np.ndarray
    hy: np.ndarray
    is_ped: np.ndarray
    path: np.ndarray
    hist_xy: np.ndarray
    hist_valid: np.ndarray
    hist_h: np.ndarray
    hist_v: np.ndarray
    params: np.ndarray


class Search:
    """One planning step's DESPOT (see the module docstring); `run()` returns the chosen action."""

    def __init__(self, cfg: SearchConfig, root: Root, exo: ExoPredictor, rng: np.random.Generator,
                 budget: Any = None) -> None:
        self.cfg, self.root, self.exo, self.budget = cfg, root, exo, budget
        K, N = cfg.num_scenarios, root.exo.shape[0]
        self.K, self.N, self.T = K, N, root.hist_xy.shape[1]
        self.p = root.params
        self.gamma = float(self.p[P_GAMMA])
        self.d_max = cfg.search_depth + cfg.max_policy_sim_len + 1
        self.u = rng.random((K, self.d_max, N + 2))
        self.tree = Tree(cfg.node_cap, K, N)
        self.counts = {"trials": 0, "expanded": 0, "tree_calls": 0, "rollout_calls": 0}
        self.root_traj: np.ndarray | None = None  # [K, N, F, 2] with exo_step=trajectory
        self.stop: str | None = None  # one of STOP_REASONS once `run()` returns
        why_not = self._why_not_fused()
        if cfg.fused == "on" and why_not:
            raise ValueError(f"despot fused=on: {why_not}")
        self.fused = cfg.fused != "off" and not why_not

    def _why_not_fused(self) -> str:
        """Why neither fused search (`fused.run_hold`, `fused.run_kernel`) can run this one ('' when one can)."""
        c, exo = self.cfg, self.exo
        if (c.exo_step, c.exo_mode) != ("first_point", "top"):
            return "it needs exo_step=first_point, exo_mode=top"
        if c.rollout_exo == "hold_prediction":
            if exo.use_kernel or exo.rows is None or not callable(getattr(exo.predictor, "kernel_constants", None)):
                return (f"with rollout_exo=hold_prediction the predictor must be GAMMA's row kernel, not "
                        f"{getattr(exo.predictor, 'name', exo.predictor)!r}")
            largest = self.K  # the root's call; rollouts follow the predictions
        else:
            if not exo.use_kernel or exo.top_rows is not None or self._kernel() is None:
                return (f"with rollout_exo=predictor the predictor must use a rollout kernel of fused.KERNELS (CV, "
                        f"CA; kernel=auto|on), not {getattr(exo.predictor, 'name', exo.predictor)!r}")
            largest = NUM_ACTIONS * self.K  # the rollouts of one expansion's children
        if self.budget is not None and self.budget.cfg.clock != "virtual":
            return "a wall-clock budget cannot be read inside numba"
        if exo.timeout_s is not None:
            rows = largest * (self.N + 1)
            if exo.timeout_cost is None or float(exo.timeout_cost(rows)) > exo.timeout_s:
                return "a predictor call could time out"
        return ""

    def _kernel(self) -> np.ndarray | None:
        """[code in `fused.KERNELS`, window] of the predictor's rollout kernel, None for another one."""
        code = fused.kernel_code(getattr(self.exo.predictor, "rollout_kernel", None))
        return None if code < 0 else np.array([code, int(self.exo.predictor.rollout_window)], np.int64)

    # -- the predictor ------------------------------------------------------------------------------
    def _predict(self, nodes: np.ndarray, scen: np.ndarray, n_roll: int, roll_xy: np.ndarray, roll_h: np.ndarray,
                 depth: int, steps: int, kind: str) -> np.ndarray:
        """[B, N + 1, F, 2] the chosen futures (F = min(steps, fut_len)) of B (node, scenario) histories
        after n_roll rollout frames."""
        B, R, T, t = nodes.size, self.N + 1, self.T, self.tree
        xy, valid = np.empty((B, R, T, 2)), np.empty((B, R, T), np.bool_)
        h, v = np.empty((B, R, T)), np.empty((B, R, T, 2))
        r = self.root
        gather_history(nodes, scen, n_roll, roll_xy, roll_h, t.parent, t.depth, t.ego, t.exo, t.exo_h, r.hist_xy,
                       r.hist_valid, r.hist_h, r.hist_v, float(self.p[0]), xy, valid, h, v)
        u_mode = self.u[scen, min(depth, self.d_max - 1), 1:] if self.cfg.exo_mode == "sample" else None
        fut = self.exo(xy, valid, h, v, steps, u_mode, need_ego=False)  # the search moves the ego itself
        self.counts[kind] += 1
        if self.budget is not None:
            self.budget.charge_predictor(B * R)
        return fut

    def _charge_sim(self, steps: int) -> None:
        if self.budget is not None:
            self.budget.charge_sim(int(steps))

    def _exhausted(self) -> bool:
        return self.budget is not None and self.budget.exhausted()

    # -- bounds ---------------------------------------------------------------------------------------
    def _rollout_steps(self, depth: int) -> int:
        return max(min(self.cfg.max_policy_sim_len, self.cfg.search_depth - depth), 0)

    def _rollouts(self, nodes: np.ndarray, scen: np.ndarray) -> np.ndarray:
        """[B] default-policy returns (discounted from the nodes, all at one depth) of live (node, scenario)
        pairs, the exo agents moved by one predictor call per rollout step (`rollout_exo=predictor`)."""
        B, N, t = nodes.size, self.N, self.tree
        value = np.zeros(B)
        if B == 0:
            return value
        d0 = int(t.depth[nodes[0]])
        steps = self._rollout_steps(d0)
        ego, exo, exo_h = t.ego[nodes, scen].copy(), t.exo[nodes, scen].copy(), t.exo_h[nodes, scen].copy()
        alive = np.ones(B, np.bool_)
        roll_xy, roll_h = np.empty((B, max(steps, 1), N + 1, 2)), np.empty((B, max(steps, 1), N + 1))
        disc = 1.0
        r = self.root
        for j in range(steps):
            idx = np.flatnonzero(alive)
            if idx.size == 0:
                break
            d = d0 + j
            nxt = self._predict(nodes[idx], scen[idx], j, roll_xy[idx], roll_h[idx], d, 1, "rollout_calls")[:, :N, 0]
            nxt = np.ascontiguousarray(nxt)
            nh = np.empty((idx.size, N))
            exo_headings(exo[idx], exo_h[idx], nxt, nh)
            new_ego, rew, term = np.empty((idx.size, 4)), np.empty(idx.size), np.empty(idx.size, np.bool_)
            step_batch(ego[idx], np.full(idx.size, -1, np.int64), self.u[scen[idx], d, 0], exo[idx], nxt, nh, r.hx,
                       r.hy, r.is_ped, r.path, r.path.shape[0], self.p, new_ego, rew, term)
            self._charge_sim(idx.size)
            value[idx] += disc * rew
            alive[idx] = ~term
            ego[idx], exo[idx], exo_h[idx] = new_ego, nxt, nh
            roll_xy[idx, j, :N], roll_xy[idx, j, N] = nxt, new_ego[:, :2]
            roll_h[idx, j, :N], roll_h[idx, j, N] = nh, new_ego[:, 2]
            disc *= self.gamma
        return value

    def _set_bounds(self, first: int, last: int, paths: np.ndarray | None, path_of: np.ndarray | None,
                    col0: int) -> None:
        """Lower (rollouts) and upper bounds of the new nodes first .. last - 1, all at one depth. With
        `paths` [P, N, F, 2] the exo agents' positions are known ahead (scenario s follows
        paths[path_of[s]] from column col0): the rollouts are one kernel; without, predictor calls."""
        t, r = self.tree, self.root
        d = int(t.depth[first])
        steps, w = self._rollout_steps(d), self.gamma ** d / self.K
        if paths is not None:
            alive_per_step = np.zeros(max(steps, 1), np.int64)
            bounds_along(first, last, paths, path_of, col0, steps, self.cfg.search_depth - d,
                         np.ascontiguousarray(self.u[:, d:d + max(steps, 1), 0]), w, r.hx, r.hy, r.is_ped, r.path, r.path.shape[0], self.p,
                         t.member, t.term, t.ego, t.exo, t.exo_h, t.l0, t.u0, t.lo, t.up, alive_per_step)
            for n in alive_per_step[:steps]:  # step by step, as `_rollouts` charges
                if n:
                    self._charge_sim(int(n))
            return
        nodes = np.arange(first, last)
        ci, ps = np.nonzero(t.member[nodes] & ~t.term[nodes])
        pn = nodes[ci]
        vals = self._rollouts(pn, ps)
        ub = upper_bounds(np.ascontiguousarray(t.ego[pn, ps, 3]), self.cfg.search_depth - d, self.p)
        t.l0[nodes] = w * np.bincount(ci, vals, minlength=nodes.size)
        t.u0[nodes] = w * np.bincount(ci, ub, minlength=nodes.size)
        t.lo[nodes], t.up[nodes] = t.l0[nodes], np.maximum(t.u0[nodes], t.l0[nodes])

    # -- expansion ------------------------------------------------------------------------------------
    def _expand(self, b: int, live: np.ndarray) -> bool:
        """Create node b's children for every action from its live scenarios [S]; False when the node
        cap leaves no room."""
        t, N, K = self.tree, self.N, self.K
        S, d = live.size, int(t.depth[b])
        if t.n + NUM_ACTIONS * S > t.capacity:
            return False
        paths, path_of, col0 = None, None, 0
        if self.root_traj is not None:
            nxt = self.root_traj[live, :, min(d, self.root_traj.shape[2] - 1)]
            paths, path_of, col0 = self.root_traj, np.arange(K), d + 1
        else:
            hold = self.cfg.rollout_exo == "hold_prediction"
            # Holding the prediction: its first point is the step, the rest the children's rollouts.
            steps = 1 + self._rollout_steps(d + 1) if hold else 1
            fut = self._predict(np.full(S, b, np.int64), live, 0, np.empty((S, 1, N + 1, 2)), np.empty((S, 1, N + 1)),
                                d, steps, "tree_calls")
            nxt = fut[:, :N, 0]
            if hold:
                paths, col0 = np.ascontiguousarray(fut[:, :N]), 1
                path_of = np.zeros(K, np.int64)
                path_of[live] = np.arange(S)
        r = self.root
        first = t.n
        t.n = int(expand_children(b, t.n, live, np.ascontiguousarray(nxt), self.u[live, d, 0], self.gamma ** d / K,
                                  self.cfg.pruning_constant, r.hx, r.hy, r.is_ped, r.path, r.path.shape[0], self.p,
                                  t.parent, t.depth, t.action, t.member, t.term, t.ego, t.exo, t.exo_h, t.child_start,
                                  t.child_n, t.q_rho))
        self._charge_sim(NUM_ACTIONS * S)
        self._set_bounds(first, t.n, paths, path_of, col0)
        self._backup(b)
        self.counts["expanded"] += 1
        return True

    def _backup(self, node: int) -> None:
        t = self.tree
        backup(node, t.parent, t.l0, t.lo, t.up, t.q_rho, t.q_lo, t.q_up, t.child_start, t.child_n)

    # -- the search -----------------------------------------------------------------------------------
    def run(self) -> int:
        """Search until a stop condition; returns the action (index into `model.ACTION_ACC`)."""
        t, r, K = self.tree, self.root, self.K
        t.add(-1, -1, np.arange(K), np.broadcast_to(r.ego, (K, 4)), np.broadcast_to(r.exo, (K, self.N, 2)),
              np.broadcast_to(r.exo_h, (K, self.N)), np.zeros(K, np.bool_))
        if self.cfg.exo_step == "trajectory":
            fut = self._predict(np.zeros(K, np.int64), np.arange(K), 0, np.empty((K, 1, self.N + 1, 2)),
                                np.empty((K, 1, self.N + 1)), 0, self.exo.fut_len, "tree_calls")
            self.root_traj = np.ascontiguousarray(fut[:, :self.N])
        if self.fused:
            self._run_fused()
        else:
            self._run_python()
        if t.expanded(0):
            return int(np.argmax(t.q_lo[0]))
        return int(default_action(*(float(x) for x in r.ego), r.exo, r.hx, r.hy, self.p))

    def _run_python(self) -> None:
        t = self.tree
        self._root_bounds()
        cap = self.cfg.max_trials
        self.stop = None
        while self.stop is None:
            if cap is not None and self.counts["trials"] >= cap:
                self.stop = "max_trials"
            elif self._exhausted():
                self.stop = "budget"
            elif t.up[0] - t.lo[0] <= self.cfg.target_gap:
                self.stop = "gap"
            else:
                self._trial()

    def _run_fused(self) -> None:
        """`_run_python`'s search as one `fused.run_hold` (GAMMA, hold_prediction) or `fused.run_kernel`
        (a rollout kernel, the release's rollouts) call; the budget's clock is charged the same amounts
        in the same order, and the predictor's seconds are the whole call's (its calls cannot be timed
        apart inside it)."""
        t, r, c, b = self.tree, self.root, self.cfg, self.budget
        if b is None:
            clock, used = np.array([fused.NO_BUDGET, 0, 0, 0, 0, 0, 0.0]), np.zeros(3, np.int64)
        else:
            clock, used = b.clock_arrays()
        tree = (t.parent, t.depth, t.action, t.member, t.term, t.ego, t.exo, t.exo_h, t.l0, t.u0, t.lo, t.up, t.q_rho,
                t.q_lo, t.q_up, t.child_start, t.child_n)
        w_of_depth = np.array([self.gamma ** d / self.K for d in range(self.d_max)])
        cfg = np.array([c.search_depth, c.max_policy_sim_len, -1 if c.max_trials is None else c.max_trials, self.K,
                        self.N, self.exo.fut_len], np.int64)
        counts = np.zeros(7, np.int64)
        rr = (r.hx, r.hy, r.is_ped, r.path, r.path.shape[0], self.p)
        hist = (r.hist_xy, r.hist_valid, r.hist_h, r.hist_v, float(self.p[0]))
        fcfg = np.array([c.pruning_constant, c.xi, c.target_gap])
        t0 = time.perf_counter()
        if c.rollout_exo == "hold_prediction":
            fused.run_hold(tree, t.n, rr, hist, self.u, w_of_depth, cfg, fcfg, self.exo.row_info,
                           self.exo.predictor.kernel_constants(), clock, used, counts)
        else:
            fused.run_kernel(tree, t.n, rr, hist, self.u, w_of_depth, cfg, fcfg, self._kernel(), clock, used, counts)
        self.exo.seconds += time.perf_counter() - t0
        t.n = int(counts[fused.C_NODES])
        for key, i in (("trials", fused.C_TRIALS), ("expanded", fused.C_EXPANDED), ("tree_calls", fused.C_TREE_CALLS),
                       ("rollout_calls", fused.C_ROLLOUT_CALLS)):
            self.counts[key] += int(counts[i])
        if b is not None:
            b.absorb_clock(clock, used)
        if counts[fused.C_NONFINITE]:
            raise PredictorFailure("predictor_nan", f"non-finite prediction in the search at step {self.exo.step}")
        self.stop = STOP_REASONS[int(counts[fused.C_STOP])]

    def _root_bounds(self) -> None:
        if self.root_traj is not None:
            self._set_bounds(0, 1, self.root_traj, np.arange(self.K), 0)
        elif self.cfg.rollout_exo == "hold_prediction":  # the root's rollout follows the root's prediction
            K, N = self.K, self.N
            fut = self._predict(np.zeros(K, np.int64), np.arange(K), 0, np.empty((K, 1, N + 1, 2)),
                                np.empty((K, 1, N + 1)), 0, max(self._rollout_steps(0), 1), "rollout_calls")
            self._set_bounds(0, 1, np.ascontiguousarray(fut[:, :N]), np.arange(K), 0)
        else:
            self._set_bounds(0, 1, None, None, 0)

    def _trial(self) -> None:
        """One descent from the root (sets `self.stop` when it cannot make progress)."""
        t, K = self.tree, self.K
        b, progressed = 0, False
        while t.depth[b] < self.cfg.search_depth:
            live = t.live(b)
            if not live.size:
                break
            if not t.expanded(b):
                if self._exhausted():
                    self.stop = "budget"
                    break
                if not self._expand(b, live):
                    self.stop = "node_cap"
                    break
                progressed = True
            b = int(choose_child(b, self.cfg.xi, K, t.member, t.lo, t.up, t.q_up, t.child_start, t.child_n))
            if b < 0:
                break
        if b >= 0:
            self._backup(b)
        if progressed:
            self.counts["trials"] += 1
        elif self.stop is None:
            self.stop = "no_expansion"  # nothing left to expand where the search looks: more trials change nothing

    def stats(self) -> dict[str, float]:
        t = self.tree
        n = t.n
        return {**{k: float(v) for k, v in self.counts.items()}, "nodes": float(n),
                "depth": float(t.depth[:n].max()) if n else 0.0, "default_policy": float(not t.expanded(0)),
                "lower": float(t.lo[0]), "upper": float(t.up[0]), "tree_bytes": float(t.nbytes),
                "stop": float(STOP_REASONS.index(self.stop)) if self.stop else -1.0}
