"""Decoding an autopilot's MAVLink telemetry into one frozen snapshot per aircraft.

`AircraftTelemetry` holds what a companion needs to plan with Eq. 18: the position in
the scenario's local ENU frame, the altitude, the heading psi and turn rate omega in
the ENU convention of Eq. 18 (psi = 0 east, counter-clockwise positive), the ground
velocity and speed, the flight mode, the armed flag and when the last heartbeat came.
``snapshot.apply(msg, now_s)`` returns a new snapshot and never mutates; messages from
other systems or components leave it unchanged (the same object is returned).

Sources:

- HEARTBEAT: mode (ArduPlane custom_mode), armed (base_mode SAFETY_ARMED), status,
  ``last_heartbeat_s`` = the caller's ``now_s`` at reception.
- GLOBAL_POSITION_INT: WGS84 position -> ENU via `protocol.geodesy` about the
  scenario origin (heights are taken as ellipsoidal, as the SITL writes them);
  ``relative_alt`` is the height above home; the NED velocity (cm/s) becomes ENU
  (vx north, vy east, vz down -> (vy, vx, -vz)). Its ``hdg`` (compass centidegrees)
  gives the heading only until the first ATTITUDE arrives.
- ATTITUDE: roll, pitch, heading psi = pi/2 - yaw (NED yaw is clockwise from north),
  wrapped to (-pi, pi]. The turn rate comes from the body rates through the Euler
  kinematics of a Z-Y-X attitude, psi_dot_ned = (q sin(phi) + r cos(phi)) / cos(theta),
  which is exact at any bank (in a coordinated turn the yaw gyro alone reads only
  psi_dot cos(phi)) and needs one message, while differentiating the heading needs two
  and amplifies the quantisation of ``hdg``. omega = -psi_dot_ned.
- VFR_HUD: airspeed, ground speed, climb rate.
- WIND (ardupilotmega, which ArduPilot streams): ``direction`` is where the wind comes
  FROM (compass degrees) and ``speed`` its horizontal speed, so the air mass moves
  towards ENU (-speed sin(direction), -speed cos(direction)) (ArduPilot's
  GCS_MAVLINK::send_wind sends direction = atan2(-wind_E, -wind_N) of the NED wind).

A malformed value (a latitude out of range, a NaN angle) raises `MessageError` naming
the field; the snapshot it was applied to stays valid, so a daemon logs, counts and
carries on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from protocol.errors import MessageError, fmt_value
from protocol.geodesy import enu_from_geodetic
from protocol.mavlink_commands import PlaneMode, mavlink2
from protocol.scenario import Origin

__all__ = [
    "AircraftTelemetry",
    "wrap_pi",
    "enu_heading_from_ned_yaw",
    "ned_yaw_from_enu_heading",
    "compass_cdeg_from_enu_heading",
    "enu_heading_from_compass_cdeg",
    "heading_rate_from_body_rates",
]

_UNKNOWN_HDG = 65535  # GLOBAL_POSITION_INT.hdg when the heading is unknown


def wrap_pi(angle_rad: float) -> float:
    """``angle_rad`` wrapped to (-pi, pi]."""
    a = math.remainder(angle_rad, 2.0 * math.pi)  # in [-pi, pi]
    return math.pi if a == -math.pi else a


def enu_heading_from_ned_yaw(yaw_rad: float) -> float:
    """ENU heading psi (0 east, CCW) of a NED yaw (0 north, clockwise): pi/2 - yaw."""
    return wrap_pi(math.pi / 2 - yaw_rad)


def ned_yaw_from_enu_heading(heading_rad: float) -> float:
    """NED yaw (0 north, clockwise) of an ENU heading psi; inverse of the above."""
    return wrap_pi(math.pi / 2 - heading_rad)


def compass_cdeg_from_enu_heading(heading_rad: float) -> int:
    """Compass heading in centidegrees, 0..35999, as GLOBAL_POSITION_INT.hdg."""
    deg = math.degrees(ned_yaw_from_enu_heading(heading_rad)) % 360.0
    return int(round(deg * 100.0)) % 36000


def enu_heading_from_compass_cdeg(hdg_cdeg: int) -> float:
    """ENU heading psi of a compass heading in centidegrees."""
    return enu_heading_from_ned_yaw(math.radians(hdg_cdeg / 100.0))


def heading_rate_from_body_rates(
    roll_rad: float, pitch_rad: float, pitch_rate_rad_s: float, yaw_rate_rad_s: float
) -> float:
    """NED yaw-angle rate psi_dot of body rates (q, r) at attitude (phi, theta).

    Z-Y-X Euler kinematics: psi_dot = (q sin(phi) + r cos(phi)) / cos(theta).
    """
    c = math.cos(pitch_rad)
    if abs(c) < 1e-6:
        raise MessageError("ATTITUDE.pitch", "vertical attitude: the heading rate is undefined")
    return (pitch_rate_rad_s * math.sin(roll_rad) + yaw_rate_rad_s * math.cos(roll_rad)) / c


def _finite_fields(msg, names: tuple[str, ...]) -> None:
    for name in names:
        value = getattr(msg, name)
        if not math.isfinite(value):
            raise MessageError(f"{msg.get_type()}.{name}",
                               f"must be finite (got {fmt_value(value)})")


@dataclass(frozen=True)
class AircraftTelemetry:
    """The latest known state of one aircraft (system_id, component_id).

    Angles in radians, ENU convention for heading and turn rate (Eq. 18); ``*_stamp_s``
    and ``last_heartbeat_s`` are the receiver's clock (the ``now_s`` given to `apply`),
    ``*_time_boot_ms`` the autopilot's. None means "not received yet".
    """

    origin: Origin
    system_id: int
    component_id: int = 1
    # HEARTBEAT
    last_heartbeat_s: float | None = None
    mode_number: int | None = None
    armed: bool = False
    base_mode: int = 0
    system_status: int | None = None
    vehicle_type: int | None = None
    autopilot: int | None = None
    # GLOBAL_POSITION_INT
    pos_enu_m: tuple[float, float, float] | None = None
    alt_msl_m: float | None = None
    alt_rel_home_m: float | None = None
    vel_enu_m_s: tuple[float, float, float] | None = None
    position_time_boot_ms: int | None = None
    position_stamp_s: float | None = None
    # ATTITUDE (heading falls back to GLOBAL_POSITION_INT.hdg, see heading_source)
    roll_rad: float | None = None
    pitch_rad: float | None = None
    heading_rad: float | None = None
    heading_source: str | None = None
    turn_rate_rad_s: float | None = None
    attitude_time_boot_ms: int | None = None
    attitude_stamp_s: float | None = None
    # VFR_HUD (ground speed also from GLOBAL_POSITION_INT; the latest wins)
    airspeed_m_s: float | None = None
    ground_speed_m_s: float | None = None
    climb_m_s: float | None = None
    # WIND: the velocity of the air mass, ENU
    wind_enu_m_s: tuple[float, float] | None = None
    wind_stamp_s: float | None = None

    # -- derived -------------------------------------------------------------------
    @property
    def mode_name(self) -> str | None:
        if self.mode_number is None:
            return None
        try:
            return PlaneMode(self.mode_number).name
        except ValueError:
            return f"MODE_{self.mode_number}"

    @property
    def guided(self) -> bool:
        return self.mode_number == PlaneMode.GUIDED

    @property
    def course_rad(self) -> float | None:
        """ENU direction of the ground velocity (the track), None when not moving."""
        if self.vel_enu_m_s is None or math.hypot(*self.vel_enu_m_s[:2]) == 0.0:
            return None
        return math.atan2(self.vel_enu_m_s[1], self.vel_enu_m_s[0])

    def heartbeat_age_s(self, now_s: float) -> float:
        """Seconds since the last heartbeat (infinite if none yet)."""
        return math.inf if self.last_heartbeat_s is None else now_s - self.last_heartbeat_s

    @property
    def ready(self) -> bool:
        """True once a heartbeat, a position and a heading have all been received."""
        return (self.last_heartbeat_s is not None and self.pos_enu_m is not None
                and self.heading_rad is not None)

    # -- decoding ------------------------------------------------------------------
    def apply(self, msg, now_s: float) -> AircraftTelemetry:
        """The snapshot after ``msg`` (received at ``now_s``); ``self`` if it is not ours."""
        if msg.get_srcSystem() != self.system_id or msg.get_srcComponent() != self.component_id:
            return self
        kind = msg.get_type()
        handler = _HANDLERS.get(kind)
        return self if handler is None else handler(self, msg, float(now_s))


def _heartbeat(t: AircraftTelemetry, msg, now_s: float) -> AircraftTelemetry:
    if msg.autopilot == mavlink2.MAV_AUTOPILOT_INVALID:
        return t  # not an autopilot heartbeat (a companion sharing the ids)
    return replace(
        t,
        last_heartbeat_s=now_s,
        mode_number=int(msg.custom_mode),
        armed=bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED),
        base_mode=int(msg.base_mode),
        system_status=int(msg.system_status),
        vehicle_type=int(msg.type),
        autopilot=int(msg.autopilot),
    )


def _global_position_int(t: AircraftTelemetry, msg, now_s: float) -> AircraftTelemetry:
    if not -900_000_000 <= msg.lat <= 900_000_000:
        raise MessageError("GLOBAL_POSITION_INT.lat", f"out of range: {msg.lat} degE7")
    if not -1_800_000_000 <= msg.lon <= 1_800_000_000:
        raise MessageError("GLOBAL_POSITION_INT.lon", f"out of range: {msg.lon} degE7")
    if msg.hdg != _UNKNOWN_HDG and not 0 <= msg.hdg < 36000:
        raise MessageError("GLOBAL_POSITION_INT.hdg", f"out of range: {msg.hdg} cdeg")
    lat, lon, alt = msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3
    e, n, u = enu_from_geodetic(lat, lon, alt, t.origin)
    vel = (msg.vy * 0.01, msg.vx * 0.01, -msg.vz * 0.01)  # NED cm/s -> ENU m/s
    changes: dict = dict(
        pos_enu_m=(float(e), float(n), float(u)),
        alt_msl_m=alt,
        alt_rel_home_m=msg.relative_alt * 1e-3,
        vel_enu_m_s=vel,
        ground_speed_m_s=math.hypot(vel[0], vel[1]),
        position_time_boot_ms=int(msg.time_boot_ms),
        position_stamp_s=now_s,
    )
    if msg.hdg != _UNKNOWN_HDG and t.heading_source != "ATTITUDE":
        changes.update(heading_rad=enu_heading_from_compass_cdeg(msg.hdg),
                       heading_source="GLOBAL_POSITION_INT")
    return replace(t, **changes)


def _attitude(t: AircraftTelemetry, msg, now_s: float) -> AircraftTelemetry:
    _finite_fields(msg, ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"))
    psi_dot_ned = heading_rate_from_body_rates(msg.roll, msg.pitch, msg.pitchspeed, msg.yawspeed)
    return replace(
        t,
        roll_rad=float(msg.roll),
        pitch_rad=float(msg.pitch),
        heading_rad=enu_heading_from_ned_yaw(msg.yaw),
        heading_source="ATTITUDE",
        turn_rate_rad_s=-psi_dot_ned,
        attitude_time_boot_ms=int(msg.time_boot_ms),
        attitude_stamp_s=now_s,
    )


def _vfr_hud(t: AircraftTelemetry, msg, now_s: float) -> AircraftTelemetry:
    _finite_fields(msg, ("airspeed", "groundspeed", "climb"))
    return replace(t, airspeed_m_s=float(msg.airspeed), ground_speed_m_s=float(msg.groundspeed),
                   climb_m_s=float(msg.climb))


def _wind(t: AircraftTelemetry, msg, now_s: float) -> AircraftTelemetry:
    _finite_fields(msg, ("direction", "speed", "speed_z"))
    if not 0.0 <= msg.speed <= 100.0:
        raise MessageError("WIND.speed", f"out of range: {fmt_value(msg.speed)} m/s")
    from_rad = math.radians(msg.direction)
    wind = (-msg.speed * math.sin(from_rad), -msg.speed * math.cos(from_rad))
    return replace(t, wind_enu_m_s=(float(wind[0]), float(wind[1])), wind_stamp_s=now_s)


_HANDLERS = {
    "HEARTBEAT": _heartbeat,
    "GLOBAL_POSITION_INT": _global_position_int,
    "ATTITUDE": _attitude,
    "VFR_HUD": _vfr_hud,
    "WIND": _wind,
}
