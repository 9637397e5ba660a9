"""The search of `search.py` in one numba call, for GAMMA as the world model (the release's
data-collection planner, ``logging=despot_gamma``).

A logging episode runs ~10,000 expansions; in `Search` each costs a dozen Python calls around its
three kernels (gather the histories, solve GAMMA for the node's scenarios, step the children, bound
them, back up, charge the clock), which was half the DESPOT ego's time. Here the trials, the
expansions and the virtual clock's charges all run in `run_hold`, calling the same kernels in the
same order, so the tree, the bounds, the clock and the action are the same numbers as `Search`'s
(tests/closedloop/test_despot_fused.py compares them node for node).

It covers one configuration: the predictor is GAMMA's row kernel (`GammaPredictor.kernel_constants`),
rollouts follow the node's prediction (``rollout_exo=hold_prediction``), the exo agents step to the
top mode's first point (``exo_mode=top``, ``exo_step=first_point``), and the budget, if any, runs on
the virtual clock (a wall clock cannot be read inside numba) with no call able to time out.
"""

from __future__ import annotations

import numpy as np
import wm_bench.jitcache  # noqa: F401  (before any @njit: caches keyed on all numba sources)
from numba import njit

from wm_bench.closedloop.gamma_predictor import simulate_scenes
from wm_bench.models.ca import ca_rollout, ca_rollout_release
from wm_bench.models.cv import cv_rollout
from wm_bench.closedloop.planning.despot.model import NUM_ACTIONS, P_GAMMA, exo_headings, step_batch, upper_bound
from wm_bench.closedloop.planning.despot.tree import (backup, bounds_along, choose_child, expand_children,
                                                      gather_history)

# Budget kinds of `run_hold` (`budget.KINDS` plus no budget at all) and what it returns.
NO_BUDGET, BUDGET_NONE, BUDGET_CALLS, BUDGET_TIME = -1, 0, 1, 2
STOP_MAX_TRIALS, STOP_BUDGET, STOP_GAP, STOP_NODE_CAP, STOP_NO_EXPANSION = range(5)  # search.STOP_REASONS
C_TRIALS, C_EXPANDED, C_TREE_CALLS, C_ROLLOUT_CALLS, C_NODES, C_STOP, C_NONFINITE = range(7)


@njit(cache=True)
def _charge_predictor(rows: int, clock: np.ndarray, used: np.ndarray) -> None:
    """`StepBudget.charge_predictor(rows)`: clock = [kind, calls cap, seconds, a, b, sim_step_s, charged];
    used = [calls, rows, sim_steps]."""
    if clock[0] == NO_BUDGET:
        return
    used[0] += 1
    used[1] += rows
    clock[6] += clock[3] + clock[4] * rows


@njit(cache=True)
def _charge_sim(steps: int, clock: np.ndarray, used: np.ndarray) -> None:
    if clock[0] == NO_BUDGET:
        return
    used[2] += steps
    clock[6] += steps * clock[5]


@njit(cache=True)
def _exhausted(clock: np.ndarray, used: np.ndarray) -> bool:
    if clock[0] == BUDGET_CALLS:
        return used[0] >= clock[1]
    if clock[0] == BUDGET_TIME:
        return clock[6] >= clock[2]
    return False


# -- pieces of `Search._run_python` / `_trial` shared by `run_hold` and `run_kernel` --------------------
@njit(cache=True)
def _stop_before_trial(counts, max_trials, clock, used, gap, target_gap) -> int:
    """`_run_python`'s checks before a trial: the STOP_* code, or -1 to run one."""
    if max_trials >= 0 and counts[C_TRIALS] >= max_trials:
        return STOP_MAX_TRIALS
    if _exhausted(clock, used):
        return STOP_BUDGET
    if gap <= target_gap:
        return STOP_GAP
    return -1


@njit(cache=True)
def _live(b, member, term, live) -> int:
    """`Tree.live(b)` into live[:S]; returns S."""
    S = 0
    for s in range(member.shape[1]):
        if member[b, s] and not term[b, s]:
            live[S] = s
            S += 1
    return S


@njit(cache=True)
def _stop_before_expansion(n, S, capacity, clock, used) -> int:
    """`_trial`'s checks before expanding a leaf of S live scenarios: the STOP_* code, or -1."""
    if _exhausted(clock, used):
        return STOP_BUDGET
    if n + NUM_ACTIONS * S > capacity:
        return STOP_NODE_CAP
    return -1


