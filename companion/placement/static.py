"""Static relay placement: the metric of the network over ground nodes and n UAVs (Sec. 4.1).

Theory of operation. The ground nodes are fixed; a placement is the 3-D position of
each of n UAVs, a point of R^(3n) laid out as (x_1, y_1, z_1, x_2, ...). Its cost is
one of the metrics of Eqs. 9-16 (J_GMC, J_WCC or J_mGMC, Eq. 10's minimisation) of
the minimum spanning tree over W_t (Eq. 8) of all n + m nodes, in the matrix order
of the harness: the UAVs first, then the ground nodes.

beta of J_mGMC (Eq. 14) is "the number of weak connections in the initial MST"
(Sec. 3.1.3): it comes from the initial network — the scenario's given UAV
positions, or the ground nodes alone when there are none — and is held fixed while
the placements are scored (PAPER-NOTES). `initial_beta` computes it.

`PlacementObjective` scores K placements in one batch. The ground-ground in-building
lengths l_b (Eq. 6) do not depend on the UAVs and are computed once; each batch makes
ONE obstruction call for the K (n (n - 1) / 2 + n m) segments with a UAV at their
lower-indexed end, oriented from the lower index to the higher one as in
`companion.comms.network`, so each placement's W_t is the one `evaluate_network` computes
for the same positions. W_t comes from `companion.comms.radio` for all K at once and the
trees and metrics from the fused kernel `companion.comms.metrics.tree_metrics`.

Eq. 7's height penalty applies to a UAV strictly below radio.min_uav_altitude_m;
`place_relays` searches a box whose floor is at least that altitude, so the penalty
only ever weighs the given (initial) placement.

The search (`METHODS`), chosen by the parameters passed:

- ``"multistart"`` (`companion.placement.multistart.MultistartParams`, the default of
  `relay-sim place`): restarted ring-topology swarms of the common PSO form, then a
  local polish. It is the global one: on random scenes with buildings it finds the
  dense-search optimum of one UAV, and for two to four it is never worse than the
  paper's swarm given the same wall time (tests/companion/test_placement_global.py);
- ``"pso-paper"`` (`companion.placement.pso.PsoParams`): one swarm of Eq. 17 as printed (r1 on
  the inertia, one global best), for the reproduction experiments (Sec. 5.1). It
  stops at the first good basin it finds (`companion.placement.multistart` says why).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass

import numpy as np

from companion.comms.metrics import TreeMetrics, tree_metrics
from companion.comms.network import NetworkEval, Obstructing, evaluate_network, inside_lengths_m
from companion.comms.radio import NodeRadios, undirected_weights, weight_matrix, weight_rows
from companion.placement.multistart import MultistartParams, MultistartResult, multistart_minimize
from companion.placement.pso import Clock, Progress, PsoParams, PsoResult, pso_minimize
from protocol.params import METRICS, RadioParams

__all__ = ["METHODS", "PlacementObjective", "PlacementResult", "initial_beta", "method_of",
           "place_relays"]

METHODS = ("multistart", "pso-paper")

log = logging.getLogger(__name__)


def _points(name: str, value: object) -> np.ndarray:
    arr = np.array(value, dtype=np.float64)
    if arr.size == 0:
        arr = arr.reshape(0, 3)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name}: expected shape (n, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: every coordinate must be finite")
    return arr


def initial_beta(
    uav_m: np.ndarray,
    ground_m: np.ndarray,
    radio: RadioParams,
    obstruction: Obstructing | None,
    desired_weight: float,
) -> int:
    """beta (Eq. 14) of the initial network: given UAVs (may be none) and ground nodes."""
    uav = _points("uav_m", uav_m)
    ground = _points("ground_m", ground_m)
    pos = np.concatenate([uav, ground])
    is_uav = np.arange(len(pos)) < len(uav)
    return evaluate_network(pos, is_uav, radio, obstruction, desired_weight).beta


class PlacementObjective:
    """J_z of K placements of ``n_uavs`` UAVs over fixed ground nodes, batched.

    ``radios`` (optional) gives every node's radio in matrix order (UAVs, then ground).
    Calling the objective with (K, 3 n) flat placements returns the (K,) metric values.
    """

    def __init__(
        self,
        ground_m: np.ndarray,
        n_uavs: int,
        radio: RadioParams,
        obstruction: Obstructing | None,
        desired_weight: float,
        metric: str,
        beta: int,
        radios: NodeRadios | None = None,
    ) -> None:
        if isinstance(n_uavs, bool) or not isinstance(n_uavs, int | np.integer) or n_uavs < 1:
            raise ValueError(f"n_uavs: must be an integer >= 1, got {n_uavs!r}")
        if metric not in METRICS:
            raise ValueError(f"metric: must be one of {list(METRICS)}, got {metric!r}")
        if isinstance(beta, bool) or not isinstance(beta, int | np.integer) or beta < 0:
            raise ValueError(f"beta: must be an integer >= 0, got {beta!r}")
        self.ground_m = _points("ground_m", ground_m)
        self.n_uavs = int(n_uavs)
        self.radio = radio
        self.obstruction = obstruction
        self.desired_weight = float(desired_weight)
        self.metric = metric
        self.beta = int(beta)
        self.n_nodes = self.n_uavs + len(self.ground_m)
        if radios is not None and len(radios) != self.n_nodes:
            raise ValueError(f"radios: expected {self.n_nodes} nodes (UAVs, then ground), "
                             f"got {len(radios)}")
        self.radios = radios
        self.is_uav = np.arange(self.n_nodes) < self.n_uavs
        # Ground-ground l_b once: the same segments, same orientation, as the full matrix.
        self.ground_inside_m = inside_lengths_m(self.ground_m, obstruction)
        # The links with a UAV at the lower-indexed end: (i, j), i < n_uavs, i < j.
        pairs = [(i, j) for i in range(self.n_uavs) for j in range(i + 1, self.n_nodes)]
        self._pi = np.array([p[0] for p in pairs], dtype=np.intp)
        self._pj = np.array([p[1] for p in pairs], dtype=np.intp)
        self.segments_per_placement = len(pairs)
        # With one radio, W_t is symmetric and its ground block is fixed: computed once
        # here, and each batch computes only the UAVs' rows (`weights`).
        self._w_ground = None
        if radios is None:
            self._w_ground = weight_matrix(self.ground_m, np.zeros(len(self.ground_m), bool),
                                           self.ground_inside_m, radio)

    @property
    def dimensions(self) -> int:
        return 3 * self.n_uavs

    def positions(self, x: np.ndarray) -> np.ndarray:
        """(K, n_uavs, 3) UAV positions of (K, 3 n_uavs) flat placements."""
        arr = np.asarray(x, dtype=np.float64)
        if arr.ndim == 1:
            arr = arr[None]
        if arr.ndim != 2 or arr.shape[1] != self.dimensions:
            raise ValueError(f"x: expected shape (K, {self.dimensions}), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError("x: every coordinate must be finite")
        return arr.reshape(len(arr), self.n_uavs, 3)

    def node_positions(self, uav_m: np.ndarray) -> np.ndarray:
        """(K, n + m, 3): each placement's UAVs followed by the ground nodes."""
        k = len(uav_m)
        ground = np.broadcast_to(self.ground_m, (k,) + self.ground_m.shape)
        return np.concatenate([uav_m, ground], axis=1)

    def weights(self, uav_m: np.ndarray) -> np.ndarray:
        """(K, n + m, n + m) directed W_t (Eq. 8) of K placements (K, n, 3)."""
        uav = np.asarray(uav_m, dtype=np.float64)
        if uav.ndim != 3 or uav.shape[1:] != (self.n_uavs, 3):
            raise ValueError(f"uav_m: expected shape (K, {self.n_uavs}, 3), got {uav.shape}")
        pos = self.node_positions(uav)
        k, n, m = len(pos), self.n_nodes, self.n_uavs
        seg = np.zeros((k, len(self._pi)))
        if self.obstruction is not None and k and len(self._pi):
            a = pos[:, self._pi].reshape(-1, 3)
            b = pos[:, self._pj].reshape(-1, 3)
            seg = np.asarray(self.obstruction.lengths_m(a, b), dtype=np.float64)
            if seg.shape != (len(a),) or not np.all(np.isfinite(seg) & (seg >= 0)):
                raise ValueError(f"obstruction: lengths_m must return {len(a)} finite "
                                 f"lengths >= 0, got shape {seg.shape}")
            seg = seg.reshape(k, -1)
        if self._w_ground is None:
            lb = np.zeros((k, n, n))
            lb[:, self._pi, self._pj] = seg
            lb[:, self._pj, self._pi] = seg
            lb[:, m:, m:] = self.ground_inside_m
            return weight_matrix(pos, self.is_uav, lb, self.radio, self.radios)
        # The UAVs' rows, their transpose (W_t is exactly symmetric with one radio,
        # `companion.comms.radio`) and the fixed ground block: the matrix weight_matrix
        # gives, value for value.
        lb_rows = np.zeros((k, m, n))
        lb_rows[:, self._pi, self._pj] = seg
        uu = self._pj < m
        lb_rows[:, self._pj[uu], self._pi[uu]] = seg[:, uu]
        rows = weight_rows(pos, m, self.is_uav, lb_rows, self.radio)
        w = np.empty((k, n, n))
        w[:, :m] = rows
        w[:, m:, :m] = np.swapaxes(rows[:, :, m:], 1, 2)
        w[:, m:, m:] = self._w_ground
        return w

    def evaluate(self, uav_m: np.ndarray) -> TreeMetrics:
        """Trees and metrics (Eqs. 9-16, J_mGMC at the fixed beta) of K placements."""
        w = self.weights(uav_m)
        return tree_metrics(w if self.radios is None else undirected_weights(w),
                            self.desired_weight, self.beta)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        tm = self.evaluate(self.positions(x))
        return getattr(tm, self.metric).copy()

    def network(self, uav_m: np.ndarray) -> NetworkEval:
        """The full network of one placement (n, 3), J_mGMC at the fixed beta."""
        uav = _points("uav_m", uav_m)
        if len(uav) != self.n_uavs:
            raise ValueError(f"uav_m: expected {self.n_uavs} UAVs, got {len(uav)}")
        pos = np.concatenate([uav, self.ground_m])
        return evaluate_network(pos, self.is_uav, self.radio, self.obstruction,
                                self.desired_weight, beta=self.beta, radios=self.radios)


