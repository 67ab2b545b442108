"""Exhaustive search: every feasible command sequence, the exact optimum for one UAV.

Theory of operation. With the other nodes held fixed (end of Sec. 4.2.4) one UAV's
problem is finite: the feasible sequences of the command grid (Eqs. 28-29), at most
3^N (243 for N = 5). They are scored in lexicographic order, in chunks of
``chunk`` sequences, checking the wall-time budget between chunks; the first chunk is
always scored. Ties keep the first sequence in that order. They are ranked by the
penalised cost, so an unsafe sequence (issue 11) never beats a safe one. Stop reason
``"exhausted"`` when all were scored, ``"deadline"`` otherwise.
"""

from __future__ import annotations

import logging

import numpy as np

from companion.control.nmpc_cost import PlanningProblem
from companion.control.planners.base import Budget, Planner, PlanResult, make_result

__all__ = ["ExhaustivePlanner"]

log = logging.getLogger(__name__)


class ExhaustivePlanner(Planner):
    """Scores every feasible sequence; exact given the others' trajectories."""

    name = "exhaustive"

    def __init__(self, chunk: int = 64) -> None:
        if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
            raise ValueError(f"chunk: must be an integer >= 1, got {chunk!r}")
        self.chunk = chunk

    def search(self, problem: PlanningProblem, rng: np.random.Generator | None,
               budget: Budget) -> PlanResult:
        seqs = problem.sequences
        best, best_cost, evaluations = 0, np.inf, 0
        stop = "exhausted"
        for start in range(0, len(seqs), self.chunk):
            if start > 0 and budget.expired():
                stop = "deadline"
                break
            cost = problem.penalised_cost(seqs[start:start + self.chunk])
            evaluations += len(cost)
            i = int(np.argmin(cost))
            if cost[i] < best_cost:
                best, best_cost = start + i, float(cost[i])
        return make_result(self.name, problem, seqs[best], evaluations, budget, stop)