@njit(cache=True)
def _end_trial(b, progressed, stop, counts, parent, l0, lo, up, q_rho, q_lo, q_up, child_start, child_n) -> int:
    """The end of `_trial`: back up from the last node, count the trial; returns the stop code."""
    if b >= 0:
        backup(b, parent, l0, lo, up, q_rho, q_lo, q_up, child_start, child_n)
    if progressed:
        counts[C_TRIALS] += 1
    elif stop < 0:
        return STOP_NO_EXPANSION
    return stop


@njit(cache=True)
def _predict(nodes, scen, steps, parent, depth, ego, exo, exo_h, hist_xy, hist_valid, hist_h, hist_v, dt, rows, g):
    """[B, R, F, 2] GAMMA's futures of B (node, scenario) histories, as `Search._predict` with
    `GammaPredictor.predict_rows` (rows = (object_type, length, width) [R]; g the kernel constants)."""
    B, R, T = nodes.size, hist_xy.shape[0], hist_xy.shape[1]
    xy, valid = np.empty((B, R, T, 2)), np.empty((B, R, T), np.bool_)
    h, v = np.empty((B, R, T)), np.empty((B, R, T, 2))
    no_roll_xy, no_roll_h = np.empty((B, 1, R, 2)), np.empty((B, 1, R))
    gather_history(nodes, scen, 0, no_roll_xy, no_roll_h, parent, depth, ego, exo, exo_h, hist_xy, hist_valid, hist_h,
                   hist_v, dt, xy, valid, h, v)
    out = np.zeros((B, R, steps, 2))
    ones = np.ones((1, R), np.bool_)
    otype, length, width = rows
    simulate_scenes(xy, valid, ones, v, h, otype.reshape(1, R), length.reshape(1, R), width.reshape(1, R), g[0], g[1],
                    g[2], g[3], g[4], g[5], g[6], g[7], g[8], g[9], g[10], g[11], g[12], g[13], g[14], g[15], g[16],
                    g[17], g[18], g[19], g[20], g[21], g[22], g[23], out)
    return out


@njit(cache=True)
def _all_finite(a: np.ndarray) -> bool:
    for x in a.ravel():
        if not np.isfinite(x):
            return False
    return True


@njit(cache=True)
def _set_bounds(first, last, paths, path_of, col0, tree, r, u, w_of_depth, cfg, clock, used) -> None:
    """`Search._set_bounds` with the paths known ahead (one `bounds_along`, charged step by step)."""
    parent, depth, action, member, term, ego, exo, exo_h, l0, u0, lo, up, q_rho, q_lo, q_up, child_start, child_n = tree
    hx, hy, is_ped, path, n_path, p = r[0], r[1], r[2], r[3], r[4], r[5]
    search_depth, max_sim = cfg[0], cfg[1]
    d = depth[first]
    steps = max(min(max_sim, search_depth - d), 0)
    alive_per_step = np.zeros(max(steps, 1), np.int64)
    u_noise = np.ascontiguousarray(u[:, d:d + max(steps, 1), 0])
    bounds_along(first, last, paths, path_of, col0, steps, search_depth - d, u_noise, w_of_depth[d], hx, hy, is_ped,
                 path, n_path, p, member, term, ego, exo, exo_h, l0, u0, lo, up, alive_per_step)
    for j in range(steps):
        if alive_per_step[j]:
            _charge_sim(alive_per_step[j], clock, used)


