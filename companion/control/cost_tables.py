"""The cost tables of one UAV's scored candidate tree, and every query a planner makes of
them (Eqs. 26, 30-31, 35).

Theory of operation. `companion.control.nmpc_cost.PlanningProblem` builds the candidate
tree of the UAV's command grid and scores every node (J_mGMC of its network, and J_z at
the leaves); `CostTables`, its base, turns those scores into tables. A pass down the
tree sums the running cost (Eq. 31) along every path,

    L_k = 0.5 * (q_c * J_mGMC(x_k) + r_w * u_k / omega_max)^2,

and adds the terminal cost Phi = p_c * J_z(x_N) (Eq. 30) at the leaves, so every leaf
holds J_d = Phi + sum_k L_k (Eq. 26) of the command sequence that leads to it.

Any command sequence's J_d is then a lookup: the base-3 code of its moves (Eq. 29: each
command holds or moves by one grid step) indexes a table of the leaves, -1 where the
sequence leaves the tree.

Infeasible sequences (Eqs. 28-29 broken; the GA's crossover and mutation can make
them) cannot be flown, so they have no trajectory to score. Their J_d is defined as
the largest J_d of any feasible sequence (the worst plan this UAV could fly), and
the penalised cost J_d + J_e adds J_e = A (Eq. 35, PlannerParams.constraint_penalty).
Every infeasible sequence is therefore strictly worse than every feasible one,
whatever the scale of J_d.

Airspace (issue 11, `companion.control.safety`). With ``constraints`` the tree is built on the
ground track (the wind's drift included) and every edge is checked at every model
sub-step against the keep-in, the no-fly zones and the peers' shared tracks; a leaf
whose path breaks any of them is unsafe, and is penalised exactly as an infeasible
sequence is (A of Eq. 35): it ranks below every safe one, and ``worst_cost`` is taken
over the safe leaves. `enforce` is what every planner's answer goes through: a safe
sequence passes, an unsafe one is replaced by the nearest safe one (fewest grid steps
away, then the lowest J_d), and when no leaf is safe the least unsafe one is flown
(largest separation slack, then smallest integrated area violation, then J_d).
Near a peer, the safe leaves inconsistent with this UAV's latest shared plan
(`companion.control.safety`, "Plan consistency") score J_e = A / 2 above the worst J_d
while a safe consistent leaf exists, between the consistent and the unsafe ones; they
are passed over on a tie in the least unsafe choice; a safe answer that is
inconsistent is replaced by the nearest safe consistent leaf ("realigned", not
"substituted": no unsafe sequence was involved).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from companion.control.fixed_wing import sequence_path, substep_offsets_s
from companion.control.safety import consistent_leaves

__all__ = ["SAFETY_STATES", "CostTerms", "CostTables"]

# What `PlanningProblem.enforce` made of a planner's sequence.
SAFETY_STATES = ("unconstrained", "ok", "realigned", "substituted", "conflict")

# A shared ground track keeps a point every this many seconds (and the horizon points).
_TRACK_SPACING_S = 1.0


@njit(cache=True, nogil=True)
def _leaf_index_kernel(seq, previous_level, move_weights, leaf_of_code):
    """Each sequence's leaf: the table entry of the base-3 code of its moves a (Eq. 29),
    -1 if a move exceeds one grid step (the table holds -1 where one leaves the grid)."""
    out = np.empty(seq.shape[0], dtype=np.int64)
    for i in range(seq.shape[0]):
        before = previous_level
        code = 0
        for k in range(seq.shape[1]):
            a = seq[i, k] - before
            if a < -1 or a > 1:
                code = -1
                break
            code += (a + 1) * move_weights[k]
            before = seq[i, k]
        out[i] = leaf_of_code[code] if code >= 0 else -1
    return out


@functools.lru_cache(maxsize=64)
def _track_samples(steps_s: tuple[float, ...], substep_s: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(offsets, mask) of the sub-steps a shared track keeps: every whole
    ``_TRACK_SPACING_S`` and the horizon points. It depends on the horizon alone, so it is
    computed once per horizon (read-only arrays)."""
    steps = np.asarray(steps_s, dtype=np.float64)
    offsets = substep_offsets_s(steps, substep_s)
    spacing = _TRACK_SPACING_S
    on_grid = np.abs(offsets / spacing - np.round(offsets / spacing)) < 1e-6
    at_point = np.isin(np.round(offsets, 9),
                       np.round(np.concatenate([[0.0], np.cumsum(steps)]), 9))
    keep = on_grid | at_point
    kept = offsets[keep]
    kept.flags.writeable = False
    keep.flags.writeable = False
    return kept, keep


