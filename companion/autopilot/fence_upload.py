"""Putting the scenario's airspace on the autopilot as its geofence, and proving it is there.

Pure state machine: values in (the fence items, the parameters, the autopilot's MAVLink
replies, ``now_s``), MAVLink messages out. The core drives it from its link supervision
(`companion.core`): `start` when the autopilot is (re)found, `on_message` with
every message from it, `poll` on every pass; the same code runs in the daemon and in
fast time.

    VERIFY    download the autopilot's fence (MISSION_REQUEST_LIST -> MISSION_COUNT ->
              MISSION_REQUEST_INT(i) -> MISSION_ITEM_INT(i), then our MISSION_ACK) and
              compare it item by item with ours: the same -> PARAMS, different -> UPLOAD
    UPLOAD    MISSION_COUNT(n) -> MISSION_REQUEST(_INT)(i) -> MISSION_ITEM_INT(i) ... ->
              MISSION_ACK: ACCEPTED -> VERIFY again (read back), anything else -> a failed
              attempt
    PARAMS    each parameter PARAM_SET, confirmed by a PARAM_VALUE of the same name and
              the same float32 value (ArduPilot: FENCE_ALT_MIN / FENCE_ALT_MAX, FENCE_TYPE,
              then FENCE_ENABLE; PX4: GF_MAX_VER_DIST)
    CONFIRMED the fence is on the autopilot as the scenario says

A step without an answer is re-sent after ``retry_s`` (at most ``tries`` times); a step
that runs out of tries, a refused upload or a refused parameter (the autopilot answers
another value, or never answers: it has no such parameter) makes the attempt fail, and
a new attempt starts from VERIFY ``backoff_s`` later. ``events`` collects one line per
outcome for the caller to log. With nothing to upload (no airspace) it is confirmed at
once (``needed`` False).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import StrEnum

from protocol.errors import MessageError
from protocol.fence_items import FENCE, FenceItem, item_from_mission_item, mission_item
from protocol.mavlink_commands import mavlink2

__all__ = ["FenceParam", "FenceState", "FenceUpload"]

M = mavlink2


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", float(x)))[0]


@dataclass(frozen=True)
class FenceParam:
    name: str
    value: float
    param_type: int = M.MAV_PARAM_TYPE_REAL32


class FenceState(StrEnum):
    IDLE = "idle"
    VERIFY = "verify"
    UPLOAD = "upload"
    PARAMS = "params"
    CONFIRMED = "confirmed"
    FAILED = "failed"


class FenceUpload:
    """The scenario's fence onto one autopilot (module docstring)."""

    def __init__(self, items: tuple[FenceItem, ...], params: tuple[FenceParam, ...], *,
                 target_system: int, target_component: int = 1, retry_s: float = 1.0,
                 tries: int = 5, backoff_s: float = 5.0) -> None:
        for name, value in (("retry_s", retry_s), ("backoff_s", backoff_s)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be > 0, got {value!r}")
        self.items = tuple(items)
        self.params = tuple(params)
        self.target = (int(target_system), int(target_component))
        self.retry_s, self.tries, self.backoff_s = float(retry_s), int(tries), float(backoff_s)
        self.needed = bool(self.items or self.params)
        self.state = FenceState.CONFIRMED if not self.needed else FenceState.IDLE
        self.events: list[str] = []
        self.attempts = 0
        self._sent_s = -math.inf
        self._sends = 0
        self._count: int | None = None  # the autopilot's item count (VERIFY)
        self._seq = 0
        self._param = 0
        self._retry_at_s = math.inf
        self._uploaded = False
        self._requested = False  # the autopilot asked for an item of this upload
        self._last = None

    @property
    def confirmed(self) -> bool:
        return self.state is FenceState.CONFIRMED

    def start(self, now_s: float) -> list:
        """Begin (again) with the download: the autopilot was (re)found."""
        if not self.needed:
            return []
        self.attempts += 1
        self._uploaded = False
        return self._verify(now_s)

    # -- steps ----------------------------------------------------------------------------
    def _send(self, msg, now_s: float, first: bool = True) -> list:
        if first:
            self._sends = 0
        self._sends += 1
        self._sent_s = now_s
        self._last = msg
        return [msg]

    def _verify(self, now_s: float) -> list:
        self.state, self._count, self._seq = FenceState.VERIFY, None, 0
        return self._send(M.MAVLink_mission_request_list_message(*self.target, FENCE), now_s)

    def _upload(self, now_s: float) -> list:
        self.state, self._seq, self._requested = FenceState.UPLOAD, 0, False
        return self._send(M.MAVLink_mission_count_message(*self.target, len(self.items), FENCE),
                          now_s)

    def _set_param(self, now_s: float) -> list:
        if self._param >= len(self.params):
            self.state = FenceState.CONFIRMED
            self.events.append(f"fence confirmed on the autopilot: {len(self.items)} item(s), "
                               f"{len(self.params)} parameter(s)")
            return []
        p = self.params[self._param]
        return self._send(M.MAVLink_param_set_message(*self.target, p.name.encode("ascii"),
                                                      float(p.value), p.param_type), now_s)

    def _fail(self, why: str, now_s: float) -> list:
        self.state = FenceState.FAILED
        self._retry_at_s = now_s + self.backoff_s
        self.events.append(f"fence not confirmed ({why}); trying again in {self.backoff_s:g} s")
        return []

    def _ack(self, result: int) -> object:
        return M.MAVLink_mission_ack_message(*self.target, result, FENCE)

    # -- input ----------------------------------------------------------------------------
    def on_message(self, msg, now_s: float) -> list:
        """The messages to send in answer to ``msg`` from the autopilot."""
        if not self.needed or (msg.get_srcSystem(), msg.get_srcComponent()) != self.target:
            return []
        kind = msg.get_type()
        if kind == "PARAM_VALUE":
            return self._on_param_value(msg, now_s)
        if getattr(msg, "mission_type", FENCE) != FENCE:
            return []
        if self.state is FenceState.VERIFY:
            return self._on_verify(kind, msg, now_s)
        if self.state is FenceState.UPLOAD:
            return self._on_upload(kind, msg, now_s)
        return []

    def _on_verify(self, kind: str, msg, now_s: float) -> list:
        if kind == "MISSION_COUNT" and self._count is None:
            self._count = int(msg.count)
            if self._count != len(self.items):
                return self._mismatch(now_s)
            if self._count == 0:
                return self._matched(now_s)
            return self._send(M.MAVLink_mission_request_int_message(*self.target, 0, FENCE), now_s)
        if kind == "MISSION_ITEM_INT" and self._count is not None and msg.seq == self._seq:
            try:
                item = item_from_mission_item(msg)
            except MessageError:
                item = None
            if item != self.items[self._seq]:
                return [self._ack(M.MAV_MISSION_ACCEPTED)] + self._mismatch(now_s)
            self._seq += 1
            if self._seq < self._count:
                return self._send(M.MAVLink_mission_request_int_message(*self.target, self._seq,
                                                                        FENCE), now_s)
            return [self._ack(M.MAV_MISSION_ACCEPTED)] + self._matched(now_s)
        if kind == "MISSION_ACK":  # the download was refused (an upload is running)
            return self._fail(f"download refused ({msg.type})", now_s)
        return []

    def _mismatch(self, now_s: float) -> list:
        if self._uploaded:
            return self._fail("read back differs from what was uploaded", now_s)
        return self._upload(now_s)

    def _matched(self, now_s: float) -> list:
        if self._uploaded or not self.params:
            self.events.append("fence read back: it matches the scenario")
        self.state, self._param = FenceState.PARAMS, 0
        return self._set_param(now_s)

    def _on_upload(self, kind: str, msg, now_s: float) -> list:
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            seq = int(msg.seq)
            if not 0 <= seq < len(self.items):
                return []
            self._seq, self._requested = seq, True
            return self._send(mission_item(self.items[seq], seq, target_system=self.target[0],
                                           target_component=self.target[1]), now_s)
        if kind == "MISSION_ACK":
            if msg.type == M.MAV_MISSION_INVALID_SEQUENCE:
                return []  # a duplicate of ours; the autopilot asks again for what it needs
            if msg.type == M.MAV_MISSION_ACCEPTED and (self._seq == len(self.items) - 1
                                                       or not self.items):
                self._uploaded = True
                self.events.append(f"fence uploaded: {len(self.items)} item(s)")
                return self._verify(now_s)
            return self._fail(f"upload refused (MISSION_ACK {msg.type})", now_s)
        return []

    def _on_param_value(self, msg, now_s: float) -> list:
        if self.state is not FenceState.PARAMS:
            return []
        p = self.params[self._param]
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode()
        if name.rstrip("\x00") != p.name:
            return []
        if _f32(msg.param_value) != _f32(p.value):
            return self._fail(f"{p.name} is {msg.param_value:g}, not {p.value:g}", now_s)
        self._param += 1
        return self._set_param(now_s)

    # -- time -----------------------------------------------------------------------------
    def poll(self, now_s: float) -> list:
        """Re-send an unanswered step, give up on one, or start the next attempt."""
        if self.state is FenceState.FAILED and now_s >= self._retry_at_s:
            self._retry_at_s = math.inf
            return self.start(now_s)
        if self.state not in (FenceState.VERIFY, FenceState.UPLOAD, FenceState.PARAMS):
            return []
        if now_s - self._sent_s < self.retry_s:
            return []
        if self.state is FenceState.UPLOAD and self._requested:
            # The autopilot drives an upload once it asks (it re-requests by itself).
            if now_s - self._sent_s < self.retry_s * self.tries:
                return []
            return self._fail("the upload stopped half way", now_s)
        if self._sends >= self.tries:
            what = {FenceState.VERIFY: "no answer to the fence download",
                    FenceState.UPLOAD: "no answer to the fence upload",
                    FenceState.PARAMS: f"no answer to PARAM_SET "
                                       f"{self.params[self._param].name}"}[self.state]
            return self._fail(what, now_s)
        return self._send(self._last, now_s, first=False)
