"""Geofence items of the MAVLink mission protocol (MAV_MISSION_TYPE_FENCE). Pure.

A polygon fence travels as MISSION_ITEM_INTs of mission_type FENCE, one per vertex,
each with command MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION (5001, keep in) or
..._EXCLUSION (5002, keep out), param1 the polygon's vertex count, x / y the vertex's
latitude / longitude in degE7 (ArduPilot: libraries/GCS_MAVLink/
MissionItemProtocol_Fence.cpp, convert_MISSION_ITEM_INT_to_AC_PolyFenceItem; PX4
accepts the same items). Consecutive items with the same command and count form one
polygon; a valid fence has complete polygons of at least 3 vertices
(libraries/AC_Fence/AC_PolyFence_loader.cpp, validate_fence).

`fence_items` turns a scenario's airspace (ENU metres about the scenario origin) into
those items: the keep-in polygon as an inclusion, every no-fly zone as an exclusion.
`polygons` groups received items back into polygons, with the reason if they are not a
valid fence. The altitude band is not an item: it goes into parameters (ArduPilot
FENCE_ALT_MIN / FENCE_ALT_MAX above home, PX4 GF_MAX_VER_DIST).
"""

from __future__ import annotations

from dataclasses import dataclass

from protocol.airspace import Airspace
from protocol.errors import MessageError
from protocol.geodesy import geodetic_from_enu
from protocol.mavlink_commands import mavlink2
from protocol.scenario import Origin

__all__ = ["FENCE", "INCLUSION", "EXCLUSION", "FenceItem", "fence_items", "mission_item",
           "item_from_mission_item", "FencePolygon", "polygons"]

M = mavlink2
FENCE = M.MAV_MISSION_TYPE_FENCE
INCLUSION = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_INCLUSION
EXCLUSION = M.MAV_CMD_NAV_FENCE_POLYGON_VERTEX_EXCLUSION
_FRAMES = (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
           M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, M.MAV_FRAME_GLOBAL_TERRAIN_ALT,
           M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT)


@dataclass(frozen=True)
class FenceItem:
    """One vertex: its polygon's kind (INCLUSION / EXCLUSION) and size, and where it is."""

    command: int
    vertex_count: int
    lat_e7: int
    lon_e7: int


def _ring_items(ring, command: int, origin: Origin) -> list[FenceItem]:
    out = []
    for x, y in ring:
        lat, lon, _ = geodetic_from_enu(float(x), float(y), 0.0, origin)
        out.append(FenceItem(command, len(ring), int(round(float(lat) * 1e7)),
                             int(round(float(lon) * 1e7))))
    return out


def fence_items(airspace: Airspace | None, origin: Origin) -> tuple[FenceItem, ...]:
    """The fence items of ``airspace``: keep-in first, then each no-fly zone."""
    if airspace is None:
        return ()
    items: list[FenceItem] = []
    if airspace.keep_in_m is not None:
        items += _ring_items(airspace.keep_in_m, INCLUSION, origin)
    for ring in airspace.no_fly_m:
        items += _ring_items(ring, EXCLUSION, origin)
    return tuple(items)


def mission_item(item: FenceItem, seq: int, *, target_system: int, target_component: int):
    """MISSION_ITEM_INT of fence item ``item`` at ``seq``."""
    return M.MAVLink_mission_item_int_message(
        target_system, target_component, seq, M.MAV_FRAME_GLOBAL, item.command, 0, 0,
        float(item.vertex_count), 0.0, 0.0, 0.0, item.lat_e7, item.lon_e7, 0.0, FENCE)


def item_from_mission_item(msg) -> FenceItem:
    """The fence item a MISSION_ITEM_INT carries; `MessageError` (with the MAV_MISSION
    result to answer in ``.result``) if it is not one."""
    def bad(field: str, why: str, result: int):
        err = MessageError(f"MISSION_ITEM_INT.{field}", why)
        err.result = result
        return err

    if msg.frame not in _FRAMES:
        raise bad("frame", f"unsupported frame {msg.frame}", M.MAV_MISSION_UNSUPPORTED_FRAME)
    if msg.command not in (INCLUSION, EXCLUSION):
        raise bad("command", f"not a polygon vertex ({msg.command})", M.MAV_MISSION_UNSUPPORTED)
    p1 = float(msg.param1)
    if not (0.0 <= p1 <= 255.0) or p1 != p1:
        raise bad("param1", f"vertex count {p1} out of 0..255", M.MAV_MISSION_INVALID_PARAM1)
    if not (-900_000_000 <= msg.x <= 900_000_000 and -1_800_000_000 <= msg.y <= 1_800_000_000):
        raise bad("x", f"latitude/longitude out of range ({msg.x}, {msg.y})",
                  M.MAV_MISSION_INVALID_PARAM5_X)
    return FenceItem(int(msg.command), int(p1), int(msg.x), int(msg.y))


@dataclass(frozen=True)
class FencePolygon:
    inclusion: bool
    vertices_deg: tuple[tuple[float, float], ...]  # (lat, lon)


def polygons(items: tuple[FenceItem, ...]) -> tuple[tuple[FencePolygon, ...], str]:
    """The polygons of ``items`` and "" if they form a valid fence, else () and why."""
    out: list[FencePolygon] = []
    i = 0
    while i < len(items):
        first = items[i]
        n = first.vertex_count
        if n < 3:
            return (), f"invalid vertex count ({n}) at item {i}"
        ring = items[i:i + n]
        if len(ring) < n or any(v.command != first.command or v.vertex_count != n
                                for v in ring):
            return (), f"incomplete polygon of {n} vertices at item {i}"
        out.append(FencePolygon(first.command == INCLUSION,
                                tuple((v.lat_e7 * 1e-7, v.lon_e7 * 1e-7) for v in ring)))
        i += n
    return tuple(out), ""