@njit(cache=True)
def run_hold(tree, n_nodes, r, hist, u, w_of_depth, cfg, fcfg, rows, g, clock, used, counts) -> None:
    """The root's bounds and the trials of `Search.run` until a stop condition, in place on the
    tree's arrays (root node 0 already added). tree: the `Tree` arrays in `_set_bounds`'s order;
    r = (hx, hy, is_ped, path, n_path, params); hist = (hist_xy, hist_valid, hist_h, hist_v, dt);
    cfg = [search_depth, max_policy_sim_len, max_trials (-1: none), K, N, fut_len]; fcfg = [pruning, xi,
    target_gap]; clock / used as `_charge_predictor`; counts [7] out (indices C_*)."""
    parent, depth, action, member, term, ego, exo, exo_h, l0, u0, lo, up, q_rho, q_lo, q_up, child_start, child_n = tree
    hx, hy, is_ped, path, n_path, p = r[0], r[1], r[2], r[3], r[4], r[5]
    hist_xy, hist_valid, hist_h, hist_v, dt = hist
    search_depth, max_sim, max_trials, K, N, fut_len = cfg[0], cfg[1], cfg[2], cfg[3], cfg[4], cfg[5]
    lam, xi, target_gap = fcfg[0], fcfg[1], fcfg[2]
    capacity, R = parent.size, N + 1
    n = n_nodes
    counts[:] = 0
    stop = -1

    # The root's lower bound follows the root's own prediction.
    root_steps = max(1, min(max(min(max_sim, search_depth), 1), fut_len))  # ExoPredictor's F
    fut = _predict(np.zeros(K, np.int64), np.arange(K), root_steps, parent, depth, ego, exo, exo_h, hist_xy,
                   hist_valid, hist_h, hist_v, dt, rows, g)
    if not _all_finite(fut):  # ExoPredictor raises before the call is counted or charged
        counts[C_NONFINITE] = 1
        counts[C_NODES] = n
        return
    counts[C_ROLLOUT_CALLS] += 1
    _charge_predictor(K * R, clock, used)
    _set_bounds(0, 1, np.ascontiguousarray(fut[:, :N]), np.arange(K), 0, tree, r, u, w_of_depth, cfg, clock, used)

    live = np.empty(K, np.int64)
    while stop < 0:
        stop = _stop_before_trial(counts, max_trials, clock, used, up[0] - lo[0], target_gap)
        if stop >= 0:
            break
        # One trial (`Search._trial`).
        b, progressed = 0, False
        while depth[b] < search_depth:
            S = _live(b, member, term, live)
            if S == 0:
                break
            if child_start[b, 0] < 0:
                stop = _stop_before_expansion(n, S, capacity, clock, used)
                if stop >= 0:
                    break
                # The expansion (`Search._expand`): one GAMMA solve whose first point is the step and
                # whose rest the children's rollouts follow.
                d = depth[b]
                lv = live[:S].copy()
                steps = max(1, min(1 + max(min(max_sim, search_depth - (d + 1)), 0), fut_len))
                fut = _predict(np.full(S, b, np.int64), lv, steps, parent, depth, ego, exo, exo_h, hist_xy, hist_valid,
                               hist_h, hist_v, dt, rows, g)
                if not _all_finite(fut):
                    counts[C_NONFINITE] = 1
                    counts[C_NODES] = n
                    return
                counts[C_TREE_CALLS] += 1
                _charge_predictor(S * R, clock, used)
                paths = np.ascontiguousarray(fut[:, :N])
                path_of = np.zeros(K, np.int64)
                noise = np.empty(S)
                for i in range(S):
                    path_of[lv[i]] = i
                    noise[i] = u[lv[i], d, 0]
                first = n
                n = expand_children(b, n, lv, np.ascontiguousarray(fut[:, :N, 0]), noise, w_of_depth[d], lam, hx, hy,
                                    is_ped, path, n_path, p, parent, depth, action, member, term, ego, exo, exo_h,
                                    child_start, child_n, q_rho)
                _charge_sim(NUM_ACTIONS * S, clock, used)
                _set_bounds(first, n, paths, path_of, 1, tree, r, u, w_of_depth, cfg, clock, used)
                backup(b, parent, l0, lo, up, q_rho, q_lo, q_up, child_start, child_n)
                counts[C_EXPANDED] += 1
                progressed = True
            b = choose_child(b, xi, K, member, lo, up, q_up, child_start, child_n)
            if b < 0:
                break
        stop = _end_trial(b, progressed, stop, counts, parent, l0, lo, up, q_rho, q_lo, q_up, child_start, child_n)
    counts[C_NODES] = n
    counts[C_STOP] = stop


# -- the release's rollouts with a numba rollout kernel (CV, CA): `run_kernel` -------------------------
# Codes of the rollout kernels `run_kernel` can call (a numba function passed as an argument would
# compile again in every process: numba does not cache such specialisations).
KERNELS = (cv_rollout, ca_rollout, ca_rollout_release)


def kernel_code(kernel) -> int:
    """The index of `kernel` in `KERNELS`, -1 for any other function."""
    for i, k in enumerate(KERNELS):
        if kernel is k:
            return i
    return -1


@njit(cache=True)
def _rollout_kernel(code, xy, valid, window, steps, out) -> None:
    if code == 0:
        cv_rollout(xy, valid, window, steps, out)
    elif code == 1:
        ca_rollout(xy, valid, window, steps, out)
    else:
        ca_rollout_release(xy, valid, window, steps, out)


