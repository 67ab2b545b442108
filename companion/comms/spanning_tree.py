"""Batched minimum spanning trees of dense link-weight matrices (Sec. 3.1.2).

Theory of operation. Every pair of nodes can talk, so the graph is complete and
dense Prim is the right algorithm: O(n^2) per graph with no heap. The tree grows
from node 0. ``key[v]`` is the cheapest known link from the tree to node v and
``parent[v]`` the tree node at its other end. Each step adds the outside node with
the smallest key and relaxes the keys of the others through it.

Deterministic tie-breaking, identical in the kernel and in the reference:
- among outside nodes with equal keys, the lowest index joins first;
- a key is replaced only by a strictly smaller weight, so among equally cheap links
  into v the one from the earliest-added tree node is kept.

Zero weights are real links (never "no edge", unlike
``scipy.sparse.csgraph.minimum_spanning_tree``). Weights must be finite and the
matrix symmetric; for directed weights pass `companion.comms.radio.undirected_weights`.

The numba kernel `prim_into` works on one graph with caller-owned buffers, so that
fused kernels (`companion.comms.metrics`) reuse it without allocating;
`reference_minimum_spanning_tree` is the plain-Python version the tests compare
it against.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from numba import njit

__all__ = [
    "SpanningTrees",
    "minimum_spanning_trees",
    "reference_minimum_spanning_tree",
    "prim_into",
    "check_weights",
    "edges_from_parent",
]

log = logging.getLogger(__name__)


@njit(cache=True, nogil=True)
def prim_into(w, parent, order, key, in_tree):
    """Dense Prim on the (n, n) matrix ``w`` into caller-owned buffers.

    On return ``order[t]`` is the t-th node added (``order[0] = 0``) and
    ``parent[v]`` its tree neighbour towards node 0 (``parent[0] = -1``). ``key`` and
    ``in_tree`` are scratch of length n.
    """
    n = w.shape[0]
    if n == 0:
        return
    for v in range(n):
        key[v] = w[0, v]
        parent[v] = 0
        in_tree[v] = False
    in_tree[0] = True
    parent[0] = -1
    order[0] = 0
    for t in range(1, n):
        best = -1
        best_key = np.inf
        for v in range(n):
            # Strict "<" with v ascending: the lowest index wins a tie.
            if not in_tree[v] and (best < 0 or key[v] < best_key):
                best = v
                best_key = key[v]
        in_tree[best] = True
        order[t] = best
        row = w[best]
        for v in range(n):
            if not in_tree[v] and row[v] < key[v]:
                key[v] = row[v]
                parent[v] = best


@njit(cache=True, nogil=True)
def _prim_batch(w, parent, order, edge_w):
    k_graphs, n = w.shape[0], w.shape[1]
    key = np.empty(n, dtype=np.float64)
    in_tree = np.empty(n, dtype=np.bool_)
    for k in range(k_graphs):
        prim_into(w[k], parent[k], order[k], key, in_tree)
        for t in range(1, n):
            v = order[k, t]
            edge_w[k, t - 1] = w[k, parent[k, v], v]


_OK, _NOT_FINITE, _ASYMMETRIC, _NEGATIVE = 0, 1, 2, 3


@njit(cache=True, nogil=True)
def _all_valid(w, allow_negative):
    """True when every entry is finite (and >= 0 unless allowed) and each matrix symmetric."""
    k_graphs, n = w.shape[0], w.shape[1]
    lo = -np.inf if allow_negative else 0.0
    flat = w.reshape(-1)
    ok = True
    # Branch-free accumulation: this pass runs before every batch.
    for t in range(flat.size):
        x = flat[t]
        ok &= (x >= lo) & (abs(x) < np.inf)
    for k in range(k_graphs):
        for i in range(n):
            for j in range(i + 1, n):
                ok &= w[k, i, j] == w[k, j, i]
    return ok


@njit(cache=True, nogil=True)
def _scan(w, allow_negative):
    """First bad entry of a (K, n, n) batch: (status, k, i, j); status 0 if none."""
    k_graphs, n = w.shape[0], w.shape[1]
    for k in range(k_graphs):
        for i in range(n):
            for j in range(n):
                x = w[k, i, j]
                if not np.isfinite(x):
                    return _NOT_FINITE, k, i, j
                if x < 0 and not allow_negative:
                    return _NEGATIVE, k, i, j
                if j > i and x != w[k, j, i]:
                    return _ASYMMETRIC, k, i, j
    return _OK, 0, 0, 0


def check_weights(
    weights: object, name: str = "weights", *, allow_negative: bool = True
) -> np.ndarray:
    """(K, n, n) float64 C-contiguous view of ``weights`` ((n, n) becomes K = 1).

    Raises ValueError, naming the first bad entry, unless every matrix is square,
    finite, exactly symmetric and (unless ``allow_negative``) non-negative.
    """
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim == 2:
        w = w[None]
    if w.ndim != 3 or w.shape[1] != w.shape[2]:
        raise ValueError(f"{name}: expected shape (n, n) or (K, n, n), got {w.shape}")
    w = np.ascontiguousarray(w)
    if w.size == 0 or _all_valid(w, allow_negative):
        return w
    status, k, i, j = _scan(w, allow_negative)
    where = f"{name}[{k}, {i}, {j}] = {w[k, i, j]!r}" if status else ""
    if status == _NOT_FINITE:
        raise ValueError(f"{where}: every weight must be finite")
    if status == _NEGATIVE:
        raise ValueError(f"{where}: link weights must be >= 0 (every term of Eq. 8 is)")
    if status == _ASYMMETRIC:
        raise ValueError(f"{where} differs from [{k}, {j}, {i}] = {w[k, j, i]!r}: weights "
                         "must be symmetric; for directed weights use "
                         "companion.comms.radio.undirected_weights (max(W_ij, W_ji))")
    return w


def edges_from_parent(parent: np.ndarray, order: np.ndarray) -> np.ndarray:
    """(K, n-1, 2) tree edges with i < j, in the order the nodes joined the tree."""
    v = order[:, 1:]
    p = np.take_along_axis(parent, v, axis=1)
    return np.stack([np.minimum(p, v), np.maximum(p, v)], axis=-1)


@dataclass(frozen=True, eq=False)
class SpanningTrees:
    """K minimum spanning trees of n nodes each.

    ``edges[k, t]`` is the t-th edge added to tree k as (i, j) with i < j and
    ``weights[k, t]`` its weight; ``parent[k, v]`` is v's neighbour towards node 0.
    """

    parent: np.ndarray  # (K, n) int64, parent[:, 0] = -1
    order: np.ndarray  # (K, n) int64, the order the nodes joined
    weights: np.ndarray  # (K, n-1) float64

    @property
    def edges(self) -> np.ndarray:
        return edges_from_parent(self.parent, self.order)

    @property
    def total_weight(self) -> np.ndarray:
        return self.weights.sum(axis=1)

    def adjacency(self) -> np.ndarray:
        """A' of Sec. 3.1.3: (K, n, n) bool, symmetric."""
        k_graphs, n = self.parent.shape
        a = np.zeros((k_graphs, n, n), dtype=np.bool_)
        e = self.edges
        kk = np.repeat(np.arange(k_graphs), max(n - 1, 0))
        a[kk, e[..., 0].ravel(), e[..., 1].ravel()] = True
        a[kk, e[..., 1].ravel(), e[..., 0].ravel()] = True
        return a


