"""Trees and metrics of K graphs that share a fixed block and differ in one node's links.

Theory of operation. The NMPC candidate tree (`companion.control.nmpc_cost`) scores K
networks per control step. In graph k, node 0 is the planning UAV at one candidate
position and nodes 1..m are the fixed nodes where they are at that candidate's horizon
point t_d, so its weights are

    W_k = [[0, s_k^T], [s_k, F_d]],   d = depth[k],

with F_d (m, m) the fixed block of depth d and s_k (m,) node 0's links (Eq. 8).

Lemma (the tree of a graph plus one node). Let T_d be a minimum spanning tree of F_d.
A fixed link off T_d closes a cycle of T_d links none heavier than it, so some minimum
spanning tree of W_k lies in H_k = T_d + {(0, j)}: m links from node 0 and m - 1 tree
links. Prim from node 0 on H_k scans the keys as dense Prim does, but relaxes only the
T_d neighbours of the node it adds, not all m, and nothing builds the (K, m + 1, m + 1)
batch that `companion.comms.metrics.tree_metrics` would take.

Bit for bit. Call T_d strict when every fixed link off it is strictly heavier than the
largest T_d link on the tree path between its ends (then T_d is F_d's only minimum
spanning tree). For a strict T_d, a link off H_k is strictly heavier than some link of
H_k across every cut it crosses, so it is never the cheapest across a cut, nor tied
with it. Each step of Prim on H_k therefore sees the same cheapest weight, the same set
of nodes that reach it and, for the node it adds, the same set of tree nodes at its
other end as `companion.comms.spanning_tree.prim_into` on W_k. The tie rules are the same
(lowest index joins first; the earliest-added tree node is kept), so the parents, the
order and the tree weights in order of addition are the dense kernel's, and so is every
metric, J_GMC's sum included. A depth whose T_d is not strict (equal weights in F_d)
is scored by dense Prim on W_k, so the result is the dense kernel's everywhere.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from companion.comms.metrics import (
    TreeMetrics,
    _check_beta,
    _check_desired_weight,
    _top_entries_sum,
)
from companion.comms.spanning_tree import check_weights, prim_into

__all__ = ["star_tree_metrics"]


@njit(cache=True, nogil=True)
def _strict(f, parent, order):
    """True when the tree (parent, order) of ``f`` is strict (module docstring)."""
    m = f.shape[0]
    # bott[a, b]: the largest tree link on the path a..b, filled in the order of addition:
    # a node's path to any earlier node runs through its parent.
    bott = np.zeros((m, m))
    for t in range(1, m):
        v = order[t]
        p = parent[v]
        e = f[p, v]
        for s in range(t):
            u = order[s]
            b = e if u == p else max(bott[p, u], e)
            bott[v, u] = b
            bott[u, v] = b
    for i in range(m):
        for j in range(i + 1, m):
            if parent[i] != j and parent[j] != i and not f[i, j] > bott[i, j]:
                return False
    return True


@njit(cache=True, nogil=True)
def _star_batch(fixed_w, depth, star_w, w_d, beta_in, parent, order, edge_w, j_gmc, j_wcc,
                beta, j_mgmc):
    n_depth, m = fixed_w.shape[0], fixed_w.shape[1]
    n = m + 1
    # T_d of every depth as adjacency lists (adj[d, start[d, i]:start[d, i + 1]]).
    start = np.zeros((n_depth, m + 1), dtype=np.int64)
    adj = np.empty((n_depth, max(2 * (m - 1), 1)), dtype=np.int64)
    strict = np.zeros(n_depth, dtype=np.bool_)
    fp = np.empty(max(m, 1), dtype=np.int64)
    fo = np.empty(max(m, 1), dtype=np.int64)
    key = np.empty(n)
    in_tree = np.empty(n, dtype=np.bool_)
    fill = np.empty(max(m, 1), dtype=np.int64)
    for d in range(n_depth):
        if m == 0:
            strict[d] = True
            continue
        prim_into(fixed_w[d], fp[:m], fo[:m], key[:m], in_tree[:m])
        strict[d] = _strict(fixed_w[d], fp, fo)
        for v in range(1, m):
            start[d, v + 1] += 1
            start[d, fp[v] + 1] += 1
        for i in range(m):
            start[d, i + 1] += start[d, i]
            fill[i] = start[d, i]
        for v in range(1, m):
            p = fp[v]
            adj[d, fill[v]] = p
            fill[v] += 1
            adj[d, fill[p]] = v
            fill[p] += 1
    rest = np.empty(max(m, 1), dtype=np.int64)
    dense = np.empty((n, n))
    buf = np.empty(max(n - 1, 1))
    for k in range(depth.shape[0]):
        d = depth[k]
        f = fixed_w[d]
        s = star_w[k]
        if strict[d]:
            # Prim from node 0 on H_k (fixed node i is node i + 1); rest[:r] are the
            # nodes outside the tree, in no particular order.
            for v in range(1, n):
                key[v] = s[v - 1]
                parent[k, v] = 0
                in_tree[v] = False
                rest[v - 1] = v
            in_tree[0] = True
            parent[k, 0] = -1
            order[k, 0] = 0
            for t in range(1, n):
                r = n - t
                at = 0
                best = rest[0]
                best_key = key[best]
                for q in range(1, r):
                    v = rest[q]
                    # The smallest key, the lowest index on a tie: prim_into's choice.
                    if key[v] < best_key or (key[v] == best_key and v < best):
                        at = q
                        best = v
                        best_key = key[v]
                rest[at] = rest[r - 1]
                in_tree[best] = True
                order[k, t] = best
                i = best - 1
                for a in range(start[d, i], start[d, i + 1]):
                    v = adj[d, a] + 1
                    if not in_tree[v] and f[i, v - 1] < key[v]:
                        key[v] = f[i, v - 1]
                        parent[k, v] = best
        else:
            dense[0, 0] = 0.0
            for i in range(m):
                dense[0, i + 1] = s[i]
                dense[i + 1, 0] = s[i]
                for j in range(m):
                    dense[i + 1, j + 1] = f[i, j]
            prim_into(dense, parent[k], order[k], key, in_tree)
        total = 0.0
        largest = 0.0
        weak = 0
        for t in range(1, n):  # as metrics._tree_metrics_batch
            v = order[k, t]
            p = parent[k, v]
            e = s[v - 1] if p == 0 else f[p - 1, v - 1]
            edge_w[k, t - 1] = e
            total += e
            if e > largest:
                largest = e
            if e > w_d:
                weak += 1
        j_gmc[k] = 2.0 * total  # Eq. 9, A' symmetric
        j_wcc[k] = largest  # Eq. 11
        beta[k] = 2 * weak  # Eqs. 13-14, directed entries
        b = beta_in[k] if beta_in[k] >= 0 else beta[k]
        j_mgmc[k] = _top_entries_sum(edge_w[k], b, buf)  # Eq. 16


def star_tree_metrics(
    fixed_weights: np.ndarray,
    depth: np.ndarray,
    star_weights: np.ndarray,
    desired_weight: float,
    beta: int | np.ndarray | None = None,
) -> TreeMetrics:
    """`companion.comms.metrics.tree_metrics` of the K graphs W_k (module docstring).

    ``fixed_weights`` (D, m, m) symmetric, finite, >= 0: the fixed blocks;
    ``depth`` (K,) integers in 0..D-1: each graph's block; ``star_weights`` (K, m)
    finite, >= 0: node 0's links to nodes 1..m. The result is the one `tree_metrics`
    gives for the assembled (K, m + 1, m + 1) weights, to the bit.
    """
    f = check_weights(fixed_weights, "fixed_weights", allow_negative=False)
    n_depth, m = f.shape[0], f.shape[1]
    dep = np.asarray(depth)
    if dep.ndim != 1 or dep.dtype == np.bool_ or not np.issubdtype(dep.dtype, np.integer):
        raise ValueError(f"depth: expected a 1-D integer array, got {dep.dtype} {dep.shape}")
    dep = np.ascontiguousarray(dep, dtype=np.int64)
    if dep.size and (dep.min() < 0 or dep.max() >= n_depth):
        raise ValueError(f"depth: every entry must be in 0..{n_depth - 1}, got "
                         f"{int(dep.min())}..{int(dep.max())}")
    s = np.ascontiguousarray(star_weights, dtype=np.float64)
    k_graphs = len(dep)
    if s.shape != (k_graphs, m):
        raise ValueError(f"star_weights: expected shape ({k_graphs}, {m}), got {s.shape}")
    if not (np.isfinite(s) & (s >= 0)).all():
        k, j = map(int, np.argwhere(~(np.isfinite(s) & (s >= 0)))[0])
        raise ValueError(f"star_weights[{k}, {j}] = {float(s[k, j])!r}: every weight must be "
                         "finite and >= 0")
    w_d = _check_desired_weight(desired_weight)
    n = m + 1
    beta_in = (np.full(k_graphs, -1, dtype=np.int64) if beta is None
               else _check_beta(beta, k_graphs))
    parent = np.full((k_graphs, n), -1, dtype=np.int64)
    order = np.zeros((k_graphs, n), dtype=np.int64)
    edge_w = np.zeros((k_graphs, m), dtype=np.float64)
    j_gmc = np.empty(k_graphs)
    j_wcc = np.empty(k_graphs)
    own_beta = np.empty(k_graphs, dtype=np.int64)
    j_mgmc = np.empty(k_graphs)
    _star_batch(f, dep, s, w_d, beta_in, parent, order, edge_w, j_gmc, j_wcc, own_beta,
                j_mgmc)
    used = np.where(beta_in >= 0, beta_in, own_beta)
    return TreeMetrics(parent, order, edge_w, j_gmc, j_wcc, own_beta, j_mgmc, used, w_d)