@njit(cache=True)
def _kernel_predict(nodes, scen, n_roll, roll_xy, roll_h, tree, hist, kern, fut_out):
    """`Search._predict` through `ExoPredictor`'s kernel branch, one step: fut_out [B, R, 1, 2] the first
    predicted point of every row of the B (node, scenario) histories. False if any is not finite."""
    parent, depth, ego, exo, exo_h = tree[0], tree[1], tree[5], tree[6], tree[7]
    hist_xy, hist_valid, hist_h, hist_v, dt = hist
    B, R, T = nodes.size, hist_xy.shape[0], hist_xy.shape[1]
    xy, valid = np.empty((B, R, T, 2)), np.empty((B, R, T), np.bool_)
    h, v = np.empty((B, R, T)), np.empty((B, R, T, 2))
    gather_history(nodes, scen, n_roll, roll_xy, roll_h, parent, depth, ego, exo, exo_h, hist_xy, hist_valid, hist_h,
                   hist_v, dt, xy, valid, h, v)
    _rollout_kernel(kern[0], xy.reshape(B * R, T, 2), valid.reshape(B * R, T), kern[1], 1, fut_out.reshape(B * R, 1, 2))
    return _all_finite(fut_out)


@njit(cache=True)
def _kernel_rollouts(nodes, scen, tree, r, hist, u, cfg, kern, clock, used, counts):
    """`Search._rollouts`: [B] default-policy returns of live (node, scenario) pairs at one depth, the
    exo agents moved by one kernel call per rollout step; (values, all predictions finite). The pairs
    still running are kept at the front of the arrays, in their order (`Search._rollouts`' flatnonzero),
    so a call reads its histories in place."""
    depth, ego_t, exo_t, exo_h_t = tree[1], tree[5], tree[6], tree[7]
    hx, hy, is_ped, path, n_path, p = r[0], r[1], r[2], r[3], r[4], r[5]
    search_depth, max_sim = cfg[0], cfg[1]
    B = nodes.size
    value = np.zeros(B)
    if B == 0:
        return value, True
    N = exo_t.shape[2]
    d0 = depth[nodes[0]]
    steps = max(min(max_sim, search_depth - d0), 0)
    ego, exo, exo_h = np.empty((B, 4)), np.empty((B, N, 2)), np.empty((B, N))
    for b in range(B):
        ego[b] = ego_t[nodes[b], scen[b]]
        exo[b] = exo_t[nodes[b], scen[b]]
        exo_h[b] = exo_h_t[nodes[b], scen[b]]
    who, nd, sc = np.arange(B), nodes.copy(), scen.copy()
    S1 = max(steps, 1)
    roll_xy, roll_h = np.empty((B, S1, N + 1, 2)), np.empty((B, S1, N + 1))
    fut, nh, new_ego = np.empty((B, N + 1, 1, 2)), np.empty((B, N)), np.empty((B, 4))
    nxt, rew, term, noise = np.empty((B, N, 2)), np.empty(B), np.empty(B, np.bool_), np.empty(B)
    actions = np.full(B, -1, np.int64)
    disc = 1.0
    A = B
    for j in range(steps):
        if A == 0:
            break
        d = d0 + j
        if not _kernel_predict(nd[:A], sc[:A], j, roll_xy[:A], roll_h[:A], tree, hist, kern, fut[:A]):
            return value, False
        counts[C_ROLLOUT_CALLS] += 1
        _charge_predictor(A * (N + 1), clock, used)
        for i in range(A):
            nxt[i] = fut[i, :N, 0]
            noise[i] = u[sc[i], d, 0]
        exo_headings(exo[:A], exo_h[:A], nxt[:A], nh[:A])
        step_batch(ego[:A], actions[:A], noise[:A], exo[:A], nxt[:A], nh[:A], hx, hy, is_ped, path, n_path, p,
                   new_ego[:A], rew[:A], term[:A])
        _charge_sim(A, clock, used)
        k = 0
        for i in range(A):
            value[who[i]] += disc * rew[i]
            if term[i]:
                continue
            if k != i:  # keep the running pairs in front, in order
                roll_xy[k, :j] = roll_xy[i, :j]
                roll_h[k, :j] = roll_h[i, :j]
                who[k], nd[k], sc[k] = who[i], nd[i], sc[i]
            ego[k], exo[k], exo_h[k] = new_ego[i], nxt[i], nh[i]
            roll_xy[k, j, :N], roll_xy[k, j, N] = nxt[i], new_ego[i, :2]
            roll_h[k, j, :N], roll_h[k, j, N] = nh[i], new_ego[i, 2]
            k += 1
        A = k
        disc *= p[P_GAMMA]
    return value, True


