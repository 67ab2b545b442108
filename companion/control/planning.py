"""One control step of one UAV from plain inputs: the planning problem, then the plan.

Theory of operation. The decentralised scheme (end of Sec. 4.2.4, PAPER-NOTES):
each UAV plans only its own commands. At a control step at time ``now_s`` it needs

- its own state (x, y, psi, omega) and the command executed in the previous step;
- the ground vehicles at the N + 1 horizon times t_k = now_s + (0, cumsum of the
  horizon steps) — the tracker's predictions (`horizon_times_s` gives the times);
- the other UAVs' latest shared predicted trajectories (`UavTrack`: times and
  positions), which `track_positions_m` interpolates linearly to this UAV's horizon
  times. Before a track's first time or after its last the UAV is held at that end
  point: a shared plan is at most one control period old, so the gap is short, and
  holding never invents a turn the other UAV did not announce.

`PlanInputs` holds every input of one plan; `build_problem` assembles its node arrays
in the order [other UAVs..., ground...] behind this UAV and builds the
`PlanningProblem`; `plan_step` adds the planner call,
so a daemon or a fast-time simulator makes one call per UAV per control step. With an
``airspace`` it also builds the hard constraints (`companion.control.safety`): the other UAVs'
tracks, at the separation each is owed (right of way by id), and the turn-back margin
for the current wind.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion.comms.network import Obstructing
from companion.comms.radio import NodeRadios
from companion.control.nmpc_cost import PlanningProblem, horizon_offsets_s
from companion.control.planners.base import Clock, Planner, PlanResult
from companion.control.safety import (
    Constraints,
    OwnPlan,
    PeerTrack,
    required_separation_m,
    turn_back_margin_m,
)
from protocol.airspace import Airspace
from protocol.params import FleetParams, PlannerParams, RadioParams

__all__ = ["UavTrack", "PlanInputs", "horizon_times_s", "track_positions_m",
           "build_constraints", "build_problem", "plan_step"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class UavTrack:
    """A UAV's shared predicted trajectory: strictly increasing ``times_s`` (T,) and
    ``positions_m`` (T, 3) ENU."""

    times_s: np.ndarray
    positions_m: np.ndarray

    def __post_init__(self) -> None:
        t = np.asarray(self.times_s, dtype=np.float64)
        p = np.asarray(self.positions_m, dtype=np.float64)
        # Array methods, not np.all / np.diff: a track is checked at every plan.
        if t.ndim != 1 or t.size == 0 or not np.isfinite(t).all():
            raise ValueError(f"times_s: expected a non-empty 1-D array of finite times, got "
                             f"shape {t.shape}")
        if (t[1:] <= t[:-1]).any():  # finite times: t_{i+1} - t_i <= 0 exactly when this
            raise ValueError("times_s: must be strictly increasing")
        if p.shape != (t.size, 3) or not np.isfinite(p).all():
            raise ValueError(f"positions_m: expected ({t.size}, 3) finite positions, got "
                             f"shape {p.shape}")
        object.__setattr__(self, "times_s", t)
        object.__setattr__(self, "positions_m", p)


def horizon_times_s(planner: PlannerParams, now_s: float) -> np.ndarray:
    """The N + 1 absolute horizon times t_0 = now_s, ..., t_N."""
    return float(now_s) + horizon_offsets_s(planner)


def track_positions_m(track: UavTrack, query_s: np.ndarray) -> np.ndarray:
    """(Q, 3) positions of ``track`` at ``query_s``: linear inside, held beyond its ends."""
    q = np.asarray(query_s, dtype=np.float64)
    return np.column_stack([np.interp(q, track.times_s, track.positions_m[:, a])
                            for a in range(3)])


def _ground(ground_enu_m: object, n_points: int, ground_height_m: float | None) -> np.ndarray:
    g = np.asarray(ground_enu_m, dtype=np.float64)
    if g.ndim != 3 or g.shape[0] != n_points or g.shape[2] not in (2, 3):
        raise ValueError(f"ground_enu_m: expected shape ({n_points}, m, 2) or ({n_points}, "
                         f"m, 3), one row per horizon time, got {g.shape}")
    if g.shape[2] == 2:
        if ground_height_m is None:
            raise ValueError("ground_height_m: needed when ground_enu_m has no z column")
        g = np.concatenate([g, np.full(g.shape[:2] + (1,), float(ground_height_m))], axis=2)
    if not np.isfinite(g).all():
        raise ValueError("ground_enu_m: every coordinate must be finite (no NaN or inf)")
    return g


def build_constraints(
    airspace: Airspace,
    *,
    own_id: int,
    altitude_m: float,
    other_ids: Sequence[int],
    other_tracks: Sequence[UavTrack],
    fleet: FleetParams,
    planner: PlannerParams,
    wind_enu_m_s: Sequence[float] = (0.0, 0.0),
    own_plan: OwnPlan | None = None,
) -> Constraints:
    """The airspace constraints of one UAV's problem (`companion.control.safety`)."""
    if len(other_ids) != len(other_tracks):
        raise ValueError(f"other_ids: expected {len(other_tracks)} ids (one per track), got "
                         f"{len(other_ids)}")
    peers = [PeerTrack(tr.times_s, tr.positions_m,
                       required_separation_m(airspace, planner, own_id, int(i)))
             for i, tr in zip(other_ids, other_tracks, strict=True)]
    return Constraints(airspace, altitude_m=altitude_m, peers=peers,
                       margin_m=turn_back_margin_m(fleet, wind_enu_m_s), own_plan=own_plan,
                       replan_levels=planner.replan_levels)