def minimum_spanning_trees(weights: np.ndarray) -> SpanningTrees:
    """Minimum spanning trees of a batch (K, n, n) (or one (n, n)) of symmetric weights."""
    w = check_weights(weights)
    k_graphs, n = w.shape[0], w.shape[1]
    parent = np.full((k_graphs, n), -1, dtype=np.int64)
    order = np.zeros((k_graphs, n), dtype=np.int64)
    edge_w = np.zeros((k_graphs, max(n - 1, 0)), dtype=np.float64)
    _prim_batch(w, parent, order, edge_w)
    return SpanningTrees(parent, order, edge_w)


def reference_minimum_spanning_tree(weights: np.ndarray) -> SpanningTrees:
    """Plain-Python dense Prim of one (n, n) matrix, same tie rules as the kernel."""
    w = np.asarray(weights, dtype=np.float64)
    n = w.shape[0]
    parent = [-1] * n
    order: list[int] = []
    key = [float(w[0, v]) for v in range(n)] if n else []
    par = [0] * n
    inside = [False] * n
    edge_w: list[float] = []
    if n:
        inside[0] = True
        order.append(0)
    while len(order) < n:
        outside = [v for v in range(n) if not inside[v]]
        best = min(outside, key=lambda v: (key[v], v))
        inside[best] = True
        order.append(best)
        parent[best] = par[best]
        edge_w.append(float(w[par[best], best]))
        for v in outside:
            if not inside[v] and w[best, v] < key[v]:
                key[v] = float(w[best, v])
                par[v] = best
    return SpanningTrees(
        np.array([parent], dtype=np.int64).reshape(1, n),
        np.array([order], dtype=np.int64).reshape(1, n),
        np.array([edge_w], dtype=np.float64).reshape(1, max(n - 1, 0)),
    )
