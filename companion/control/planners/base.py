"""The planner interface, its result object and the anytime budget.

Theory of operation. A planner turns one `PlanningProblem` (one UAV, one control
step; `companion.control.nmpc_cost`) into a `PlanResult`: the command to execute now, the
whole sequence, the trajectory it predicts for sharing with the other UAVs (N + 1
points including now), its J_d (Eq. 26), how many sequences it scored, its wall time
and why it stopped:

- ``"generations"``: the GA ran all N_g generations (Sec. 4.2.5);
- ``"deadline"``: the wall-time budget ran out, the best plan so far is returned;
- ``"exhausted"``: every feasible sequence was scored (exhaustive search);
- ``"baseline"``: a fixed rule (random, loiter, none), one sequence scored.

Every answer goes through `PlanningProblem.enforce` in `make_result`: with an airspace
(issue 11) an unsafe sequence is never flown while a safe one exists, whatever the
planner (``safety``: "ok", "realigned", "substituted" or "conflict"; "unconstrained"
without one).
The result also carries the sequence's ground track, sampled about every second, which
is what the UAV shares with its peers.

Time is passed in: ``clock`` (default `time.perf_counter`) is read, never slept on.
The budget counts from the start of ``plan``; a planner always scores its first
candidates (the GA's initial population, the exhaustive search's first chunk)
before it looks at the clock, so it returns a plan even with a zero budget.
"""

from __future__ import annotations

import logging
import math
import time
from abc import ABC, abstractmethod
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from companion.control.cost_tables import SAFETY_STATES
from companion.control.nmpc_cost import PlanningProblem

__all__ = [
    "STOP_REASONS",
    "Clock",
    "Budget",
    "PlanResult",
    "Planner",
    "make_result",
    "require_rng",
]

log = logging.getLogger(__name__)

STOP_REASONS = ("generations", "deadline", "exhausted", "baseline")

Clock = Callable[[], float]


class Budget:
    """A wall-time budget of ``budget_s`` seconds on ``clock``, from construction."""

    def __init__(self, budget_s: float | None, clock: Clock) -> None:
        if budget_s is not None and not (math.isfinite(budget_s) and budget_s >= 0):
            raise ValueError(f"budget_s: must be None or a finite number >= 0, got "
                             f"{budget_s!r}")
        self.budget_s = budget_s
        self.clock = clock
        self.start_s = float(clock())

    def elapsed_s(self) -> float:
        return float(self.clock()) - self.start_s

    def expired(self) -> bool:
        return self.budget_s is not None and self.elapsed_s() >= self.budget_s


@dataclass(frozen=True)
class PlanResult:
    """One planner's answer for one UAV and one control step."""

    planner: str  # registry name
    command_rad_s: float  # u_0, to execute now
    commands_rad_s: np.ndarray  # (N,) the whole sequence U
    times_s: np.ndarray  # (N + 1,) horizon points t_0 (now) .. t_N
    states: np.ndarray  # (N + 1, 4) predicted (x_m, y_m, heading_rad, turn_rate_rad_s)
    positions_m: np.ndarray  # (N + 1, 3) predicted ENU positions, for sharing
    cost: float  # J_d of the sequence, Eq. 26
    evaluations: int  # sequences scored (looked up in the candidate tree)
    wall_time_s: float  # time spent in plan(), on the clock passed in
    stop_reason: str  # one of STOP_REASONS
    safety: str = "unconstrained"  # one of SAFETY_STATES (PlanningProblem.enforce)
    area_margin_m: float = math.inf  # smallest predicted margin to the shrunk area
    separation_slack_m: float = math.inf  # smallest predicted distance - required
    # The ground track to share: (T,) UNIX times and (T, 3) ENU positions.
    track_times_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    track_positions_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    def __post_init__(self) -> None:
        if self.stop_reason not in STOP_REASONS:
            raise ValueError(f"stop_reason: must be one of {list(STOP_REASONS)}, got "
                             f"{self.stop_reason!r}")
        if self.safety not in SAFETY_STATES:
            raise ValueError(f"safety: must be one of {list(SAFETY_STATES)}, got "
                             f"{self.safety!r}")


def make_result(
    name: str,
    problem: PlanningProblem,
    sequence: np.ndarray,
    evaluations: int,
    budget: Budget,
    stop_reason: str,
) -> PlanResult:
    """The PlanResult of a feasible level ``sequence`` of ``problem``, made safe first
    (`PlanningProblem.enforce`)."""
    seq, safety = problem.enforce(np.asarray(sequence, dtype=np.int64))
    states = problem.trajectory(seq)
    commands = problem.grid.to_rad_s(seq).astype(np.float64)
    cost = float(problem.cost(seq)[0])
    area_m, slack_m = problem.leaf_safety(seq)
    track_t, track_p = problem.ground_track_m(seq)
    result = PlanResult(
        planner=name,
        command_rad_s=float(commands[0]),
        commands_rad_s=commands,
        times_s=problem.times_s.copy(),
        states=states,
        positions_m=problem.positions_m(states),
        cost=cost,
        evaluations=int(evaluations),
        wall_time_s=budget.elapsed_s(),
        stop_reason=stop_reason,
        safety=safety,
        area_margin_m=area_m,
        separation_slack_m=slack_m,
        track_times_s=track_t,
        track_positions_m=track_p,
    )
    log.debug("%s: u0=%s J_d=%.6g after %d evaluations (%s)", name, result.command_rad_s,
              cost, evaluations, stop_reason)
    return result


class Planner(ABC):
    """Chooses one UAV's command sequence for one control step.

    A planner implements `search`; `plan` starts the budget and calls it."""

    name: ClassVar[str]

    def plan(
        self,
        problem: PlanningProblem,
        rng: np.random.Generator | None = None,
        *,
        budget_s: float | None = None,
        clock: Clock = time.perf_counter,
    ) -> PlanResult:
        """The best plan found for ``problem`` within ``budget_s`` seconds of ``clock``."""
        return self.search(problem, rng, Budget(budget_s, clock))

    @abstractmethod
    def search(self, problem: PlanningProblem, rng: np.random.Generator | None,
               budget: Budget) -> PlanResult:
        """The best plan found for ``problem`` before ``budget`` expires."""


def require_rng(name: str, rng: object) -> np.random.Generator:
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: the {name} planner needs a np.random.Generator, got {rng!r}")
    return rng