@njit(cache=True)
def _kernel_bounds(first, last, tree, r, hist, u, w_of_depth, cfg, kern, clock, used, counts) -> bool:
    """`Search._set_bounds` without known paths (rollouts through the kernel); False on a non-finite
    prediction."""
    depth, member, term, ego, l0, u0, lo, up = tree[1], tree[3], tree[4], tree[5], tree[8], tree[9], tree[10], tree[11]
    search_depth, max_sim = cfg[0], cfg[1]
    p = r[5]
    d = depth[first]
    w = w_of_depth[d]
    K = member.shape[1]
    M = 0
    for c in range(first, last):
        for s in range(K):
            if member[c, s] and not term[c, s]:
                M += 1
    ci, pn, ps = np.empty(M, np.int64), np.empty(M, np.int64), np.empty(M, np.int64)
    M = 0
    for c in range(first, last):  # np.nonzero's order: node by node, scenarios in order
        for s in range(K):
            if member[c, s] and not term[c, s]:
                ci[M], pn[M], ps[M] = c - first, c, s
                M += 1
    vals, ok = _kernel_rollouts(pn, ps, tree, r, hist, u, cfg, kern, clock, used, counts)
    if not ok:
        return False
    sum_l, sum_u = np.zeros(last - first), np.zeros(last - first)
    for i in range(M):  # np.bincount's order
        sum_l[ci[i]] += vals[i]
        sum_u[ci[i]] += upper_bound(ego[pn[i], ps[i], 3], search_depth - d, p)
    for i in range(last - first):
        c = first + i
        l0[c] = w * sum_l[i]
        u0[c] = w * sum_u[i]
        lo[c] = l0[c]
        up[c] = max(u0[c], l0[c])
    return True


@njit(cache=True)
def run_kernel(tree, n_nodes, r, hist, u, w_of_depth, cfg, fcfg, kern, clock, used, counts) -> None:
    """`Search.run`'s bounds and trials with the release's rollouts (``rollout_exo=predictor``) and a
    numba rollout kernel, kern = [code in `KERNELS`, window]; the other arguments as `run_hold`'s."""
    parent, depth, action, member, term, ego, exo, exo_h, l0, u0, lo, up, q_rho, q_lo, q_up, child_start, child_n = tree
    hx, hy, is_ped, path, n_path, p = r[0], r[1], r[2], r[3], r[4], r[5]
    search_depth, max_trials, K, N = cfg[0], cfg[2], cfg[3], cfg[4]
    lam, xi, target_gap = fcfg[0], fcfg[1], fcfg[2]
    capacity = parent.size
    n = n_nodes
    counts[:] = 0
    stop = -1
    if not _kernel_bounds(0, 1, tree, r, hist, u, w_of_depth, cfg, kern, clock, used, counts):
        counts[C_NONFINITE] = 1
        counts[C_NODES] = n
        return
    live = np.empty(K, np.int64)
    while stop < 0:
        stop = _stop_before_trial(counts, max_trials, clock, used, up[0] - lo[0], target_gap)
        if stop >= 0:
            break
        b, progressed = 0, False
        while depth[b] < search_depth:
            S = _live(b, member, term, live)
            if S == 0:
                break
            if child_start[b, 0] < 0:
                stop = _stop_before_expansion(n, S, capacity, clock, used)
                if stop >= 0:
                    break
                # The expansion (`Search._expand` with rollout_exo=predictor): one call for the step.
                d = depth[b]
                lv = live[:S].copy()
                fut = np.empty((S, N + 1, 1, 2))
                if not _kernel_predict(np.full(S, b, np.int64), lv, 0, np.empty((S, 1, N + 1, 2)),
                                       np.empty((S, 1, N + 1)), tree, hist, kern, fut):
                    counts[C_NONFINITE] = 1
                    counts[C_NODES] = n
                    return
                counts[C_TREE_CALLS] += 1
                _charge_predictor(S * (N + 1), clock, used)
                noise = np.empty(S)
                for i in range(S):
                    noise[i] = u[lv[i], d, 0]
                first = n
                n = expand_children(b, n, lv, np.ascontiguousarray(fut[:, :N, 0]), noise, w_of_depth[d], lam, hx, hy,
                                    is_ped, path, n_path, p, parent, depth, action, member, term, ego, exo, exo_h,
                                    child_start, child_n, q_rho)
                _charge_sim(NUM_ACTIONS * S, clock, used)
                if not _kernel_bounds(first, n, tree, r, hist, u, w_of_depth, cfg, kern, clock, used, counts):
                    counts[C_NONFINITE] = 1
                    counts[C_NODES] = n
                    return
                backup(b, parent, l0, lo, up, q_rho, q_lo, q_up, child_start, child_n)
                counts[C_EXPANDED] += 1
                progressed = True
            b = choose_child(b, xi, K, member, lo, up, q_up, child_start, child_n)
            if b < 0:
                break
        stop = _end_trial(b, progressed, stop, counts, parent, l0, lo, up, q_rho, q_lo, q_up, child_start, child_n)
    counts[C_NODES] = n
    counts[C_STOP] = stop
