"""NMEA 0183 for a GPS receiver: sentences written with checksums, and one fix per epoch
read back from GGA, RMC and GSA.

Writing (`gga`, `rmc`, `gsa`, `sentence`) makes logs and test streams: each sentence is
``$<body>*<XOR of the body's bytes, two hex digits>\\r\\n``.

Reading. `NmeaReader.feed(line, host_s)` takes one line as received and returns a
`Reading` when the line closes an epoch (a GGA), else None. pynmea2 parses the sentence
after its checksum has been verified; a line with a wrong or missing checksum, or that
does not parse, is counted (``bad_checksum``, ``malformed``) and changes nothing. The
epoch's fix:

* **Position and height** from GGA: latitude, longitude, and the height above the
  ellipsoid h = H + N, the altitude above mean sea level H plus the geoid separation N
  (both in GGA; N is 0 when the receiver leaves it empty).
* **Accuracy.** HDOP x UERE is the 1-sigma horizontal (radial) error of a receiver whose
  ranges err by UERE (1 sigma); split evenly over the two axes, the per-axis 1-sigma
  accuracy is HDOP x UERE / sqrt(2). The default UERE, 4 m, is a conservative figure
  for a single-frequency receiver without corrections (a typical "2.5 m CEP" module at
  HDOP 0.9 corresponds to about 3.3 m); give yours with ``uere_m``. HDOP comes from the
  GGA, or the latest GSA when the GGA leaves it empty.
* **Time.** GGA carries only the time of day. The date is the one that puts it nearest
  to the latest RMC's date and time (so an epoch that starts with GGA before its RMC, or
  crosses midnight, still gets the right day), or to the host's clock before any RMC.
* **No fix** (a `NoFix`, nothing to publish): GGA fix quality 0 (invalid), 6 (dead
  reckoning), 7 (manual input) or 8 (simulator); an empty position; no HDOP; or a 2-D
  fix: no altitude in the GGA, or the latest GSA saying mode 2. A 2-D fix rests
  on fewer than four satellites and an assumed height, so its horizontal error is not
  bounded by the HDOP; it is not published. An RMC with status V (void) makes the next
  GGA of the same time a no-fix too. A GSA carries no time: the latest one (of the last
  2 s) may speak of this epoch or of the one before, so only its mode 2 is used (a 2-D
  fix ends, or starts, one epoch late) and its HDOP stands in for a missing GGA HDOP;
  the GGA's fix quality alone says whether there is a fix.

Everything is pure: bytes and times in, readings and counters out.
"""

from __future__ import annotations

import datetime as dt
import math
from dataclasses import dataclass
from functools import reduce

import pynmea2

from sitl_sim.ground.gps_bridge import NoFix, Reading, ReceiverFix

__all__ = ["DEFAULT_UERE_M", "MAX_LINE", "checksum", "sentence", "gga", "rmc", "gsa",
           "utc_fields", "NmeaCounters", "NmeaReader", "LineSplitter", "place_in_day"]

DEFAULT_UERE_M = 4.0
MAX_LINE = 256  # NMEA allows 82 characters; anything past this is not a sentence
_GSA_FRESH_S = 2.0
_GOOD_QUALITY = {1, 2, 3, 4, 5}  # GPS, DGPS, PPS, RTK fixed, RTK float
_DAY_S = 86_400.0


# -- writing ----------------------------------------------------------------------------
def checksum(body: str) -> str:
    """The two hex digits of the XOR of every character between ``$`` and ``*``."""
    return f"{reduce(lambda acc, c: acc ^ ord(c), body, 0):02X}"


def sentence(body: str) -> str:
    return f"${body}*{checksum(body)}\r\n"


def _angle(value_deg: float, width: int, hemispheres: str) -> str:
    """(d)ddmm.mmmmm,H: whole degrees, then minutes to 1e-5 (1.9 cm of latitude)."""
    d = abs(value_deg)
    deg = int(d)
    minutes = round((d - deg) * 60.0, 5)
    if minutes >= 60.0:
        deg, minutes = deg + 1, 0.0
    return f"{deg:0{width}d}{minutes:08.5f},{hemispheres[value_deg < 0]}"


def _lat(lat_deg: float) -> str:
    return _angle(lat_deg, 2, "NS")


