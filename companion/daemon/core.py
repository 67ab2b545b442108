"""The companion's pure core: values in, values out; no sockets, no clocks, no threads.

Theory of operation. One `CompanionCore` per UAV holds everything the daemon knows:
the ground tracks (Kalman tracker, Sec. 4.2.2), the peers' latest shared plans, the
autopilot's telemetry and the state of the link to it. The service feeds it inputs
with the time they arrived, ``now_s`` (UNIX seconds on the service's steady clock),
and sends what it returns:

    on_fix(key, payload, now_s)             GroundFix -> ENU (scenario origin) -> tracker
    on_peer_plan(key, payload, now_s)       a peer's Plan -> its predicted trajectory
    on_peer_liveliness(key, alive, now_s)   a peer's token appeared / was withdrawn
    on_telemetry(msg, now_s)                MAVLink -> protocol.telemetry snapshot
    poll(now_s)                  -> MAVLink requests due (GUIDED, stream intervals)
    begin_tick(tick_s)           -> the ONE turn command of the tick at tick_s
    prepare_plan(for_s, now_s)   -> a PlanRequest: every input of the next plan, frozen
    solve(request, ...)          -> the planner's answer (pure; the service runs it in a
                                    worker thread so that no command is ever late)
    accept_plan(request, ...)    -> the Plan message to publish, and the pending command
    step(now_s, budget_s, clock) -> all of the above at once (tests, fast time)
    report(now_s, tick, extra)   -> the CompanionReport of this tick (its counters, the
                                    peers of the latest plan request, the link state)

The pipeline. The control period T (scenario planner.control_period_s) defines the
ticks t_k. The command sent at t_k was planned during period k-1 for the state
predicted forward to t_k; planning for t_{k+1} starts right after the send:

* the own state at t_{k+1} is the latest telemetry propagated through Eq. 18
  (`companion.control.fixed_wing.advance`) with the commands in effect: the one sent before
  the telemetry's stamp, then each later one from its tick time (`predict_own_state`).
  Outside GUIDED the autopilot flies its own guidance, so the measured turn rate is
  held instead. The attitude (heading, turn rate) and the position come in different
  messages: the heading is carried to the position's stamp by psi += omega dt first;
* u_{-1} of Eqs. 29 and 33 is the command sent at t_k (the one in effect just before
  t_{k+1}); before any command it is the measured turn rate snapped to the grid;
* ground vehicles are the tracker's predictions at the horizon times t_{k+1} + (0,
  cumsum of the horizon steps) (Sec. 4.2.4, PAPER-NOTES);
* peers are their latest plans, interpolated to those times by
  `companion.control.planning`; a plan that ends before the horizon does is first extended
  along its last segment (constant velocity, `extend_track`): a plan is at most
  ``peer_timeout_s`` old, so the extension is short, and it keeps the peer moving
  instead of parking it. A one-point plan is held. A peer whose plan has gone stale
  but whose token is alive and whose UavState (its telemetry) is fresh is flown on
  from that state along its current circle (`circle_track`): still an obstacle to
  keep separated from, and still a relay;
* the wind is the autopilot's WIND, or the wind triangle of the telemetry
  (`companion.control.wind`); the own state and the whole tree are propagated with its drift;
* with an ``airspace`` in the scenario the plan keeps its hard constraints
  (`companion.control.safety`); a plan for which no sequence was safe is a conflict, logged
  and counted (``plan_conflicts``), and one the safety filter had to replace is
  counted ``plans_substituted``. The plan shared is the ground track, about every
  second, so that a peer interpolating it does not cut the turns into chords.

At t_{k+1} `begin_tick` sends the pending command if it was planned for this tick.
Otherwise (the plan overran, or the tick before was missed) the latest plan's own
continuation stands in: the command its sequence holds at t_{k+1}, for at most
``fallback_horizon_s`` after the tick that plan was made for. Failing that, nothing
is sent ("withheld"): a planner that has stopped producing plans (hung, crashed,
starved) must not keep the aircraft on stale commands, so the companion falls silent
on the command channel while its heartbeats go on, and the autopilot's own GUIDED
timeout takes over (ArduPlane loiters; the stand-in switches to LOITER). The one
exception is startup: before the first plan ever, the hold command (the measured
turn rate snapped to the command grid) stands in, for at most ``startup_hold_s``
after commanding starts. A plan that finishes after its tick has passed is discarded
(counted late).

Autopilot supervision (`LinkSupervisor`). Commanding needs a fresh autopilot heartbeat
(at most ``heartbeat_timeout_s`` old):

    WAITING   no heartbeat yet; nothing is commanded
    ENGAGING  heartbeat fresh, not in GUIDED: GUIDED is requested every guided_retry_s
              and turn commands are already streamed (PX4 accepts OFFBOARD only while
              setpoints arrive; ArduPlane ignores them outside GUIDED)
    ENGAGED   in GUIDED: commanding
    YIELDED   the autopilot left GUIDED on its own (pilot, ground station, its
              failsafe) while we were commanding: hands off, no commands, no requests
    LOST      heartbeat silent: commands stop (logged once)

Policy: GUIDED is requested only when commanding starts or resumes: at startup, when
the heartbeat returns after a loss that began while we were engaging or engaged, and
when the autopilot left GUIDED after our own commands had stopped for more than
1.5 control periods (its GUIDED timeout or heartbeat failsafe answering our own
outage: withheld commands, a stalled process). A mode change made while we were
commanding is the operator's or the autopilot's decision and is respected; YIELDED
ends when the autopilot is put back in GUIDED. GUIDED is requested only while a
command can follow at the next tick (a fresh plan, its fallback, or the startup
hold): after a planner outage the companion takes the aircraft back only once it
plans again. Stream intervals (SET_MESSAGE_INTERVAL) are requested on every
(re)connection and again while the position or attitude stays missing.

Inputs are checked, never trusted: malformed payloads (MessageError), keys that do not
match the payload, and replayed or old sequence numbers (`SequenceGuard`) are counted,
logged at most once per ``invalid_log_interval_s`` per kind, and dropped; nothing
already received is lost. On top of the schema (`protocol.messages`):

* a payload the bus did not copy because it was too large (`Oversized`) is invalid;
* time: a fix is taken only if its stamp lies within the tracker's ``dead_timeout_s``
  of its arrival, a plan only if its stamp lies within ``peer_timeout_s`` and its
  trajectory overlaps [now - peer_timeout_s, now + peer_timeout_s] (counted
  ``*_misdated``). An older input would be expired at once; a stamp further ahead is a
  broken clock or a forgery, and the sequence guard would otherwise refuse the
  sender's genuine inputs until that time. The window bounds such a lock-out to one
  timeout, after which the track or peer would have been dropped anyway;
* space: a fix whose ENU position lies beyond `protocol.messages.MAX_COORD_M` of the
  origin is invalid (no relay mission spans 1000 km), and at most
  max(tracker ``max_tracks``, the scenario's vehicle count) tracks are held: a fix of a
  new vehicle beyond that is refused (``fixes_refused``), so a flood of forged ids
  cannot grow the planning problem or the per-sender tables;
* identity: plans and liveliness tokens count only from the scenario's UAVs (a
  companion will not start with an id outside it); others are ``plans_foreign`` or
  ``liveliness_invalid``.

Only finite numbers pass these checks, so the planner's inputs stay finite. Routine
events that a sender can repeat at will (a peer's token coming and going, a sender
restarting its sequence) are logged like warnings: at most once per interval each.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, fields
from enum import StrEnum
from functools import cached_property

import numpy as np

from companion.autopilot.setup import (
    AutopilotSetup,
    CommandEncoder,
    ardupilot_mode_name,
    profile_of,
)
from companion.comms.network import Obstructing
from companion.control.command_grid import CommandGrid
from companion.control.fixed_wing import advance
from companion.control.planners import Planner, PlanResult, make_planner
from companion.control.planning import UavTrack, horizon_times_s, plan_step
from companion.control.wind import WindEstimator
from companion.daemon.config import CompanionConfig
from companion.tracking.tracker import FixStatus, Tracker
from protocol import keys
from protocol.errors import MessageError, fmt_value
from protocol.geodesy import enu_from_geodetic, enu_point
from protocol.mavlink_commands import (
    PlaneMode,
    mavlink2,
    set_message_interval,
    set_mode,
)
from protocol.messages import (
    MAX_COORD_M,
    CompanionReport,
    GroundFix,
    Oversized,
    Plan,
    UavState,
    decode_as,
    encode,
)
from protocol.params import FleetParams
from protocol.scenario import Scenario
from protocol.telemetry import AircraftTelemetry, wrap_pi

__all__ = [
    "Counters",
    "SequenceGuard",
    "LinkState",
    "LinkSupervisor",
    "predict_own_state",
    "extend_track",
    "circle_track",
    "command_at",
    "PlanRequest",
    "PlanOutcome",
    "TickCommand",
    "PlanOutput",
    "StepOutput",
    "solve",
    "warm_up_request",
    "CompanionCore",
]

log = logging.getLogger(__name__)

Clock = Callable[[], float]


@dataclass
class Counters:
    """Event counts of one companion (logged periodically and at shutdown)."""

    fixes_received: int = 0
    fixes_accepted: int = 0  # entered a filter (created, updated, re-initialised)
    fixes_rejected: int = 0  # failed the tracker's gate
    fixes_invalid: int = 0  # malformed payload, key / id mismatch, bad values
    fixes_duplicate: int = 0  # a stamp the track already has
    fixes_out_of_order: int = 0  # older than the tracker's reorder buffer
    fixes_reordered: int = 0  # late but inserted in order (also counted accepted or rejected)
    fixes_replayed: int = 0  # sequence number not newer than the sender's last
    fixes_misdated: int = 0  # stamp outside dead_timeout_s of the arrival time
    fixes_refused: int = 0  # a new vehicle while the track table is full
    plans_received: int = 0
    plans_used: int = 0  # stored as the peer's latest trajectory
    plans_own: int = 0  # our own plans echoed back by the bus
    plans_dropped: int = 0  # from a peer whose token was withdrawn
    plans_invalid: int = 0
    plans_replayed: int = 0
    plans_misdated: int = 0  # stamp or trajectory outside peer_timeout_s of the arrival
    plans_foreign: int = 0  # from a UAV id that is not in the scenario
    states_received: int = 0  # peers' UavState (their telemetry)
    states_invalid: int = 0
    peers_extrapolated: int = 0  # plans made with a stale peer flown on from its state
    peers_dropped: int = 0  # on token withdrawal or plan timeout
    liveliness_invalid: int = 0
    telemetry_invalid: int = 0
    ticks: int = 0
    missed_ticks: int = 0
    commands_sent: int = 0
    commands_planned: int = 0
    commands_fallback: int = 0
    commands_hold: int = 0
    commands_withheld: int = 0  # commanding ticks without a fresh plan: nothing sent
    plans_made: int = 0
    plans_late: int = 0  # finished after their tick had passed: discarded
    plans_deadline: int = 0  # the planner stopped at its deadline
    plan_errors: int = 0
    plan_conflicts: int = 0  # no safe sequence: the least unsafe one was flown
    plans_substituted: int = 0  # the planner's answer was unsafe: the nearest safe one
    mode_requests: int = 0
    stream_requests: int = 0
    setpoints_streamed: int = 0  # px4: setpoints between ticks
    repositions: int = 0  # ardupilot: the guided point moved to here after a lapse

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


class SequenceGuard:
    """Per sender: the last seq, the newest stamp and the stamp of its last restart.

    A message is new when its seq is above the sender's last and it is not older than
    the sender's last restart. A seq at or below the last one with a stamp newer than
    any seen from that sender is a restart (sequence numbers start again at 0): it is
    accepted, and from then on anything stamped before it belongs to the sender's
    previous run. Everything else is a replay or an old message.
    """

    NEW, RESTART, REPLAY = "new", "restart", "replay"

    def __init__(self) -> None:
        # sender -> (last seq, newest stamp, stamp of the last restart)
        self._last: dict[str, tuple[int, float, float]] = {}

    def check(self, sender: str, seq: int, stamp_s: float) -> str:
        last = self._last.get(sender)
        if last is None:
            self._last[sender] = (seq, stamp_s, -math.inf)
            return self.NEW
        last_seq, newest_s, epoch_s = last
        if seq > last_seq and stamp_s >= epoch_s:
            self._last[sender] = (seq, max(stamp_s, newest_s), epoch_s)
            return self.NEW
        if stamp_s > newest_s:
            self._last[sender] = (seq, stamp_s, stamp_s)
            return self.RESTART
        return self.REPLAY

    def __len__(self) -> int:
        return len(self._last)

    def forget_all_but(self, keep) -> None:
        """Drop every sender not in ``keep`` (senders whose inputs can no longer matter)."""
        self._last = {k: v for k, v in self._last.items() if k in keep}


class _Warnings:
    """At most one line per kind per interval; the next one says how many were held.

    ``level`` is WARNING by default; routine events that a sender can repeat at will
    are rate-limited the same way at INFO.
    """

    def __init__(self, interval_s: float) -> None:
        self.interval_s = interval_s
        self._last: dict[str, float] = {}
        self._held: dict[str, int] = {}

    def warn(self, kind: str, now_s: float, message: str, *args: object,
             level: int = logging.WARNING) -> None:
        last = self._last.get(kind)
        if last is not None and now_s - last < self.interval_s:
            self._held[kind] = self._held.get(kind, 0) + 1
            return
        held = self._held.pop(kind, 0)
        self._last[kind] = now_s
        noun = "warning" if level >= logging.WARNING else "message"
        if held:
            log.log(level, message + f" (%d more since the last such {noun})", *args, held)
        else:
            log.log(level, message, *args)


_LOG_CHARS = 160  # longest key or error text quoted in one log line
_OUTBOX_MAX = 64  # answers to the autopilot waiting for the next poll
_STREAM_BEFORE_MODE_S = 0.2  # px4: setpoints streamed this long before OFFBOARD is asked


def _short(value: object) -> str:
    text = str(value)
    return text if len(text) <= _LOG_CHARS else text[:_LOG_CHARS - 3] + "..."


def _payload_bytes(payload: bytes | Oversized) -> bytes:
    """The payload's bytes; MessageError for one the bus did not copy (too large)."""
    if isinstance(payload, Oversized):
        raise MessageError("payload", f"too large ({payload.size_bytes} > "
                                      f"{payload.limit_bytes} bytes)")
    return payload


