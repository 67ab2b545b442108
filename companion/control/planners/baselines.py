"""Baseline motions to compare the GA-NMPC against (Fig. 13): random, loiter and none.

Theory of operation. Each baseline picks one feasible sequence by a fixed rule and
scores it (one evaluation, stop reason ``"baseline"``), so its PlanResult carries a
J_d and a predicted trajectory like any planner's.

- ``random``: a random walk on the command grid from u_{-1} (Eq. 33: a uniform in
  {-1, 0, +1}, clipped to the grid). Executing only its first command each step
  makes the aircraft's command a random walk: the "random movement" of Fig. 13.
- ``loiter``: circle at the maximum turn rate. The command moves one grid step per
  step (Eq. 29) towards direction * omega_max and holds there; direction +1 (the
  default) is +omega_max, a counter-clockwise (left) circle seen from above in ENU,
  of radius v / omega_max once the lag has settled.
- ``none``: hold the previous command u_{-1} over the whole horizon.
"""

from __future__ import annotations

import logging

import numpy as np

from companion.control.nmpc_cost import PlanningProblem
from companion.control.planners.base import (
    Budget,
    Planner,
    PlanResult,
    make_result,
    require_rng,
)

__all__ = ["RandomPlanner", "LoiterPlanner", "HoldPlanner"]

log = logging.getLogger(__name__)


class RandomPlanner(Planner):
    """A random feasible sequence (a random walk on the grid)."""

    name = "random"

    def search(self, problem: PlanningProblem, rng: np.random.Generator | None,
               budget: Budget) -> PlanResult:
        rng = require_rng(self.name, rng)
        seq = problem.grid.random_walk(problem.previous_level, problem.n_steps, rng)[0]
        return make_result(self.name, problem, seq, 1, budget, "baseline")


class LoiterPlanner(Planner):
    """Turn towards ``direction`` * omega_max one grid step at a time, then hold."""

    name = "loiter"

    def __init__(self, direction: int = 1) -> None:
        if direction not in (-1, 1) or isinstance(direction, bool):
            raise ValueError(f"direction: must be +1 (counter-clockwise) or -1 (clockwise), "
                             f"got {direction!r}")
        self.direction = direction

    def search(self, problem: PlanningProblem, rng: np.random.Generator | None,
               budget: Budget) -> PlanResult:
        target = self.direction * problem.grid.max_level
        steps = np.arange(1, problem.n_steps + 1)
        gap = target - problem.previous_level
        seq = problem.previous_level + int(np.sign(gap)) * np.minimum(steps, abs(gap))
        return make_result(self.name, problem, seq, 1, budget, "baseline")


class HoldPlanner(Planner):
    """Hold the previous command over the whole horizon."""

    name = "none"

    def search(self, problem: PlanningProblem, rng: np.random.Generator | None,
               budget: Budget) -> PlanResult:
        seq = np.full(problem.n_steps, problem.previous_level, dtype=np.int64)
        return make_result(self.name, problem, seq, 1, budget, "baseline")
