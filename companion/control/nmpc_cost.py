"""One UAV's NMPC cost J_d over the candidate tree of its command grid, Eqs. 26-31 and 35.

Theory of operation. At each control step one UAV plans its own command sequence
U = (u_0, ..., u_{N-1}) over the horizon points t_0 = 0 < t_1 < ... < t_N, holding
the other nodes fixed (end of Sec. 4.2.4): ground vehicles at the tracker's
predictions, other UAVs on their shared predicted trajectories. Its cost is (Eq. 26)

    J_d = Phi + sum_{k=0}^{N-1} L_k,
    Phi = p_c * J_z(x_N)                                                   (Eq. 30)
    L_k = 0.5 * (q_c * J_mGMC(x_k) + r_w * u_k / omega_max)^2              (Eq. 31)

with J_z the metric in use (GMC, WCC or mGMC; PlannerParams.metric) and the square
of the sum as printed (PAPER-NOTES). beta of J_mGMC is computed once, from the
current network (this UAV at x_0, everyone else at t_0), and held fixed across the
horizon (PAPER-NOTES, "When beta is computed"), unless the caller passes one; it is
never below PlannerParams.min_beta (0 by default, as in the paper).

Candidate tree. x_k depends only on u_0..u_{k-1}, and each command holds or moves by
one grid step (Eq. 29), so the UAV's reachable positions form a tree: depth k holds
one node per feasible prefix of length k (at most 3^k; fewer where the grid limits
clip the moves), 1 + 3 + 9 + 27 + 81 + 243 nodes at most for N = 5. `PlanningProblem`
evaluates every node once, when it is built:

1. the aircraft model (Eq. 18, `companion.control.fixed_wing`) is advanced level by level;
2. every link that involves a tree node, and every link among the fixed nodes at
   every t_k, goes into ONE batched obstruction call (l_b of Eq. 6);
3. W_t (Eq. 8) of every node's network is the fixed block of its depth plus the
   node's own row and column, and ONE batched tree + metrics call scores them all
   (Eqs. 9-16): `companion.comms.star_metrics`, which grows each node's tree from its
   depth's fixed tree and gives the trees `companion.comms.metrics.tree_metrics` would
   give for the assembled matrices, to the bit;
4. a pass down the tree sums Eq. 31 along every path and adds Eq. 30 at the leaves
   (`companion.control.cost_tables`, the base class that also answers every query).

With many fixed nodes (a city: 109 fixed nodes, 5,886 pairs per t_k) most fixed-fixed
links can never be in a tree. Their l_b is not needed: step 2 asks only for each fixed
node's links to its nearest neighbours, and one more call, for fixed-fixed links only,
settles those that the cycle property cannot rule out (`PlanningProblem._prune_fixed`).
The trees, hence the metrics and J_d, are exactly those of the full computation.

Nodes are ordered [this UAV, fixed nodes...] and every segment runs from the lower node
index to the higher, as in `companion.comms.network`, so a node's W_t is bit-identical
to `network.link_weights` of the same configuration. Any command sequence's J_d is then
a table lookup; infeasible and unsafe sequences (Eqs. 28-29 broken, or the airspace's
constraints with ``constraints``) score the penalised cost of Eq. 35
(`companion.control.cost_tables`).
"""

from __future__ import annotations

import logging
import math

import numpy as np
from numba import njit

from companion.comms.metrics import mgmc, tree_metrics
from companion.comms.network import Obstructing
from companion.comms.radio import (
    NodeRadios,
    fan_weights,
    pair_weights,
    undirected_weights,
    weight_matrix,
)
from companion.comms.star_metrics import star_tree_metrics
from companion.control.candidate_tree import build_tree, tree_bound
from companion.control.command_grid import CommandGrid
from companion.control.cost_tables import CostTables
from companion.control.safety import Constraints
from protocol.params import FleetParams, PlannerParams, RadioParams

__all__ = ["MAX_TREE_NODES", "PlanningProblem", "horizon_offsets_s"]

log = logging.getLogger(__name__)

# The candidate tree grows as 3^N; beyond this many nodes the horizon is too long
# for exhaustive tree evaluation (N = 11 has 265,720 nodes at most).
MAX_TREE_NODES = 300_000
# Fixed-fixed link pruning (`PlanningProblem._prune_fixed`) first measures each node's
# links to _PRUNE_NEIGHBOURS nearest neighbours. It costs a tree and a bottleneck matrix
# per horizon point and saves obstruction queries, so it pays only when queries are
# dear: by default it runs when n_fixed * sqrt(buildings) >= _PRUNE_MIN_WORK (never
# without buildings; from 22 fixed nodes with 3,000 buildings, 70 with 300, 220 with
# 30), a fit to where the measured times with and without it cross: the table over
# 5-200 vehicles and 0-3,000 buildings is in sitl_sim/harness/bench/pruning.py.
_PRUNE_MIN_WORK = 1200.0
_PRUNE_NEIGHBOURS = 8


