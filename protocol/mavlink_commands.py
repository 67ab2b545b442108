"""MAVLink command helpers: turn-rate commands, flight modes and the usual requests.

Pure: every function builds or reads a pymavlink message object (MAVLink 2, the
``ardupilotmega`` dialect) and never touches a socket. A shell sends the result with
``connection.mav.send(msg)``.

Sign conventions. The project's turn rate omega is the ENU heading rate of Eq. 18
(psi = 0 east, counter-clockwise positive). MAVLink attitude is NED / FRD: roll is
positive with the right wing down, yaw and body yaw rate are positive clockwise seen
from above. A left turn (omega > 0) is therefore a negative roll and a negative body
yaw rate; every helper here converts, so callers only ever see the ENU omega.

Turn commands in SET_ATTITUDE_TARGET (see also `protocol.px4_offboard` for PX4):

``bank`` (ArduPlane GUIDED). A coordinated turn at airspeed v and compass turn rate
chi_dot needs the bank angle tan(phi) = v chi_dot / g, so with chi_dot = -omega

    phi = atan(-v omega / g),        omega = -g tan(phi) / v,        g = 9.80665 m/s^2.

The roll goes into the quaternion (roll phi, pitch 0, yaw 0) with type_mask 198 =
0b11000110. ArduPlane's handler (ArduPlane/GCS_MAVLink_Plane.cpp,
handle_set_attitude_target) inverts the mask, ``inverted = mask ^ 0xFF``, and keeps
``inverted & 0b10000111`` to decide which Euler angles of the quaternion to force: roll
if that value has bit 0 or bit 7 set (or equals 0b10000000), pitch for bit 1, yaw for
bit 2. For 198 the inverted mask is 0b00111001, so only bit 0 survives: ArduPlane takes
the ROLL of the quaternion and nothing else ("roll only"), while TECS keeps pitch and
throttle (throttle is forced only when bit 6 of the inverted mask is set, and it is
not). ArduPlane ignores body rates entirely, so this is the only turn command it
honours. It forces the roll only in GUIDED, and only for GUIDED_TIMEOUT after the last
message.

``body_rate`` (the naive PX4 command): ATTITUDE_IGNORE | THROTTLE_IGNORE (type_mask 192
= 0b11000000) with body roll and pitch rates 0 and body yaw rate -omega. It flies on
neither autopilot. ArduPlane reads the three cleared rate bits as "force roll, pitch
and yaw from the quaternion": with the identity quaternion, wings level.
PX4's receiver takes its rate branch, pins roll and pitch rates at 0 and, with the
throttle ignored, has no thrust (before PR #27627) or takes no setpoint at all (after
it). `body_rate_command` still builds it (with an optional thrust) for the tests that
show this.

`decode_turn_fields` reads a mask the ArduPlane way: the roll of the quaternion when the
rule above forces it (192 is a wings-level command), None when it forces no roll.

Flight modes are ArduPlane's custom-mode numbers (`PlaneMode`), with pymavlink's
names so that MAVProxy and these helpers agree.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from protocol.errors import MessageError, ProtocolError, fmt_value

__all__ = [
    "mavlink2",
    "STANDARD_GRAVITY_M_S2",
    "BANK_TYPE_MASK",
    "BODY_RATE_TYPE_MASK",
    "FORCE_ARM_DISARM_MAGIC",
    "PlaneMode",
    "mode_number",
    "mode_name",
    "bank_angle_rad",
    "turn_rate_from_bank_rad_s",
    "quaternion_from_euler",
    "euler_from_quaternion",
    "TurnCommand",
    "bank_command",
    "body_rate_command",
    "decode_turn_fields",
    "decode_turn_command",
    "set_mode",
    "command_long",
    "do_set_mode",
    "arm_disarm",
    "request_message",
    "set_message_interval",
    "param_set",
    "param_request_read",
    "param_request_list",
    "companion_heartbeat",
]

STANDARD_GRAVITY_M_S2 = 9.80665  # g, the conventional standard value (CGPM 1901)

_ROLL_RATE_IGNORE = mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE  # bit 0
_PITCH_RATE_IGNORE = mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE  # bit 1
_YAW_RATE_IGNORE = mavlink2.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE  # bit 2
_THROTTLE_IGNORE = mavlink2.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE  # bit 6
_ATTITUDE_IGNORE = mavlink2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE  # bit 7

# 0b11000110: ignore attitude, throttle, pitch and yaw rates; ArduPlane reads it as
# "force the roll angle of the quaternion only" (module docstring).
BANK_TYPE_MASK = _ATTITUDE_IGNORE | _THROTTLE_IGNORE | _PITCH_RATE_IGNORE | _YAW_RATE_IGNORE
# 0b11000000: PX4 body-rate setpoint (roll, pitch and yaw rates all supplied).
BODY_RATE_TYPE_MASK = _ATTITUDE_IGNORE | _THROTTLE_IGNORE
assert BANK_TYPE_MASK == 198 and BODY_RATE_TYPE_MASK == 192

# ArduPilot's param2 of MAV_CMD_COMPONENT_ARM_DISARM that skips checks ("force").
FORCE_ARM_DISARM_MAGIC = 21196.0

_QUATERNION_NORM_TOL = 1e-3  # the tolerance ArduCopter applies to attitude targets


class PlaneMode(enum.IntEnum):
    """ArduPlane custom_mode numbers (HEARTBEAT.custom_mode, SET_MODE, DO_SET_MODE)."""

    MANUAL = 0
    CIRCLE = 1
    STABILIZE = 2
    TRAINING = 3
    ACRO = 4
    FBWA = 5
    FBWB = 6
    CRUISE = 7
    AUTOTUNE = 8
    AUTO = 10
    RTL = 11
    LOITER = 12
    TAKEOFF = 13
    AVOID_ADSB = 14
    GUIDED = 15
    INITIALISING = 16
    QSTABILIZE = 17
    QHOVER = 18
    QLOITER = 19
    QLAND = 20
    QRTL = 21
    QAUTOTUNE = 22
    QACRO = 23
    THERMAL = 24
    LOITERALTQLAND = 25
    AUTOLAND = 26


def mode_number(name: str | int | PlaneMode) -> PlaneMode:
    """The ArduPlane mode called ``name`` (case-insensitive), or the mode numbered so."""
    if isinstance(name, PlaneMode):
        return name
    if isinstance(name, int) and not isinstance(name, bool):
        try:
            return PlaneMode(name)
        except ValueError:
            raise ProtocolError("mode", f"unknown ArduPlane mode number {name}") from None
    if isinstance(name, str):
        key = name.strip().upper()
        if key in PlaneMode.__members__:
            return PlaneMode[key]
    raise ProtocolError(
        "mode",
        f"unknown ArduPlane mode {fmt_value(name)}; expected one of {list(PlaneMode.__members__)}",
    )


def mode_name(number: int) -> str:
    """The name of ArduPlane custom mode ``number`` (e.g. 15 -> "GUIDED")."""
    return mode_number(int(number)).name


def _finite(name: str, value: float) -> float:
    x = float(value)
    if not math.isfinite(x):
        raise ProtocolError(name, f"must be a finite number (got {fmt_value(value)})")
    return x


def _airspeed(airspeed_m_s: float) -> float:
    v = _finite("airspeed_m_s", airspeed_m_s)
    if v <= 0:
        raise ProtocolError("airspeed_m_s", f"must be > 0 (got {fmt_value(airspeed_m_s)})")
    return v


def bank_angle_rad(turn_rate_rad_s: float, airspeed_m_s: float) -> float:
    """MAVLink roll (right wing down positive) of a coordinated turn at ENU rate omega.

    phi = atan(-v omega / g); a left (counter-clockwise) turn banks left.
    """
    omega = _finite("turn_rate_rad_s", turn_rate_rad_s)
    v = _airspeed(airspeed_m_s)
    return math.atan(-v * omega / STANDARD_GRAVITY_M_S2)


def turn_rate_from_bank_rad_s(roll_rad: float, airspeed_m_s: float) -> float:
    """ENU turn rate of a coordinated turn at MAVLink roll phi: omega = -g tan(phi) / v."""
    phi = _finite("roll_rad", roll_rad)
    if not abs(phi) < math.pi / 2:
        raise ProtocolError("roll_rad", f"must be within (-pi/2, pi/2) (got {fmt_value(phi)})")
    v = _airspeed(airspeed_m_s)
    return -STANDARD_GRAVITY_M_S2 * math.tan(phi) / v


def quaternion_from_euler(
    roll_rad: float, pitch_rad: float, yaw_rad: float
) -> tuple[float, float, float, float]:
    """(w, x, y, z) of the intrinsic Z-Y-X rotation (yaw, then pitch, then roll).

    The same convention as ArduPilot's ``Quaternion::from_euler`` and MAVLink's
    ATTITUDE_QUATERNION.
    """
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return (
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def euler_from_quaternion(q) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of a unit quaternion (w, x, y, z); inverse of the above.

    roll = atan2(2(wx + yz), 1 - 2(x^2 + y^2)), as ``Quaternion::get_euler_roll``.
    """
    w, x, y, z = (float(c) for c in q)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


