"""The stand-in's geofence: the mission-protocol upload and download, and the breach test.

Pure: every method takes ``now_s`` and returns the messages to send.

Transfer (`FenceTransfer`), as ArduPilot's MissionItemProtocol.cpp and
MissionItemProtocol_Fence.cpp do it for MAV_MISSION_TYPE_FENCE:

    upload    MISSION_COUNT(n) -> MISSION_REQUEST_INT(0) -> MISSION_ITEM_INT(0) -> ... ->
              MISSION_REQUEST_INT(n-1) -> MISSION_ITEM_INT(n-1) -> MISSION_ACK(result)
    download  MISSION_REQUEST_LIST -> MISSION_COUNT(n) -> MISSION_REQUEST_INT(i) ->
              MISSION_ITEM_INT(i) ... (-> the client's MISSION_ACK)
    clear     MISSION_CLEAR_ALL -> MISSION_ACK(ACCEPTED)

* an upload is owned by the (system, component) that sent MISSION_COUNT: a count from
  anyone else meanwhile is DENIED, the owner may restart it; items from another sender
  are DENIED, an item out of sequence is answered INVALID_SEQUENCE (the upload goes on);
  an item that is not a polygon vertex ends the upload with its result (UNSUPPORTED,
  UNSUPPORTED_FRAME, INVALID_PARAM1, ...);
* the request is re-sent after 1 s without the next item, and the upload is cancelled
  after 8 s (MISSION_ACK OPERATION_CANCELLED, "Fence upload timeout");
* on the last item the fence is validated (complete polygons of >= 3 vertices,
  AC_PolyFence_loader::validate_fence): ACCEPTED and stored, or ERROR and the old fence
  kept; a count of 0 clears the fence;
* while an upload runs, downloads are DENIED; a request beyond the end is
  INVALID_SEQUENCE. Legacy MISSION_REQUEST is answered with MISSION_ITEM.

Breach test (`Geofence.check`), as AC_Fence.cpp: with FENCE_TYPE bits 1 max altitude,
2 circle about home, 4 polygons, 8 min altitude, a position breaches the polygons when
it is inside any exclusion or outside an inclusion (the intersection of the inclusions;
FENCE_OPTIONS bit 1: their union), the circle beyond FENCE_RADIUS from home, the
ceiling at or above FENCE_ALT_MAX and the floor at or below FENCE_ALT_MIN (heights above
home). The floor arms itself only once the aircraft is FENCE_MARGIN above it
(auto_enable_fence_floor). A fence type is "present" when configured (polygons: once
loaded). `check` returns the fences newly breached; the caller takes the action.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

from protocol.airspace import inside_point
from protocol.errors import MessageError
from protocol.fence_items import (
    FENCE,
    FenceItem,
    FencePolygon,
    item_from_mission_item,
    mission_item,
    polygons,
)
from protocol.geodesy import enu_from_geodetic
from protocol.mavlink_commands import mavlink2
from protocol.scenario import Origin

__all__ = ["ALT_MAX", "CIRCLE", "POLYGON", "ALT_MIN", "FenceTransfer", "FenceLimits",
           "Geofence", "Reply"]

log = logging.getLogger(__name__)
M = mavlink2
ALT_MAX, CIRCLE, POLYGON, ALT_MIN = 1, 2, 4, 8  # AC_FENCE_TYPE_*
MAX_ITEMS = 100  # fence items the stand-in stores
UPLOAD_TIMEOUT_S = 8.0  # MissionItemProtocol::upload_timeout_ms
REQUEST_RESEND_S = 1.0  # wp_recv_timeout_ms


@dataclass(frozen=True)
class Reply:
    msg: object
    link: int


@dataclass
class _Upload:
    owner: tuple[int, int]
    link: int
    count: int
    items: list[FenceItem | None]
    next_seq: int = 0
    last_receive_s: float = 0.0
    last_request_s: float = 0.0


class FenceTransfer:
    """The fence's mission-protocol transfers (module docstring)."""

    def __init__(self) -> None:
        self.items: tuple[FenceItem, ...] = ()
        self.polygons: tuple[FencePolygon, ...] = ()
        self.version = 0  # bumped on every change of the stored fence
        self._upload: _Upload | None = None
        self.announcements: list[str] = []  # STATUSTEXT texts for the caller

    @property
    def receiving(self) -> bool:
        return self._upload is not None

    def _ack(self, src, result: int, link: int) -> Reply:
        return Reply(M.MAVLink_mission_ack_message(src[0], src[1], result, FENCE), link)

    def _request(self, u: _Upload, now_s: float) -> Reply:
        u.last_request_s = now_s
        return Reply(M.MAVLink_mission_request_int_message(u.owner[0], u.owner[1], u.next_seq,
                                                           FENCE), u.link)

    def _store(self, items: tuple[FenceItem, ...]) -> str:
        polys, why = polygons(items)
        if why:
            return why
        self.items, self.polygons = items, polys
        self.version += 1
        log.info("fence: %d item(s), %d polygon(s) stored", len(items), len(polys))
        return ""

    def on_count(self, msg, link: int, src, now_s: float) -> list[Reply]:
        u = self._upload
        if u is not None and src != u.owner:
            return [self._ack(src, M.MAV_MISSION_DENIED, link)]
        self._upload = None
        if msg.count > MAX_ITEMS:
            self.announcements.append(f"Only {MAX_ITEMS} items are supported")
            return [self._ack(src, M.MAV_MISSION_NO_SPACE, link)]
        if msg.count == 0:
            why = self._store(())
            return [self._ack(src, M.MAV_MISSION_ACCEPTED if not why else M.MAV_MISSION_ERROR,
                              link)]
        self._upload = _Upload(src, link, int(msg.count), [None] * int(msg.count),
                               last_receive_s=now_s)
        return [self._request(self._upload, now_s)]

    def on_item(self, msg, link: int, src, now_s: float) -> list[Reply]:
        u = self._upload
        if u is None:
            return [self._ack(src, M.MAV_MISSION_ERROR, link)]
        if msg.seq != u.next_seq:
            return [self._ack(src, M.MAV_MISSION_INVALID_SEQUENCE, link)]
        if src != u.owner:
            return [self._ack(src, M.MAV_MISSION_DENIED, link)]
        try:
            u.items[msg.seq] = item_from_mission_item(msg)
        except MessageError as exc:
            self._upload = None
            return [self._ack(src, getattr(exc, "result", M.MAV_MISSION_ERROR), link)]
        u.last_receive_s = now_s
        u.next_seq += 1
        if u.next_seq < u.count:
            return [self._request(u, now_s)]
        self._upload = None
        why = self._store(tuple(u.items))
        if why:
            self.announcements.append(f"Fence upload refused: {why}")
            return [self._ack(src, M.MAV_MISSION_ERROR, link)]
        return [self._ack(src, M.MAV_MISSION_ACCEPTED, link)]

    def on_request_list(self, msg, link: int, src) -> list[Reply]:
        if self._upload is not None:
            return [self._ack(src, M.MAV_MISSION_DENIED, link)]
        return [Reply(M.MAVLink_mission_count_message(src[0], src[1], len(self.items), FENCE),
                      link)]

    def on_request(self, msg, link: int, src, legacy: bool = False) -> list[Reply]:
        if self._upload is not None:
            return [self._ack(src, M.MAV_MISSION_DENIED, link)]
        if not 0 <= msg.seq < len(self.items):
            return [self._ack(src, M.MAV_MISSION_INVALID_SEQUENCE, link)]
        item = mission_item(self.items[msg.seq], msg.seq, target_system=src[0],
                            target_component=src[1])
        if legacy:
            item = M.MAVLink_mission_item_message(
                src[0], src[1], msg.seq, item.frame, item.command, 0, 0, item.param1, 0.0, 0.0,
                0.0, item.x * 1e-7, item.y * 1e-7, 0.0, FENCE)
        return [Reply(item, link)]

    def on_clear_all(self, link: int, src) -> list[Reply]:
        if self._upload is not None:
            return [self._ack(src, M.MAV_MISSION_ERROR, link)]
        self._store(())
        return [self._ack(src, M.MAV_MISSION_ACCEPTED, link)]

    def poll(self, now_s: float) -> list[Reply]:
        """Re-send the pending request, or cancel an upload gone silent."""
        u = self._upload
        if u is None:
            return []
        if now_s - u.last_receive_s > UPLOAD_TIMEOUT_S:
            self._upload = None
            self.announcements.append("Fence upload timeout")
            return [self._ack(u.owner, M.MAV_MISSION_OPERATION_CANCELLED, u.link)]
        if now_s - u.last_request_s > REQUEST_RESEND_S:
            return [self._request(u, now_s)]
        return []


