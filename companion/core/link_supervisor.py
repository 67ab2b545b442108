"""Supervision of the autopilot link: when the companion may command, and what it asks.

Commanding needs a fresh autopilot heartbeat (at most ``heartbeat_timeout_s`` old):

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
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable
from enum import StrEnum

from companion.autopilot.setup import ardupilot_mode_name
from protocol.telemetry import AircraftTelemetry

__all__ = ["LinkState", "LinkSupervisor"]

log = logging.getLogger("companion.core")  # one logger for the whole core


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
