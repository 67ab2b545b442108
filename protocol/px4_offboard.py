"""PX4 on MAVLink: custom modes, offboard setpoints and how PX4 reads them. Pure.

Custom modes. PX4 packs HEARTBEAT.custom_mode as a union (src/modules/commander/
px4_custom_mode.h): bits 0-15 reserved, bits 16-23 the main mode, bits 24-31 the sub
mode. OFFBOARD is main mode 6 with sub mode 0, so custom_mode = 6 << 16 = 393216; AUTO
(main 4) carries the sub mode (LOITER 3, RTL 5). SET_MODE's custom_mode uses the same
packing (mavlink_receiver.cpp, handle_message_set_mode, unpacks main and sub mode into
MAV_CMD_DO_SET_MODE's param2 and param3).

Offboard setpoints in SET_ATTITUDE_TARGET, as PX4's receiver reads them
(src/modules/mavlink/mavlink_receiver.cpp, handle_message_set_attitude_target):

* attitude branch: ATTITUDE_IGNORE (bit 7) clear. The quaternion gives roll, pitch and
  yaw; the thrust is copied only when THROTTLE_IGNORE (bit 6) is clear;
* body-rate branch: ATTITUDE_IGNORE set and neither the roll- nor the pitch-rate bit
  (bits 0, 1) set. Ignored rates are NaN; the thrust again only without
  THROTTLE_IGNORE;
* anything else (e.g. a roll-only mask like ArduPlane's 198) is no setpoint at all.

Before PX4-Autopilot PR #27627 (v1.16 and earlier) every such message also refreshed
the offboard signal, with thrust zero when it was ignored. PR #27627 (merged 2026-06,
for issue #27622) refuses an attitude or rate setpoint without thrust: it neither
refreshes offboard_control_mode nor publishes the setpoint. `decode_attitude_target`
returns the setpoint with ``thrust`` None in that case and leaves the policy to the
caller.

The fixed-wing offboard page (docs/en/flight_modes/offboard.md, "Fixed-wing") lists
what a plane accepts: attitude with thrust, body rates with thrust, and position
setpoints (SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT; type_mask 12288 = loiter
around the point).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from protocol.errors import MessageError, ProtocolError, fmt_value
from protocol.mavlink_commands import euler_from_quaternion, mavlink2, quaternion_from_euler

__all__ = [
    "MAIN_MODES",
    "AUTO_SUB_MODES",
    "PX4_MODES",
    "OFFBOARD_CUSTOM_MODE",
    "custom_mode",
    "main_sub_mode",
    "px4_mode_name",
    "px4_mode_number",
    "ATTITUDE_TYPE_MASK",
    "attitude_setpoint",
    "rates_setpoint",
    "Px4Setpoint",
    "decode_attitude_target",
    "LOITER_SETPOINT_TYPE",
]

M = mavlink2

# PX4_CUSTOM_MAIN_MODE and PX4_CUSTOM_SUB_MODE_AUTO (px4_custom_mode.h).
MAIN_MODES = {"MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6,
              "STABILIZED": 7}
AUTO_SUB_MODES = {"READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6}


def custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode of PX4 main mode ``main`` and sub mode ``sub``."""
    if not (0 <= main <= 255 and 0 <= sub <= 255):
        raise ProtocolError("custom_mode", f"main and sub mode must be bytes (got {main}, {sub})")
    return (main << 16) | (sub << 24)


def main_sub_mode(custom: int) -> tuple[int, int]:
    """(main mode, sub mode) of a PX4 custom_mode."""
    return (int(custom) >> 16) & 0xFF, (int(custom) >> 24) & 0xFF


PX4_MODES: dict[str, int] = {name: custom_mode(n) for name, n in MAIN_MODES.items()
                             if name != "AUTO"}
PX4_MODES.update({f"AUTO_{name}": custom_mode(MAIN_MODES["AUTO"], n)
                  for name, n in AUTO_SUB_MODES.items()})
OFFBOARD_CUSTOM_MODE = PX4_MODES["OFFBOARD"]
assert OFFBOARD_CUSTOM_MODE == 393216
_NAMES = {v: k for k, v in PX4_MODES.items()}


def px4_mode_name(custom: int) -> str:
    """The name of a PX4 custom_mode (e.g. 393216 -> "OFFBOARD"), or MODE_<n>."""
    return _NAMES.get(int(custom), f"MODE_{int(custom)}")


def px4_mode_number(name: str | int) -> int:
    """The custom_mode of a PX4 mode name (case-insensitive), or a number given as is."""
    if isinstance(name, int) and not isinstance(name, bool):
        return name
    key = str(name).strip().upper()
    if key not in PX4_MODES:
        raise ProtocolError("mode", f"unknown PX4 mode {fmt_value(name)}; expected one of "
                                    f"{sorted(PX4_MODES)}")
    return PX4_MODES[key]