@dataclass(frozen=True)
class TurnCommand:
    """A decoded turn-rate command: ENU turn rate (Eq. 18's u_omega) and its style."""

    turn_rate_rad_s: float
    style: str


def _target(name: str, value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= 255:
        raise ProtocolError(name, f"must be an integer in 0..255 (got {fmt_value(value)})")
    return value


def _time_boot_ms(value: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 0:
        raise ProtocolError("time_boot_ms", f"must be an integer >= 0 (got {fmt_value(value)})")
    return value & 0xFFFFFFFF


def bank_command(
    turn_rate_rad_s: float,
    airspeed_m_s: float,
    *,
    target_system: int,
    target_component: int = 1,
    time_boot_ms: int = 0,
):
    """SET_ATTITUDE_TARGET for ArduPlane GUIDED: roll phi = atan(-v omega / g), mask 198."""
    phi = bank_angle_rad(turn_rate_rad_s, airspeed_m_s)
    return mavlink2.MAVLink_set_attitude_target_message(
        _time_boot_ms(time_boot_ms),
        _target("target_system", target_system),
        _target("target_component", target_component),
        BANK_TYPE_MASK,
        list(quaternion_from_euler(phi, 0.0, 0.0)),
        0.0,
        0.0,
        0.0,
        0.0,
    )


def body_rate_command(
    turn_rate_rad_s: float,
    *,
    target_system: int,
    target_component: int = 1,
    time_boot_ms: int = 0,
    thrust: float | None = None,
):
    """SET_ATTITUDE_TARGET for PX4 offboard: body yaw rate -omega, attitude ignored.

    With ``thrust`` None the throttle is ignored too (mask 192); otherwise the thrust
    (0..1) is supplied and the mask is 128.
    """
    omega = _finite("turn_rate_rad_s", turn_rate_rad_s)
    mask = BODY_RATE_TYPE_MASK
    thrust_value = 0.0
    if thrust is not None:
        thrust_value = _finite("thrust", thrust)
        if not 0.0 <= thrust_value <= 1.0:
            raise ProtocolError("thrust", f"must be within [0, 1] (got {fmt_value(thrust)})")
        mask &= ~_THROTTLE_IGNORE
    return mavlink2.MAVLink_set_attitude_target_message(
        _time_boot_ms(time_boot_ms),
        _target("target_system", target_system),
        _target("target_component", target_component),
        mask,
        [1.0, 0.0, 0.0, 0.0],
        0.0,
        0.0,
        -omega,  # FRD body yaw rate: clockwise positive
        thrust_value,
    )


def decode_turn_fields(
    type_mask: int, q, body_yaw_rate: float, airspeed_m_s: float
) -> TurnCommand | None:
    """The turn command ArduPlane takes from SET_ATTITUDE_TARGET fields (module
    docstring), or None if the mask forces no roll. ``body_yaw_rate`` is never used.

    Raises `MessageError` naming the field for non-finite values or a quaternion that
    is not of unit norm (when it is used).
    """
    if isinstance(type_mask, bool) or not isinstance(type_mask, int) or not 0 <= type_mask <= 255:
        raise MessageError("SET_ATTITUDE_TARGET.type_mask",
                           f"must be an integer in 0..255 (got {fmt_value(type_mask)})")
    used = (type_mask ^ 0xFF) & 0b10000111  # ArduPlane: inverted mask, q plus rpy bits
    if not (used & 0b10000001 or used == 0b10000000):
        return None
    try:
        quat = tuple(float(c) for c in q)
    except (TypeError, ValueError):
        raise MessageError(
            "SET_ATTITUDE_TARGET.q", f"expected 4 numbers (got {fmt_value(q)})"
        ) from None
    if len(quat) != 4 or not all(math.isfinite(c) for c in quat):
        raise MessageError("SET_ATTITUDE_TARGET.q", f"expected 4 finite numbers (got {quat!r})")
    norm = math.sqrt(sum(c * c for c in quat))
    if abs(norm - 1.0) > _QUATERNION_NORM_TOL:
        raise MessageError("SET_ATTITUDE_TARGET.q", f"not a unit quaternion (norm {norm:.6g})")
    roll, _, _ = euler_from_quaternion(quat)
    if not abs(roll) < math.pi / 2:
        raise MessageError("SET_ATTITUDE_TARGET.q",
                           f"roll {math.degrees(roll):.1f} deg is not a coordinated-turn bank")
    v = _airspeed(airspeed_m_s)
    return TurnCommand(-STANDARD_GRAVITY_M_S2 * math.tan(roll) / v, "bank")


def decode_turn_command(msg, airspeed_m_s: float) -> TurnCommand | None:
    """`decode_turn_fields` of a parsed SET_ATTITUDE_TARGET message."""
    if msg.get_type() != "SET_ATTITUDE_TARGET":
        raise MessageError("SET_ATTITUDE_TARGET", f"wrong message type {msg.get_type()}")
    return decode_turn_fields(msg.type_mask, msg.q, msg.body_yaw_rate, airspeed_m_s)


def set_mode(mode: str | int | PlaneMode, *, target_system: int):
    """SET_MODE with CUSTOM_MODE_ENABLED and the ArduPlane custom mode."""
    return mavlink2.MAVLink_set_mode_message(
        _target("target_system", target_system),
        mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
        int(mode_number(mode)),
    )


def command_long(
    command: int,
    params: tuple[float, ...] = (),
    *,
    target_system: int,
    target_component: int = 1,
    confirmation: int = 0,
):
    """COMMAND_LONG with up to seven parameters (missing ones are 0)."""
    if len(params) > 7:
        raise ProtocolError("params", f"at most 7 parameters (got {len(params)})")
    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    return mavlink2.MAVLink_command_long_message(
        _target("target_system", target_system),
        _target("target_component", target_component),
        int(command),
        int(confirmation),
        *p,
    )


def do_set_mode(mode: str | int | PlaneMode, *, target_system: int, target_component: int = 1):
    """MAV_CMD_DO_SET_MODE: param1 = CUSTOM_MODE_ENABLED, param2 = custom mode."""
    return command_long(
        mavlink2.MAV_CMD_DO_SET_MODE,
        (float(mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(mode_number(mode))),
        target_system=target_system,
        target_component=target_component,
    )


def arm_disarm(arm: bool, *, target_system: int, target_component: int = 1, force: bool = False):
    """MAV_CMD_COMPONENT_ARM_DISARM; ``force`` sends ArduPilot's 21196 in param2."""
    return command_long(
        mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
        (1.0 if arm else 0.0, FORCE_ARM_DISARM_MAGIC if force else 0.0),
        target_system=target_system,
        target_component=target_component,
    )


def request_message(message_id: int, *, target_system: int, target_component: int = 1):
    """MAV_CMD_REQUEST_MESSAGE for one instance of message ``message_id``."""
    return command_long(
        mavlink2.MAV_CMD_REQUEST_MESSAGE,
        (float(message_id),),
        target_system=target_system,
        target_component=target_component,
    )


def set_message_interval(
    message_id: int, rate_hz: float | None, *, target_system: int, target_component: int = 1
):
    """MAV_CMD_SET_MESSAGE_INTERVAL: ``rate_hz`` > 0 sets the rate, 0 stops the stream,
    None restores the autopilot's default (interval_us = 1e6 / rate, -1, 0)."""
    if rate_hz is None:
        interval_us = 0.0
    else:
        rate = _finite("rate_hz", rate_hz)
        if rate < 0:
            raise ProtocolError("rate_hz", f"must be >= 0 (got {fmt_value(rate_hz)})")
        interval_us = -1.0 if rate == 0 else float(round(1e6 / rate))
        if interval_us > 2**31 - 1:
            raise ProtocolError("rate_hz", f"too small for an int32 interval (got {rate_hz})")
    return command_long(
        mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL,
        (float(message_id), interval_us),
        target_system=target_system,
        target_component=target_component,
    )


def _param_id(name: str) -> bytes:
    if not isinstance(name, str) or not name or len(name) > 16 or not name.isascii():
        raise ProtocolError("param_id", f"must be 1..16 ASCII characters (got {fmt_value(name)})")
    return name.encode("ascii")


def param_set(
    name: str,
    value: float,
    *,
    target_system: int,
    target_component: int = 1,
    param_type: int = mavlink2.MAV_PARAM_TYPE_REAL32,
):
    """PARAM_SET of ``name`` to ``value`` (sent as float32)."""
    return mavlink2.MAVLink_param_set_message(
        _target("target_system", target_system),
        _target("target_component", target_component),
        _param_id(name),
        _finite("value", value),
        int(param_type),
    )


def param_request_read(
    name_or_index: str | int, *, target_system: int, target_component: int = 1
):
    """PARAM_REQUEST_READ by name (param_index -1) or by index."""
    if isinstance(name_or_index, str):
        pid, index = _param_id(name_or_index), -1
    else:
        pid, index = b"", int(name_or_index)
        if not 0 <= index <= 32767:
            raise ProtocolError("param_index", f"must be in 0..32767 (got {index})")
    return mavlink2.MAVLink_param_request_read_message(
        _target("target_system", target_system),
        _target("target_component", target_component),
        pid,
        index,
    )


def param_request_list(*, target_system: int, target_component: int = 1):
    """PARAM_REQUEST_LIST."""
    return mavlink2.MAVLink_param_request_list_message(
        _target("target_system", target_system), _target("target_component", target_component)
    )


def companion_heartbeat(system_status: int = mavlink2.MAV_STATE_ACTIVE):
    """HEARTBEAT of a companion computer (MAV_TYPE_ONBOARD_CONTROLLER, no autopilot)."""
    return mavlink2.MAVLink_heartbeat_message(
        mavlink2.MAV_TYPE_ONBOARD_CONTROLLER,
        mavlink2.MAV_AUTOPILOT_INVALID,
        0,
        0,
        int(system_status),
        3,
    )