def _lon(lon_deg: float) -> str:
    return _angle(lon_deg, 3, "EW")


def _utc(unix_s: float) -> dt.datetime:
    return dt.datetime.fromtimestamp(round(unix_s, 2), tz=dt.UTC)


def _hhmmss(t: dt.datetime) -> str:
    return f"{t:%H%M%S}.{t.microsecond // 10_000:02d}"


def utc_fields(unix_s: float) -> tuple[str, str]:
    """The NMEA time of day (hhmmss.ss) and date (ddmmyy) of a UNIX time."""
    t = _utc(unix_s)
    return _hhmmss(t), f"{t:%d%m%y}"


def gga(unix_s: float, lat_deg: float, lon_deg: float, height_m: float, *, hdop: float,
        geoid_sep_m: float = 0.0, quality: int = 1, satellites: int = 10,
        talker: str = "GP") -> str:
    """A GGA sentence; ``height_m`` is above the ellipsoid (GGA gets H = h - N and N)."""
    return sentence(f"{talker}GGA,{_hhmmss(_utc(unix_s))},{_lat(lat_deg)},{_lon(lon_deg)},"
                    f"{quality},{satellites:02d},{hdop:.1f},{height_m - geoid_sep_m:.2f},M,"
                    f"{geoid_sep_m:.2f},M,,")


def rmc(unix_s: float, lat_deg: float, lon_deg: float, *, speed_m_s: float,
        course_deg: float, valid: bool = True, talker: str = "GP") -> str:
    t = _utc(unix_s)
    knots = speed_m_s / 0.514444
    return sentence(f"{talker}RMC,{_hhmmss(t)},{'A' if valid else 'V'},{_lat(lat_deg)},"
                    f"{_lon(lon_deg)},{knots:.2f},{course_deg % 360.0:.1f},{t:%d%m%y},,,"
                    f"{'A' if valid else 'N'}")


def gsa(*, mode: int, hdop: float, pdop: float, vdop: float, prns: tuple[int, ...] = (),
        talker: str = "GP") -> str:
    sats = [f"{p:02d}" for p in prns[:12]] + [""] * (12 - len(prns[:12]))
    return sentence(f"{talker}GSA,A,{mode},{','.join(sats)},{pdop:.1f},{hdop:.1f},{vdop:.1f}")


# -- reading ----------------------------------------------------------------------------
@dataclass
class NmeaCounters:
    lines: int = 0
    sentences: int = 0  # checksum verified and parsed
    bad_checksum: int = 0  # wrong or missing checksum
    malformed: int = 0  # not a sentence, or a field that does not parse
    ignored: int = 0  # valid sentences of other types (GSV, VTG, ...)
    epochs: int = 0  # GGA sentences: one reading each


class LineSplitter:
    """Complete lines out of a byte stream, each at most ``max_line`` bytes. A line that
    runs past that is dropped whole, up to its end, however the stream was chunked
    (what arrives after the cut is the same line's tail, not a line of its own)."""

    def __init__(self, max_line: int = MAX_LINE) -> None:
        self.max_line = max_line
        self.buffer = bytearray()
        self._discarding = False  # inside a line that already ran past max_line

    def clear(self) -> None:
        self.buffer.clear()
        self._discarding = False

    def feed(self, data: bytes) -> tuple[list[bytes], int]:
        """The complete lines ``data`` ends, and the bytes dropped from over-long ones."""
        buffer = self.buffer
        buffer += data
        lines = []
        dropped = 0
        while True:
            end = buffer.find(b"\n")
            if end < 0:
                break
            line = bytes(buffer[:end])
            del buffer[:end + 1]
            if self._discarding or len(line) > self.max_line:
                dropped += len(line)
                self._discarding = False
            else:
                lines.append(line)
        if len(buffer) > self.max_line or (self._discarding and buffer):
            dropped += len(buffer)
            buffer.clear()
            self._discarding = True
        return lines, dropped


def _float(text: str) -> float | None:
    try:
        x = float(text)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


