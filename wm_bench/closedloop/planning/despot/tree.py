"""The DESPOT belief tree as preallocated arrays, bounded by the node cap (spec/simulation.md C.1).

Node 0 is the root. A belief node holds the scenarios that reached it (`member` [C, K]) and, for
those, only the state of *this* step: the ego [C, K, 4] (x, y, heading, speed) and the exo agents'
positions [C, K, N, 2] and headings [C, K, N]. A predictor's history for a node is rebuilt by walking
the parent pointers (`gather_history`), so a node costs the same at any depth and the memory is
`capacity x bytes_per_node` whatever the tree's shape.

Bounds are DESPOT's weighted, regularised ones: l0 / u0 the default-policy / optimistic values of
the node's scenarios, each scenario weighted 1/K and discounted to the root; lo / up the bounds of
the best policy in the subtree (an expanded action pays lambda), floored at l0 (the default policy
from the node, which is what pruning a subtree means). Per action (q_*): rho = the weighted step
reward minus lambda, and its children are the nodes child_start .. child_start + child_n - 1.
"""

from __future__ import annotations

import numpy as np
import wm_bench.jitcache  # noqa: F401  (before any @njit: caches keyed on all numba sources)
from numba import njit

from wm_bench.closedloop.planning.despot.model import (NUM_ACTIONS, P_NOISE, exo_headings, rollout_one, step_batch,
                                                       upper_bound)


class Tree:
    """Arrays of up to `capacity` belief nodes for K scenarios and N exo agents."""

    def __init__(self, capacity: int, K: int, N: int) -> None:
        if capacity < 1 + NUM_ACTIONS * K:
            raise ValueError(f"node_cap {capacity} < {1 + NUM_ACTIONS * K}: no room for one expansion")
        C, A = int(capacity), NUM_ACTIONS
        self.capacity, self.K, self.N = C, K, N
        self.n = 0
        self.parent = np.full(C, -1, np.int64)
        self.depth = np.zeros(C, np.int64)
        self.action = np.full(C, -1, np.int64)   # the action that led here from the parent
        self.member = np.zeros((C, K), np.bool_)
        self.term = np.zeros((C, K), np.bool_)   # the scenario ended (collision) on reaching this node
        self.ego = np.zeros((C, K, 4))
        self.exo = np.zeros((C, K, N, 2))
        self.exo_h = np.zeros((C, K, N))
        self.l0 = np.zeros(C)
        self.u0 = np.zeros(C)
        self.lo = np.zeros(C)
        self.up = np.zeros(C)
        self.q_rho = np.zeros((C, A))
        self.q_lo = np.full((C, A), -np.inf)
        self.q_up = np.full((C, A), -np.inf)
        self.child_start = np.full((C, A), -1, np.int64)
        self.child_n = np.zeros((C, A), np.int64)

    @property
    def nbytes(self) -> int:
        return int(sum(a.nbytes for a in vars(self).values() if isinstance(a, np.ndarray)))

    def live(self, node: int) -> np.ndarray:
        """[S] int64 scenarios at `node` that have not ended."""
        return np.flatnonzero(self.member[node] & ~self.term[node])

    def expanded(self, node: int) -> bool:
        return bool(self.child_start[node, 0] >= 0)

    def add(self, parent: int, action: int, scen: np.ndarray, ego: np.ndarray, exo: np.ndarray, exo_h: np.ndarray,
            term: np.ndarray) -> int:
        """A new node with scenarios scen [S] and their states ([S, 4], [S, N, 2], [S, N], [S] bool)."""
        i = self.n
        if i >= self.capacity:
            raise IndexError("node cap reached")
        self.n += 1
        self.parent[i], self.action[i] = parent, action
        self.depth[i] = 0 if parent < 0 else self.depth[parent] + 1
        self.member[i, scen] = True
        self.term[i, scen] = term
        self.ego[i, scen], self.exo[i, scen], self.exo_h[i, scen] = ego, exo, exo_h
        return i


