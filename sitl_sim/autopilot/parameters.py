"""The stand-in's MAVLink parameters: names, types, defaults, validation, float32 values.

Parameters travel as float32 in PARAM_VALUE / PARAM_SET, so every value is stored already
rounded to float32: what a client sets is exactly what it reads back. Integer types are
encoded as the autopilot does: ArduPilot sends the float of the integer ("C cast",
GCS_Param.cpp), PX4 puts an INT32's four bytes into the float field ("bytewise",
MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); `ParamTable.wire_value` and
`ParamTable.from_wire` convert. The table is sorted by name; a parameter's index is its
position, and ``count`` is fixed. The profiles' sets are in `param_sets`.

A set of an unknown name is not answered at all, as ArduPilot does (its
``handle_param_set`` returns when ``AP_Param::find`` fails); a rejected value (out of
range, not finite, not an integer for an integer type, or a read-only parameter) leaves
the value unchanged, and the caller answers with the unchanged value so the client can
see the set did not take. Sets are applied live by the autopilot: every accepted set
bumps ``version``, on which the autopilot keys what it derives from the parameters.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from dataclasses import dataclass

from protocol.mavlink_commands import mavlink2

__all__ = ["ParamSpec", "SetResult", "ParamTable", "float32", "choices", "value_range",
           "wind_enu_from_speed_dir", "wind_speed_dir_from_enu", "REAL32", "INT8", "INT16",
           "INT32", "C_CAST", "BYTEWISE"]

REAL32 = mavlink2.MAV_PARAM_TYPE_REAL32
INT8 = mavlink2.MAV_PARAM_TYPE_INT8
INT16 = mavlink2.MAV_PARAM_TYPE_INT16
INT32 = mavlink2.MAV_PARAM_TYPE_INT32
C_CAST = "c_cast"  # ArduPilot: an integer travels as the float of the integer
BYTEWISE = "bytewise"  # PX4: an INT32 travels as its four bytes in the float field


def float32(value: float) -> float:
    """``value`` rounded to the nearest float32 (as a Python float)."""
    return struct.unpack("<f", struct.pack("<f", value))[0]


def value_range(lo: float, hi: float, lo_open: bool = False) -> Callable[[float], str | None]:
    def validate(x: float) -> str | None:
        ok = (x > lo if lo_open else x >= lo) and x <= hi
        return None if ok else f"must be in {'(' if lo_open else '['}{lo:g}, {hi:g}]"
    return validate


def choices(*allowed: int) -> Callable[[float], str | None]:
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


class ParamTable:
    """Current values of a fixed, name-sorted parameter set."""

    def __init__(self, specs: tuple[ParamSpec, ...], encoding: str = C_CAST) -> None:
        if encoding not in (C_CAST, BYTEWISE):
            raise ValueError(f"encoding: must be {C_CAST!r} or {BYTEWISE!r}, got {encoding!r}")
        self.encoding = encoding
        self._specs = tuple(sorted(specs, key=lambda s: s.name))
        names = [s.name for s in self._specs]
        if len(set(names)) != len(names) or any(len(n) > 16 for n in names):
            raise ValueError(f"parameter names must be unique and <= 16 characters: {names}")
        self._index = {s.name: i for i, s in enumerate(self._specs)}
        self._values = [float32(s.default) for s in self._specs]
        # Bumped by every accepted set: values derived from the parameters are cached
        # per version, so a change reaches them at once however it is made.
        self.version = 0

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

    def get(self, name: str, default: float | None = None) -> float | None:
        i = self._index.get(name)
        return default if i is None else self._values[i]

    def wire_value(self, index: int) -> float:
        """PARAM_VALUE.param_value of parameter ``index`` in the table's encoding."""
        spec, value = self._specs[index], self._values[index]
        if self.encoding == BYTEWISE and spec.param_type == INT32:
            return struct.unpack("<f", struct.pack("<i", int(value)))[0]
        return value

    def from_wire(self, name: str, wire: float, wire_type: int | None = None) -> float:
        """The value a PARAM_SET of ``name`` means (bytewise INT32s unpacked)."""
        i = self._index.get(name)
        if i is not None and self.encoding == BYTEWISE and self._specs[i].param_type == INT32:
            return float(struct.unpack("<i", struct.pack("<f", float(wire)))[0])
        return float(wire)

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
        self.version += 1
        return SetResult(name, i, x, True)
