"""The position of a MAVLink vehicle (ArduRover, a PX4 rover, anything speaking MAVLink) as
receiver fixes: the pure part of `relay-mavlink-bridge`.

Theory of operation. `MavlinkFixes.apply(msg, host_s)` takes one accepted pymavlink
message and returns a `gps_bridge.Reading` for each GLOBAL_POSITION_INT of the vehicle
it follows (at most ``max_rate_hz`` of them), None otherwise. The vehicle is the
system ``system_id`` (component ``component_id``, 1 = the autopilot), or with
``system_id=None`` the first system whose GLOBAL_POSITION_INT arrives; others are
counted and ignored.

* **Position**: GLOBAL_POSITION_INT's lat, lon (degE7): the autopilot's fused estimate.
  lat = lon = 0 is the "no position yet" an autopilot sends before its estimate is up:
  a `NoFix`.
* **Height** above the ellipsoid: GLOBAL_POSITION_INT.alt is above mean sea level (mm);
  GPS_RAW_INT gives the geoid separation as alt_ellipsoid - alt when it carries
  alt_ellipsoid (non-zero); otherwise the MSL height is taken as it is.
* **Accuracy** from the latest GPS_RAW_INT of the last ``raw_timeout_s``: a fix_type
  below 3 (no GPS, no fix, 2-D) is a `NoFix`; h_acc (mm, the receiver's 1-sigma
  horizontal estimate, as u-blox's hAcc) gives h_acc / sqrt(2) per axis; without h_acc,
  eph (HDOP x 100) gives HDOP x UERE / sqrt(2) as in `nmea`. Without a GPS_RAW_INT the
  fix states ``default_accuracy_m``.
* **Time**: SYSTEM_TIME maps the vehicle's boot time to UNIX time (time_unix_usec -
  time_boot_ms, once time_unix_usec is set); the fix's stamp is then time_boot_ms plus
  that offset, else the host's time ``host_s`` at reception.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from protocol.fields import check
from sitl_sim.ground.gps_bridge import NoFix, Reading, ReceiverFix
from sitl_sim.ground.nmea import DEFAULT_UERE_M

__all__ = ["MavlinkCounters", "MavlinkFixes", "DEFAULT_ACCURACY_M"]

DEFAULT_ACCURACY_M = 3.0
_EPH_UNKNOWN = 65535
_FIX_3D = 3


@dataclass
class MavlinkCounters:
    positions: int = 0  # GLOBAL_POSITION_INT of the vehicle
    gps_raw: int = 0
    system_time: int = 0
    decimated: int = 0  # positions skipped to keep to max_rate_hz
    other_systems: int = 0


@dataclass(frozen=True)
class _Raw:
    fix_type: int
    accuracy_m: float | None
    geoid_sep_m: float | None
    host_s: float


class MavlinkFixes:
    """GLOBAL_POSITION_INT (+ GPS_RAW_INT, SYSTEM_TIME) of one vehicle -> `Reading`s."""

    def __init__(self, system_id: int | None = None, *, component_id: int = 1,
                 max_rate_hz: float = 2.0, uere_m: float = DEFAULT_UERE_M,
                 default_accuracy_m: float = DEFAULT_ACCURACY_M,
                 raw_timeout_s: float = 5.0) -> None:
        check(system_id is None or 1 <= system_id <= 255, "system_id", system_id,
              "must be in 1..255")
        for name, value in (("max_rate_hz", max_rate_hz), ("uere_m", uere_m),
                            ("default_accuracy_m", default_accuracy_m),
                            ("raw_timeout_s", raw_timeout_s)):
            check(math.isfinite(value) and value > 0, name, value, "must be > 0")
        self.system_id = system_id
        self.component_id = component_id
        self.min_interval_s = 1.0 / max_rate_hz
        self.uere_m = uere_m
        self.default_accuracy_m = default_accuracy_m
        self.raw_timeout_s = raw_timeout_s
        self.counters = MavlinkCounters()
        self._raw: _Raw | None = None
        self._boot_offset_s: float | None = None
        self._last_emit_s: float | None = None  # vehicle (or host) time of the last reading

    def apply(self, msg, host_s: float) -> Reading | None:
        kind = msg.get_type()
        if kind not in ("GLOBAL_POSITION_INT", "GPS_RAW_INT", "SYSTEM_TIME"):
            return None
        system, component = msg.get_srcSystem(), msg.get_srcComponent()
        if self.system_id is None and kind == "GLOBAL_POSITION_INT":
            self.system_id, self.component_id = system, component
        if system != self.system_id or component != self.component_id:
            self.counters.other_systems += 1
            return None
        if kind == "GPS_RAW_INT":
            self._gps_raw(msg, host_s)
            return None
        if kind == "SYSTEM_TIME":
            self.counters.system_time += 1
            if msg.time_unix_usec > 0:
                self._boot_offset_s = msg.time_unix_usec * 1e-6 - msg.time_boot_ms * 1e-3
            return None
        return self._position(msg, host_s)

    def _gps_raw(self, msg, host_s: float) -> None:
        self.counters.gps_raw += 1
        h_acc = getattr(msg, "h_acc", 0) or 0
        if h_acc > 0:
            accuracy = h_acc * 1e-3 / math.sqrt(2.0)
        elif 0 < msg.eph < _EPH_UNKNOWN:
            accuracy = msg.eph * 1e-2 * self.uere_m / math.sqrt(2.0)
        else:
            accuracy = None
        alt_ellipsoid = getattr(msg, "alt_ellipsoid", 0) or 0
        sep = (alt_ellipsoid - msg.alt) * 1e-3 if alt_ellipsoid else None
        self._raw = _Raw(int(msg.fix_type), accuracy, sep, host_s)

    def _position(self, msg, host_s: float) -> Reading | None:
        self.counters.positions += 1
        stamp = None
        if self._boot_offset_s is not None:
            stamp = msg.time_boot_ms * 1e-3 + self._boot_offset_s
        t = stamp if stamp is not None else host_s
        if self._last_emit_s is not None and \
                t - self._last_emit_s < self.min_interval_s - 1e-3:
            self.counters.decimated += 1
            return None
        self._last_emit_s = t
        raw = self._raw
        if raw is not None and host_s - raw.host_s > self.raw_timeout_s:
            raw = None
        if raw is not None and raw.fix_type < _FIX_3D:
            return NoFix(f"GPS_RAW_INT fix_type {raw.fix_type}")
        if msg.lat == 0 and msg.lon == 0:
            return NoFix("GLOBAL_POSITION_INT at 0, 0: no position estimate yet")
        accuracy = raw.accuracy_m if raw is not None and raw.accuracy_m is not None \
            else self.default_accuracy_m
        height = msg.alt * 1e-3
        if raw is not None and raw.geoid_sep_m is not None:
            height += raw.geoid_sep_m
        return ReceiverFix(msg.lat * 1e-7, msg.lon * 1e-7, height, accuracy, t)