@dataclass(frozen=True)
class FenceLimits:
    """What the profile's parameters switch on (None: that fence is off)."""

    polygons: bool = False
    union: bool = False  # FENCE_OPTIONS bit 1
    alt_max_m: float | None = None
    alt_min_m: float | None = None
    radius_m: float | None = None
    margin_m: float = 2.0


# Farther than this from every edge, `inside_point` gives the exact even-odd answer: its
# only rounded step, the x of an edge's crossing, errs by some 1e-16 of the coordinates,
# and a crossing is at least the point's distance to that edge away from it.
_EDGE_MARGIN_M = 1e-3


def _distance_to_edge_m(x: float, y: float, ax: float, ay: float, bx: float,
                        by: float) -> float:
    """Distance from (x, y) to the segment a-b."""
    dx, dy = bx - ax, by - ay
    len2 = dx * dx + dy * dy
    t = 0.0 if len2 == 0.0 else min(1.0, max(0.0, ((x - ax) * dx + (y - ay) * dy) / len2))
    return math.hypot(x - (ax + t * dx), y - (ay + t * dy))


@dataclass
class Geofence:
    """Stored polygons in ENU about the scenario origin, and the breach state."""

    origin: Origin
    transfer: FenceTransfer = field(default_factory=FenceTransfer)
    breaches: int = 0  # AC_FENCE_TYPE_* bits currently breached
    breach_count: int = 0
    breach_time_s: float = 0.0  # of the first breach of the current episode
    floor_armed: bool = False
    # (inclusion, ring of (east_m, north_m) floats) per stored polygon
    _enu: list[tuple[bool, tuple[tuple[float, float], ...]]] = field(default_factory=list)
    _version: int = -1
    # The last answer of `polygon_breached` and the disk about its position where it
    # holds: (x_m, y_m, radius_m^2, union, breached), None before the first.
    _answer: tuple | None = None

    def _rings(self) -> list[tuple[bool, tuple[tuple[float, float], ...]]]:
        if self._version != self.transfer.version:
            self._enu = []
            for poly in self.transfer.polygons:
                pts = [enu_from_geodetic(lat, lon, self.origin.alt_m, self.origin)[:2]
                       for lat, lon in poly.vertices_deg]
                ring = tuple((float(e), float(n)) for e, n in pts)
                self._enu.append((poly.inclusion, ring))
            self._version = self.transfer.version
            self._answer = None
        return self._enu

    @property
    def has_polygons(self) -> bool:
        return bool(self.transfer.polygons)

    def polygon_breached(self, pos_enu_m, union: bool = False) -> bool:
        """Inside an exclusion, or outside the inclusions (their intersection; ``union``:
        their union).

        The fence is tested at every physics step, mostly far from its edges. So the
        answer is kept with the disk about the tested position whose points all lie more
        than _EDGE_MARGIN_M from every edge: within it no edge is crossed, so the exact
        answer is the same, and `inside_point` gives the exact answer. A position in the
        disk gets the kept answer; any other a fresh test and a new disk."""
        x, y = float(pos_enu_m[0]), float(pos_enu_m[1])
        rings = self._rings()
        kept = self._answer
        if kept is not None and kept[3] == union and \
                (x - kept[0]) ** 2 + (y - kept[1]) ** 2 < kept[2]:
            return kept[4]
        breached = self._polygon_breached(x, y, rings, union)
        clear_m = min((_distance_to_edge_m(x, y, *ring[i - 1], *ring[i])
                       for _, ring in rings for i in range(len(ring))), default=math.inf)
        radius_m = clear_m - 2 * _EDGE_MARGIN_M
        self._answer = (x, y, radius_m * radius_m if radius_m > 0 else -1.0, union, breached)
        return breached

    @staticmethod
    def _polygon_breached(x: float, y: float, rings, union: bool) -> bool:
        if any(inside_point(r, x, y) for inc, r in rings if not inc):
            return True
        incl = [inside_point(r, x, y) for inc, r in rings if inc]
        if not incl:
            return False
        return not (any(incl) if union else all(incl))

    def check(self, pos_enu_m, home_enu_m, limits: FenceLimits, now_s: float) -> int:
        """The fence types newly breached at ``pos_enu_m`` (and the state updated)."""
        height = float(pos_enu_m[2]) - float(home_enu_m[2])
        now_breached = 0
        if limits.alt_max_m is not None and height >= limits.alt_max_m:
            now_breached |= ALT_MAX
        if limits.alt_min_m is not None:
            if not self.floor_armed and height >= limits.alt_min_m + limits.margin_m:
                self.floor_armed = True
            if self.floor_armed and height <= limits.alt_min_m:
                now_breached |= ALT_MIN
        else:
            self.floor_armed = False
        if limits.radius_m is not None and math.hypot(
                pos_enu_m[0] - home_enu_m[0], pos_enu_m[1] - home_enu_m[1]) >= limits.radius_m:
            now_breached |= CIRCLE
        if limits.polygons and self.has_polygons and self.polygon_breached(pos_enu_m,
                                                                          limits.union):
            now_breached |= POLYGON
        fresh = now_breached & ~self.breaches
        if fresh:
            if not self.breaches:
                self.breach_time_s = now_s
            self.breach_count += 1
        self.breaches = now_breached
        return fresh

    def clear(self) -> None:
        self.breaches = 0
