"""The stand-in's MAVLink parameters: names, types, defaults, validation, float32 values.

Parameters travel as float32 in PARAM_VALUE / PARAM_SET (integer types are sent as the
float of the integer, ArduPilot's "C cast" encoding), so every value is stored already
rounded to float32: what a client sets is exactly what it reads back. The table is
sorted by name; a parameter's index is its position, and ``count`` is fixed.

A set of an unknown name is not answered at all, as ArduPilot does (its
``handle_param_set`` returns when ``AP_Param::find`` fails); a rejected value (out of
range, not finite, not an integer for an integer type, or a read-only parameter) leaves
the value unchanged, and the caller answers with the unchanged value so the client can
see the set did not take. Sets are applied live by the autopilot.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass

from protocol.mavlink_commands import mavlink2
from protocol.params import FleetParams, SitlParams

__all__ = ["ParamSpec", "SetResult", "ParamTable", "float32", "default_specs",
           "wind_enu_from_speed_dir", "wind_speed_dir_from_enu"]

REAL32 = mavlink2.MAV_PARAM_TYPE_REAL32
INT8 = mavlink2.MAV_PARAM_TYPE_INT8
INT16 = mavlink2.MAV_PARAM_TYPE_INT16


def float32(value: float) -> float:
    """``value`` rounded to the nearest float32 (as a Python float)."""
    return struct.unpack("<f", struct.pack("<f", value))[0]


def _range(lo: float, hi: float, lo_open: bool = False) -> Callable[[float], str | None]:
    def validate(x: float) -> str | None:
        ok = (x > lo if lo_open else x >= lo) and x <= hi
        return None if ok else f"must be in {'(' if lo_open else '['}{lo:g}, {hi:g}]"
    return validate


def _choices(*allowed: int) -> Callable[[float], str | None]:
    def validate(x: float) -> str | None:
        return None if x in allowed else f"must be one of {list(allowed)}"
    return validate


@dataclass(frozen=True)
class ParamSpec:
    name: str  # at most 16 characters
    param_type: int  # MAV_PARAM_TYPE_*
    default: float
    description: str
    validate: Callable[[float], str | None]  # an error text, or None if acceptable
    read_only: bool = False


@dataclass(frozen=True)
class SetResult:
    name: str
    index: int
    value: float  # the value now held (unchanged when rejected)
    accepted: bool
    reason: str = ""


def wind_speed_dir_from_enu(wind_enu_m_s) -> tuple[float, float]:
    """(speed, direction the wind comes FROM in compass degrees), ArduPilot SITL style."""
    e, n = float(wind_enu_m_s[0]), float(wind_enu_m_s[1])
    speed = math.hypot(e, n)
    if speed == 0.0:
        return 0.0, 0.0
    towards_deg = math.degrees(math.atan2(e, n))  # compass bearing the air moves to
    return speed, (towards_deg + 180.0) % 360.0


def wind_enu_from_speed_dir(speed_m_s: float, from_deg: float) -> tuple[float, float]:
    """(east, north) wind vector of a speed and a compass direction it comes from."""
    a = math.radians(from_deg)
    return (-speed_m_s * math.sin(a), -speed_m_s * math.cos(a))


def default_specs(system_id: int, fleet: FleetParams, sitl: SitlParams) -> tuple[ParamSpec, ...]:
    """The parameter set, with defaults from the scenario's fleet and SITL sections."""
    wind_speed, wind_from = wind_speed_dir_from_enu(sitl.wind_enu_m_s)
    return (
        ParamSpec("AIRSPEED_CRUISE", REAL32, fleet.speed_m_s,
                  "airspeed v (m/s), ArduPlane 4.5 name", _range(0.0, 100.0, lo_open=True)),
        ParamSpec("FS_ACTION", INT8, 1.0 if sitl.failsafe_action == "rtl" else 0.0,
                  "companion heartbeat failsafe action: 0 LOITER, 1 RTL", _choices(0, 1)),
        ParamSpec("FS_GCS_ENABL", INT8, 1.0,
                  "companion heartbeat failsafe: 0 off, 1 on (in GUIDED)", _choices(0, 1)),
        ParamSpec("FS_GCS_TIMEOUT", REAL32, sitl.heartbeat_failsafe_s,
                  "companion heartbeat loss before the failsafe (s)",
                  _range(0.0, 3600.0, lo_open=True)),
        ParamSpec("GUIDED_TIMEOUT", REAL32, sitl.guided_timeout_s,
                  "age (s) after which a GUIDED turn command is stale -> LOITER",
                  _range(0.0, 3600.0, lo_open=True)),
        ParamSpec("SIM_WIND_DIR", REAL32, wind_from,
                  "steady wind, compass direction it comes from (deg)", _range(0.0, 360.0)),
        ParamSpec("SIM_WIND_SPD", REAL32, wind_speed, "steady wind speed (m/s)",
                  _range(0.0, 50.0)),
        ParamSpec("SYSID_THISMAV", INT16, float(system_id), "MAVLink system id (read-only)",
                  _range(1.0, 255.0), read_only=True),
        ParamSpec("TURN_RATE_MAX", REAL32, fleet.max_turn_rate_rad_s,
                  "turn-rate limit omega_max (rad/s), Eq. 19", _range(0.0, 3.0, lo_open=True)),
        ParamSpec("TURN_RATE_TAU", REAL32, fleet.tau_s,
                  "turn-rate lag tau_omega (s), Eq. 18", _range(0.0, 10.0, lo_open=True)),
    )


class ParamTable:
    """Current values of a fixed, name-sorted parameter set."""

    def __init__(self, specs: tuple[ParamSpec, ...]) -> None:
        self._specs = tuple(sorted(specs, key=lambda s: s.name))
        names = [s.name for s in self._specs]
        if len(set(names)) != len(names) or any(len(n) > 16 for n in names):
            raise ValueError(f"parameter names must be unique and <= 16 characters: {names}")
        self._index = {s.name: i for i, s in enumerate(self._specs)}
        self._values = [float32(s.default) for s in self._specs]

    @property
    def count(self) -> int:
        return len(self._specs)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self._specs)

    def index(self, name: str) -> int | None:
        return self._index.get(name)

    def spec(self, index: int) -> ParamSpec:
        return self._specs[index]

    def value(self, index: int) -> float:
        return self._values[index]

    def __getitem__(self, name: str) -> float:
        return self._values[self._index[name]]

    def set(self, name: str, value: float) -> SetResult | None:
        """Try to set ``name``; None if there is no such parameter."""
        i = self._index.get(name)
        if i is None:
            return None
        spec = self._specs[i]
        current = self._values[i]
        if spec.read_only:
            return SetResult(name, i, current, False, "read-only")
        x = float(value)
        if not math.isfinite(x):
            return SetResult(name, i, current, False, "not a finite number")
        if spec.param_type != REAL32 and x != math.floor(x):
            return SetResult(name, i, current, False, "must be an integer")
        x = float32(x)
        reason = spec.validate(x)
        if reason is not None:
            return SetResult(name, i, current, False, reason)
        self._values[i] = x
        return SetResult(name, i, x, True)