class NmeaReader:
    """One `Reading` per GGA (module docstring); counts everything it is given."""

    def __init__(self, uere_m: float = DEFAULT_UERE_M) -> None:
        if not (math.isfinite(uere_m) and uere_m > 0):
            raise ValueError(f"uere_m: must be > 0, got {uere_m!r}")
        self.uere_m = float(uere_m)
        self.counters = NmeaCounters()
        self._rmc_unix_s: float | None = None  # date and time of the latest RMC
        self._rmc_void: float | None = None  # time of day (s) of the latest void RMC
        self._gsa: tuple[int | None, float | None, float] | None = None  # mode, hdop, host_s
        self.last_epoch_s: float | None = None  # receiver time of the latest GGA

    def feed(self, line: bytes | str, host_s: float) -> Reading | None:
        c = self.counters
        c.lines += 1
        if isinstance(line, bytes):
            try:
                line = line.decode("ascii")
            except UnicodeDecodeError:
                c.malformed += 1
                return None
        line = line.strip()
        if not line:
            return None
        try:
            msg = pynmea2.parse(line, check=True)
        except pynmea2.ChecksumError:
            c.bad_checksum += 1
            return None
        except (pynmea2.ParseError, ValueError, TypeError, AttributeError):
            c.malformed += 1
            return None
        kind = getattr(msg, "sentence_type", "")
        try:
            if kind == "GGA":
                reading = self._gga(msg, host_s)
            elif kind == "RMC":
                reading = self._rmc(msg)
            elif kind == "GSA":
                reading = self._gsa_seen(msg, host_s)
            else:
                c.sentences += 1
                c.ignored += 1
                return None
        except (ValueError, TypeError, AttributeError, OverflowError):
            c.malformed += 1
            return None
        c.sentences += 1
        if kind == "GGA":
            c.epochs += 1
        return reading

    def _rmc(self, msg) -> None:
        t, d = msg.timestamp, msg.datestamp
        if t is None or d is None:
            return None
        unix = dt.datetime.combine(d, t.replace(tzinfo=None), dt.UTC).timestamp()
        self._rmc_unix_s = unix
        self._rmc_void = _seconds_of_day(t) if msg.status != "A" else None
        return None

    def _gsa_seen(self, msg, host_s: float) -> None:
        mode = int(msg.mode_fix_type) if msg.mode_fix_type else None
        self._gsa = (mode, _float(msg.hdop), host_s)
        return None

    def _gga(self, msg, host_s: float) -> Reading:
        stamp = None
        if msg.timestamp is not None:
            tod = _seconds_of_day(msg.timestamp)
            stamp = place_in_day(tod, self._rmc_unix_s if self._rmc_unix_s is not None
                                 else host_s)
            self.last_epoch_s = stamp
            if self._rmc_void is not None and abs(tod - self._rmc_void) < 1e-3:
                return NoFix("RMC status void")
        quality = int(msg.gps_qual or 0)
        if quality not in _GOOD_QUALITY:
            return NoFix(f"GGA fix quality {quality}")
        if not msg.lat or not msg.lon or not msg.lat_dir or not msg.lon_dir:
            return NoFix("GGA without a position")
        lat, lon = float(msg.latitude), float(msg.longitude)
        gsa = self._gsa if self._gsa is not None and host_s - self._gsa[2] <= _GSA_FRESH_S \
            else None
        if gsa is not None and gsa[0] == 2:
            return NoFix("GSA mode 2 (2-D fix)")
        altitude = _float(msg.altitude) if msg.altitude is not None else None
        if altitude is None:
            return NoFix("GGA without an altitude (2-D fix)")
        hdop = _float(msg.horizontal_dil)
        if hdop is None and gsa is not None:
            hdop = gsa[1]
        if hdop is None or hdop <= 0:
            return NoFix("no HDOP")
        sep = _float(msg.geo_sep) or 0.0
        return ReceiverFix(lat, lon, altitude + sep, hdop * self.uere_m / math.sqrt(2.0),
                           stamp)


def _seconds_of_day(t: dt.time) -> float:
    return t.hour * 3600.0 + t.minute * 60.0 + t.second + t.microsecond * 1e-6


def place_in_day(seconds_of_day: float, near_unix_s: float) -> float:
    """The UNIX time with this UTC time of day nearest to ``near_unix_s``."""
    midnight = math.floor(near_unix_s / _DAY_S) * _DAY_S
    candidates = (midnight - _DAY_S + seconds_of_day, midnight + seconds_of_day,
                  midnight + _DAY_S + seconds_of_day)
    return min(candidates, key=lambda t: abs(t - near_unix_s))