@dataclass(frozen=True, eq=False)
class PlanInputs:
    """Every input of one UAV's plan, in the scenario's local ENU frame (x east, y north,
    z up; metres, radians, seconds). The core fills it (`companion.core.plan_cycle`),
    `build_problem` turns it into the `PlanningProblem`.

    ``ground_enu_m`` is (N + 1, m, 3), or (N + 1, m, 2) with ``ground_height_m``, at
    `horizon_times_s` (planner, plan_for_s). ``radios`` (optional) lists the radios in
    node order [this UAV, peers in ``peer_tracks`` order, ground vehicles]. With an
    ``airspace``, ``own_id`` and ``peer_ids`` (one per track; default: all with the right
    of way over us) set who gives way. ``wind_enu_m_s`` is the wind estimate.
    ``own_plan`` is this UAV's latest shared plan, which a new one keeps consistent with
    (`companion.control.safety`, "Plan consistency").
    """

    own_state_enu: np.ndarray  # (4,) x_m, y_m, psi_rad (ENU heading), omega_rad_s
    previous_command_rad_s: float  # u_{-1} of Eqs. 29 and 33
    altitude_m: float
    ground_enu_m: np.ndarray  # the ground vehicles at the horizon times
    desired_weight: float  # W_d
    radio: RadioParams
    fleet: FleetParams
    planner: PlannerParams
    peer_tracks: Sequence[UavTrack] = ()
    peer_ids: Sequence[int] | None = None
    plan_for_s: float = 0.0  # t_0 of the horizon
    obstruction: Obstructing | None = None
    ground_height_m: float | None = None
    radios: NodeRadios | None = None
    beta: int | None = None
    airspace: Airspace | None = None
    own_id: int = 0
    wind_enu_m_s: Sequence[float] = (0.0, 0.0)
    own_plan: OwnPlan | None = None


def build_problem(inputs: PlanInputs) -> PlanningProblem:
    """The `PlanningProblem` of one UAV's ``inputs`` at ``inputs.plan_for_s``."""
    i = inputs
    times = horizon_times_s(i.planner, i.plan_for_s)
    ground = _ground(i.ground_enu_m, len(times), i.ground_height_m)
    for k, tr in enumerate(i.peer_tracks):
        if not isinstance(tr, UavTrack):
            raise ValueError(f"peer_tracks[{k}]: expected a UavTrack, got {type(tr).__name__}")
    others = np.stack([track_positions_m(tr, times) for tr in i.peer_tracks], axis=1) \
        if i.peer_tracks else np.zeros((len(times), 0, 3))
    fixed = np.concatenate([others, ground], axis=1)
    is_uav = np.concatenate([np.ones(len(i.peer_tracks), dtype=np.bool_),
                             np.zeros(ground.shape[1], dtype=np.bool_)])
    constraints = None
    if i.airspace is not None:
        ids = i.peer_ids if i.peer_ids is not None else [-1] * len(i.peer_tracks)
        constraints = build_constraints(
            i.airspace, own_id=i.own_id, altitude_m=i.altitude_m, other_ids=ids,
            other_tracks=i.peer_tracks, fleet=i.fleet, planner=i.planner,
            wind_enu_m_s=i.wind_enu_m_s, own_plan=i.own_plan)
    wind = (float(i.wind_enu_m_s[0]), float(i.wind_enu_m_s[1]))
    return PlanningProblem(
        i.own_state_enu, i.previous_command_rad_s, fixed, is_uav, i.desired_weight,
        altitude_m=i.altitude_m, radio=i.radio, fleet=i.fleet, planner=i.planner,
        obstruction=i.obstruction, radios=i.radios, beta=i.beta, now_s=i.plan_for_s,
        constraints=constraints, wind_enu_m_s=wind,
    )


def plan_step(
    planner_impl: Planner,
    inputs: PlanInputs,
    rng: np.random.Generator | None = None,
    *,
    budget_s: float | None = None,
    clock: Clock = time.perf_counter,
) -> tuple[PlanningProblem, PlanResult]:
    """`build_problem` (``inputs``) then ``planner_impl.plan``; returns both.

    ``budget_s`` covers the whole step: the planner gets what the build left of it.
    """
    start = clock()
    problem = build_problem(inputs)
    remaining = None if budget_s is None else max(0.0, budget_s - (clock() - start))
    result = planner_impl.plan(problem, rng, budget_s=remaining, clock=clock)
    log.debug("plan_step: %s -> u0=%s in %.3g s", planner_impl.name, result.command_rad_s,
              clock() - start)
    return problem, result
