"""The paper's GA with every individual scored on its own: T1's like-for-like timing.

Theory of operation. Our planner (`companion.control.nmpc_cost.PlanningProblem`) scores the
whole candidate tree once per control step (363 reachable positions for N = 5 from a
level start, one batched obstruction call and one batched tree + metrics call) and
the GA then looks each chromosome's J_d up in that table. The paper's GA evaluated
each sequence on its own (Sec. 4.2.5; Table 4 times that). `IndividualProblem` is
that evaluation, for timing the same algorithm as the paper:

- for each chromosome U: the trajectory x_0..x_N from the aircraft model (Eq. 18,
  `companion.control.fixed_wing.propagate`);
- at every horizon point t_k, the whole network of this UAV at x_k and the fixed
  nodes at t_k: every link's l_b (Eq. 6), the fixed-fixed links included, W_t (Eq. 8)
  and the tree and metrics (Eqs. 9-16, `companion.comms.metrics.tree_metrics`). Nothing is
  shared between chromosomes or generations; the chromosomes of one generation go
  through the batched kernels together (one obstruction call per generation), as a
  vectorised implementation of the paper's loop would;
- J_d = p_c J_z(x_N) + sum_k 0.5 (q_c J_mGMC(x_k) + r_w u_k / omega_max)^2
  (Eqs. 26, 30, 31), beta fixed from the current network (as `PlanningProblem`);
- a chromosome that breaks Eq. 28 or 29 is flown as it is and gets J_e = A on top
  (Eq. 35).

It offers what `companion.control.planners.ga.GaPlanner.plan` and
`companion.control.planners.base.make_result` use of a `PlanningProblem` (planner, grid,
previous_level, n_steps, times_s, penalised_cost, cost, trajectory, positions_m,
enforce, leaf_safety, ground_track_m), so the production GA runs on it unchanged: same
operators, same random draws. For a
feasible chromosome its J_d equals the tree table's (tests/sitl_sim/test_faithful_ga.py);
an infeasible one scores its own J_d + A instead of the table's worst J_d + A, so the
two GAs can part ways after a generation that bred one. `faithful_iteration_ms` times
one whole iteration as `bench_planner.iteration_ms` does for the tree table.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from companion.comms.metrics import mgmc, tree_metrics
from companion.comms.network import Obstructing, link_weights
from companion.comms.radio import NodeRadios, undirected_weights, weight_matrix
from companion.control.command_grid import CommandGrid
from companion.control.fixed_wing import propagate
from companion.control.nmpc_cost import horizon_offsets_s
from protocol.params import FleetParams, PlannerParams, RadioParams

__all__ = ["IndividualProblem", "faithful_problem", "faithful_iteration_ms"]

log = logging.getLogger(__name__)


class IndividualProblem:
    """One UAV's NMPC cost, each command sequence scored on its own (no candidate tree).

    The arguments are `PlanningProblem`'s: ``fixed_pos_m`` (N + 1, n_f, 3) the other
    nodes at the horizon points, ``fixed_is_uav`` (n_f,), node order [this UAV,
    fixed...].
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
        now_s: float = 0.0,
    ) -> None:
        self.radio, self.fleet, self.planner = radio, fleet, planner
        self.obstruction, self.radios = obstruction, radios
        self.grid = CommandGrid.from_fleet(fleet)
        self.n_steps = planner.horizon_len
        self.steps_s = np.asarray(planner.horizon_steps_s, dtype=np.float64)
        self.times_s = float(now_s) + horizon_offsets_s(planner)
        self.own_state = np.asarray(own_state, dtype=np.float64)
        self.altitude_m = float(altitude_m)
        self.previous_level = self.grid.level_of(previous_command_rad_s,
                                                 "previous_command_rad_s")
        self.fixed_pos_m = np.asarray(fixed_pos_m, dtype=np.float64)
        if self.fixed_pos_m.shape[0] != self.n_steps + 1:
            raise ValueError(f"fixed_pos_m: expected {self.n_steps + 1} horizon points, got "
                             f"{self.fixed_pos_m.shape[0]}")
        self.is_uav = np.concatenate([[True], np.asarray(fixed_is_uav, dtype=np.bool_)])
        self.desired_weight = float(desired_weight)
        # beta (Eq. 14) once, from the current network: this UAV now, the others at t_0.
        pos0 = np.concatenate([[[*self.own_state[:2], self.altitude_m]], self.fixed_pos_m[0]])
        w0 = link_weights(pos0, self.is_uav, radio, obstruction, radios)
        own_beta = int(tree_metrics(w0 if radios is None else undirected_weights(w0),
                                    self.desired_weight).beta[0])
        self.beta = max(own_beta, planner.min_beta)
        self.evaluations = 0

    def _score(self, levels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(J_d (K,), feasible (K,)) of K sequences (K, N), each scored on its own.

        The K chromosomes of a generation go through the kernels together (one
        obstruction call, one W_t and one tree + metrics call over their K (N + 1)
        networks), but nothing is shared between them: every network is built whole.
        """
        k_seq = len(levels)
        u = self.grid.to_rad_s(levels).astype(np.float64)  # (K, N)
        moves = np.diff(np.concatenate([np.full((k_seq, 1), self.previous_level), levels],
                                       axis=1), axis=1)
        feasible = np.all(np.abs(levels) <= self.grid.max_level, axis=1) & \
            np.all(np.abs(moves) <= 1, axis=1)  # Eqs. 28-29
        states = propagate(self.own_state, u, self.steps_s, self.fleet)  # Eq. 18, (K, N + 1, 4)
        pts = self.n_steps + 1
        n = self.fixed_pos_m.shape[1] + 1
        nodes = np.empty((k_seq, pts, n, 3))
        nodes[:, :, 0, :2] = states[:, :, :2]
        nodes[:, :, 0, 2] = self.altitude_m
        nodes[:, :, 1:] = self.fixed_pos_m[None]
        nodes = nodes.reshape(k_seq * pts, n, 3)
        iu, ju = np.triu_indices(n, 1)
        inside = np.zeros((len(nodes), n, n))
        if self.obstruction is not None and len(iu):
            seg = self.obstruction.lengths_m(np.ascontiguousarray(nodes[:, iu].reshape(-1, 3)),
                                             np.ascontiguousarray(nodes[:, ju].reshape(-1, 3)))
            lb = np.asarray(seg, dtype=np.float64).reshape(len(nodes), -1)  # Eq. 6
            inside[:, iu, ju] = lb
            inside[:, ju, iu] = lb
        w = weight_matrix(nodes, self.is_uav, inside, self.radio, self.radios)  # Eq. 8
        tm = tree_metrics(w if self.radios is None else undirected_weights(w),
                          self.desired_weight)
        j_mgmc = np.asarray(mgmc(tm.tree_weights, self.beta),
                            dtype=np.float64).reshape(k_seq, pts)  # Eq. 16
        p = self.planner
        j_z = {"gmc": tm.gmc.reshape(k_seq, pts), "wcc": tm.wcc.reshape(k_seq, pts),
               "mgmc": j_mgmc}[p.metric][:, -1]
        omega_max = self.fleet.max_turn_rate_rad_s
        running = 0.5 * (p.q_c_value * j_mgmc[:, :-1] + p.r_w * u / omega_max) ** 2  # Eq. 31
        return p.p_c * j_z + running.sum(axis=1), feasible  # Eqs. 26, 30

    def _levels(self, sequences: np.ndarray) -> np.ndarray:
        seq = np.asarray(sequences, dtype=np.int64)
        return seq[None] if seq.ndim == 1 else seq

    def cost(self, sequences: np.ndarray) -> np.ndarray:
        """J_d (Eq. 26) of each sequence, each scored on its own."""
        return self._score(self._levels(sequences))[0]

    def penalised_cost(self, sequences: np.ndarray) -> np.ndarray:
        """J_d + J_e (Eqs. 26, 35), each sequence on its own: what the GA's fitness uses."""
        levels = self._levels(sequences)
        j, ok = self._score(levels)
        self.evaluations += len(levels)
        return np.where(ok, j, j + self.planner.constraint_penalty)

    def trajectory(self, sequence: np.ndarray) -> np.ndarray:
        """(N + 1, 4) states x_0..x_N of a sequence (the aircraft model, Eq. 18)."""
        u = self.grid.to_rad_s(self._levels(sequence)[0]).astype(np.float64)
        return propagate(self.own_state, u, self.steps_s, self.fleet)

    def positions_m(self, states: np.ndarray) -> np.ndarray:
        s = np.asarray(states, dtype=np.float64)
        return np.concatenate([s[..., :2], np.full(s.shape[:-1] + (1,), self.altitude_m)],
                              axis=-1)

    # The paper has no airspace: every sequence is flown as chosen, nothing constrains it,
    # and the shared track is the horizon points (what `make_result` asks of a problem).
    def enforce(self, sequence: np.ndarray) -> tuple[np.ndarray, str]:
        return self._levels(sequence)[0], "unconstrained"

    def leaf_safety(self, sequence: np.ndarray) -> tuple[float, float]:
        return float("inf"), float("inf")

    def ground_track_m(self, sequence: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.times_s.copy(), self.positions_m(self.trajectory(sequence))


def faithful_problem(scene, own_state: np.ndarray, previous_command_rad_s: float
                     ) -> IndividualProblem:
    """The `IndividualProblem` of a `bench_planner.BenchScene` (inputs as `build_problem`)."""
    from companion.control.planning import horizon_times_s, track_positions_m

    times = horizon_times_s(scene.planner, 0.0)
    others = (np.stack([track_positions_m(tr, times) for tr in scene.other_tracks], axis=1)
              if scene.other_tracks else np.zeros((len(times), 0, 3)))
    fixed = np.concatenate([others, scene.ground_pos_m], axis=1)
    is_uav = np.concatenate([np.ones(len(scene.other_tracks), dtype=np.bool_),
                             np.zeros(scene.ground_pos_m.shape[1], dtype=np.bool_)])
    return IndividualProblem(own_state, previous_command_rad_s, fixed, is_uav,
                             scene.desired_weight, altitude_m=scene.altitude_m,
                             radio=scene.radio, fleet=scene.fleet, planner=scene.planner,
                             obstruction=scene.obstruction)


def faithful_iteration_ms(scene, rng: np.random.Generator) -> float:
    """Wall time (ms) of one GA iteration scoring each individual on its own: the
    problem's set-up (beta), then `GaPlanner.plan` on it (the draws of
    `bench_planner.iteration_ms`)."""
    from companion.control.planners.ga import GaPlanner

    grid_levels = int(round(scene.fleet.max_turn_rate_rad_s / scene.fleet.turn_rate_step_rad_s))
    prev = float(rng.integers(-grid_levels, grid_levels + 1)) * scene.fleet.turn_rate_step_rad_s
    own = scene.own_state.copy()
    own[2] = rng.uniform(-np.pi, np.pi)
    own[3] = prev
    t0 = time.perf_counter()
    problem = faithful_problem(scene, own, prev)
    GaPlanner().plan(problem, rng)
    return (time.perf_counter() - t0) * 1e3
