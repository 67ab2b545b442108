"""Input admission: every fix, plan and state is checked, never trusted.

Malformed payloads (MessageError), keys that do not match the payload, and replayed
or old sequence numbers (`SequenceGuard`) are counted, logged at most once per
``invalid_log_interval_s`` per kind, and dropped; nothing already received is lost.
On top of the schema (`protocol.messages`):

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

`GroundAdmission` takes the ground fixes into the tracker; the peers' plans and states
go through `admit_uav_message` into `companion.core.peers`.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

from companion.core.counters import Counters, Warnings, short
from companion.tracking.tracker import FixStatus, Tracker
from protocol import keys
from protocol.errors import MessageError
from protocol.geodesy import enu_from_geodetic, enu_point
from protocol.messages import MAX_COORD_M, GroundFix, Oversized, decode_as
from protocol.scenario import Origin

__all__ = ["SequenceGuard", "payload_bytes", "decode_uav_message", "Admitted",
           "admit_uav_message", "GroundAdmission"]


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



def payload_bytes(payload: bytes | Oversized) -> bytes:
    """The payload's bytes; MessageError for one the bus did not copy (too large)."""
    if isinstance(payload, Oversized):
        raise MessageError("payload", f"too large ({payload.size_bytes} > "
                                      f"{payload.limit_bytes} bytes)")
    return payload


def decode_uav_message(key: str, kind: str, cls, payload: bytes | Oversized):
    """A peer's Plan or UavState from its ``kind`` key; MessageError if either is wrong."""
    _, key_kind, key_id = keys.parse_key(key)
    if key_kind != kind:
        raise MessageError("key", f"not a {kind} key: {key!r}")
    msg = decode_as(cls, payload_bytes(payload))
    if str(msg.uav_id) != key_id:
        raise MessageError("uav_id", f"{msg.uav_id} does not match the key {key!r}")
    return msg


@dataclass(frozen=True)
class Admitted:
    """What became of one peer message: ``verdict`` is "new" (then ``msg`` is it),
    "invalid", "own", "foreign", "misdated" or "replayed"; ``why`` explains the
    last three and ``error`` an invalid one."""

    verdict: str
    msg: object | None = None
    why: str = ""
    error: MessageError | None = None


def admit_uav_message(key: str, payload: bytes | Oversized, kind: str, cls, *, own_id: int,
                      fleet_ids: frozenset[int], now_s: float, window_s: float,
                      guard: SequenceGuard, misdated=None) -> Admitted:
    """The checks a peer's Plan and UavState share, in order: schema and key, own,
    scenario membership, time window (``misdated(msg, now_s)`` -> reason, default the
    stamp within ``window_s`` of the arrival) and the sender's sequence."""
    try:
        msg = decode_uav_message(key, kind, cls, payload)
    except MessageError as exc:
        return Admitted("invalid", error=exc)
    if msg.uav_id == own_id:
        return Admitted("own", msg)
    if msg.uav_id not in fleet_ids:
        return Admitted("foreign", msg)
    why = misdated(msg, now_s) if misdated is not None else (
        "" if abs(msg.stamp_s - now_s) <= window_s else
        f"stamped {msg.stamp_s - now_s:+.1f} s from its arrival (window +-{window_s:g} s)")
    if why:
        return Admitted("misdated", msg, why)
    if guard.check(str(msg.uav_id), msg.seq, msg.stamp_s) == SequenceGuard.REPLAY:
        return Admitted("replayed", msg)
    return Admitted("new", msg)


class GroundAdmission:
    """Ground fixes into the tracker, through the checks of the module docstring."""

    def __init__(self, tracker: Tracker, origin: Origin, max_tracks: int, counters: Counters,
                 warn: Warnings) -> None:
        self.tracker = tracker
        self.origin = origin
        self.max_tracks = max_tracks
        self.counters = counters
        self._warn = warn
        self.guard = SequenceGuard()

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
            fix = decode_as(GroundFix, payload_bytes(payload))
            if fix.id != key_id:
                raise MessageError("id", f"{fix.id!r} does not match the key {key!r}")
            origin = self.origin
            e, n, u = enu_point(fix.lat_deg, fix.lon_deg, fix.alt_m, origin) or (
                float(x) for x in enu_from_geodetic(fix.lat_deg, fix.lon_deg, fix.alt_m, origin))
            if not max(abs(e), abs(n), abs(u)) <= MAX_COORD_M:
                raise MessageError("lat_deg/lon_deg", f"{e:.0f}, {n:.0f}, {u:.0f} m ENU: "
                                                      "beyond any relay mission")
        except MessageError as exc:
            c.fixes_invalid += 1
            self._warn.warn("fix", now_s, "invalid ground fix on %s dropped: %s", short(key),
                            short(exc))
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
        if len(self.guard) > 2 * self.max_tracks:
            # Senders without a track: their stamps are all older than the window now.
            self.guard.forget_all_but(set(self.tracker.vehicle_ids))
        verdict = self.guard.check(fix.id, fix.seq, fix.stamp_s)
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
        if result.outcome is not None:  # it reached the filter (the common case first)
            if status is FixStatus.REPROCESSED:
                c.fixes_reordered += 1
            if result.accepted:
                c.fixes_accepted += 1
            else:
                c.fixes_rejected += 1
        elif status is FixStatus.INVALID:
            c.fixes_invalid += 1
            self._warn.warn("fix", now_s, "ground fix %s refused by the tracker: %s", fix.id,
                            result.reason)
        elif status is FixStatus.DUPLICATE:
            c.fixes_duplicate += 1
        elif status is FixStatus.OUT_OF_ORDER_DROPPED:
            c.fixes_out_of_order += 1
        return str(status)  # a StrEnum's str is its value
