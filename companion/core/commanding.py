"""The command policy: the ONE turn command of each tick, and PX4's stream between ticks.

The command sent at t_k was planned during period k-1 for the state predicted forward
to t_k. At t_k `Commanding.begin_tick` sends the pending command if it was planned for
this tick. Otherwise (the plan overran, or the tick before was missed) the latest
plan's own continuation stands in: the command its sequence holds at t_k, for at most
``fallback_horizon_s`` after the tick that plan was made for. Failing that, nothing is
sent ("withheld"): a planner that has stopped producing plans (hung, crashed, starved)
must not keep the aircraft on stale commands, so the companion falls silent on the
command channel while its heartbeats go on, and the autopilot's own GUIDED timeout
takes over (ArduPlane loiters; the stand-in switches to LOITER). The one exception is
startup: before the first plan ever, the hold command (the measured turn rate snapped
to the command grid) stands in, for at most ``startup_hold_s`` after commanding
starts. After a lapse in GUIDED, ArduPlane loiters about its old guided point: the
point is moved to here before the next command. PX4 (OFFBOARD) gets the tick's
setpoint again from fresh telemetry at ``setpoint_rate_hz`` until the next tick.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from companion.autopilot.setup import AutopilotProfile, AutopilotSetup, CommandEncoder
from companion.control.command_grid import CommandGrid
from companion.core.counters import Counters, Warnings
from companion.core.link_supervisor import LinkState, LinkSupervisor
from companion.core.own_state import CommandHistory
from companion.core.policy import CorePolicy
from protocol.telemetry import AircraftTelemetry

__all__ = ["TickCommand", "command_at", "Commanding"]

log = logging.getLogger("companion.core")  # one logger for the whole core


def command_at(times_s: np.ndarray, commands_rad_s: np.ndarray, at_s: float) -> float | None:
    """The command a plan holds at ``at_s`` (command k over [t_k, t_{k+1})), None outside."""
    k = int(np.searchsorted(times_s, at_s, side="right")) - 1
    if k < 0 or k >= len(commands_rad_s):
        return None
    return float(commands_rad_s[k])



@dataclass(frozen=True, eq=False)
class TickCommand:
    """What one tick sends: at most one turn command."""

    tick_s: float
    command_rad_s: float | None  # None: nothing sent this tick
    source: str  # "plan" | "fallback" | "hold" | "withheld" (no fresh plan) | "none"
    message: object | None  # the SET_ATTITUDE_TARGET, or None
    link_state: LinkState
    # The plan behind a "plan" or "fallback" command (companion.core.plan_cycle.PlanOutput).
    plan: object | None = None
    # Sent just before ``message``: after a lapse, ArduPlane's guided point moved to here.
    before: tuple = ()


class Commanding:
    """The command policy of one UAV (module docstring): what each tick sends."""

    def __init__(self, policy: CorePolicy, period_s: float, grid: CommandGrid,
                 supervisor: LinkSupervisor, setup: AutopilotSetup, encoder: CommandEncoder,
                 profile: AutopilotProfile, counters: Counters, warn: Warnings,
                 start_s: float) -> None:
        self.policy = policy
        self.period_s = period_s
        self.grid = grid
        self.supervisor = supervisor
        self.setup = setup
        self.commands = encoder
        self.profile = profile
        self.counters = counters
        self._warn = warn
        self.start_s = start_s
        self.sent = CommandHistory()
        self.pending = None  # PlanOutput planned for the next tick
        self.latest = None  # the newest accepted PlanOutput
        self.last_tick_s: float | None = None
        self._stream: tuple[float, float] | None = None  # (tick, u) being streamed (px4)
        self._next_setpoint_s = math.inf
        self._stream_since_s = math.inf  # when the current run of setpoints began
        self._hold_since_s: float | None = None  # first startup-hold tick

    def streamed_for_s(self, now_s: float) -> float | None:
        """How long setpoints have streamed without a break (None: not streaming)."""
        return None if self._stream is None else now_s - self._stream_since_s

    def _turn_message(self, u: float, at_s: float, telemetry: AircraftTelemetry):
        boot_ms = max(0, int(round((at_s - self.start_s) * 1e3)))
        return self.commands.message(u, telemetry, at_s, boot_ms)

    def begin_tick(self, tick_s: float, telemetry: AircraftTelemetry) -> TickCommand:
        """The one command of the tick at ``tick_s`` (send it at once)."""
        self.counters.ticks += 1
        self.last_tick_s = tick_s
        streaming, self._stream = self._stream, None
        pending, self.pending = self.pending, None
        state = self.supervisor.state
        if not self.supervisor.commanding:
            return TickCommand(tick_s, None, "none", None, state)
        tol = 0.25 * self.period_s
        u: float | None = None
        source, plan = "none", None
        if pending is not None and abs(pending.request.plan_for_s - tick_s) <= tol:
            u, source, plan = pending.result.command_rad_s, "plan", pending
        elif self.fallback_ok(tick_s):
            r = self.latest.result
            u = command_at(r.times_s, r.commands_rad_s, tick_s)
            if u is not None:
                source, plan = "fallback", self.latest
        if u is None and self.startup_hold_ok(tick_s) and \
                telemetry.turn_rate_rad_s is not None:
            if self._hold_since_s is None:
                self._hold_since_s = tick_s
            u = float(self.grid.to_rad_s(self.grid.snap(telemetry.turn_rate_rad_s)))
            source = "hold"
        if u is None:
            if self.latest is not None or self._hold_since_s is not None:
                self.counters.commands_withheld += 1
                self._warn.warn("withheld", tick_s, "no fresh plan (%s): turn commands "
                                "withheld, the autopilot's GUIDED timeout takes over",
                                "none yet" if self.latest is None else
                                f"the latest is {tick_s - self.latest.request.plan_for_s:.1f}"
                                " s old")
                return TickCommand(tick_s, None, "withheld", None, state)
            return TickCommand(tick_s, None, "none", None, state)
        if streaming is None:  # commanding (re)starts: a bumpless energy loop (px4)
            self.commands.engage(self.setup.thrust_trim)
            self._stream_since_s = tick_s
        before = ()
        if self.supervisor.lapsed:  # ArduPlane loiters far away: its guided point to here
            reposition = self.setup.reposition_here(telemetry)
            if reposition is not None:
                self.counters.repositions += 1
                before = (reposition,)
            self.supervisor.resume()
        msg = self._turn_message(u, tick_s, telemetry)
        self._stream = (tick_s, u)
        self._next_setpoint_s = tick_s + 1.0 / self.policy.setpoint_rate_hz
        self.sent.add(tick_s, u)
        c = self.counters
        c.commands_sent += 1
        if source == "plan":
            c.commands_planned += 1
        elif source == "fallback":
            c.commands_fallback += 1
        else:
            c.commands_hold += 1
        return TickCommand(tick_s, u, source, msg, state, plan, before)

    def stream_setpoint(self, now_s: float, telemetry: AircraftTelemetry) -> list:
        """PX4: the setpoint of the tick's command again, from fresh telemetry, on a grid
        of 1 / setpoint_rate_hz after the tick, until the next tick."""
        if self._stream is None or not self.profile.streams or \
                not self.supervisor.commanding:
            return []
        tick_s, u = self._stream
        if now_s - tick_s > 1.25 * self.period_s:  # the next tick sent nothing
            self._stream = None
            return []
        if now_s < self._next_setpoint_s:
            return []
        step = 1.0 / self.policy.setpoint_rate_hz
        self._next_setpoint_s += step * (math.floor((now_s - self._next_setpoint_s) / step) + 1)
        if abs(now_s - (tick_s + self.period_s)) < 0.5 * step:
            return []  # the next tick is due: it sends the new command
        self.counters.setpoints_streamed += 1
        return [self._turn_message(u, now_s, telemetry)]

    @property
    def next_setpoint_s(self) -> float:
        """When `poll` next streams a setpoint (inf when it does not stream)."""
        if self._stream is None or not self.profile.streams or not self.supervisor.commanding:
            return math.inf
        return self._next_setpoint_s

    def fallback_ok(self, at_s: float) -> bool:
        latest = self.latest
        return latest is not None and latest.result is not None and \
            at_s - latest.request.plan_for_s <= self.policy.fallback_horizon_s + 1e-9

    def startup_hold_ok(self, at_s: float) -> bool:
        return self.latest is None and (self._hold_since_s is None or
                                         at_s - self._hold_since_s <= self.policy.startup_hold_s)

    def can_command(self, now_s: float) -> bool:
        """Whether the next tick after ``now_s`` would have a command to send."""
        at_s = now_s + self.period_s
        return self.pending is not None or self.fallback_ok(now_s) or \
            self.startup_hold_ok(at_s)