_ROLL_RATE_IGNORE = M.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE  # bit 0
_PITCH_RATE_IGNORE = M.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE  # bit 1
_YAW_RATE_IGNORE = M.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE  # bit 2
_THROTTLE_IGNORE = M.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE  # bit 6
_ATTITUDE_IGNORE = M.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE  # bit 7
# Attitude and thrust, body rates ignored: 0b00000111.
ATTITUDE_TYPE_MASK = _ROLL_RATE_IGNORE | _PITCH_RATE_IGNORE | _YAW_RATE_IGNORE
assert ATTITUDE_TYPE_MASK == 7
LOITER_SETPOINT_TYPE = 12288  # PX4 fixed-wing position setpoint type: loiter (offboard.md)


def _unit_interval(name: str, x: float) -> float:
    v = float(x)
    if not (math.isfinite(v) and 0.0 <= v <= 1.0):
        raise ProtocolError(name, f"must be within [0, 1] (got {fmt_value(x)})")
    return v


def _angle(name: str, x: float) -> float:
    v = float(x)
    if not math.isfinite(v):
        raise ProtocolError(name, f"must be finite (got {fmt_value(x)})")
    return v


def attitude_setpoint(roll_rad: float, pitch_rad: float, yaw_rad: float, thrust: float, *,
                      target_system: int, target_component: int = 1, time_boot_ms: int = 0):
    """SET_ATTITUDE_TARGET for PX4 offboard attitude control: the FRD attitude (NED
    roll right wing down, pitch nose up, yaw) and thrust 0..1; type_mask 7."""
    q = quaternion_from_euler(_angle("roll_rad", roll_rad), _angle("pitch_rad", pitch_rad),
                              _angle("yaw_rad", yaw_rad))
    return M.MAVLink_set_attitude_target_message(
        int(time_boot_ms) & 0xFFFFFFFF, int(target_system), int(target_component),
        ATTITUDE_TYPE_MASK, list(q), 0.0, 0.0, 0.0, _unit_interval("thrust", thrust))


def rates_setpoint(roll_rate_rad_s: float, pitch_rate_rad_s: float, yaw_rate_rad_s: float,
                   thrust: float | None, *, target_system: int, target_component: int = 1,
                   time_boot_ms: int = 0):
    """SET_ATTITUDE_TARGET with FRD body rates (attitude ignored); ``thrust`` None sets
    THROTTLE_IGNORE (mask 192), which PX4 cannot fly a plane with."""
    mask = _ATTITUDE_IGNORE | (_THROTTLE_IGNORE if thrust is None else 0)
    return M.MAVLink_set_attitude_target_message(
        int(time_boot_ms) & 0xFFFFFFFF, int(target_system), int(target_component), mask,
        [1.0, 0.0, 0.0, 0.0], _angle("roll_rate", roll_rate_rad_s),
        _angle("pitch_rate", pitch_rate_rad_s), _angle("yaw_rate", yaw_rate_rad_s),
        0.0 if thrust is None else _unit_interval("thrust", thrust))


@dataclass(frozen=True)
class Px4Setpoint:
    """One offboard setpoint as PX4's receiver takes it apart.

    ``kind`` "attitude": roll, pitch, yaw (NED, rad); "body_rate": FRD rates (rad/s),
    NaN where ignored. ``thrust`` None when THROTTLE_IGNORE was set.
    """

    kind: str
    roll_rad: float = math.nan
    pitch_rad: float = math.nan
    yaw_rad: float = math.nan
    roll_rate_rad_s: float = math.nan
    pitch_rate_rad_s: float = math.nan
    yaw_rate_rad_s: float = math.nan
    thrust: float | None = None


def decode_attitude_target(msg) -> Px4Setpoint | None:
    """The setpoint PX4 takes from a SET_ATTITUDE_TARGET, or None if it takes none.

    Raises `MessageError` for non-finite values (PX4 drops those too) or a quaternion
    of (near) zero norm.
    """
    mask = int(msg.type_mask)
    thrust = None if mask & _THROTTLE_IGNORE else float(msg.thrust)
    if thrust is not None and not math.isfinite(thrust):
        raise MessageError("SET_ATTITUDE_TARGET.thrust", f"not finite: {thrust}")
    if not mask & _ATTITUDE_IGNORE:
        q = [float(c) for c in msg.q]
        norm = math.sqrt(sum(c * c for c in q))
        if not all(math.isfinite(c) for c in q) or norm < 1e-3:
            raise MessageError("SET_ATTITUDE_TARGET.q", f"not a usable quaternion {q}")
        roll, pitch, yaw = euler_from_quaternion([c / norm for c in q])
        return Px4Setpoint("attitude", roll_rad=roll, pitch_rad=pitch, yaw_rad=yaw,
                           thrust=thrust)
    if mask & (_ROLL_RATE_IGNORE | _PITCH_RATE_IGNORE):
        return None
    rates = []
    for bit, name in ((_ROLL_RATE_IGNORE, "body_roll_rate"),
                      (_PITCH_RATE_IGNORE, "body_pitch_rate"),
                      (_YAW_RATE_IGNORE, "body_yaw_rate")):
        value = math.nan if mask & bit else float(getattr(msg, name))
        if not (mask & bit) and not math.isfinite(value):
            raise MessageError(f"SET_ATTITUDE_TARGET.{name}", f"not finite: {value}")
        rates.append(value)
    return Px4Setpoint("body_rate", roll_rate_rad_s=rates[0], pitch_rate_rad_s=rates[1],
                       yaw_rate_rad_s=rates[2], thrust=thrust)
