"""Telemetry the stand-in sends: message builders and a per-link stream schedule.

`build` turns a `VehicleSnapshot` (the simulated time, the flight state as the profile's
model reports it, and the status) into one MAVLink 2 message of the requested id, in the
units and frames MAVLink specifies: positions in WGS84 (degE7, mm) from the ENU state via
`protocol.geodesy`, heights ellipsoidal (no geoid model, so "MSL" = ellipsoidal here),
NED velocities in cm/s, compass headings, the NED attitude and FRD body rates. A message
the snapshot does not call for (FENCE_STATUS with the fence disabled, as ArduPilot's
GCS_Fence.cpp) builds to None and is not sent.

WIND is built as ArduPlane builds it (ArduPlane/GCS_MAVLink_Plane.cpp, send_wind): with
the wind (the air's velocity) in NED, direction = degrees(atan2(-wind_e, -wind_n)), the
compass direction it comes FROM in (-180, 180]; speed = the horizontal speed;
speed_z = the NED down component (0 here).

`StreamSchedule` keeps, for one link, the interval of every streamed message and when
it is next due, as ArduPilot keeps them per channel: MAV_CMD_SET_MESSAGE_INTERVAL and
REQUEST_DATA_STREAM on one link change that link only. Due times advance by whole
intervals on the simulated clock, so rates are exact in simulated time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

from protocol.geodesy import geodetic_from_enu
from protocol.mavlink_commands import PlaneMode, mavlink2
from protocol.scenario import Origin
from protocol.telemetry import compass_cdeg_from_enu_heading, enu_heading_from_ned_yaw
from sitl_sim.autopilot.aircraft import Attitude

__all__ = [
    "DEFAULT_RATES_HZ",
    "PX4_RATES_HZ",
    "DATA_STREAM_GROUPS",
    "FenceReport",
    "VehicleSnapshot",
    "geodetic",
    "StreamSchedule",
    "build",
    "base_mode",
    "statustext",
    "FLIGHT_SW_VERSION",
    "CAPABILITIES",
]

M = mavlink2
HEARTBEAT = M.MAVLINK_MSG_ID_HEARTBEAT
SYS_STATUS = M.MAVLINK_MSG_ID_SYS_STATUS
GPS_RAW_INT = M.MAVLINK_MSG_ID_GPS_RAW_INT
GLOBAL_POSITION_INT = M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT
ATTITUDE = M.MAVLINK_MSG_ID_ATTITUDE
VFR_HUD = M.MAVLINK_MSG_ID_VFR_HUD
HOME_POSITION = M.MAVLINK_MSG_ID_HOME_POSITION
EXTENDED_SYS_STATE = M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE
AUTOPILOT_VERSION = M.MAVLINK_MSG_ID_AUTOPILOT_VERSION
WIND = M.MAVLINK_MSG_ID_WIND
FENCE_STATUS = M.MAVLINK_MSG_ID_FENCE_STATUS

# Default rates (Hz) of the streamed messages, per link. ArduPlane streams WIND in its
# EXTRA3 group and FENCE_STATUS in EXTENDED_STATUS (while the fence is enabled).
DEFAULT_RATES_HZ: dict[int, float] = {
    HEARTBEAT: 1.0,
    SYS_STATUS: 1.0,
    GPS_RAW_INT: 2.0,
    GLOBAL_POSITION_INT: 10.0,
    ATTITUDE: 10.0,
    VFR_HUD: 2.0,
    HOME_POSITION: 1.0,
    EXTENDED_SYS_STATE: 1.0,
    WIND: 1.0,
    FENCE_STATUS: 1.0,
}
# PX4 has no ardupilotmega WIND.
PX4_RATES_HZ: dict[int, float] = {k: v for k, v in DEFAULT_RATES_HZ.items() if k != WIND}

# REQUEST_DATA_STREAM groups (ArduPilot-like); MAV_DATA_STREAM_ALL sets all of them.
DATA_STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (SYS_STATUS, GPS_RAW_INT, FENCE_STATUS),
    M.MAV_DATA_STREAM_POSITION: (GLOBAL_POSITION_INT,),
    M.MAV_DATA_STREAM_EXTRA1: (ATTITUDE,),
    M.MAV_DATA_STREAM_EXTRA2: (VFR_HUD,),
    M.MAV_DATA_STREAM_EXTRA3: (EXTENDED_SYS_STATE, HOME_POSITION, WIND),
}

# Reported as ArduPilot 4.5.0, development build: ground stations pick their ArduPlane
# support from the autopilot type and this version.
FLIGHT_SW_VERSION = (4 << 24) | (5 << 16) | (0 << 8) | M.FIRMWARE_VERSION_TYPE_DEV
CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE
    | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
)

_SENSORS = (
    M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | M.MAV_SYS_STATUS_SENSOR_3D_MAG | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | M.MAV_SYS_STATUS_SENSOR_DIFFERENTIAL_PRESSURE | M.MAV_SYS_STATUS_SENSOR_GPS
    | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
)

_GUIDED_LIKE = {PlaneMode.AUTO, PlaneMode.RTL, PlaneMode.LOITER, PlaneMode.GUIDED,
                PlaneMode.CIRCLE, PlaneMode.AVOID_ADSB, PlaneMode.TAKEOFF}
_MANUAL_LIKE = {PlaneMode.MANUAL, PlaneMode.TRAINING, PlaneMode.ACRO}


def base_mode(mode: PlaneMode, armed: bool) -> int:
    """HEARTBEAT.base_mode as ArduPlane computes it (GCS_MAVLINK_Plane::base_mode)."""
    flags = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if mode in _GUIDED_LIKE:
        flags |= M.MAV_MODE_FLAG_GUIDED_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
    elif mode in _MANUAL_LIKE:
        flags |= M.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
    elif mode != PlaneMode.INITIALISING:
        flags |= M.MAV_MODE_FLAG_STABILIZE_ENABLED
    if armed:
        flags |= M.MAV_MODE_FLAG_SAFETY_ARMED
    return flags


class FenceReport(NamedTuple):  # a tuple: built for every snapshot
    """The geofence as SYS_STATUS and FENCE_STATUS report it (AC_Fence sys_status_*)."""

    present: bool
    enabled: bool  # enabled and not report-only
    breached: bool
    streaming: bool  # FENCE_STATUS is sent (the fence is enabled)
    breach_count: int = 0
    breach_type: int = 0  # FENCE_BREACH_*
    breach_time_ms: int = 0


@dataclass
class VehicleSnapshot:
    """What the streams describe at one instant, as the profile's flight model has it.
    Read-only once built; not a frozen dataclass, whose __init__ (an object.__setattr__
    per field) would cost more than some of the messages built from it."""

    time_s: float  # simulated seconds since boot
    pos_enu_m: tuple[float, float, float]
    attitude: Attitude  # NED attitude, FRD body rates
    vel_enu_m_s: tuple[float, float, float]  # ground velocity
    airspeed_m_s: float
    on_ground: bool
    origin: Origin
    home_enu_m: tuple[float, float, float]
    home_geodetic: tuple[float, float, float]  # (lat_deg, lon_deg, alt_m) of home
    base_mode: int
    custom_mode: int
    armed: bool
    system_id: int
    autopilot: int = M.MAV_AUTOPILOT_ARDUPILOTMEGA
    system_status: int = M.MAV_STATE_ACTIVE
    errors_comm: int = 0
    throttle_pct: int = 50
    wind_enu_m_s: tuple[float, float] = (0.0, 0.0)
    fence: FenceReport | None = None
    flight_sw_version: int = FLIGHT_SW_VERSION
    capabilities: int = CAPABILITIES

    @cached_property
    def geodetic(self) -> tuple[float, float, float]:
        return geodetic(self.pos_enu_m, self.origin)

    @property
    def heading_rad(self) -> float:
        """ENU heading of the nose (from the NED yaw)."""
        return enu_heading_from_ned_yaw(self.attitude.yaw_rad)

    @property
    def time_boot_ms(self) -> int:
        return int(round(self.time_s * 1000.0)) & 0xFFFFFFFF

    @property
    def time_usec(self) -> int:
        return int(round(self.time_s * 1e6))


def geodetic(enu_m, origin: Origin) -> tuple[float, float, float]:
    """(lat_deg, lon_deg, alt_m) of an ENU point."""
    lat, lon, alt = geodetic_from_enu(enu_m[0], enu_m[1], enu_m[2], origin)
    return float(lat), float(lon), float(alt)


def _clamp_int(x: float, lo: int, hi: int) -> int:
    return int(max(lo, min(hi, round(x))))


def _deg_e7(x: float) -> int:
    return int(round(x * 1e7))


def statustext(severity: int, text: str):
    """STATUSTEXT, truncated to the 50 characters the field holds."""
    return M.MAVLink_statustext_message(int(severity), text.encode("ascii", "replace")[:50])


def _heartbeat(s: VehicleSnapshot):
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_FIXED_WING, s.autopilot, s.base_mode,
                                       s.custom_mode, s.system_status, 3)


def _sys_status(s: VehicleSnapshot):
    # As ArduPilot (GCS_Common.cpp, AC_Fence sys_status_*): the fence bit is present when
    # a fence is configured, enabled when enabled and not report-only, and healthy unless
    # breached; ground stations read a cleared health bit as a breach.
    present = enabled = _SENSORS
    health = _SENSORS | M.MAV_SYS_STATUS_GEOFENCE
    f = s.fence
    if f is not None:
        present |= M.MAV_SYS_STATUS_GEOFENCE if f.present else 0
        enabled |= M.MAV_SYS_STATUS_GEOFENCE if f.present and f.enabled else 0
        if f.present and f.breached:
            health &= ~M.MAV_SYS_STATUS_GEOFENCE
    return M.MAVLink_sys_status_message(present, enabled, health, 150, 12600, -1, -1, 0,
                                        min(s.errors_comm, 65535), 0, 0, 0, 0, 0, 0, 0)


def _gps_raw_int(s: VehicleSnapshot):
    lat, lon, alt = s.geodetic
    ve, vn, _ = s.vel_enu_m_s
    speed = math.hypot(ve, vn)
    cog = compass_cdeg_from_enu_heading(math.atan2(vn, ve)) if speed > 0 else 65535
    return M.MAVLink_gps_raw_int_message(
        s.time_usec, M.GPS_FIX_TYPE_3D_FIX, _deg_e7(lat), _deg_e7(lon), int(round(alt * 1000)),
        100, 150, _clamp_int(speed * 100, 0, 65534), cog, 12,
        int(round(alt * 1000)), 1000, 1500, 100, 0, 0)


def _global_position_int(s: VehicleSnapshot):
    lat, lon, alt = s.geodetic
    ve, vn, vu = s.vel_enu_m_s
    return M.MAVLink_global_position_int_message(
        s.time_boot_ms, _deg_e7(lat), _deg_e7(lon), int(round(alt * 1000)),
        int(round((alt - s.home_geodetic[2]) * 1000)),
        _clamp_int(vn * 100, -32768, 32767), _clamp_int(ve * 100, -32768, 32767),
        _clamp_int(-vu * 100, -32768, 32767), compass_cdeg_from_enu_heading(s.heading_rad))


def _attitude(s: VehicleSnapshot):
    a = s.attitude
    return M.MAVLink_attitude_message(s.time_boot_ms, a.roll_rad, a.pitch_rad, a.yaw_rad,
                                      a.roll_rate_rad_s, a.pitch_rate_rad_s, a.yaw_rate_rad_s)


def _vfr_hud(s: VehicleSnapshot):
    ve, vn, vu = s.vel_enu_m_s
    airspeed = 0.0 if s.on_ground else s.airspeed_m_s
    heading_deg = compass_cdeg_from_enu_heading(s.heading_rad) // 100
    throttle = 0 if (s.on_ground or not s.armed) else s.throttle_pct
    return M.MAVLink_vfr_hud_message(airspeed, math.hypot(ve, vn), heading_deg, throttle,
                                     s.geodetic[2], vu)


def _home_position(s: VehicleSnapshot):
    lat, lon, alt = s.home_geodetic
    hx, hy, hz = s.home_enu_m
    return M.MAVLink_home_position_message(
        _deg_e7(lat), _deg_e7(lon), int(round(alt * 1000)), hy, hx, -hz,  # local NED
        [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, s.time_usec)


def _extended_sys_state(s: VehicleSnapshot):
    landed = M.MAV_LANDED_STATE_ON_GROUND if s.on_ground else M.MAV_LANDED_STATE_IN_AIR
    return M.MAVLink_extended_sys_state_message(M.MAV_VTOL_STATE_FW, landed)


def _autopilot_version(s: VehicleSnapshot):
    return M.MAVLink_autopilot_version_message(
        s.capabilities, s.flight_sw_version, 0, 0, 0, b"relaysit", bytes(8), bytes(8), 0, 0,
        s.system_id, bytes(18))


def _wind(s: VehicleSnapshot):
    we, wn = s.wind_enu_m_s
    # ArduPlane: degrees(atan2f(-wind.y, -wind.x)) with wind = (north, east, down).
    return M.MAVLink_wind_message(math.degrees(math.atan2(-we, -wn)), math.hypot(we, wn), 0.0)


def _fence_status(s: VehicleSnapshot):
    f = s.fence
    if f is None or not f.streaming:
        return None
    return M.MAVLink_fence_status_message(int(f.breached), min(f.breach_count, 65535),
                                          f.breach_type, f.breach_time_ms & 0xFFFFFFFF,
                                          M.FENCE_MITIGATE_UNKNOWN)


_BUILDERS = {
    HEARTBEAT: _heartbeat,
    SYS_STATUS: _sys_status,
    GPS_RAW_INT: _gps_raw_int,
    GLOBAL_POSITION_INT: _global_position_int,
    ATTITUDE: _attitude,
    VFR_HUD: _vfr_hud,
    HOME_POSITION: _home_position,
    EXTENDED_SYS_STATE: _extended_sys_state,
    AUTOPILOT_VERSION: _autopilot_version,
    WIND: _wind,
    FENCE_STATUS: _fence_status,
}
BUILDABLE = frozenset(_BUILDERS)


def build(message_id: int, snapshot: VehicleSnapshot):
    """The message ``message_id`` describing ``snapshot`` (None if the snapshot does not
    call for one); KeyError if not buildable."""
    return _BUILDERS[message_id](snapshot)


class StreamSchedule:
    """Intervals and due times of the streamed messages on one link."""

    _EPS_S = 1e-9  # tolerance of the float sums of due times

    def __init__(self, now_s: float = 0.0, rates_hz: dict[int, float] | None = None) -> None:
        self._defaults = dict(DEFAULT_RATES_HZ if rates_hz is None else rates_hz)
        self._interval_s: dict[int, float | None] = {
            mid: 1.0 / hz for mid, hz in self._defaults.items()
        }
        self._next_s: dict[int, float] = {mid: now_s for mid in self._defaults}
        self._update_earliest()

    def streamable(self, message_id: int) -> bool:
        return message_id in self._defaults

    def interval_s(self, message_id: int) -> float | None:
        """The current interval of ``message_id`` (None: not streamed)."""
        return self._interval_s.get(message_id)

    def set_interval(self, message_id: int, interval_s: float | None, now_s: float) -> None:
        """Stream ``message_id`` every ``interval_s`` (None stops it), the first one now."""
        if message_id not in self._defaults:
            raise KeyError(message_id)
        self._interval_s[message_id] = interval_s
        self._next_s[message_id] = now_s
        self._update_earliest()

    def _update_earliest(self) -> None:
        """_earliest_s: the first due time of a streamed message (inf: none streamed)."""
        self._earliest_s = min((self._next_s[mid] for mid, interval in self._interval_s.items()
                                if interval is not None), default=math.inf)

    def reset(self, message_id: int, now_s: float) -> None:
        """Back to the default rate."""
        self.set_interval(message_id, 1.0 / self._defaults[message_id], now_s)

    def due(self, now_s: float) -> list[int]:
        """The message ids due at ``now_s``; each is then scheduled one interval later."""
        if now_s + self._EPS_S < self._earliest_s:
            return []  # nothing due (most steps): what the loop below finds, sooner
        out: list[int] = []
        for mid, interval in self._interval_s.items():
            if interval is None or now_s + self._EPS_S < self._next_s[mid]:
                continue
            out.append(mid)
            nxt = self._next_s[mid] + interval
            # After a stall, restart the cadence rather than send a burst.
            self._next_s[mid] = nxt if nxt + self._EPS_S > now_s else now_s + interval
        self._update_earliest()
        return out
