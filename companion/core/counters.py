"""The companion's event counters and its rate-limited warnings.

Every input the core refuses and every decision it takes is counted (`Counters`): the
``counters:`` log line and the CompanionReport's ``counters`` are these. Bad inputs and
routine events a sender can repeat at will are logged through `Warnings`: at most once
per kind per interval, the next line saying how many were held, so that no input can
flood the log.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, fields

__all__ = ["Counters", "Warnings", "short"]

log = logging.getLogger("companion.core")  # one logger for the whole core

_LOG_CHARS = 160  # longest key or error text quoted in one log line


def short(value: object) -> str:
    """``value`` as text, cut to _LOG_CHARS for a log line."""
    text = str(value)
    return text if len(text) <= _LOG_CHARS else text[:_LOG_CHARS - 3] + "..."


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
    plans_realigned: int = 0  # a safe answer off the shared plan: the nearest consistent one
    mode_requests: int = 0
    stream_requests: int = 0
    setpoints_streamed: int = 0  # px4: setpoints between ticks
    repositions: int = 0  # ardupilot: the guided point moved to here after a lapse

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}



class Warnings:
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