@dataclass(frozen=True)
class CostTerms:
    """J_d of one sequence, term by term (Eqs. 26, 30, 31)."""

    running: np.ndarray  # (N,) L_k, Eq. 31
    terminal: float  # Phi, Eq. 30
    mgmc: np.ndarray  # (N + 1,) J_mGMC(x_k) at the fixed beta
    terminal_metric: float  # J_z(x_N)

    @property
    def total(self) -> float:
        return float(self.terminal + self.running.sum())


class CostTables:
    """J_d of every leaf of a scored candidate tree, and the lookups into it.

    The base of `companion.control.nmpc_cost.PlanningProblem`, which builds and scores
    the tree and then calls `_sum_costs` and `_classify_safety`. It reads what the
    subclass set: ``planner``, ``fleet``, ``grid``, ``constraints``, ``n_steps``,
    ``steps_s``, ``times_s``, ``own_state``, ``altitude_m``, ``wind_enu_m_s``,
    ``previous_level``; the tree by depth, ``node_level``, ``node_parent``,
    ``node_state``, ``node_area_m``, ``node_violation_m_s``, ``node_slack_m``;
    ``sequences`` (every leaf's sequence) and its lookup table ``_move_weights`` and
    ``_leaf_of_code``; the scores ``node_mgmc`` (J_mGMC per node, by depth) and
    ``leaf_metric`` (J_z per leaf).
    """

    def _sum_costs(self) -> None:
        p = self.planner
        q_c, r_w, p_c = p.q_c_value, p.r_w, p.p_c
        omega_max = self.fleet.max_turn_rate_rad_s
        du = self.grid.step_rad_s
        cum = np.zeros(1)
        self.node_cum_cost = [cum]
        for d in range(self.n_steps):
            parent = self.node_parent[d + 1]
            u = self.node_level[d + 1] * du
            # Eq. 31 on the edge from x_d (the parent) under u_d (the child's command).
            l_d = 0.5 * (q_c * self.node_mgmc[d][parent] + r_w * u / omega_max) ** 2
            cum = cum[parent] + l_d
            self.node_cum_cost.append(cum)
        self.leaf_costs = cum + p_c * self.leaf_metric  # Eq. 30 at the leaves

    def _classify_safety(self) -> None:
        """Safe leaves; ``worst_cost`` over them, and the penalised cost of the others."""
        n_leaves = len(self.leaf_costs)
        if self.constraints is None:
            self.leaf_safe = np.ones(n_leaves, dtype=np.bool_)
            self.leaf_area_m = np.full(n_leaves, np.inf)
            self.leaf_violation_m_s = np.zeros(n_leaves)
            self.leaf_slack_m = np.full(n_leaves, np.inf)
        else:
            self.leaf_area_m = self.node_area_m[-1]
            self.leaf_violation_m_s = self.node_violation_m_s[-1]
            self.leaf_slack_m = self.node_slack_m[-1]
            self.leaf_safe = (self.leaf_area_m >= 0.0) & (self.leaf_slack_m >= 0.0)
        own = None if self.constraints is None else self.constraints.own_plan
        if own is not None and not self.leaf_slack_m.min() < self.planner.replan_range_m:
            own = None  # no candidate comes near a peer (companion.control.safety)
        self.leaf_consistent = np.ones(n_leaves, dtype=np.bool_) if own is None else \
            consistent_leaves(own, self.times_s, self.sequences, self.grid.step_rad_s,
                              self.constraints.replan_levels)
        # The leaves the planners choose among: safe and consistent, else safe.
        preferred = self.leaf_safe & self.leaf_consistent
        self.leaf_preferred = preferred if preferred.any() else self.leaf_safe
        safe_costs = self.leaf_costs[self.leaf_safe]
        self.worst_cost = float((safe_costs if safe_costs.size else self.leaf_costs).max())
        penalised = self.worst_cost + self.planner.constraint_penalty  # Eq. 35
        self.infeasible_penalised_cost = max(penalised, math.nextafter(self.worst_cost,
                                                                       math.inf))
        # A safe leaf that strays from the shared plan ranks between the preferred ones
        # and the unsafe ones, so that a search that meets no preferred leaf still
        # returns a safe one: half of A above the worst J_d.
        stray = max(self.worst_cost + 0.5 * self.planner.constraint_penalty,
                    math.nextafter(self.worst_cost, math.inf))
        self._penalised_leaf = np.where(
            self.leaf_preferred, self.leaf_costs,
            np.where(self.leaf_safe, min(stray, self.infeasible_penalised_cost),
                     self.infeasible_penalised_cost))

    # -- queries ------------------------------------------------------------------
    def _levels(self, sequences: np.ndarray) -> np.ndarray:
        seq = np.asarray(sequences)
        if seq.ndim == 1:
            seq = seq[None]
        if seq.ndim != 2 or seq.shape[1] != self.n_steps:
            raise ValueError(f"sequences: expected shape (K, {self.n_steps}) of grid levels, "
                             f"got {np.shape(sequences)}")
        if not np.issubdtype(seq.dtype, np.integer):
            raise ValueError(f"sequences: expected integer grid levels, got {seq.dtype}")
        return seq.astype(np.int64, copy=False)

    def leaf_index(self, sequences: np.ndarray) -> np.ndarray:
        """(K,) index into ``sequences`` / ``leaf_costs`` of each sequence, -1 if infeasible."""
        seq = np.ascontiguousarray(self._levels(sequences))
        return _leaf_index_kernel(seq, self.previous_level, self._move_weights,
                                  self._leaf_of_code)

    def penalty_tables(self) -> tuple:
        """What `penalised_cost` looks sequences up in, for a compiled caller (the GA):
        move weights, leaf of each move code, penalised cost of each leaf, the cost of
        an infeasible sequence."""
        return (self._move_weights, self._leaf_of_code, self._penalised_leaf,
                self.infeasible_penalised_cost)

    def feasible(self, sequences: np.ndarray) -> np.ndarray:
        return self.leaf_index(sequences) >= 0

    def cost(self, sequences: np.ndarray) -> np.ndarray:
        """J_d (Eq. 26) of each sequence; an infeasible one scores ``worst_cost``."""
        leaf = self.leaf_index(sequences)
        return np.where(leaf >= 0, self.leaf_costs[np.maximum(leaf, 0)], self.worst_cost)

    def penalised_cost(self, sequences: np.ndarray) -> np.ndarray:
        """J_d + J_e (Eqs. 26, 35): what the GA's fitness (Eq. 34) is built on; an unsafe
        sequence is penalised as an infeasible one is."""
        leaf = self.leaf_index(sequences)
        return np.where(leaf >= 0, self._penalised_leaf[np.maximum(leaf, 0)],
                        self.infeasible_penalised_cost)

    @property
    def any_safe(self) -> bool:
        return bool(self.leaf_safe.any())

    def enforce(self, sequence: np.ndarray) -> tuple[np.ndarray, str]:
        """The sequence to fly for a planner's feasible ``sequence``, and what was made of
        it: one of `SAFETY_STATES` (module docstring)."""
        seq = self._levels(sequence)[0]
        if self.constraints is None:
            return seq, "unconstrained"
        leaf = int(self.leaf_index(seq)[0])
        if leaf >= 0 and self.leaf_preferred[leaf]:
            return seq, "ok"
        if self.any_safe:
            safe = np.nonzero(self.leaf_preferred)[0]
            steps = np.abs(self.sequences[safe] - seq[None]).sum(axis=1)
            pick = safe[np.lexsort((self.leaf_costs[safe], steps))[0]]
            # A safe answer only inconsistent with the shared plan is realigned.
            kept_safe = leaf >= 0 and bool(self.leaf_safe[leaf])
            return self.sequences[pick].copy(), "realigned" if kept_safe else "substituted"
        # Least unsafe: the largest separation slack, then the smallest area violation,
        # then a consistent leaf, then J_d.
        order = np.lexsort((self.leaf_costs, ~self.leaf_consistent, self.leaf_violation_m_s,
                            -np.minimum(self.leaf_slack_m, 0.0)))
        return self.sequences[order[0]].copy(), "conflict"

    def leaf_safety(self, sequence: np.ndarray) -> tuple[float, float]:
        """(smallest area margin m, smallest separation slack m) of a feasible sequence;
        +inf where nothing constrains it."""
        leaf = int(self.leaf_index(sequence)[0])
        if leaf < 0:
            raise ValueError(f"sequence: {np.asarray(sequence).tolist()} breaks Eq. 28 or 29")
        return float(self.leaf_area_m[leaf]), float(self.leaf_slack_m[leaf])

    @property
    def _track_samples(self) -> tuple[np.ndarray, np.ndarray]:
        """The sub-steps a shared track keeps: (offsets, mask), horizon-only data."""
        return _track_samples(tuple(float(s) for s in self.steps_s), self.fleet.substep_s)

    def ground_track_m(self, sequence: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(T,) times and (T, 3) positions of a feasible sequence's ground track: now, the
        horizon points and every whole second, for sharing (a peer interpolates between
        them linearly, so that a turn is not cut into chords)."""
        seq = self._levels(sequence)[0]
        if self.leaf_index(seq)[0] < 0:
            raise ValueError(f"sequence: {seq.tolist()} breaks Eq. 28 or 29")
        path = sequence_path(self.own_state, self.grid.to_rad_s(seq), self.steps_s,
                             self.fleet, self.wind_enu_m_s)
        offsets, keep = self._track_samples
        times = np.concatenate([self.times_s[:1], self.times_s[0] + offsets])
        points = [self.own_state[None, :2], path[keep]]
        xy = np.concatenate(points)
        return times, np.column_stack([xy, np.full(len(xy), self.altitude_m)])

    def _path(self, sequence: np.ndarray) -> list[int]:
        leaf = int(self.leaf_index(sequence)[0])
        if leaf < 0:
            raise ValueError(f"sequence: {np.asarray(sequence).tolist()} breaks Eq. 28 or 29 "
                             f"from the previous level {self.previous_level}")
        path = [leaf]
        for d in range(self.n_steps, 0, -1):
            path.append(int(self.node_parent[d][path[-1]]))
        return path[::-1]

    def trajectory(self, sequence: np.ndarray) -> np.ndarray:
        """(N + 1, 4) states x_0..x_N of a feasible sequence (from the tree)."""
        path = self._path(sequence)
        return np.array([self.node_state[d][i] for d, i in enumerate(path)])

    def positions_m(self, states: np.ndarray) -> np.ndarray:
        """(..., 3) ENU positions of (..., 4) states at this UAV's altitude."""
        s = np.asarray(states, dtype=np.float64)
        return np.concatenate([s[..., :2], np.full(s.shape[:-1] + (1,), self.altitude_m)],
                              axis=-1)

    def terms(self, sequence: np.ndarray) -> CostTerms:
        """The terms of J_d (Eqs. 30-31) of one feasible sequence."""
        path = self._path(sequence)
        seq = self._levels(sequence)[0]
        p = self.planner
        j_m = np.array([self.node_mgmc[d][i] for d, i in enumerate(path)])
        u = seq * self.grid.step_rad_s
        running = 0.5 * (p.q_c_value * j_m[:-1]
                         + p.r_w * u / self.fleet.max_turn_rate_rad_s) ** 2  # Eq. 31
        j_z = float(self.leaf_metric[path[-1]])
        return CostTerms(running, p.p_c * j_z, j_m, j_z)  # Eq. 30