@njit(cache=True)
def gather_history(nodes: np.ndarray, scen: np.ndarray, n_roll: int, roll_xy: np.ndarray, roll_h: np.ndarray,
                   parent: np.ndarray, depth: np.ndarray, ego: np.ndarray, exo: np.ndarray, exo_h: np.ndarray,
                   hist_xy: np.ndarray, hist_valid: np.ndarray, hist_h: np.ndarray, hist_v: np.ndarray, dt: float,
                   out_xy: np.ndarray, out_valid: np.ndarray, out_h: np.ndarray, out_v: np.ndarray) -> None:
    """Predictor histories [B, N + 1, T] (exo rows, then the ego) of B (node, scenario) pairs after
    `n_roll` further simulated frames roll_xy [B, R, N + 1, 2] / roll_h [B, R, N + 1].

    Newest first: the rollout frames, the node and its ancestors below the root, then the real
    history hist_* [N + 1, T] (the root's own frame is its last entry). Simulated frames are valid,
    their velocity the displacement from the frame before over dt.
    """
    B, R1, T = out_xy.shape[0], out_xy.shape[1], out_xy.shape[2]
    N = R1 - 1
    for b in range(B):
        s = scen[b]
        node = nodes[b]
        synth = n_roll + depth[node]
        t = T - 1
        for k in range(n_roll - 1, -1, -1):
            if t < 0:
                break
            for r in range(R1):
                out_xy[b, r, t, 0], out_xy[b, r, t, 1] = roll_xy[b, k, r, 0], roll_xy[b, k, r, 1]
                out_h[b, r, t] = roll_h[b, k, r]
                out_valid[b, r, t] = True
            t -= 1
        while depth[node] > 0 and t >= 0:
            for j in range(N):
                out_xy[b, j, t, 0], out_xy[b, j, t, 1] = exo[node, s, j, 0], exo[node, s, j, 1]
                out_h[b, j, t] = exo_h[node, s, j]
                out_valid[b, j, t] = True
            out_xy[b, N, t, 0], out_xy[b, N, t, 1] = ego[node, s, 0], ego[node, s, 1]
            out_h[b, N, t] = ego[node, s, 2]
            out_valid[b, N, t] = True
            node = parent[node]
            t -= 1
        for tt in range(t, -1, -1):
            src = tt + synth  # the root's frame (real index T - 1) lands at T - 1 - synth
            for r in range(R1):
                out_xy[b, r, tt, 0], out_xy[b, r, tt, 1] = hist_xy[r, src, 0], hist_xy[r, src, 1]
                out_valid[b, r, tt] = hist_valid[r, src]
                out_h[b, r, tt] = hist_h[r, src]
                out_v[b, r, tt, 0], out_v[b, r, tt, 1] = hist_v[r, src, 0], hist_v[r, src, 1]
        for tt in range(max(t + 1, 0), T):
            for r in range(R1):
                if tt > 0 and out_valid[b, r, tt - 1]:
                    out_v[b, r, tt, 0] = (out_xy[b, r, tt, 0] - out_xy[b, r, tt - 1, 0]) / dt
                    out_v[b, r, tt, 1] = (out_xy[b, r, tt, 1] - out_xy[b, r, tt - 1, 1]) / dt
                else:
                    out_v[b, r, tt, 0], out_v[b, r, tt, 1] = 0.0, 0.0


@njit(cache=True)
def backup(node: int, parent: np.ndarray, l0: np.ndarray, lo: np.ndarray, up: np.ndarray, q_rho: np.ndarray,
           q_lo: np.ndarray, q_up: np.ndarray, child_start: np.ndarray, child_n: np.ndarray) -> None:
    """Recompute the bounds of `node` and its ancestors from their children (BACKUP)."""
    while node >= 0:
        if child_start[node, 0] >= 0:
            best_lo, best_up = -np.inf, -np.inf
            for a in range(q_rho.shape[1]):
                sl, su = q_rho[node, a], q_rho[node, a]
                for c in range(child_start[node, a], child_start[node, a] + child_n[node, a]):
                    sl += lo[c]
                    su += up[c]
                q_lo[node, a], q_up[node, a] = sl, su
                best_lo, best_up = max(best_lo, sl), max(best_up, su)
            lo[node] = max(l0[node], best_lo)
            up[node] = max(l0[node], best_up)
        node = parent[node]


