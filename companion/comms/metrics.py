"""Communication performance metrics of a spanning tree, Eqs. 9-16.

Theory of operation. A' is the adjacency matrix of the minimum spanning tree. It
is symmetric, so every tree edge of weight w appears twice in W_t A' (PAPER-NOTES):

- J_GMC = sum_ij A'_ij W_ij (Eq. 9) = 2 * (sum of the tree's edge weights);
- J_WCC = max_ij W_ij A'_ij (Eq. 11) = the largest tree edge;
- beta = sum_ij [W_ij A'_ij > W_d] (Eqs. 13-14) counts directed entries, so it is
  always even: twice the number of tree edges heavier than W_d;
- J_mGMC = sum of the beta largest entries of vec(W_t A') (Eqs. 15-16). Those entries
  are each tree edge twice followed by zeros, so an odd beta takes one copy of its
  last edge, and a beta beyond 2 (n - 1) adds only zeros: J_mGMC saturates at J_GMC.
  beta = 0 gives J_mGMC = 0.

beta is an argument of J_mGMC because it is held fixed while other configurations
are scored: in static scenarios it comes from the initial tree, in dynamic ones from
the current network at every step (PAPER-NOTES). `weak_link_count` computes it.

Weights are non-negative (every term of Eq. 8 is), which is what makes the tree
entries the largest of vec(W_t A'). An empty or one-node network has every metric 0.

`tree_metrics` is the fast path: one fused numba kernel that takes K weight
matrices to their trees and all four metrics in one pass. The plain functions
(`gmc`, `wcc`, `weak_link_count`, `mgmc`) work on tree edge weights, and
`matrix_metrics` evaluates Eqs. 9-16 literally on the n x n matrices; the tests
compare the kernel against both.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from companion.comms.spanning_tree import check_weights, edges_from_parent, prim_into

__all__ = [
    "MetricValues",
    "TreeMetrics",
    "gmc",
    "wcc",
    "weak_link_count",
    "mgmc",
    "matrix_metrics",
    "tree_metrics",
]

log = logging.getLogger(__name__)


def _check_desired_weight(desired_weight: float) -> float:
    w_d = float(desired_weight)
    if not (math.isfinite(w_d) and w_d >= 0):
        raise ValueError(f"desired_weight: W_d = -ln(P_d) must be finite and >= 0, "
                         f"got {desired_weight!r}")
    return w_d


def _check_beta(beta: object, k_graphs: int) -> np.ndarray:
    arr = np.asarray(beta)
    if arr.dtype == np.bool_ or not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"beta: expected a non-negative integer (or one per graph), "
                         f"got {beta!r}")
    if (arr < 0).any():
        raise ValueError(f"beta: must be >= 0, got {beta!r}")
    try:
        return np.ascontiguousarray(np.broadcast_to(arr, (k_graphs,)), dtype=np.int64)
    except ValueError:
        raise ValueError(f"beta: expected a scalar or {k_graphs} values, got shape "
                         f"{arr.shape}") from None


def _tree_weights(tree_weights: object) -> np.ndarray:
    t = np.asarray(tree_weights, dtype=np.float64)
    if not (np.isfinite(t) & (t >= 0)).all():
        raise ValueError("tree_weights: every edge weight must be finite and >= 0")
    return t


def gmc(tree_weights: np.ndarray) -> np.ndarray | float:
    """J_GMC (Eq. 9): twice the sum of the tree edges (A' is symmetric). Last axis = edges."""
    return 2.0 * _tree_weights(tree_weights).sum(axis=-1)


def wcc(tree_weights: np.ndarray) -> np.ndarray | float:
    """J_WCC (Eq. 11): the largest tree edge; 0 for a tree without edges."""
    return _tree_weights(tree_weights).max(axis=-1, initial=0.0)


def weak_link_count(tree_weights: np.ndarray, desired_weight: float) -> np.ndarray | int:
    """beta (Eqs. 13-14): directed tree entries with W_ij A'_ij > W_d; always even."""
    w_d = _check_desired_weight(desired_weight)
    return 2 * np.count_nonzero(_tree_weights(tree_weights) > w_d, axis=-1)


def mgmc(tree_weights: np.ndarray, beta: int | np.ndarray) -> np.ndarray | float:
    """J_mGMC (Eq. 16): the sum of the beta largest entries of vec(W_t A').

    ``tree_weights`` is (..., n-1); ``beta`` a non-negative integer or an array
    broadcasting to the leading shape.
    """
    t = _tree_weights(tree_weights)
    b = np.asarray(beta)
    if b.dtype == np.bool_ or not np.issubdtype(b.dtype, np.integer) or (b < 0).any():
        raise ValueError(f"beta: expected non-negative integer(s), got {beta!r}")
    lead = t.shape[:-1]
    flat = np.ascontiguousarray(t.reshape(math.prod(lead), t.shape[-1]))
    counts = np.ascontiguousarray(np.broadcast_to(b, lead).reshape(-1), dtype=np.int64)
    out = np.empty(len(flat))
    _mgmc_kernel(flat, counts, out)
    return out.reshape(lead) if lead else out[0]


@njit(cache=True, nogil=True)
def _mgmc_kernel(tree_w, beta, out):
    """Eqs. 15-16 per row: the non-zero part of vec(W_t A') sorted descending (each edge
    twice), summed in that order over its first beta entries (all of them if fewer).

    Only the ceil(beta / 2) largest edges are needed, in descending order: a partial
    selection sort of a scratch copy puts the r-th largest value at position r, the
    value a full sort would put there, so the sum is the same float."""
    m = tree_w.shape[1]
    buf = np.empty(m)
    for k in range(tree_w.shape[0]):
        count = min(beta[k], 2 * m)
        top = (count + 1) // 2
        for i in range(m):
            buf[i] = tree_w[k, i]
        for r in range(top):
            best = r
            for i in range(r + 1, m):
                if buf[i] > buf[best]:
                    best = i
            buf[r], buf[best] = buf[best], buf[r]
        total = 0.0
        for i in range(count):
            total += buf[i // 2]
        out[k] = total


@dataclass(frozen=True)
class MetricValues:
    """The metrics of one tree."""

    gmc: float  # Eq. 9
    wcc: float  # Eq. 11
    beta: int  # Eq. 14, at the given W_d
    mgmc: float  # Eq. 16, at mgmc_beta
    mgmc_beta: int  # the beta that J_mGMC used


def matrix_metrics(
    weights: np.ndarray,
    adjacency: np.ndarray,
    desired_weight: float,
    beta: int | None = None,
) -> MetricValues:
    """Eqs. 9-16 evaluated literally on one (n, n) W_t and A'.

    ``beta`` None uses this tree's own beta (Eq. 14) for J_mGMC.
    """
    w = np.asarray(weights, dtype=np.float64)
    a = np.asarray(adjacency, dtype=np.float64)
    w_d = _check_desired_weight(desired_weight)
    # W_t A' is the element-wise product, as Eqs. 11 and 13 write it entry by entry
    # (W_ij A'_ij); Fig. 7's worked example confirms it for Eq. 15.
    wa = w * a
    j_gmc = float(np.sum(a * w))  # Eq. 9
    j_wcc = float(np.max(wa)) if wa.size else 0.0  # Eq. 11
    w_tc = wa > w_d  # Eq. 13
    own_beta = int(np.sum(w_tc))  # Eq. 14
    use_beta = own_beta if beta is None else int(_check_beta(beta, 1)[0])
    w_ts = np.sort(wa.ravel(order="F"))[::-1]  # Eq. 15, vec() stacks columns
    j_mgmc = float(np.sum(w_ts[:use_beta]))  # Eq. 16
    return MetricValues(j_gmc, j_wcc, own_beta, j_mgmc, use_beta)


@njit(cache=True, nogil=True)
def _top_entries_sum(edge_w, beta, buf):
    """Sum of the beta largest entries of the multiset {each edge twice} (Eq. 16)."""
    m = edge_w.shape[0]
    if beta <= 0 or m == 0:
        return 0.0
    if beta >= 2 * m:
        s = 0.0
        for t in range(m):
            s += edge_w[t]
        return 2.0 * s
    for t in range(m):
        buf[t] = edge_w[t]
    b = buf[:m]
    b.sort()
    total = 0.0
    idx = m - 1
    remaining = beta
    while remaining >= 2:
        total += 2.0 * b[idx]
        idx -= 1
        remaining -= 2
    if remaining == 1:
        total += b[idx]
    return total


@njit(cache=True, nogil=True)
def _tree_metrics_batch(w, w_d, beta_in, parent, order, edge_w, j_gmc, j_wcc, beta, j_mgmc):
    k_graphs, n = w.shape[0], w.shape[1]
    key = np.empty(n, dtype=np.float64)
    in_tree = np.empty(n, dtype=np.bool_)
    buf = np.empty(max(n - 1, 1), dtype=np.float64)
    for k in range(k_graphs):
        prim_into(w[k], parent[k], order[k], key, in_tree)
        total = 0.0
        largest = 0.0
        weak = 0
        for t in range(1, n):
            v = order[k, t]
            e = w[k, parent[k, v], v]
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


@dataclass(frozen=True, eq=False)
class TreeMetrics:
    """Trees and metrics of K graphs; ``beta`` is each tree's own count at W_d."""

    parent: np.ndarray  # (K, n) int64, parent[:, 0] = -1
    order: np.ndarray  # (K, n) int64, the order the nodes joined the tree
    tree_weights: np.ndarray  # (K, n-1) float64, in order of addition
    gmc: np.ndarray  # (K,) Eq. 9
    wcc: np.ndarray  # (K,) Eq. 11
    beta: np.ndarray  # (K,) int64, Eq. 14 at desired_weight
    mgmc: np.ndarray  # (K,) Eq. 16 at mgmc_beta
    mgmc_beta: np.ndarray  # (K,) int64, the beta J_mGMC used
    desired_weight: float

    @property
    def edges(self) -> np.ndarray:
        """(K, n-1, 2) tree edges (i, j), i < j, aligned with ``tree_weights``."""
        return edges_from_parent(self.parent, self.order)

    def values(self, k: int = 0) -> MetricValues:
        return MetricValues(float(self.gmc[k]), float(self.wcc[k]), int(self.beta[k]),
                            float(self.mgmc[k]), int(self.mgmc_beta[k]))


def tree_metrics(
    weights: np.ndarray,
    desired_weight: float,
    beta: int | np.ndarray | None = None,
) -> TreeMetrics:
    """Minimum spanning trees and J_GMC, J_WCC, beta, J_mGMC of K graphs at once.

    ``weights`` is (K, n, n) or (n, n), symmetric, finite, >= 0. ``beta`` None
    scores J_mGMC at each graph's own beta; an integer (or K integers) holds it fixed.
    """
    w = check_weights(weights, allow_negative=False)
    w_d = _check_desired_weight(desired_weight)
    k_graphs, n = w.shape[0], w.shape[1]
    beta_in = (np.full(k_graphs, -1, dtype=np.int64) if beta is None
               else _check_beta(beta, k_graphs))
    parent = np.full((k_graphs, n), -1, dtype=np.int64)
    order = np.zeros((k_graphs, n), dtype=np.int64)
    edge_w = np.zeros((k_graphs, max(n - 1, 0)), dtype=np.float64)
    j_gmc = np.empty(k_graphs)
    j_wcc = np.empty(k_graphs)
    own_beta = np.empty(k_graphs, dtype=np.int64)
    j_mgmc = np.empty(k_graphs)
    _tree_metrics_batch(w, w_d, beta_in, parent, order, edge_w, j_gmc, j_wcc, own_beta, j_mgmc)
    used = np.where(beta_in >= 0, beta_in, own_beta)
    return TreeMetrics(parent, order, edge_w, j_gmc, j_wcc, own_beta, j_mgmc, used, w_d)