def method_of(params: object) -> str:
    """The search method that ``params`` select (`METHODS`)."""
    if isinstance(params, MultistartParams):
        return "multistart"
    if isinstance(params, PsoParams):
        return "pso-paper"
    raise ValueError(f"params: expected MultistartParams (multistart) or PsoParams "
                     f"(pso-paper), got {params!r}")


@dataclass(frozen=True, eq=False)
class PlacementResult:
    """The placed UAVs, their network and the search's record."""

    uav_positions_m: np.ndarray  # (n, 3) ENU
    network: NetworkEval  # all nodes (UAVs first), J_mGMC at the fixed beta
    metric: str  # the minimised J_z: "gmc", "wcc" or "mgmc"
    value: float  # J_z at uav_positions_m
    beta: int  # the fixed beta of J_mGMC (from the initial network)
    lower_m: np.ndarray  # (3,) the search box
    upper_m: np.ndarray  # (3,)
    method: str  # one of METHODS
    search: PsoResult | MultistartResult  # the search's own record

    @property
    def evaluations(self) -> int:
        """Placements scored by the search."""
        return int(self.search.evaluations)

    @property
    def wall_time_s(self) -> float:
        return float(self.search.wall_time_s)


def place_relays(
    ground_m: np.ndarray,
    n_uavs: int,
    lower_m: np.ndarray,
    upper_m: np.ndarray,
    radio: RadioParams,
    obstruction: Obstructing | None,
    desired_weight: float,
    metric: str,
    params: PsoParams | MultistartParams,
    rng: np.random.Generator,
    *,
    beta: int | None = None,
    initial_uav_m: np.ndarray | None = None,
    seed_initial: bool = True,
    radios: NodeRadios | None = None,
    budget_s: float | None = None,
    clock: Clock = time.perf_counter,
    callback: Progress | None = None,
) -> PlacementResult:
    """Place ``n_uavs`` UAVs in the box [lower_m, upper_m] (each (3,)) minimising J_``metric``.

    ``params`` choose the search: `MultistartParams` (multistart) or `PsoParams`
    (pso-paper, Eq. 17). ``initial_uav_m`` is the given placement (any number of UAVs,
    possibly none).
    ``beta`` None takes beta from it (Eq. 14 of the initial network). With
    ``seed_initial`` and exactly ``n_uavs`` given UAVs, those positions, clipped into
    the box, are one particle of the initial swarm.
    """
    method = method_of(params)
    lo = np.array(lower_m, dtype=np.float64)
    hi = np.array(upper_m, dtype=np.float64)
    if lo.shape != (3,) or hi.shape != (3,):
        raise ValueError(f"lower_m, upper_m: expected two (3,) corners, got {lo.shape} and "
                         f"{hi.shape}")
    if lo[2] < radio.min_uav_altitude_m:
        raise ValueError(f"lower_m: the box floor {lo[2]:g} m is below the minimum UAV "
                         f"altitude {radio.min_uav_altitude_m:g} m (Eq. 7)")
    given = _points("initial_uav_m", [] if initial_uav_m is None else initial_uav_m)
    ground = _points("ground_m", ground_m)
    if beta is None:
        beta = initial_beta(given, ground, radio, obstruction, desired_weight)
    objective = PlacementObjective(ground, n_uavs, radio, obstruction, desired_weight, metric,
                                   beta, radios)
    if metric == "mgmc" and beta == 0:
        log.warning("beta = 0: the initial network has no weak links, J_mGMC is 0 everywhere")
    start = None
    if seed_initial and len(given) == objective.n_uavs:
        start = np.clip(given, lo, hi).reshape(1, -1)
    search = pso_minimize if method == "pso-paper" else multistart_minimize
    res = search(objective, np.tile(lo, objective.n_uavs), np.tile(hi, objective.n_uavs),
                 params, rng, initial=start, budget_s=budget_s, clock=clock, callback=callback)
    uav = res.best_position.reshape(objective.n_uavs, 3)
    net = objective.network(uav)
    log.info("placed %d UAVs (%s): J_%s = %.6g (beta %d), %d evaluations in %.3f s", len(uav),
             method, metric, res.best_value, beta, res.evaluations, res.wall_time_s)
    return PlacementResult(
        uav_positions_m=uav,
        network=net,
        metric=metric,
        value=res.best_value,
        beta=int(beta),
        lower_m=lo,
        upper_m=hi,
        method=method,
        search=res,
    )