@njit(cache=True)
def choose_child(node: int, xi: float, K: int, member: np.ndarray, lo: np.ndarray,
                 up: np.ndarray, q_up: np.ndarray, child_start: np.ndarray, child_n: np.ndarray) -> int:
    """The child of `node` under its action with the highest upper bound that has the largest weighted
    excess uncertainty WEU = gap - xi x (|scenarios| / K) x gap(root); -1 when none is positive."""
    a = 0
    for k in range(1, q_up.shape[1]):
        if q_up[node, k] > q_up[node, a]:
            a = k
    root_gap = up[0] - lo[0]
    best, best_e = -1, 0.0
    for c in range(child_start[node, a], child_start[node, a] + child_n[node, a]):
        n = 0
        for s in range(K):
            n += member[c, s]
        e = (up[c] - lo[c]) - xi * (n / K) * root_gap
        if e > best_e:
            best, best_e = c, e
    return best


@njit(cache=True)
def _same(i: int, j: int, q: np.ndarray, term: np.ndarray) -> bool:
    if term[i] != term[j]:
        return False
    for k in range(q.shape[1]):
        if q[i, k] != q[j, k]:
            return False
    return True


@njit(cache=True)
def add_children(b: int, a: int, n: int, live: np.ndarray, new_ego: np.ndarray, nxt: np.ndarray, nh: np.ndarray,
                 new_term: np.ndarray, parent: np.ndarray, depth: np.ndarray, action: np.ndarray, member: np.ndarray,
                 term: np.ndarray, ego: np.ndarray, exo: np.ndarray, exo_h: np.ndarray, child_start: np.ndarray,
                 child_n: np.ndarray) -> int:
    """The children of node b under action a from its live scenarios' next states (new_ego [S, 4],
    nxt [S, N, 2], nh [S, N], new_term [S]); scenarios with the same observation (ego pose and speed,
    exo positions to 1 cm, ended or not) share a child. Returns the new node count."""
    S, N = live.size, nxt.shape[1]
    q = np.empty((S, 3 + 2 * N))
    for i in range(S):
        q[i, 0], q[i, 1], q[i, 2] = np.round(new_ego[i, 0] * 100.0), np.round(new_ego[i, 1] * 100.0), \
            np.round(new_ego[i, 3] * 100.0)
        for j in range(N):
            q[i, 3 + 2 * j], q[i, 4 + 2 * j] = np.round(nxt[i, j, 0] * 100.0), np.round(nxt[i, j, 1] * 100.0)
    child_start[b, a] = n
    node_of = np.empty(S, np.int64)
    for i in range(S):
        node_of[i] = -1
        for j in range(i):
            if _same(i, j, q, new_term):
                node_of[i] = node_of[j]
                break
        if node_of[i] < 0:
            node_of[i] = n
            parent[n], depth[n], action[n] = b, depth[b] + 1, a
            n += 1
        c, s = node_of[i], live[i]
        member[c, s], term[c, s] = True, new_term[i]
        ego[c, s, :] = new_ego[i]
        exo[c, s, :, :] = nxt[i]
        exo_h[c, s, :] = nh[i]
    child_n[b, a] = n - child_start[b, a]
    return n


@njit(cache=True)
def expand_children(b: int, n: int, live: np.ndarray, nxt: np.ndarray, u_noise: np.ndarray, w: float, lam: float,
                    hx: np.ndarray, hy: np.ndarray, is_ped: np.ndarray, path: np.ndarray, n_path: int, p: np.ndarray,
                    parent: np.ndarray, depth: np.ndarray, action: np.ndarray, member: np.ndarray, term: np.ndarray,
                    ego: np.ndarray, exo: np.ndarray, exo_h: np.ndarray, child_start: np.ndarray, child_n: np.ndarray,
                    q_rho: np.ndarray) -> int:
    """Node b's children under every action (n nodes so far; returns the new count): its live
    scenarios live [S] step with the exo agents moving to nxt [S, N, 2] (headings from the jump) and
    the ego's noise uniforms u_noise [S]; each action's rho = w x its summed step rewards - lam."""
    S, N = live.size, nxt.shape[1]
    ego0, exo0, h0 = np.empty((S, 4)), np.empty((S, N, 2)), np.empty((S, N))
    for i in range(S):
        ego0[i] = ego[b, live[i]]
        exo0[i] = exo[b, live[i]]
        h0[i] = exo_h[b, live[i]]
    nh = np.empty((S, N))
    exo_headings(exo0, h0, nxt, nh)
    new_ego, rew, new_term = np.empty((S, 4)), np.empty(S), np.empty(S, np.bool_)
    for a in range(q_rho.shape[1]):
        step_batch(ego0, np.full(S, a, np.int64), u_noise, exo0, nxt, nh, hx, hy, is_ped, path, n_path, p, new_ego,
                   rew, new_term)
        q_rho[b, a] = w * rew.sum() - lam
        n = add_children(b, a, n, live, new_ego, nxt, nh, new_term, parent, depth, action, member, term, ego, exo,
                         exo_h, child_start, child_n)
    return n


