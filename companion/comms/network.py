"""From node positions to the relay network: W_t, its spanning tree and its metrics.

Theory of operation. For n nodes (UAVs and ground vehicles) the in-building length
l_b of every link (Eq. 6) comes from an obstruction model: only the n (n - 1) / 2
segments of the upper triangle are asked for, each from the lower-indexed node to
the higher one, since a segment's inside length does not depend on its direction.
`companion.comms.radio` turns distances and l_b into W_t (Eqs. 3-8); with different
radios the tree and the metrics use the weaker direction max(W_ij, W_ji)
(PAPER-NOTES); `companion.comms.metrics` builds the minimum spanning tree and evaluates
Eqs. 9-16.

The planner moves one UAV at a time against fixed other nodes (end of Sec. 4.2.4).
`candidate_weights` therefore takes K candidate positions of ONE node and computes
only its K (n - 1) links, copying the fixed block of the others. The segments keep
the same orientation as in `link_weights`, so a candidate's matrix is bit-identical
to the full matrix of that configuration.

The obstruction model is anything with ``lengths_m(a_m (K, 3), b_m (K, 3)) -> (K,)``
(`companion.comms.obstruction.Obstruction` over a city); None means open space.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from companion.comms.metrics import MetricValues, TreeMetrics, tree_metrics
from companion.comms.radio import NodeRadios, pair_weights, undirected_weights, weight_matrix
from protocol.params import RadioParams

__all__ = [
    "Obstructing",
    "NetworkEval",
    "inside_lengths_m",
    "link_weights",
    "evaluate_network",
    "candidate_weights",
    "evaluate_candidates",
]

log = logging.getLogger(__name__)


class Obstructing(Protocol):
    """Exact in-building lengths of K segments a -> b (Eq. 6's l_b)."""

    def lengths_m(self, a_m: np.ndarray, b_m: np.ndarray) -> np.ndarray: ...


def _segment_lengths(
    obstruction: Obstructing | None, a_m: np.ndarray, b_m: np.ndarray
) -> np.ndarray:
    if obstruction is None or len(a_m) == 0:
        return np.zeros(len(a_m))
    lb = np.asarray(
        obstruction.lengths_m(np.ascontiguousarray(a_m), np.ascontiguousarray(b_m)),
        dtype=np.float64,
    )
    if lb.shape != (len(a_m),) or not (np.isfinite(lb) & (lb >= 0)).all():
        raise ValueError(f"obstruction: lengths_m must return {len(a_m)} finite lengths "
                         f">= 0, got shape {lb.shape}")
    return lb


def _check_positions(pos_m: object) -> np.ndarray:
    pos = np.asarray(pos_m, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError(f"pos_m: expected shape (n, 3), got {pos.shape}")
    if not np.isfinite(pos).all():
        raise ValueError("pos_m: every coordinate must be finite")
    return pos


def inside_lengths_m(pos_m: np.ndarray, obstruction: Obstructing | None) -> np.ndarray:
    """l_b of every link, (n, n) symmetric with a zero diagonal."""
    pos = _check_positions(pos_m)
    n = len(pos)
    iu, ju = np.triu_indices(n, 1)
    lb = np.zeros((n, n))
    lb[iu, ju] = _segment_lengths(obstruction, pos[iu], pos[ju])
    lb[ju, iu] = lb[iu, ju]
    return lb


def link_weights(
    pos_m: np.ndarray,
    is_uav: np.ndarray,
    radio: RadioParams,
    obstruction: Obstructing | None,
    radios: NodeRadios | None = None,
) -> np.ndarray:
    """W_t (Eq. 8) of n nodes: (n, n), [i, j] for the link i -> j, zero diagonal."""
    pos = _check_positions(pos_m)
    return weight_matrix(pos, is_uav, inside_lengths_m(pos, obstruction), radio, radios)


@dataclass(frozen=True, eq=False)
class NetworkEval:
    """One network: its weights, its minimum spanning tree and its metrics."""

    weights: np.ndarray  # (n, n) W_t, directed (row transmits), zero diagonal
    inside_m: np.ndarray  # (n, n) l_b, symmetric
    tree_edges: np.ndarray  # (n-1, 2) int64, (i, j) with i < j, in order of addition
    tree_weights: np.ndarray  # (n-1,) max(W_ij, W_ji) of each tree edge
    gmc: float  # Eq. 9
    wcc: float  # Eq. 11
    mgmc: float  # Eq. 16 at mgmc_beta
    beta: int  # Eq. 14: this network's weak entries at desired_weight
    mgmc_beta: int  # the beta J_mGMC used (beta unless one was passed in)
    desired_weight: float  # W_d, Eq. 12

    @property
    def n(self) -> int:
        return len(self.weights)

    @property
    def link_weights(self) -> np.ndarray:
        """The undirected weights the tree was built on, max(W_ij, W_ji)."""
        return undirected_weights(self.weights)

    def adjacency(self) -> np.ndarray:
        """A' (n, n) bool, symmetric."""
        a = np.zeros((self.n, self.n), dtype=np.bool_)
        a[self.tree_edges[:, 0], self.tree_edges[:, 1]] = True
        a[self.tree_edges[:, 1], self.tree_edges[:, 0]] = True
        return a

    @property
    def metrics(self) -> MetricValues:
        return MetricValues(self.gmc, self.wcc, self.beta, self.mgmc, self.mgmc_beta)


def evaluate_network(
    pos_m: np.ndarray,
    is_uav: np.ndarray,
    radio: RadioParams,
    obstruction: Obstructing | None,
    desired_weight: float,
    *,
    beta: int | None = None,
    radios: NodeRadios | None = None,
    inside_m: np.ndarray | None = None,
) -> NetworkEval:
    """W_t, the minimum spanning tree and Eqs. 9-16 for one set of positions.

    ``beta`` None scores J_mGMC at this network's own beta; pass the beta of the
    current network to hold it fixed (PAPER-NOTES). ``inside_m`` (n, n): the l_b of
    these positions when already known (`inside_lengths_m`; a sub-block of a larger
    network's, whose segments have the same ends and orientation).
    """
    pos = _check_positions(pos_m)
    if inside_m is None:
        lb = inside_lengths_m(pos, obstruction)
    else:
        lb = np.asarray(inside_m, dtype=np.float64)
        if lb.shape != (len(pos), len(pos)):
            raise ValueError(f"inside_m: expected shape ({len(pos)}, {len(pos)}), got "
                             f"{lb.shape}")
    w = weight_matrix(pos, is_uav, lb, radio, radios)
    tm = tree_metrics(w if radios is None else undirected_weights(w), desired_weight, beta)
    log.debug("network of %s nodes: gmc=%s wcc=%s beta=%s", len(pos), tm.gmc[0], tm.wcc[0],
              tm.beta[0])
    return NetworkEval(
        weights=w,
        inside_m=lb,
        tree_edges=tm.edges[0],
        tree_weights=tm.tree_weights[0],
        gmc=float(tm.gmc[0]),
        wcc=float(tm.wcc[0]),
        mgmc=float(tm.mgmc[0]),
        beta=int(tm.beta[0]),
        mgmc_beta=int(tm.mgmc_beta[0]),
        desired_weight=tm.desired_weight,
    )


def candidate_weights(
    fixed_weights: np.ndarray,
    pos_m: np.ndarray,
    is_uav: np.ndarray,
    node: int,
    candidates_m: np.ndarray,
    radio: RadioParams,
    obstruction: Obstructing | None,
    radios: NodeRadios | None = None,
) -> np.ndarray:
    """W_t of K configurations that differ only in the position of ``node``.

    ``fixed_weights`` is W_t (n, n) of the other nodes at ``pos_m``; its row and
    column ``node`` are ignored (as is ``pos_m[node]``). ``candidates_m`` is (K, 3).
    Returns (K, n, n) directed weights with a zero diagonal; only the K (n - 1)
    links of the moving node are computed.
    """
    pos = _check_positions(pos_m)
    n = len(pos)
    fixed = np.asarray(fixed_weights, dtype=np.float64)
    if fixed.shape != (n, n):
        raise ValueError(f"fixed_weights: expected shape ({n}, {n}), got {fixed.shape}")
    if not 0 <= int(node) < n:
        raise ValueError(f"node: must be a node index in [0, {n}), got {node!r}")
    node = int(node)
    cand = np.asarray(candidates_m, dtype=np.float64)
    if cand.ndim != 2 or cand.shape[1] != 3:
        raise ValueError(f"candidates_m: expected shape (K, 3), got {cand.shape}")
    if not np.isfinite(cand).all():
        raise ValueError("candidates_m: every coordinate must be finite")
    k_cand = len(cand)
    others = np.array([j for j in range(n) if j != node], dtype=np.intp)
    # Segment (lower index -> higher index), as in inside_lengths_m.
    a = np.repeat(cand[:, None, :], len(others), axis=1)
    b = np.broadcast_to(pos[others][None], a.shape)
    low_side = others < node
    seg_a = np.where(low_side[None, :, None], b, a).reshape(-1, 3)
    seg_b = np.where(low_side[None, :, None], a, b).reshape(-1, 3)
    lb = _segment_lengths(obstruction, seg_a, seg_b).reshape(k_cand, len(others))

    config = np.broadcast_to(pos, (k_cand, n, 3)).copy()
    config[:, node] = cand
    ii = np.full(len(others), node, dtype=np.intp)
    w_out = pair_weights(config, ii, others, lb, is_uav, radio, radios)
    w_in = w_out if radios is None else pair_weights(config, others, ii, lb, is_uav, radio,
                                                     radios)
    out = np.broadcast_to(fixed, (k_cand, n, n)).copy()
    out[:, node, others] = w_out
    out[:, others, node] = w_in
    out[:, node, node] = 0.0
    return out


def evaluate_candidates(
    fixed_weights: np.ndarray,
    pos_m: np.ndarray,
    is_uav: np.ndarray,
    node: int,
    candidates_m: np.ndarray,
    radio: RadioParams,
    obstruction: Obstructing | None,
    desired_weight: float,
    beta: int | None = None,
    radios: NodeRadios | None = None,
) -> TreeMetrics:
    """Trees and metrics of the K configurations of `candidate_weights`, batched."""
    w = candidate_weights(fixed_weights, pos_m, is_uav, node, candidates_m, radio,
                          obstruction, radios)
    return tree_metrics(w if radios is None else undirected_weights(w), desired_weight, beta)