def _decode_uav_message(key: str, kind: str, cls, payload: bytes | Oversized):
    """A peer's Plan or UavState from its ``kind`` key; MessageError if either is wrong."""
    _, key_kind, key_id = keys.parse_key(key)
    if key_kind != kind:
        raise MessageError("key", f"not a {kind} key: {key!r}")
    msg = decode_as(cls, _payload_bytes(payload))
    if str(msg.uav_id) != key_id:
        raise MessageError("uav_id", f"{msg.uav_id} does not match the key {key!r}")
    return msg


class LinkState(StrEnum):
    WAITING = "waiting"
    ENGAGING = "engaging"
    ENGAGED = "engaged"
    YIELDED = "yielded"
    LOST = "lost"


_COMMANDING = (LinkState.ENGAGING, LinkState.ENGAGED)


class LinkSupervisor:
    """The autopilot link's state machine (module docstring); pure, time passed in."""

    REQUEST_GUIDED, REQUEST_STREAMS = "request_guided", "request_streams"
    REQUEST_SETUP = "request_setup"

    def __init__(self, *, guided_mode: int, heartbeat_timeout_s: float, guided_retry_s: float,
                 stream_retry_s: float, telemetry_timeout_s: float,
                 own_silence_s: float | None = None,
                 mode_name: Callable[[int | None], str] | None = None,
                 guided_name: str = "GUIDED") -> None:
        self.guided_mode = int(guided_mode)
        self.guided_name = guided_name
        self._mode_name_of = mode_name
        self.ready = True  # the autopilot's setup (its fence) allows commanding
        self._lapsed = False  # our commands stopped longer than the autopilot's timeout
        self._lapse_s: float | None = None
        self.heartbeat_timeout_s = heartbeat_timeout_s
        # Our commands stopped longer than this: a mode change is the autopilot's answer.
        self.own_silence_s = heartbeat_timeout_s if own_silence_s is None else own_silence_s
        self.guided_retry_s = guided_retry_s
        self.stream_retry_s = stream_retry_s
        self.telemetry_timeout_s = telemetry_timeout_s
        self.state = LinkState.WAITING
        self._before_loss = LinkState.ENGAGING
        self._next_guided_s = -math.inf
        self._last_guided_s = -math.inf  # when GUIDED was last requested
        self._last_streams_s = -math.inf
        self._last_mode: int | None = None

    @property
    def commanding(self) -> bool:
        return self.state in _COMMANDING and self.ready

    @property
    def lapsed(self) -> bool:
        """Our commands lapsed in GUIDED: the autopilot loiters about an old guided point."""
        return self._lapsed and self.state is LinkState.ENGAGED and self._lapse_s is not None

    def resume(self) -> None:
        """The guided point was moved to here: commanding goes on from a fresh point."""
        if self._lapsed:
            log.info("commanding again: the guided point moved to here first")
        self._lapsed = False

    def _mode_name(self, number: int | None) -> str:
        return (self._mode_name_of or ardupilot_mode_name)(number)

    def _enter(self, state: LinkState, now_s: float) -> None:
        if state is LinkState.ENGAGING:
            # At once, but never more often than guided_retry_s: an autopilot that keeps
            # refusing or leaving GUIDED must not be flooded with requests.
            self._next_guided_s = max(now_s, self._last_guided_s + self.guided_retry_s)
        self.state = state

    def update(self, t: AircraftTelemetry, now_s: float, last_command_s: float | None,
               can_command: bool = True, ready: bool = True,
               lapse_s: float | None = None, can_request: bool = True) -> list[str]:
        """Advance the state machine at ``now_s``; the requests to send now.

        ``can_command`` False (no command could follow at the next tick) holds back the
        GUIDED request of ENGAGING, and so does ``can_request`` False (PX4 enters OFFBOARD
        only once setpoints stream). ``ready`` False (the autopilot's fence is not
        confirmed yet) holds back GUIDED and every command. ``lapse_s`` (ArduPlane's
        GUIDED timeout): our commands silent longer than that while in GUIDED is a lapse
        (`lapsed`), after which ArduPlane loiters about its old guided point; the core
        moves that point to here before its next command (`resume`).
        """
        actions: list[str] = []
        self.ready = bool(ready)
        self._lapse_s = lapse_s
        fresh = t.heartbeat_age_s(now_s) <= self.heartbeat_timeout_s
        guided = t.mode_number == self.guided_mode
        mode = self._mode_name(t.mode_number)
        state = self.state
        if state is LinkState.WAITING:
            if fresh:
                log.info("autopilot heartbeat: system %d, mode %s", t.system_id, mode)
                self._enter(LinkState.ENGAGED if guided else LinkState.ENGAGING, now_s)
                self._lapsed = guided  # found in GUIDED: its guided point is not ours
                actions += [self.REQUEST_STREAMS, self.REQUEST_SETUP]
        elif state is LinkState.LOST:
            if fresh:
                if self._before_loss is LinkState.YIELDED and not guided:
                    nxt = LinkState.YIELDED
                else:
                    nxt = LinkState.ENGAGED if guided else LinkState.ENGAGING
                log.warning("autopilot heartbeat back (mode %s): %s", mode,
                            "commanding again" if nxt in _COMMANDING else
                            "still not in GUIDED, hands off")
                self._enter(nxt, now_s)
                actions += [self.REQUEST_STREAMS, self.REQUEST_SETUP]
        elif not fresh:
            log.warning("autopilot heartbeat lost for %.1f s: commanding stopped",
                        t.heartbeat_age_s(now_s))
            self._before_loss = state
            self._enter(LinkState.LOST, now_s)
        elif state is LinkState.ENGAGING and guided:
            log.info("autopilot in %s: commanding", mode)
            self._lapsed = False  # entering GUIDED set its guided point here
            self._enter(LinkState.ENGAGED, now_s)
        elif state is LinkState.ENGAGED and not guided:
            silent_s = math.inf if last_command_s is None else now_s - last_command_s
            if silent_s > self.own_silence_s:
                log.warning("autopilot left %s for %s after %.1f s without our commands: "
                            "%s is requested again %s", self.guided_name, mode, silent_s,
                            self.guided_name,
                            "now" if can_command else "once a fresh plan is ready")
                self._enter(LinkState.ENGAGING, now_s)
            else:
                log.warning("autopilot left %s for %s on its own: commanding stopped; "
                            "%s is not re-requested until the autopilot is put back in it",
                            self.guided_name, mode, self.guided_name)
                self._enter(LinkState.YIELDED, now_s)
        elif state is LinkState.YIELDED and guided:
            log.info("autopilot back in %s: commanding", mode)
            self._enter(LinkState.ENGAGED, now_s)
        if self._last_mode is not None and t.mode_number != self._last_mode and fresh:
            log.info("autopilot mode %s -> %s", self._mode_name(self._last_mode), mode)
        self._last_mode = t.mode_number
        if self.state is LinkState.ENGAGED and lapse_s is not None and not self._lapsed:
            silent_s = math.inf if last_command_s is None else now_s - last_command_s
            if last_command_s is not None and silent_s > lapse_s:
                self._lapsed = True
                log.warning("our commands stopped %.1f s ago (the autopilot's timeout is "
                            "%.1f s): it loiters about its guided point again", silent_s,
                            lapse_s)
        if self.state is LinkState.ENGAGING and now_s >= self._next_guided_s and can_command \
                and self.ready and can_request:
            actions.append(self.REQUEST_GUIDED)
            self._last_guided_s = now_s
            self._next_guided_s = now_s + self.guided_retry_s
        if fresh and self.state is not LinkState.WAITING:
            missing = any(s is None or now_s - s > self.telemetry_timeout_s
                          for s in (t.position_stamp_s, t.attitude_stamp_s))
            if self.REQUEST_STREAMS in actions:
                self._last_streams_s = now_s
            elif missing and now_s - self._last_streams_s >= self.stream_retry_s:
                actions.append(self.REQUEST_STREAMS)
                self._last_streams_s = now_s
        return actions