@njit(cache=True)
def _same_rollout(c: int, s: int, o: int, paths: np.ndarray, path_of: np.ndarray, col0: int, steps: int,
                  u_noise: np.ndarray, noise: float, ego: np.ndarray, exo: np.ndarray, exo_h: np.ndarray) -> bool:
    """Scenarios s and o of node c start from the same state, meet the same exo positions and have
    their noise fire at the same steps: their default-policy rollouts are the same numbers."""
    for i in range(4):
        if ego[c, s, i] != ego[c, o, i]:
            return False
    for j in range(exo.shape[2]):
        if exo[c, s, j, 0] != exo[c, o, j, 0] or exo[c, s, j, 1] != exo[c, o, j, 1] or exo_h[c, s, j] != exo_h[c, o, j]:
            return False
    for j in range(steps):
        if (u_noise[s, j] < noise) != (u_noise[o, j] < noise):
            return False
    ks, ko, F = path_of[s], path_of[o], paths.shape[2]
    if ks != ko:
        for j in range(steps):
            col = min(col0 + j, F - 1)
            for i in range(paths.shape[1]):
                if paths[ks, i, col, 0] != paths[ko, i, col, 0] or paths[ks, i, col, 1] != paths[ko, i, col, 1]:
                    return False
    return True


@njit(cache=True)
def bounds_along(first: int, last: int, paths: np.ndarray, path_of: np.ndarray, col0: int, steps: int,
                 ub_steps: int, u_noise: np.ndarray, w: float, hx: np.ndarray, hy: np.ndarray, is_ped: np.ndarray,
                 path: np.ndarray, n_path: int, p: np.ndarray, member: np.ndarray, term: np.ndarray, ego: np.ndarray,
                 exo: np.ndarray, exo_h: np.ndarray, l0: np.ndarray, u0: np.ndarray, lo: np.ndarray, up: np.ndarray,
                 alive_per_step: np.ndarray) -> None:
    """Bounds of the new nodes first .. last - 1 (all at one depth) when the exo agents' positions are
    known ahead: a scenario s follows paths[path_of[s]] from column col0 for `steps` rollout steps
    (`rollout_one`, noise uniforms u_noise [K, >= steps]); upper bounds over ub_steps; each live
    scenario weighted w. alive_per_step [steps] counts the scenario steps taken (a rollout that
    `_same_rollout` shows equal to an earlier one of the node is copied, and counted as taken)."""
    K = member.shape[1]
    alive_per_step[:] = 0
    value, taken = np.empty(K), np.empty(K, np.int64)
    for c in range(first, last):
        sl, su = 0.0, 0.0
        for s in range(K):
            if not member[c, s] or term[c, s]:
                continue
            same = -1
            for o in range(s):
                if member[c, o] and not term[c, o] and _same_rollout(c, s, o, paths, path_of, col0, steps, u_noise,
                                                                     p[P_NOISE], ego, exo, exo_h):
                    same = o
                    break
            if same >= 0:
                value[s], taken[s] = value[same], taken[same]
            else:
                value[s], taken[s] = rollout_one(ego[c, s, 0], ego[c, s, 1], ego[c, s, 2], ego[c, s, 3], exo[c, s],
                                                 exo_h[c, s], paths, path_of[s], col0, steps, u_noise[s], hx, hy,
                                                 is_ped, path, n_path, p)
            for j in range(taken[s]):
                alive_per_step[j] += 1
            sl += value[s]
            su += upper_bound(ego[c, s, 3], ub_steps, p)
        l0[c], u0[c] = w * sl, w * su
        lo[c], up[c] = l0[c], max(u0[c], l0[c])
