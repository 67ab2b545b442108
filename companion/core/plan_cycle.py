"""One plan: its frozen inputs (`PlanRequest`), the planner call (`solve`) and what
comes of it (`PlanOutput`: the Plan message to share and the pending command).

The inputs of the plan for t_{k+1}, fixed right after the command of t_k is sent:

* the own state at t_{k+1} (`companion.core.own_state.predict_own_state`);
* u_{-1} of Eqs. 29 and 33 is the command sent at t_k (the one in effect just before
  t_{k+1}); before any command it is the measured turn rate snapped to the grid;
* ground vehicles are the tracker's predictions at the horizon times t_{k+1} + (0,
  cumsum of the horizon steps) (Sec. 4.2.4, PAPER-NOTES);
* peers are their latest plans (`companion.core.peers`), interpolated to those times
  by `companion.control.planning`;
* the wind is the autopilot's WIND, or the wind triangle of the telemetry
  (`companion.control.wind`); the own state and the whole tree are propagated with
  its drift;
* with an ``airspace`` in the scenario the plan keeps its hard constraints
  (`companion.control.safety`); a plan for which no sequence was safe is a conflict,
  logged and counted (``plan_conflicts``), and one the safety filter had to replace is
  counted ``plans_substituted``. The plan shared is the ground track, about every
  second, so that a peer interpolating it does not cut the turns into chords.

A request is a frozen value, so the daemon solves it in a worker thread while its main
thread keeps commanding; a plan that finishes after its tick has passed is discarded
(counted late).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from companion.comms.network import Obstructing
from companion.control.planners import Planner, PlanResult
from companion.control.planners.base import Budget, make_result
from companion.control.planning import (
    PlanInputs,
    UavTrack,
    build_problem,
    horizon_times_s,
    plan_step,
)
from protocol.messages import Plan
from protocol.scenario import Scenario

__all__ = ["Clock", "PlanRequest", "scenario_inputs", "PlanOutcome", "PlanOutput",
           "StepOutput", "solve", "known_outcome", "warm_up_request", "plan_message"]

Clock = Callable[[], float]


@dataclass(frozen=True, eq=False)
class PlanRequest:
    """One plan to solve, fixed when it is prepared (safe to solve in a thread): the
    planner and its `PlanInputs`, when they were taken, and which ground vehicles they
    hold."""

    planner: Planner
    inputs: PlanInputs
    stamp_s: float  # when it was prepared
    ground_ids: tuple[str, ...]  # the vehicles of inputs.ground_enu_m, in order

    @property
    def plan_for_s(self) -> float:
        """t_0 of the horizon: the tick whose command this plans."""
        return self.inputs.plan_for_s

    @property
    def peer_ids(self) -> tuple[int, ...]:
        return tuple(self.inputs.peer_ids or ())


def scenario_inputs(scenario: Scenario, uav_id: int, **inputs) -> PlanInputs:
    """`PlanInputs` with the scenario's part (W_d, radio, fleet, planner, airspace)."""
    return PlanInputs(desired_weight=scenario.desired_weight, radio=scenario.radio,
                      fleet=scenario.fleet, planner=scenario.planner,
                      airspace=scenario.airspace, own_id=uav_id, **inputs)


def warm_up_request(scenario: Scenario, uav_id: int, planner: Planner,
                    obstruction: Obstructing | None) -> PlanRequest:
    """A plan from the scenario's start positions, to compile the kernels before flight.

    The other UAVs of the scenario, if any, are held at their start points.
    """
    uav = scenario.uav(uav_id)
    times = horizon_times_s(scenario.planner, 0.0)
    g = np.array([gs.position_m for gs in scenario.ground], dtype=np.float64).reshape(-1, 3)
    others = [u for u in scenario.uavs if u.id != uav_id]
    tracks = tuple(UavTrack(np.array([0.0]), np.array([u.position_m], dtype=np.float64))
                   for u in others)
    inputs = scenario_inputs(
        scenario, uav_id,
        own_state_enu=np.array([uav.position_m[0], uav.position_m[1], uav.heading_rad, 0.0]),
        previous_command_rad_s=0.0, altitude_m=float(uav.position_m[2]),
        ground_enu_m=np.repeat(g[None], len(times), axis=0), peer_tracks=tracks,
        peer_ids=tuple(u.id for u in others), plan_for_s=0.0, obstruction=obstruction)
    return PlanRequest(planner, inputs, 0.0, tuple(gs.id for gs in scenario.ground))


@dataclass(frozen=True, eq=False)
class PlanOutcome:
    result: PlanResult
    beta: int


def solve(request: PlanRequest, rng: np.random.Generator, *, budget_s: float | None,
          clock: Clock) -> PlanOutcome:
    """One planner call for ``request`` (`companion.control.planning.plan_step`); pure."""
    problem, result = plan_step(request.planner, request.inputs, rng, budget_s=budget_s,
                                clock=clock)
    return PlanOutcome(result, int(problem.beta))


def known_outcome(request: PlanRequest, planner: str, commands_rad_s: Sequence[float], *,
                  stop_reason: str, evaluations: int, safety: str, wall_time_s: float
                  ) -> PlanOutcome:
    """The outcome of ``request`` whose answer is already known (a flight record's): the
    command sequence scored on the request's problem, as the planner's own answer is
    (`make_result`), with the recorded stop reason, count, safety state and time."""
    problem = build_problem(request.inputs)
    levels = np.array([problem.grid.level_of(u) for u in commands_rad_s], dtype=np.int64)
    result = make_result(planner, problem, levels, evaluations, Budget(None, lambda: 0.0),
                         stop_reason)
    return PlanOutcome(replace(result, safety=safety, wall_time_s=float(wall_time_s)),
                       int(problem.beta))


@dataclass(frozen=True, eq=False)
class PlanOutput:
    """The result of accepting one plan: the message to publish and its log fields."""

    request: PlanRequest
    result: PlanResult | None
    beta: int | None
    plan: Plan | None  # the message (None when the plan failed or came late)
    payload: bytes | None
    key: str
    status: str  # "ok" | "late" | "error"
    error: str = ""

    @property
    def fields(self) -> dict[str, object]:
        r = self.result
        return {
            "status": self.status,
            "planner": self.request.planner.name,
            "cost": None if r is None else r.cost,
            "beta": self.beta,
            "plan_time_s": None if r is None else r.wall_time_s,
            "stop_reason": None if r is None else r.stop_reason,
            "evaluations": None if r is None else r.evaluations,
            "tracks": len(self.request.ground_ids),
            "peers": len(self.request.peer_ids),
            "safety": None if r is None else r.safety,
        }


@dataclass(frozen=True, eq=False)
class StepOutput:
    requests: list  # MAVLink requests from `poll`, to send before the command
    tick: object  # companion.core.commanding.TickCommand
    plan: PlanOutput | None



def plan_message(uav_id: int, result: PlanResult, beta: int, metric: str, seq: int,
                 stamp_s: float) -> Plan:
    """The Plan to share: the ground track (about every second) when the planner gave
    one, else the horizon points."""
    times, positions = (result.track_times_s, result.track_positions_m) \
        if len(result.track_times_s) else (result.times_s, result.positions_m)
    return Plan(
        uav_id=uav_id,
        times_s=tuple(float(x) for x in times),
        positions_m=tuple(tuple(float(c) for c in p) for p in positions),
        commands_rad_s=tuple(float(u) for u in result.commands_rad_s),
        cost=float(result.cost), metric=metric, beta=int(beta), seq=seq,
        stamp_s=float(stamp_s))