def predict_own_state(
    t: AircraftTelemetry,
    to_s: float,
    commands: Sequence[tuple[float, float]],
    fleet: FleetParams,
    *,
    obeyed: bool,
    wind_enu_m_s: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """The state (x, y, psi, omega) at ``to_s`` from the latest telemetry, Eq. 18 with
    the wind's drift.

    ``commands`` are (start_s, u) of the turn commands sent, oldest first; with
    ``obeyed`` False (the autopilot is not in GUIDED) the measured turn rate is held.
    The heading is first carried from the attitude's stamp to the position's by
    psi += omega (t_pos - t_att).
    """
    if t.pos_enu_m is None or t.heading_rad is None or t.turn_rate_rad_s is None \
            or t.position_stamp_s is None:
        raise ValueError("telemetry: needs a position, a heading and a turn rate")
    t_pos = float(t.position_stamp_s)
    t_att = float(t.attitude_stamp_s) if t.attitude_stamp_s is not None else t_pos
    omega = float(t.turn_rate_rad_s)
    psi = float(t.heading_rad) + omega * (t_pos - t_att)
    state = np.array([t.pos_enu_m[0], t.pos_enu_m[1], psi, omega], dtype=np.float64)
    if not obeyed or not commands:
        segments = [(t_pos, omega)]
    else:
        before = [c for c in commands if c[0] <= t_pos]
        later = [c for c in commands if t_pos < c[0] < to_s]
        first_u = before[-1][1] if before else omega
        segments = [(t_pos, first_u)] + list(later)
    for i, (start_s, u) in enumerate(segments):
        end_s = segments[i + 1][0] if i + 1 < len(segments) else to_s
        dt = end_s - max(start_s, t_pos)
        if dt > 1e-9:
            state = advance(state, float(u), dt, fleet, wind_enu_m_s)
    return state


_MIN_SEGMENT_S = 5e-4  # a shorter last segment gives no usable velocity


def extend_track(track: UavTrack, until_s: float) -> UavTrack:
    """``track`` with one more point at ``until_s`` along its last segment, if it ends
    before then (constant velocity). A one-point track, or one whose last segment is
    shorter than half a millisecond, is held instead."""
    t, p = track.times_s, track.positions_m
    if until_s <= t[-1] or t.size < 2 or t[-1] - t[-2] < _MIN_SEGMENT_S:
        return track
    v = (p[-1] - p[-2]) / (t[-1] - t[-2])
    end = p[-1] + v * (until_s - t[-1])
    if not np.all(np.isfinite(end)):
        return track
    return UavTrack(np.append(t, until_s), np.vstack([p, end]))


def circle_track(state: UavState, from_s: float, until_s: float, step_s: float = 1.0
                 ) -> UavTrack:
    """A peer flown on from its UavState along its current circle (a straight line at
    zero turn rate), at its ground speed, from ``from_s`` to ``until_s``:

        psi(t) = psi_0 + omega t,
        p(t) = p_0 + v (sin psi(t) - sin psi_0, cos psi_0 - cos psi(t)) / omega.
    """
    t = np.arange(from_s, until_s + step_s, step_s)
    dt = t - state.stamp_s
    psi0, omega, v = state.heading_rad, state.turn_rate_rad_s, state.speed_m_s
    if abs(omega) < 1e-6:
        dx, dy = v * dt * math.cos(psi0), v * dt * math.sin(psi0)
    else:
        psi = psi0 + omega * dt
        dx = v * (np.sin(psi) - math.sin(psi0)) / omega
        dy = v * (math.cos(psi0) - np.cos(psi)) / omega
    p0 = state.position_m
    pos = np.column_stack([p0[0] + dx, p0[1] + dy, np.full(len(t), p0[2])])
    return UavTrack(t, pos)


def command_at(times_s: np.ndarray, commands_rad_s: np.ndarray, at_s: float) -> float | None:
    """The command a plan holds at ``at_s`` (command k over [t_k, t_{k+1})), None outside."""
    k = int(np.searchsorted(times_s, at_s, side="right")) - 1
    if k < 0 or k >= len(commands_rad_s):
        return None
    return float(commands_rad_s[k])


@dataclass(frozen=True, eq=False)
class PlanRequest:
    """Every input of one plan, fixed when it is prepared (safe to solve in a thread)."""

    plan_for_s: float  # t_0 of the horizon: the tick whose command this plans
    stamp_s: float  # when it was prepared
    planner: Planner
    own_state: np.ndarray  # (4,) predicted at plan_for_s
    previous_command_rad_s: float  # u_{-1}
    altitude_m: float
    ground_ids: tuple[str, ...]
    ground_pos_m: np.ndarray  # (N + 1, V, 3) tracker predictions at the horizon times
    peer_ids: tuple[int, ...]
    peer_tracks: tuple[UavTrack, ...]
    scenario: Scenario
    obstruction: Obstructing | None
    uav_id: int = 0
    wind_enu_m_s: tuple[float, float] = (0.0, 0.0)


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
    return PlanRequest(
        plan_for_s=0.0, stamp_s=0.0, planner=planner,
        own_state=np.array([uav.position_m[0], uav.position_m[1], uav.heading_rad, 0.0]),
        previous_command_rad_s=0.0, altitude_m=float(uav.position_m[2]),
        ground_ids=tuple(gs.id for gs in scenario.ground),
        ground_pos_m=np.repeat(g[None], len(times), axis=0), peer_ids=tuple(u.id for u in others),
        peer_tracks=tracks, scenario=scenario, obstruction=obstruction, uav_id=uav_id)


@dataclass(frozen=True, eq=False)
class PlanOutcome:
    result: PlanResult
    beta: int


def solve(request: PlanRequest, rng: np.random.Generator, *, budget_s: float | None,
          clock: Clock) -> PlanOutcome:
    """One planner call for ``request`` (`companion.control.planning.plan_step`); pure."""
    s = request.scenario
    problem, result = plan_step(
        request.planner, rng, budget_s=budget_s, clock=clock,
        own_state=request.own_state, previous_command_rad_s=request.previous_command_rad_s,
        altitude_m=request.altitude_m, ground_pos_m=request.ground_pos_m,
        other_tracks=request.peer_tracks, now_s=request.plan_for_s,
        desired_weight=s.desired_weight, radio=s.radio, fleet=s.fleet, planner=s.planner,
        obstruction=request.obstruction, airspace=s.airspace, own_id=request.uav_id,
        other_ids=request.peer_ids, wind_enu_m_s=request.wind_enu_m_s,
    )
    return PlanOutcome(result, int(problem.beta))


@dataclass(frozen=True, eq=False)
class TickCommand:
    """What one tick sends: at most one turn command."""

    tick_s: float
    command_rad_s: float | None  # None: nothing sent this tick
    source: str  # "plan" | "fallback" | "hold" | "withheld" (no fresh plan) | "none"
    message: object | None  # the SET_ATTITUDE_TARGET, or None
    link_state: LinkState
    plan: PlanOutput | None = None  # the plan behind a "plan" or "fallback" command
    # Sent just before ``message``: after a lapse, ArduPlane's guided point moved to here.
    before: tuple = ()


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
    tick: TickCommand
    plan: PlanOutput | None


@dataclass
class _Peer:
    uav_id: int
    alive: bool = False
    withdrawn: bool = False  # token deleted and not seen again
    plan: Plan | None = None
    track: UavTrack | None = None
    received_s: float = -math.inf
    dropped: bool = False  # dropped (and logged) since its last plan
    state: UavState | None = None  # its latest telemetry, shared
    state_received_s: float = -math.inf


@dataclass
class _Sent:
    history: list[tuple[float, float]] = field(default_factory=list)  # (tick_s, u)

    def add(self, tick_s: float, u: float) -> None:
        self.history.append((tick_s, u))
        del self.history[:-8]

    @property
    def last(self) -> tuple[float, float] | None:
        return self.history[-1] if self.history else None


class CompanionCore:
    """One UAV's companion state and decisions (module docstring)."""

    def __init__(
        self,
        scenario: Scenario,
        config: CompanionConfig,
        *,
        rng: np.random.Generator,
        obstruction: Obstructing | None = None,
        planner: Planner | None = None,
        start_s: float = 0.0,
    ) -> None:
        self.scenario = scenario
        self.config = config
        self.uav_id = config.uav_id
        scenario.uav(self.uav_id)  # ScenarioError naming the id if it is not there
        self.fleet_name = config.fleet
        self.rng = rng
        self.obstruction = obstruction
        self.planner = planner if planner is not None else make_planner(config.planner)
        self._hold_planner = make_planner("none")
        self.period_s = float(scenario.planner.control_period_s)
        self.grid = CommandGrid.from_fleet(scenario.fleet)
        self.start_s = float(start_s)
        self.tracker = Tracker(config.tracker)
        self.telemetry = AircraftTelemetry(scenario.origin, self.uav_id,
                                           config.target_component or 1)
        self.wind = WindEstimator()
        self.profile = profile_of(config.autopilot)
        self.supervisor = LinkSupervisor(
            guided_mode=config.guided_mode,
            heartbeat_timeout_s=config.heartbeat_timeout_s,
            guided_retry_s=config.guided_retry_s, stream_retry_s=config.stream_retry_s,
            telemetry_timeout_s=config.telemetry_timeout_s, own_silence_s=1.5 * self.period_s,
            mode_name=self.profile.mode_name, guided_name=self.profile.guided_name)
        self.setup = AutopilotSetup(scenario, self.uav_id, config.autopilot,
                                    target_component=config.target_component,
                                    fence_upload=config.fence_upload,
                                    guided_timeout_s=config.guided_timeout_s)
        self.commands = CommandEncoder(scenario, self.uav_id, config.autopilot, config.style,
                                       target_component=config.target_component)
        self._outbox: list = []  # answers to the autopilot's messages, sent by poll
        self._stream: tuple[float, float] | None = None  # (tick, u) being streamed (px4)
        self._next_setpoint_s = math.inf
        self._stream_since_s = math.inf  # when the current run of setpoints began
        self.counters = Counters()
        self._warn = _Warnings(config.invalid_log_interval_s)
        self._fix_seq = SequenceGuard()
        self._plan_seq = SequenceGuard()
        self._state_seq = SequenceGuard()
        self._peers: dict[int, _Peer] = {}
        self._sent = _Sent()
        self._pending: PlanOutput | None = None  # planned for the next tick
        self._latest: PlanOutput | None = None  # the newest accepted plan
        self._last_tick_s: float | None = None
        self._hold_since_s: float | None = None  # first startup-hold tick
        self._plan_seq_out = 0
        self._state_seq_out = 0
        self._diag_seq_out = 0
        self._peers_used: tuple[int, ...] = ()  # the peers of the latest plan request
        self.plan_key = keys.uav_plan(self.fleet_name, self.uav_id)
        self.state_key = keys.uav_state(self.fleet_name, self.uav_id)
        self.diag_key = keys.uav_diag(self.fleet_name, self.uav_id)

    # -- keys the service subscribes to ---------------------------------------------
    @property
    def subscriptions(self) -> dict[str, str]:
        f = self.fleet_name
        return {"fix": keys.ground_gps_all(f), "plan": keys.uav_plan_all(f),
                "state": keys.uav_state_all(f), "alive": keys.alive_uav_all(f)}

    @property
    def token_key(self) -> str:
        return keys.alive_uav(self.fleet_name, self.uav_id)

    @property
    def link_state(self) -> LinkState:
        return self.supervisor.state

    # -- inputs ---------------------------------------------------------------------
    @property
    def max_tracks(self) -> int:
        """Tracks held at once: the tracker's ``max_tracks``, or the scenario's count."""
        return max(self.tracker.params.max_tracks, len(self.scenario.ground))

    def _has_room_for(self, vehicle_id: str, now_s: float) -> bool:
        tracker = self.tracker
        if vehicle_id in tracker or len(tracker) < self.max_tracks:
            return True
        tracker.prune(now_s)  # dead tracks free their places first
        return len(tracker) < self.max_tracks

    def on_fix(self, key: str, payload: bytes | Oversized, now_s: float) -> str:
        """Feed one GroundFix; returns what became of it (a FixStatus value, "invalid",
        "replayed", "misdated" or "refused")."""
        c = self.counters
        c.fixes_received += 1
        try:
            _, kind, key_id = keys.parse_key(key)
            if kind != "gps":
                raise MessageError("key", f"not a ground GPS key: {key!r}")
            fix = decode_as(GroundFix, _payload_bytes(payload))
            if fix.id != key_id:
                raise MessageError("id", f"{fix.id!r} does not match the key {key!r}")
            origin = self.scenario.origin
            e, n, u = enu_point(fix.lat_deg, fix.lon_deg, fix.alt_m, origin) or (
                float(x) for x in enu_from_geodetic(fix.lat_deg, fix.lon_deg, fix.alt_m, origin))
            if not max(abs(e), abs(n), abs(u)) <= MAX_COORD_M:
                raise MessageError("lat_deg/lon_deg", f"{e:.0f}, {n:.0f}, {u:.0f} m ENU: "
                                                      "beyond any relay mission")
        except MessageError as exc:
            c.fixes_invalid += 1
            self._warn.warn("fix", now_s, "invalid ground fix on %s dropped: %s", _short(key),
                            _short(exc))
            return "invalid"
        window_s = self.tracker.params.dead_timeout_s
        if not abs(fix.stamp_s - now_s) <= window_s:
            c.fixes_misdated += 1
            self._warn.warn("fix-misdated", now_s, "ground fix %s stamped %+.1f s from its "
                            "arrival (window +-%g s): dropped", fix.id, fix.stamp_s - now_s,
                            window_s)
            return "misdated"
        if not self._has_room_for(fix.id, now_s):
            c.fixes_refused += 1
            self._warn.warn("fix-refused", now_s, "ground fix of a new vehicle %s refused: "
                            "already %d tracks", fix.id, len(self.tracker))
            return "refused"
        if len(self._fix_seq) > 2 * self.max_tracks:
            # Senders without a track: their stamps are all older than the window now.
            self._fix_seq.forget_all_but(set(self.tracker.vehicle_ids))
        verdict = self._fix_seq.check(fix.id, fix.seq, fix.stamp_s)
        if verdict == SequenceGuard.REPLAY:
            c.fixes_replayed += 1
            self._warn.warn("fix-replay", now_s, "ground fix %s seq %d is not newer than the "
                            "last one: dropped", fix.id, fix.seq)
            return "replayed"
        if verdict == SequenceGuard.RESTART:
            self._warn.warn("fix-restart", now_s, "ground vehicle %s restarted its sequence "
                            "at %d", fix.id, fix.seq, level=logging.INFO)
        result = self.tracker.update(fix.id, fix.stamp_s, (e, n, u), fix.accuracy_m)
        status = result.status
        if status is FixStatus.INVALID:
            c.fixes_invalid += 1
            self._warn.warn("fix", now_s, "ground fix %s refused by the tracker: %s", fix.id,
                            result.reason)
        elif status is FixStatus.DUPLICATE:
            c.fixes_duplicate += 1
        elif status is FixStatus.OUT_OF_ORDER_DROPPED:
            c.fixes_out_of_order += 1
        else:
            if status is FixStatus.REPROCESSED:
                c.fixes_reordered += 1
            if result.accepted:
                c.fixes_accepted += 1
            else:
                c.fixes_rejected += 1
        return str(status.value)

    def _plan_misdated(self, plan: Plan, now_s: float) -> str:
        """Why ``plan`` is outside the time window of its arrival ("" if it is not)."""
        w = self.config.peer_timeout_s
        if not abs(plan.stamp_s - now_s) <= w:
            return f"stamped {plan.stamp_s - now_s:+.1f} s from its arrival (window +-{w:g} s)"
        if plan.times_s[0] > now_s + w or plan.times_s[-1] < now_s - w:
            return (f"covers {plan.times_s[0] - now_s:+.1f}..{plan.times_s[-1] - now_s:+.1f} s "
                    f"from its arrival (window +-{w:g} s)")
        return ""

    def on_peer_plan(self, key: str, payload: bytes | Oversized, now_s: float) -> str:
        """Feed one Plan; returns "used", "own", "dropped", "replayed", "misdated",
        "foreign" or "invalid"."""
        c = self.counters
        c.plans_received += 1
        try:
            plan = _decode_uav_message(key, "plan", Plan, payload)
        except MessageError as exc:
            c.plans_invalid += 1
            self._warn.warn("plan", now_s, "invalid plan on %s dropped: %s", _short(key),
                            _short(exc))
            return "invalid"
        if plan.uav_id == self.uav_id:
            c.plans_own += 1
            return "own"
        if plan.uav_id not in self._fleet_ids:
            c.plans_foreign += 1
            self._warn.warn("plan-foreign", now_s, "plan of UAV %d dropped: not a UAV of the "
                            "scenario", plan.uav_id)
            return "foreign"
        why = self._plan_misdated(plan, now_s)
        if why:
            c.plans_misdated += 1
            self._warn.warn("plan-misdated", now_s, "plan of UAV %d seq %d %s: dropped",
                            plan.uav_id, plan.seq, why)
            return "misdated"
        if self._plan_seq.check(str(plan.uav_id), plan.seq, plan.stamp_s) == \
                SequenceGuard.REPLAY:
            c.plans_replayed += 1
            self._warn.warn("plan-replay", now_s, "plan of UAV %d seq %d is not newer than "
                            "the last one: dropped", plan.uav_id, plan.seq)
            return "replayed"
        peer = self._peers.setdefault(plan.uav_id, _Peer(plan.uav_id))
        if peer.withdrawn:
            c.plans_dropped += 1
            return "dropped"
        if peer.dropped:
            self._warn.warn(f"peer-{plan.uav_id}", now_s, "peer UAV %d is back: plan seq %d",
                            plan.uav_id, plan.seq, level=logging.INFO)
        elif peer.plan is None:
            log.info("peer UAV %d: first plan (seq %d)", plan.uav_id, plan.seq)
        peer.plan = plan
        peer.track = UavTrack(np.asarray(plan.times_s), np.asarray(plan.positions_m))
        peer.received_s = now_s
        peer.dropped = False
        c.plans_used += 1
        return "used"

    def on_peer_state(self, key: str, payload: bytes | Oversized, now_s: float) -> str:
        """Feed one peer's UavState; returns "used", "own", "foreign", "misdated",
        "replayed" or "invalid"."""
        c = self.counters
        c.states_received += 1
        try:
            st = _decode_uav_message(key, "state", UavState, payload)
        except MessageError as exc:
            c.states_invalid += 1
            self._warn.warn("state", now_s, "invalid peer state on %s dropped: %s",
                            _short(key), _short(exc))
            return "invalid"
        if st.uav_id == self.uav_id:
            return "own"
        if st.uav_id not in self._fleet_ids:
            c.states_invalid += 1
            return "foreign"
        if not abs(st.stamp_s - now_s) <= self.config.peer_timeout_s:
            c.states_invalid += 1
            return "misdated"
        if self._state_seq.check(str(st.uav_id), st.seq, st.stamp_s) == SequenceGuard.REPLAY:
            c.states_invalid += 1
            return "replayed"
        peer = self._peers.setdefault(st.uav_id, _Peer(st.uav_id))
        peer.state, peer.state_received_s = st, now_s
        return "used"

    @cached_property
    def _fleet_ids(self) -> frozenset[int]:
        return frozenset(u.id for u in self.scenario.uavs)

    def on_peer_liveliness(self, key: str, alive: bool, now_s: float) -> None:
        """A peer's liveliness token appeared (``alive``) or was withdrawn."""
        try:
            _, kind, key_id = keys.parse_key(key)
            if kind != "alive":
                raise MessageError("key", f"not a liveliness key: {key!r}")
            uav_id = int(key_id)
            if str(uav_id) != key_id or uav_id not in self._fleet_ids:
                raise ValueError
        except (MessageError, ValueError):
            self.counters.liveliness_invalid += 1
            self._warn.warn("alive", now_s, "liveliness event on %s ignored: not a UAV of "
                            "the scenario", fmt_value(key, _LOG_CHARS))
            return
        if uav_id == self.uav_id:
            return
        peer = self._peers.setdefault(uav_id, _Peer(uav_id))
        if alive:
            if not peer.alive or peer.withdrawn:
                self._warn.warn(f"alive-{uav_id}", now_s, "peer UAV %d is alive", uav_id,
                                level=logging.INFO)
            peer.alive, peer.withdrawn = True, False
            return
        peer.alive, peer.withdrawn = False, True
        if peer.plan is not None:
            self.counters.peers_dropped += 1
        self._warn.warn(f"gone-{uav_id}", now_s, "peer UAV %d withdrew its token: dropped",
                        uav_id, level=logging.INFO)
        peer.plan, peer.track, peer.dropped = None, None, True

    def on_telemetry(self, msg, now_s: float) -> None:
        """Apply one MAVLink message from the autopilot (others are ignored)."""
        try:
            self.telemetry = self.telemetry.apply(msg, now_s)
            self.wind.observe(self.telemetry)
        except MessageError as exc:
            self.counters.telemetry_invalid += 1
            self._warn.warn("telemetry", now_s, "bad autopilot telemetry dropped: %s", exc)
        replies = self.setup.on_message(msg, now_s)
        if replies and len(self._outbox) < _OUTBOX_MAX:
            self._outbox += replies

    # -- time-driven ----------------------------------------------------------------
    def _expire_peers(self, now_s: float) -> None:
        timeout = self.config.peer_timeout_s
        for peer in self._peers.values():
            if peer.plan is not None and now_s - peer.received_s > timeout:
                log.info("peer UAV %d dropped: no plan for %.1f s", peer.uav_id,
                         now_s - peer.received_s)
                self.counters.peers_dropped += 1
                peer.plan, peer.track, peer.dropped = None, None, True

    def active_peers(self, now_s: float, until_s: float | None = None
                     ) -> dict[int, UavTrack]:
        """The peers planned around at ``now_s`` and their latest trajectories; a live
        peer without a fresh plan but with a fresh state is flown on from that state
        until ``until_s`` (`circle_track`)."""
        self._expire_peers(now_s)
        out = {}
        for i, p in sorted(self._peers.items()):
            if p.track is not None:
                out[i] = p.track
            elif until_s is not None and p.alive and not p.withdrawn and p.state is not None \
                    and now_s - p.state_received_s <= self.config.peer_timeout_s:
                out[i] = circle_track(p.state, p.state.stamp_s, until_s)
                self.counters.peers_extrapolated += 1
        return out

    def poll(self, now_s: float) -> list:
        """MAVLink messages due at ``now_s``: GUIDED / OFFBOARD and stream requests, the
        autopilot setup (fence, parameters, the reposition after a lapse), answers to
        the autopilot's messages, and (px4) the setpoints between ticks."""
        self._expire_peers(now_s)
        last = self._sent.last
        t = self.telemetry
        lapse = self.setup.guided_timeout_s if self.profile.name == "ardupilot" else None
        # PX4 takes OFFBOARD only from a vehicle already receiving setpoints (offboard.md):
        # ask once they have streamed for _STREAM_BEFORE_MODE_S.
        can_request = not self.profile.streams or (
            self._stream is not None and now_s - self._stream_since_s >= _STREAM_BEFORE_MODE_S)
        actions = self.supervisor.update(t, now_s, None if last is None else last[0],
                                         self.can_command(now_s), ready=self.setup.ready,
                                         lapse_s=lapse, can_request=can_request)
        out, self._outbox = self._outbox, []
        cfg = self.config
        target = dict(target_system=self.uav_id, target_component=cfg.target_component)
        for action in actions:
            if action == LinkSupervisor.REQUEST_GUIDED:
                self.counters.mode_requests += 1
                out.append(self._mode_request(cfg.guided_mode))
            elif action == LinkSupervisor.REQUEST_STREAMS:
                self.counters.stream_requests += 1
                vfr_hz = max(cfg.vfr_hud_rate_hz, 10.0) if self.profile.streams else \
                    cfg.vfr_hud_rate_hz  # the energy loop differentiates the airspeed
                for mid, rate in ((mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                   cfg.position_rate_hz),
                                  (mavlink2.MAVLINK_MSG_ID_ATTITUDE, cfg.attitude_rate_hz),
                                  (mavlink2.MAVLINK_MSG_ID_VFR_HUD, vfr_hz)):
                    out.append(set_message_interval(mid, rate, **target))
            elif action == LinkSupervisor.REQUEST_SETUP:
                out += self.setup.restart(now_s)
        out += self.setup.poll(t, now_s)
        for line in self.setup.take_events():
            log.info("%s", line)
        out += self._stream_setpoint(now_s)
        return out

    def _stream_setpoint(self, now_s: float) -> list:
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
        step = 1.0 / self.config.setpoint_rate_hz
        self._next_setpoint_s += step * (math.floor((now_s - self._next_setpoint_s) / step) + 1)
        if abs(now_s - (tick_s + self.period_s)) < 0.5 * step:
            return []  # the next tick is due: it sends the new command
        self.counters.setpoints_streamed += 1
        return [self._turn_message(u, now_s)]

    @property
    def next_setpoint_s(self) -> float:
        """When `poll` next streams a setpoint (inf when it does not stream)."""
        if self._stream is None or not self.profile.streams or not self.supervisor.commanding:
            return math.inf
        return self._next_setpoint_s

    def _mode_request(self, mode: int):
        try:
            if self.profile.name == "ardupilot":
                return set_mode(PlaneMode(mode), target_system=self.uav_id)
        except ValueError:  # not an ArduPlane mode number
            pass
        return mavlink2.MAVLink_set_mode_message(
            self.uav_id, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)

    def _fallback_ok(self, at_s: float) -> bool:
        latest = self._latest
        return latest is not None and latest.result is not None and \
            at_s - latest.request.plan_for_s <= self.config.fallback_horizon_s + 1e-9

    def _startup_hold_ok(self, at_s: float) -> bool:
        return self._latest is None and (self._hold_since_s is None or
                                         at_s - self._hold_since_s <= self.config.startup_hold_s)

    def can_command(self, now_s: float) -> bool:
        """Whether the next tick after ``now_s`` would have a command to send."""
        at_s = now_s + self.period_s
        return self._pending is not None or self._fallback_ok(now_s) or \
            self._startup_hold_ok(at_s)

    def note_missed_ticks(self, n: int) -> None:
        self.counters.missed_ticks += int(n)

    def _telemetry_fresh(self, now_s: float) -> bool:
        t = self.telemetry
        if not t.ready or t.turn_rate_rad_s is None or t.position_stamp_s is None:
            return False
        return now_s - t.position_stamp_s <= self.config.telemetry_timeout_s

    def _turn_message(self, u: float, at_s: float):
        boot_ms = max(0, int(round((at_s - self.start_s) * 1e3)))
        return self.commands.message(u, self.telemetry, at_s, boot_ms)

    def begin_tick(self, tick_s: float) -> TickCommand:
        """The one command of the tick at ``tick_s`` (send it at once)."""
        self.counters.ticks += 1
        self._last_tick_s = tick_s
        streaming, self._stream = self._stream, None
        pending, self._pending = self._pending, None
        state = self.supervisor.state
        if not self.supervisor.commanding:
            return TickCommand(tick_s, None, "none", None, state)
        tol = 0.25 * self.period_s
        u: float | None = None
        source, plan = "none", None
        if pending is not None and abs(pending.request.plan_for_s - tick_s) <= tol:
            u, source, plan = pending.result.command_rad_s, "plan", pending
        elif self._fallback_ok(tick_s):
            r = self._latest.result
            u = command_at(r.times_s, r.commands_rad_s, tick_s)
            if u is not None:
                source, plan = "fallback", self._latest
        if u is None and self._startup_hold_ok(tick_s) and \
                self.telemetry.turn_rate_rad_s is not None:
            if self._hold_since_s is None:
                self._hold_since_s = tick_s
            u = float(self.grid.to_rad_s(self.grid.snap(self.telemetry.turn_rate_rad_s)))
            source = "hold"
        if u is None:
            if self._latest is not None or self._hold_since_s is not None:
                self.counters.commands_withheld += 1
                self._warn.warn("withheld", tick_s, "no fresh plan (%s): turn commands "
                                "withheld, the autopilot's GUIDED timeout takes over",
                                "none yet" if self._latest is None else
                                f"the latest is {tick_s - self._latest.request.plan_for_s:.1f}"
                                " s old")
                return TickCommand(tick_s, None, "withheld", None, state)
            return TickCommand(tick_s, None, "none", None, state)
        if streaming is None:  # commanding (re)starts: a bumpless energy loop (px4)
            self.commands.engage(self.setup.thrust_trim)
            self._stream_since_s = tick_s
        before = ()
        if self.supervisor.lapsed:  # ArduPlane loiters far away: its guided point to here
            reposition = self.setup.reposition_here(self.telemetry)
            if reposition is not None:
                self.counters.repositions += 1
                before = (reposition,)
            self.supervisor.resume()
        msg = self._turn_message(u, tick_s)
        self._stream = (tick_s, u)
        self._next_setpoint_s = tick_s + 1.0 / self.config.setpoint_rate_hz
        self._sent.add(tick_s, u)
        c = self.counters
        c.commands_sent += 1
        if source == "plan":
            c.commands_planned += 1
        elif source == "fallback":
            c.commands_fallback += 1
        else:
            c.commands_hold += 1
        return TickCommand(tick_s, u, source, msg, state, plan, before)

    def prepare_plan(self, plan_for_s: float, now_s: float) -> PlanRequest | None:
        """The inputs of the plan for the tick at ``plan_for_s``; None without telemetry."""
        if not self._telemetry_fresh(now_s):
            return None
        t = self.telemetry
        obeyed = self.supervisor.state is LinkState.ENGAGED
        commands = self._sent.history if obeyed else []
        wind = self.wind.wind_enu_m_s(t, now_s)
        own = predict_own_state(t, plan_for_s, commands, self.scenario.fleet, obeyed=obeyed,
                                wind_enu_m_s=wind)
        last = self._sent.last
        if obeyed and last is not None:
            previous = last[1]
        else:
            previous = float(self.grid.to_rad_s(self.grid.snap(float(t.turn_rate_rad_s))))
        times = horizon_times_s(self.scenario.planner, plan_for_s)
        self.tracker.prune(now_s)
        prediction = self.tracker.predict(times)
        ground = prediction.positions_by_time_m()
        peers = self.active_peers(now_s, float(times[-1]))
        self._peers_used = tuple(peers)
        tracks = tuple(extend_track(tr, float(times[-1])) for tr in peers.values())
        planner = self.planner if self.supervisor.commanding else self._hold_planner
        return PlanRequest(
            plan_for_s=float(plan_for_s), stamp_s=float(now_s), planner=planner,
            own_state=own, previous_command_rad_s=previous,
            altitude_m=float(t.pos_enu_m[2]), ground_ids=prediction.vehicle_ids,
            ground_pos_m=ground, peer_ids=tuple(peers), peer_tracks=tracks,
            scenario=self.scenario, obstruction=self.obstruction, uav_id=self.uav_id,
            wind_enu_m_s=wind)

    def accept_plan(self, request: PlanRequest, outcome: PlanOutcome | BaseException,
                    now_s: float) -> PlanOutput:
        """Take a solved plan: it becomes the pending command and a Plan to publish."""
        if isinstance(outcome, BaseException):
            self.counters.plan_errors += 1
            self._warn.warn("plan-error", now_s, "planning failed: %s", outcome)
            return PlanOutput(request, None, None, None, None, self.plan_key, "error",
                              str(outcome))
        result = outcome.result
        if result.stop_reason == "deadline":
            self.counters.plans_deadline += 1
        if result.safety == "conflict":
            self.counters.plan_conflicts += 1
            self._warn.warn("conflict", now_s, "airspace conflict: no safe sequence for "
                            "%.2f; flying the least unsafe one (separation slack %.1f m, "
                            "area margin %.1f m)", request.plan_for_s,
                            result.separation_slack_m, result.area_margin_m)
        elif result.safety == "substituted":
            self.counters.plans_substituted += 1
        if self._last_tick_s is not None and request.plan_for_s <= self._last_tick_s + \
                0.25 * self.period_s:
            self.counters.plans_late += 1
            self._warn.warn("plan-late", now_s, "plan for %.2f finished after its tick: "
                            "discarded", request.plan_for_s)
            return PlanOutput(request, result, outcome.beta, None, None, self.plan_key, "late")
        self._plan_seq_out += 1
        times, positions = (result.track_times_s, result.track_positions_m) \
            if len(result.track_times_s) else (result.times_s, result.positions_m)
        plan = Plan(
            uav_id=self.uav_id,
            times_s=tuple(float(x) for x in times),
            positions_m=tuple(tuple(float(c) for c in p) for p in positions),
            commands_rad_s=tuple(float(u) for u in result.commands_rad_s),
            cost=float(result.cost), metric=self.scenario.planner.metric,
            beta=int(outcome.beta), seq=self._plan_seq_out, stamp_s=float(now_s))
        try:
            payload = encode(plan)
        except MessageError as exc:
            self.counters.plan_errors += 1
            self._warn.warn("plan-encode", now_s, "own plan not publishable: %s", exc)
            plan, payload = None, None
        out = PlanOutput(request, result, outcome.beta, plan, payload, self.plan_key, "ok")
        self.counters.plans_made += 1
        self._pending = out
        self._latest = out
        return out

    def state_message(self, now_s: float) -> bytes | None:
        """Our UavState payload (None before the telemetry has a position and heading)."""
        t = self.telemetry
        if t.pos_enu_m is None or t.heading_rad is None:
            return None
        self._state_seq_out += 1
        speed = t.ground_speed_m_s if t.ground_speed_m_s is not None else \
            self.scenario.fleet.speed_m_s
        msg = UavState(uav_id=self.uav_id, position_m=tuple(float(c) for c in t.pos_enu_m),
                       heading_rad=wrap_pi(float(t.heading_rad)),
                       turn_rate_rad_s=float(t.turn_rate_rad_s or 0.0),
                       speed_m_s=float(speed),
                       mode=self.profile.mode_name(t.mode_number).upper().replace(" ", "_"),
                       seq=self._state_seq_out, stamp_s=float(now_s))
        try:
            return encode(msg)
        except MessageError as exc:
            self._warn.warn("state-encode", now_s, "own state not publishable: %s", exc)
            return None

    def counter_values(self, extra: Mapping[str, int] | None = None) -> dict[str, int]:
        """Every counter (`Counters`), then ``extra`` (the service's own), then the track
        gauges: the ``counters:`` log line and a CompanionReport's ``counters``."""
        values = self.counters.as_dict()
        if extra:
            values.update(extra)
        # Gauges: the tracks held now (stale: no fix for stale_timeout_s, as of the last
        # tick).
        tracker = self.tracker
        stale = sum(tracker.track(v).stale for v in tracker.vehicle_ids)
        values.update(tracks_live=len(tracker) - stale, tracks_stale=stale)
        return values

    def report(self, now_s: float, tick: int, extra: Mapping[str, int] | None = None, *,
               final: bool = False) -> CompanionReport:
        """The CompanionReport of tick ``tick`` at ``now_s``: `counter_values` (with the
        service's ``extra``), the link state and the peers of the latest plan request;
        ``final`` on the last one."""
        self._diag_seq_out += 1
        return CompanionReport(
            uav_id=self.uav_id, tick=int(tick), link=self.supervisor.state.value,
            peers_used=self._peers_used, plan_seq=self._plan_seq_out,
            counters=self.counter_values(extra), final=bool(final), seq=self._diag_seq_out,
            stamp_s=float(now_s))

    def step(self, now_s: float, budget_s: float | None = None, clock: Clock | None = None
             ) -> StepOutput:
        """`poll`, `begin_tick` at ``now_s``, then the plan for ``now_s`` + T, inline.

        ``clock`` (for the planner's deadline) defaults to one frozen at ``now_s``, so
        the budget never runs out and a seeded run is exactly repeatable.
        """
        requests = self.poll(now_s)
        tick = self.begin_tick(now_s)
        request = self.prepare_plan(now_s + self.period_s, now_s)
        if request is None:
            return StepOutput(requests, tick, None)
        try:
            outcome: PlanOutcome | BaseException = solve(
                request, self.rng, budget_s=budget_s,
                clock=clock if clock is not None else (lambda: now_s))
        except ValueError as exc:
            outcome = exc
        return StepOutput(requests, tick, self.accept_plan(request, outcome, now_s))
