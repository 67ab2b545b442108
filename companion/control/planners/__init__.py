"""Planners for one UAV's NMPC step, by name: ga | exhaustive | random | loiter | none.

    planner = make_planner("ga")
    result = planner.plan(problem, rng, budget_s=0.4)

Every planner implements `Planner.search` (`Planner.plan` starts its budget) and returns
a `PlanResult` (see `companion.control.planners.base`).
"""

from __future__ import annotations

from companion.control.planners.base import STOP_REASONS, Budget, Planner, PlanResult
from companion.control.planners.baselines import HoldPlanner, LoiterPlanner, RandomPlanner
from companion.control.planners.exhaustive import ExhaustivePlanner
from companion.control.planners.ga import GaPlanner

__all__ = [
    "PLANNERS",
    "STOP_REASONS",
    "Budget",
    "Planner",
    "PlanResult",
    "GaPlanner",
    "ExhaustivePlanner",
    "RandomPlanner",
    "LoiterPlanner",
    "HoldPlanner",
    "make_planner",
]

PLANNERS: dict[str, type[Planner]] = {
    cls.name: cls
    for cls in (GaPlanner, ExhaustivePlanner, RandomPlanner, LoiterPlanner, HoldPlanner)
}


def make_planner(name: str, **kwargs) -> Planner:
    """A planner by registry name; ``kwargs`` go to its constructor."""
    try:
        cls = PLANNERS[name]
    except KeyError:
        raise ValueError(f"planner: unknown planner {name!r}; choose one of "
                         f"{sorted(PLANNERS)}") from None
    return cls(**kwargs)
