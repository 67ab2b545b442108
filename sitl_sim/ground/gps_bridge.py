"""The core of `relay-gps-bridge` and `relay-mavlink-bridge`: receiver fixes in, GroundFix out.

Theory of operation. A source (gpsd, an NMEA stream, a MAVLink vehicle) turns what its
receiver says into one `Reading` per epoch: a `ReceiverFix` (WGS84 position, height
above the ellipsoid, 1-sigma horizontal accuracy per axis, and the receiver's own UNIX
time when it has one) or a `NoFix` with the reason. `GpsBridge.handle(reading, host_s)`
then decides, with no clock or network of its own:

* a fix is published as one `GroundFix` on ``relay/v1/<fleet>/ground/<id>/gps``, with
  ``seq`` +1 per fix published (0 first; a restarted bridge starts again at 0 with newer
  stamps, which receivers take as a restart) and ``stamp_s`` = the receiver's time, or
  the host's time ``host_s`` when the receiver gave none or ``stamp="host"``;
* a fix whose stamp is not newer than the last one published (a receiver repeating an
  epoch, a clock stepping back) is dropped and counted ``stale``, so stamps, like
  ``seq``, strictly increase;
* a fix the protocol refuses (a latitude out of range, an accuracy of 0) is dropped and
  counted ``invalid``;
* a fix stating an accuracy worse than ``max_accuracy_m`` (1 sigma, 50 m by default) is
  taken as no fix and counted ``inaccurate``: it would not help a tracker, and it is
  usually a stale estimate (gpsd, after an outage, scales the first fix by the void
  epochs' DOP of 99.9);
* a receiver time more than 10 s from the host's clock is published as it is, with a
  warning (rate-limited): companions drop fixes stamped over 30 s from their arrival;
* no fix publishes nothing: it is counted, the loss and the recovery are logged once
  each, and while it lasts a warning repeats at most once per ``warn_interval_s``.

The payloads go to a `sitl_sim.ground.publisher.Sink`, the same one-method interface as
`relay-ground`'s (`MemorySink` in tests, a Zenoh publisher in the CLIs).
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

from protocol import keys
from protocol.errors import MessageError
from protocol.fields import check
from protocol.mavlink_input import WarnLimiter
from protocol.messages import GroundFix, encode
from sitl_sim.ground.publisher import Sink

__all__ = ["ReceiverFix", "NoFix", "Reading", "BridgeCounters", "GpsBridge", "STAMP_SOURCES",
           "DEFAULT_MAX_ACCURACY_M",
           "SIGMA_PER_95_1D", "SIGMA_PER_95_2D"]

log = logging.getLogger(__name__)

STAMP_SOURCES = ("receiver", "host")
DEFAULT_MAX_ACCURACY_M = 50.0
CLOCK_WARN_S = 10.0  # a receiver time this far from the host's is worth a warning
# A 95 % bound of a Gaussian error is 1.960 sigma on one axis and, as the radius of a
# circular error in the plane, sqrt(chi2_2(0.95)) = sqrt(-2 ln 0.05) = 2.448 sigma.
SIGMA_PER_95_1D = 1.959964
SIGMA_PER_95_2D = math.sqrt(-2.0 * math.log(0.05))


@dataclass(frozen=True)
class ReceiverFix:
    lat_deg: float
    lon_deg: float
    alt_m: float  # above the WGS84 ellipsoid
    accuracy_m: float  # 1-sigma horizontal, per axis
    stamp_s: float | None = None  # the receiver's UNIX time of the fix, if it has one


@dataclass(frozen=True)
class NoFix:
    reason: str


Reading = ReceiverFix | NoFix


@dataclass
class BridgeCounters:
    published: int = 0
    no_fix: int = 0
    stale: int = 0
    invalid: int = 0
    inaccurate: int = 0


class GpsBridge:
    """Turns `Reading`s of one vehicle into GroundFix payloads on a `Sink`."""

    def __init__(self, vehicle_id: str, sink: Sink, *, fleet: str = keys.DEFAULT_FLEET,
                 stamp: str = "receiver", max_accuracy_m: float = DEFAULT_MAX_ACCURACY_M,
                 warn_interval_s: float = 10.0) -> None:
        check(stamp in STAMP_SOURCES, "stamp", stamp, f"must be one of {STAMP_SOURCES}")
        check(math.isfinite(max_accuracy_m) and max_accuracy_m > 0, "max_accuracy_m",
              max_accuracy_m, "must be a finite number > 0")
        self.max_accuracy_m = float(max_accuracy_m)
        self.vehicle_id = keys.check_name(vehicle_id, "--id")
        self.key = keys.ground_gps(fleet, vehicle_id)
        self.sink = sink
        self.stamp = stamp
        self.seq = 0
        self.last_stamp_s: float | None = None
        self.counters = BridgeCounters()
        self._warn = WarnLimiter(warn_interval_s)
        self._has_fix: bool | None = None  # None until the first reading

    def handle(self, reading: Reading, host_s: float) -> bytes | None:
        """Publish ``reading`` if it is a new, valid fix; returns the payload sent."""
        if isinstance(reading, NoFix):
            self._no_fix(reading.reason, host_s)
            return None
        if reading.accuracy_m > self.max_accuracy_m:
            self.counters.inaccurate += 1
            self._no_fix(f"stated accuracy {reading.accuracy_m:.3g} m, worse than "
                         f"{self.max_accuracy_m:g} m", host_s)
            return None
        stamp = reading.stamp_s if self.stamp == "receiver" and reading.stamp_s is not None \
            else host_s
        if abs(stamp - host_s) > CLOCK_WARN_S:
            held = self._warn.due("clock", host_s)
            if held is not None:
                log.warning("the receiver's time is %+.0f s from this host's clock: "
                            "companions drop fixes stamped over 30 s from their arrival "
                            "(--stamp host replays an old log as now)", stamp - host_s)
        if self.last_stamp_s is not None and not stamp > self.last_stamp_s:
            self.counters.stale += 1
            log.debug("fix stamped %.3f, not after the last one (%.3f): dropped", stamp,
                      self.last_stamp_s)
            return None
        fix = GroundFix(self.vehicle_id, reading.lat_deg, reading.lon_deg, reading.alt_m,
                        reading.accuracy_m, self.seq, stamp)
        try:
            payload = encode(fix)
        except MessageError as exc:
            self.counters.invalid += 1
            held = self._warn.due("invalid", host_s)
            if held is not None:
                log.warning("receiver fix refused by the protocol (%s)%s", exc, _held(held))
            return None
        self.sink.put(self.key, payload)
        if self._has_fix is not True:
            log.info("fix: %.6f, %.6f, %.1f m, accuracy %.1f m; publishing on %s",
                     reading.lat_deg, reading.lon_deg, reading.alt_m, reading.accuracy_m,
                     self.key)
        self._has_fix = True
        self.seq += 1
        self.last_stamp_s = stamp
        self.counters.published += 1
        return payload

    def _no_fix(self, reason: str, host_s: float) -> None:
        self.counters.no_fix += 1
        if self._has_fix is not False:
            log.warning("no fix (%s): publishing nothing until it is back", reason)
            self._has_fix = False
            self._warn.due("no-fix", host_s)  # the repeats start one interval from now
            return
        held = self._warn.due("no-fix", host_s)
        if held is not None:
            log.warning("still no fix (%s)%s", reason, _held(held))


def _held(n: int) -> str:
    return f"; {n} more since the last warning" if n else ""