def _tree_bottlenecks(order: np.ndarray, parent: np.ndarray, edge_w: np.ndarray) -> np.ndarray:
    """B[i, j]: the largest edge on the tree path from i to j, (n, n).

    Nodes are taken in the order they joined the tree; node v (parent p, edge w)
    sees every earlier node u through p: B[v, u] = max(B[p, u], w).
    """
    n = len(order)
    b = np.zeros((n, n))
    for t in range(1, n):
        v, earlier = order[t], order[:t]
        row = np.maximum(b[parent[v], earlier], edge_w[t - 1])
        b[v, earlier] = row
        b[earlier, v] = row
    return b


def horizon_offsets_s(planner: PlannerParams) -> np.ndarray:
    """t_k - t_0 of the N + 1 horizon points: 0 and the running sums of the steps."""
    return np.concatenate([[0.0], np.cumsum(np.asarray(planner.horizon_steps_s, float))])


def _finite_array(value: object, name: str, shape: tuple[int | None, ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    want = "(" + ", ".join("?" if s is None else str(s) for s in shape) + ")"
    if arr.ndim != len(shape) or any(s is not None and s != a
                                     for s, a in zip(shape, arr.shape, strict=True)):
        raise ValueError(f"{name}: expected shape {want}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name}: every value must be finite (no NaN or inf)")
    return arr


@njit(cache=True, nogil=True)
def _own_segments(own_m, fixed, depth, seg_a, seg_b):
    """Rows k n_f + j of ``seg_a`` / ``seg_b``: tree node k's position (``own_m[k]``) and
    fixed node j at that node's horizon time (``fixed[depth[k], j]``), copied as they are."""
    n_f = fixed.shape[1]
    for k in range(own_m.shape[0]):
        d = depth[k]
        for j in range(n_f):
            r = k * n_f + j
            for c in range(3):
                seg_a[r, c] = own_m[k, c]
                seg_b[r, c] = fixed[d, j, c]


class PlanningProblem(CostTables):
    """The candidate tree of one UAV at one control step, with every node scored.

    ``own_state`` (4,) is (x_m, y_m, heading_rad, turn_rate_rad_s) now, at altitude
    ``altitude_m``; ``previous_command_rad_s`` the command executed in the previous
    control step (u_{-1}, on the grid). ``fixed_pos_m`` (N + 1, n_f, 3) holds the
    other nodes (other UAVs and ground vehicles) at the horizon points t_0..t_N and
    ``fixed_is_uav`` (n_f,) marks which are UAVs (Eq. 7). ``obstruction`` None means
    open space. ``radios`` (optional) lists the n_f + 1 radios in node order
    [this UAV, fixed...]. ``beta`` None takes it from the current network.
    ``prune_fixed_links`` None prunes fixed-fixed obstruction queries where that pays,
    n_fixed * sqrt(obstruction.n_buildings) >= _PRUNE_MIN_WORK (an obstruction model
    without ``n_buildings`` counts as none); True or False forces it. The costs are the
    same either way. ``constraints`` (optional) are the airspace's hard constraints, and
    ``wind_enu_m_s`` the steady wind whose drift the own tree is propagated with.
    """

    def __init__(
        self,
        own_state: np.ndarray,
        previous_command_rad_s: float,
        fixed_pos_m: np.ndarray,
        fixed_is_uav: np.ndarray,
        desired_weight: float,
        *,
        altitude_m: float,
        radio: RadioParams,
        fleet: FleetParams,
        planner: PlannerParams,
        obstruction: Obstructing | None = None,
        radios: NodeRadios | None = None,
        beta: int | None = None,
        now_s: float = 0.0,
        prune_fixed_links: bool | None = None,
        constraints: Constraints | None = None,
        wind_enu_m_s: tuple[float, float] = (0.0, 0.0),
    ) -> None:
        self.radio, self.fleet, self.planner = radio, fleet, planner
        self.constraints = constraints
        self.wind_enu_m_s = (float(wind_enu_m_s[0]), float(wind_enu_m_s[1]))
        if not all(math.isfinite(w) for w in self.wind_enu_m_s):
            raise ValueError(f"wind_enu_m_s: expected a finite (east, north) pair, got "
                             f"{list(self.wind_enu_m_s)}")
        if prune_fixed_links is not None and not isinstance(prune_fixed_links, bool):
            raise ValueError(f"prune_fixed_links: expected None or a bool, got "
                             f"{prune_fixed_links!r}")
        self.prune_fixed_links = prune_fixed_links
        self.fixed_links_measured = -1  # set when pruning runs
        self.grid = CommandGrid.from_fleet(fleet)
        self.n_steps = planner.horizon_len
        self.steps_s = np.asarray(planner.horizon_steps_s, dtype=np.float64)
        if not math.isfinite(now_s):
            raise ValueError(f"now_s: must be finite, got {now_s!r}")
        self.times_s = float(now_s) + horizon_offsets_s(planner)
        self.own_state = _finite_array(own_state, "own_state", (4,))
        if not math.isfinite(altitude_m):
            raise ValueError(f"altitude_m: must be finite, got {altitude_m!r}")
        self.altitude_m = float(altitude_m)
        self.previous_level = self.grid.level_of(previous_command_rad_s,
                                                 "previous_command_rad_s")
        self.fixed_pos_m = _finite_array(fixed_pos_m, "fixed_pos_m",
                                         (self.n_steps + 1, None, 3))
        n_f = self.fixed_pos_m.shape[1]
        flags = np.asarray(fixed_is_uav)
        if flags.shape != (n_f,) or flags.dtype != np.bool_:
            raise ValueError(f"fixed_is_uav: expected a bool array of shape ({n_f},), got "
                             f"{flags.dtype} {flags.shape}")
        self.is_uav = np.concatenate([[True], flags])
        if not (math.isfinite(desired_weight) and desired_weight >= 0):
            raise ValueError(f"desired_weight: W_d must be finite and >= 0, got "
                             f"{desired_weight!r}")
        self.desired_weight = float(desired_weight)
        if beta is not None and (isinstance(beta, bool) or not isinstance(beta, int | np.integer)
                                 or beta < 0):
            raise ValueError(f"beta: expected None or an integer >= 0, got {beta!r}")
        if radios is not None and len(radios) != n_f + 1:
            raise ValueError(f"radios: expected {n_f + 1} radios (this UAV first), got "
                             f"{len(radios)}")
        self.radios = radios
        self._build_tree()
        self._score(obstruction, beta)
        self._sum_costs()
        self._classify_safety()
        log.debug("planning problem: %d tree nodes, %d sequences, beta=%d, best=%.6g",
                  self.n_tree_nodes, len(self.sequences), self.beta, self.leaf_costs.min())

    # -- construction -------------------------------------------------------------
    def _build_tree(self) -> None:
        g, n = self.grid, self.n_steps
        bound = tree_bound(g.max_level, n)
        if bound > MAX_TREE_NODES:
            raise ValueError(f"horizon_steps_s: N = {n} steps give up to {bound} tree nodes, "
                             f"more than {MAX_TREE_NODES}; shorten the horizon")
        # Depth d: level[d] (n_d,) the command that led to each node (the root holds
        # u_{-1}), parent[d] its parent at depth d-1, state[d] (n_d, 4); with constraints,
        # the safety along the path from the root (companion.control.safety): smallest area
        # margin, integrated area violation, smallest separation slack.
        tree = build_tree(self.own_state, self.previous_level, max_level=g.max_level,
                          step_rad_s=g.step_rad_s, steps_s=self.steps_s, times_s=self.times_s,
                          fleet=self.fleet, wind_enu_m_s=self.wind_enu_m_s,
                          constraints=self.constraints)
        self.node_level, self.node_parent, self.node_state = tree.level, tree.parent, tree.state
        self.node_area_m, self.node_violation_m_s = tree.area_m, tree.violation_m_s
        self.node_slack_m = tree.slack_m
        self.depth_sizes = np.array([len(lv) for lv in self.node_level])
        self.n_tree_nodes = int(self.depth_sizes.sum())
        # Every leaf's full sequence, lexicographic (parents first, moves ascending).
        seq = np.zeros((1, 0), dtype=np.int64)
        for d in range(1, n + 1):
            seq = np.concatenate([seq[self.node_parent[d]], self.node_level[d][:, None]],
                                 axis=1)
        self.sequences = seq
        # Lookup table from the base-3 code of a sequence's moves to its leaf (-1: none).
        self._move_weights = 3 ** np.arange(n - 1, -1, -1, dtype=np.int64)
        moves = np.diff(np.concatenate([np.full((len(seq), 1), self.previous_level), seq],
                                       axis=1), axis=1)
        self._leaf_of_code = np.full(3**n, -1, dtype=np.int64)
        self._leaf_of_code[(moves + 1) @ self._move_weights] = np.arange(len(seq))

    def _score(self, obstruction: Obstructing | None, beta: int | None) -> None:
        n_steps, fixed = self.n_steps, self.fixed_pos_m
        n_f = fixed.shape[1]
        n = n_f + 1
        depth = np.repeat(np.arange(n_steps + 1), self.depth_sizes)  # depth of each node
        own = np.concatenate(self.node_state)[:, :2]
        own_m = np.column_stack([own, np.full(len(own), self.altitude_m)])
        k_nodes = len(own_m)

        # Step 2: one obstruction call for every link of every tree node: this UAV
        # (node 0, the lower index) to each fixed node at its node's t_k. The fixed-fixed
        # segments (i < j) at every t_k join it: all of them, or, when pruning, those to
        # each node's nearest neighbours, the rest being settled in `_prune_fixed`.
        sub = None if self.radios is None else self.radios.subset(np.arange(1, n))
        iu, ju = np.triu_indices(n_f, 1)
        prune = obstruction is not None and n_f >= 3 and (
            self.prune_fixed_links if self.prune_fixed_links is not None
            else n_f * math.sqrt(getattr(obstruction, "n_buildings", 0)) >= _PRUNE_MIN_WORK)
        w_free = None
        if prune:
            w_free = self._fixed_weights(np.zeros((n_steps + 1, n_f, n_f)), sub)
            ask = self._nearest_pairs(w_free)
        else:
            ask = np.ones((n_steps + 1, len(iu)), dtype=np.bool_)
        dd, pp = np.nonzero(ask)
        # The segments' ends, filled in place: every node to each fixed node (node k's
        # rows k n_f .. k n_f + n_f - 1), then the fixed-fixed pairs.
        n_own = k_nodes * n_f
        seg_a = np.empty((n_own + len(dd), 3))
        seg_b = np.empty((n_own + len(dd), 3))
        _own_segments(own_m, fixed, depth, seg_a, seg_b)
        fixed_at = seg_b[:n_own].reshape(k_nodes, n_f, 3)  # the fixed nodes at each t_k
        seg_a[n_own:] = fixed[dd, iu[pp]]
        seg_b[n_own:] = fixed[dd, ju[pp]]
        lb = self._lengths(obstruction, seg_a, seg_b)
        lb_own = lb[:n_own].reshape(k_nodes, n_f)
        lb_ff = np.zeros((n_steps + 1, n_f, n_f))
        lb_ff[dd, iu[pp], ju[pp]] = lb[n_own:]
        if prune:
            self._prune_fixed(obstruction, w_free, ask, lb_ff, sub)
        lb_ff[:, ju, iu] = lb_ff[:, iu, ju]

        # Step 3: W_t (Eq. 8) per node = fixed block of its depth + its own links.
        w_ff = self._fixed_weights(lb_ff, sub)
        if self.radios is None:  # one radio: W_t is symmetric
            w_own = fan_weights(own_m, True, fixed_at, self.is_uav[1:], lb_own, self.radio)
        else:
            config = np.empty((k_nodes, n, 3))
            config[:, 0] = own_m
            config[:, 1:] = fixed_at
            ii = np.zeros(n_f, dtype=np.intp)
            jj = np.arange(1, n, dtype=np.intp)
            w_out = pair_weights(config, ii, jj, lb_own, self.is_uav, self.radio, self.radios)
            w_in = pair_weights(config, jj, ii, lb_own, self.is_uav, self.radio, self.radios)
            w_own = np.maximum(w_out, w_in)  # undirected, as undirected_weights

        # The K node graphs share their depth's fixed block, so their trees come from
        # that block's tree plus the node's own links (companion.comms.star_metrics), the
        # same trees and metrics as the assembled (K, n, n) batch would give. J_mGMC is
        # scored below, at the beta of the current network, so the batch scores it at
        # beta 0, which costs nothing.
        tm = star_tree_metrics(w_ff, depth, w_own, self.desired_weight, beta=0)
        gmc, wcc, tree_w = tm.gmc, tm.wcc, tm.tree_weights
        own_beta = int(tm.beta[0])  # the root: the current network
        self.current_beta = own_beta
        # PlannerParams.min_beta (ours; 0 = the paper) keeps the worst links in J_mGMC
        # when the current network has none above W_d: with beta = 0 the cost is flat
        # in position and the aircraft would fly straight out of the area.
        self.beta = max(own_beta, self.planner.min_beta) if beta is None else int(beta)
        j_mgmc = np.asarray(mgmc(tree_w, self.beta), dtype=np.float64)  # Eq. 16
        j_z = {"gmc": gmc, "wcc": wcc, "mgmc": j_mgmc}[self.planner.metric]
        bounds = np.cumsum(self.depth_sizes)[:-1]
        self.node_mgmc = np.split(j_mgmc, bounds)
        self.leaf_metric = np.split(j_z, bounds)[-1]

    def _fixed_weights(self, lb_ff: np.ndarray, sub: NodeRadios | None) -> np.ndarray:
        """Undirected W_t (Eq. 8) among the fixed nodes at every t_k, (N + 1, n_f, n_f)."""
        w = weight_matrix(self.fixed_pos_m, self.is_uav[1:], lb_ff, self.radio, sub)
        return w if sub is None else undirected_weights(w)

    @staticmethod
    def _nearest_pairs(w_free: np.ndarray) -> np.ndarray:
        """(N + 1, P) upper-triangle pairs to ask first: each node's cheapest open-space links."""
        n_f = w_free.shape[1]
        k = min(_PRUNE_NEIGHBOURS, n_f - 1)
        w = w_free + np.diag(np.full(n_f, np.inf))
        near = np.argpartition(w, k - 1, axis=2)[:, :, :k]
        mask = np.zeros(w.shape, dtype=np.bool_)
        np.put_along_axis(mask, near, True, axis=2)
        mask |= np.swapaxes(mask, 1, 2)
        iu, ju = np.triu_indices(n_f, 1)
        return mask[:, iu, ju]

    def _prune_fixed(self, obstruction: Obstructing, w_free: np.ndarray, asked: np.ndarray,
                     lb_ff: np.ndarray, sub: NodeRadios | None) -> None:
        """Fill ``lb_ff`` (upper triangle) wherever a fixed-fixed link may be in a tree.

        Cycle property: a link that is the strict maximum of some cycle is in no
        minimum spanning tree. With l_b >= 0, the open-space weight W_free (Eq. 8 with
        l_b = 0) is a lower bound of W_t. Let T be the minimum spanning tree of the
        links already measured (unmeasured ones count as heavier than all) and B(i, j)
        the largest edge on its path from i to j. A link with W_free(i, j) > B(i, j)
        closes a cycle of measured links all lighter than it, so it is in no tree of
        the fixed nodes, nor of the fixed nodes plus this UAV: its l_b is never
        needed, and it keeps l_b = 0 (weight W_free, still heavier than that cycle).
        Every other unmeasured link is measured, in one more obstruction call.
        """
        n_f = w_free.shape[1]
        iu, ju = np.triu_indices(n_f, 1)
        known = np.zeros(w_free.shape, dtype=np.bool_)
        known[:, iu, ju] = asked
        known |= np.swapaxes(known, 1, 2)
        lb_sym = lb_ff + np.swapaxes(lb_ff, 1, 2)
        w = self._fixed_weights(lb_sym, sub)
        heavy = 2.0 * float(w[known].max(initial=0.0)) + 1.0
        w = np.where(known, w, heavy)
        w[:, np.arange(n_f), np.arange(n_f)] = 0.0
        tm = tree_metrics(w, self.desired_weight)
        need = np.zeros_like(asked)
        for d in range(len(w)):
            b = _tree_bottlenecks(tm.order[d], tm.parent[d], tm.tree_weights[d])
            need[d] = ~asked[d] & (w_free[d, iu, ju] <= b[iu, ju])
        dd, pp = np.nonzero(need)
        if len(dd):
            fixed = self.fixed_pos_m
            lb_ff[dd, iu[pp], ju[pp]] = self._lengths(obstruction, fixed[dd, iu[pp]],
                                                      fixed[dd, ju[pp]])
        self.fixed_links_measured = int(asked.sum() + need.sum())
        log.debug("fixed links: %d of %d measured (%d nearest, %d more)",
                  self.fixed_links_measured, asked.size, int(asked.sum()), int(need.sum()))

    @staticmethod
    def _lengths(obstruction: Obstructing | None, a_m: np.ndarray, b_m: np.ndarray
                 ) -> np.ndarray:
        if obstruction is None or len(a_m) == 0:
            return np.zeros(len(a_m))
        lb = np.asarray(obstruction.lengths_m(np.ascontiguousarray(a_m),
                                              np.ascontiguousarray(b_m)), dtype=np.float64)
        if lb.shape != (len(a_m),) or not (np.isfinite(lb) & (lb >= 0)).all():
            raise ValueError(f"obstruction: lengths_m must return {len(a_m)} finite lengths "
                             f">= 0, got shape {lb.shape}")
        return lb
