"""gpsd's JSON protocol: the WATCH request, TPV reports as `Reading`s, and a TCP client.

Theory of operation (https://gpsd.gitlab.io/gpsd/gpsd_json.html). A client connects to
gpsd (TCP port 2947 by default), gpsd greets it with a VERSION object, and the client
sends ``?WATCH={"enable":true,"json":true}``; from then on gpsd writes one JSON object
per line: DEVICES, WATCH, SKY, TPV, ... `tpv_reading` turns a TPV into a `Reading`:

* ``mode`` 3 (3-D fix) is a fix; 0 or 1 (no fix) and 2 (a 2-D fix, see `nmea` for why
  it is not published) are a `NoFix`;
* the height above the ellipsoid is ``altHAE``, else ``altMSL + geoidSep``, else the
  older ``alt`` (MSL) as it stands;
* accuracy: gpsd's error estimates are 95 % bounds (its gpsd_error_model, in
  libgpsd_core.c, scales the DOPs by UEREs "meters, 95% confidence"). With the per-axis
  ``epx`` and ``epy``, sigma = max(epx, epy) / 1.96; with only the horizontal radius
  ``eph``, sigma = eph / 2.448 (`gps_bridge.SIGMA_PER_95_2D`). A TPV with neither is a
  `NoFix`: nothing says how good it is;
* ``time`` (ISO 8601, UTC) is the receiver's time of the fix;
* a 3-D TPV without a position, a height or an error estimate is not complete yet
  (gpsd reports as the epoch's sentences arrive): it is counted ``incomplete`` and
  skipped; the complete TPV of the same time follows.

`GpsdClient` is the thin socket shell: it connects, sends the WATCH, and returns the
readings of whatever arrived within a timeout; a closed or broken connection raises
`SourceLost`, so the caller can reconnect. Lines longer than 64 KiB and objects that
are not JSON are counted and skipped.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import select
import socket
from dataclasses import dataclass

from sitl_sim.ground.gps_bridge import (
    SIGMA_PER_95_1D,
    SIGMA_PER_95_2D,
    NoFix,
    Reading,
    ReceiverFix,
)
from sitl_sim.ground.nmea import LineSplitter

__all__ = ["WATCH", "DEFAULT_PORT", "SourceLost", "GpsdCounters", "tpv_reading",
           "parse_endpoint", "GpsdClient"]

WATCH = b'?WATCH={"enable":true,"json":true}\n'
DEFAULT_PORT = 2947
_MAX_LINE = 65_536


class SourceLost(ConnectionError):
    """The receiver's connection or device went away (or could not be opened)."""


@dataclass
class GpsdCounters:
    lines: int = 0
    tpv: int = 0
    incomplete: int = 0  # 3-D TPVs without a position, height or error estimate
    bad_json: int = 0
    other: int = 0  # VERSION, DEVICES, WATCH, SKY, ...
    dropped_bytes: int = 0  # lines longer than the limit
    connects: int = 0


def _number(obj: dict, name: str) -> float | None:
    value = obj.get(name)
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    x = float(value)
    return x if math.isfinite(x) else None


def _iso_time(text: object) -> float | None:
    if not isinstance(text, str) or not text:
        return None
    try:
        t = dt.datetime.fromisoformat(text.replace("Z", "+00:00"))
    except ValueError:
        return None
    if t.tzinfo is None:
        t = t.replace(tzinfo=dt.UTC)
    return t.timestamp()


def tpv_reading(obj: dict) -> Reading | None:
    """The `Reading` of one TPV object (module docstring); None for a 3-D TPV that is not
    complete yet (gpsd reports each epoch as its sentences come: an RMC gives a TPV
    without the height that the GGA brings a moment later)."""
    mode = obj.get("mode")
    if mode != 3:
        return NoFix("gpsd: 2-D fix" if mode == 2 else "gpsd: no fix")
    lat, lon = _number(obj, "lat"), _number(obj, "lon")
    if lat is None or lon is None:
        return None
    alt = _number(obj, "altHAE")
    if alt is None:
        msl, sep = _number(obj, "altMSL"), _number(obj, "geoidSep")
        alt = msl + sep if msl is not None and sep is not None else _number(obj, "alt")
    if alt is None:
        return None
    epx, epy, eph = _number(obj, "epx"), _number(obj, "epy"), _number(obj, "eph")
    if epx is not None and epy is not None and max(epx, epy) > 0:
        sigma = max(epx, epy) / SIGMA_PER_95_1D
    elif eph is not None and eph > 0:
        sigma = eph / SIGMA_PER_95_2D
    else:
        return None
    return ReceiverFix(lat, lon, alt, sigma, _iso_time(obj.get("time")))


def parse_endpoint(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (or ``HOST``, port 2947; ``[::1]:2947`` for IPv6) as (host, port)."""
    host, sep, port_text = text.rpartition(":")
    if not sep or "]" in port_text:
        host, port_text = text, str(DEFAULT_PORT)
    host = host.strip("[]")
    try:
        port = int(port_text)
    except ValueError:
        raise ValueError(f"expected HOST:PORT, got {text!r}") from None
    if not host or not 0 < port < 65536:
        raise ValueError(f"expected HOST:PORT with a port in 1..65535, got {text!r}")
    return host, port


class GpsdClient:
    """One TCP connection to gpsd, watching in JSON (module docstring)."""

    def __init__(self, host: str, port: int = DEFAULT_PORT, *, device: str | None = None,
                 connect_timeout_s: float = 5.0) -> None:
        self.host, self.port = host, port
        self.device = device
        self.connect_timeout_s = connect_timeout_s
        self.counters = GpsdCounters()
        self._sock: socket.socket | None = None
        self._lines = LineSplitter(_MAX_LINE)

    @property
    def name(self) -> str:
        return f"gpsd {self.host}:{self.port}"

    def open(self) -> None:
        try:
            sock = socket.create_connection((self.host, self.port), self.connect_timeout_s)
            sock.sendall(WATCH)
        except OSError as exc:
            raise SourceLost(f"cannot connect to {self.name}: {exc.strerror or exc}") from None
        sock.setblocking(False)
        self._sock = sock
        self._lines.clear()
        self.counters.connects += 1

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None

    def read(self, timeout_s: float) -> list[Reading]:
        """The readings of what arrives within ``timeout_s``; raises `SourceLost`."""
        sock = self._sock
        if sock is None:
            raise SourceLost(f"{self.name}: not connected")
        ready, _, _ = select.select([sock], [], [], timeout_s)
        if not ready:
            return []
        try:
            data = sock.recv(65_536)
        except BlockingIOError:
            return []
        except OSError as exc:
            raise SourceLost(f"{self.name}: {exc.strerror or exc}") from None
        if not data:
            raise SourceLost(f"{self.name} closed the connection")
        lines, dropped = self._lines.feed(data)
        self.counters.dropped_bytes += dropped
        return [r for r in map(self._line, lines) if r is not None]

    def _line(self, line: bytes) -> Reading | None:
        c = self.counters
        c.lines += 1
        try:
            obj = json.loads(line)
        except (ValueError, RecursionError):
            c.bad_json += 1
            return None
        if not isinstance(obj, dict) or obj.get("class") != "TPV":
            c.other += 1
            return None
        if self.device is not None and obj.get("device") != self.device:
            c.other += 1
            return None
        c.tpv += 1
        reading = tpv_reading(obj)
        if reading is None:
            c.incomplete += 1
        return reading
