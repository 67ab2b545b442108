"""Where NMEA comes from: a serial device or a pyserial URL, or a log file replayed.

Both sources have the shape of `gpsd_client.GpsdClient`: ``open()``, ``read(timeout_s)``
returning the `Reading`s of the lines that arrived, ``close()``, and `SourceLost` when
the device goes away, so one loop reconnects them all.

* `NmeaPort`: a serial device (``/dev/ttyUSB0``, ``/dev/serial/by-id/...``, a pty) at a
  baud rate, or any pyserial URL (``socket://HOST:PORT`` for a receiver or a phone app
  serving NMEA over TCP, ``rfc2217://``). A read error, an unplugged device or a closed
  socket raises `SourceLost`; reopening waits for the device to be back.
* `NmeaFile`: a recorded log, replayed at the pace it was recorded: each epoch is
  handed out when as much time has passed since the first epoch as its receiver time
  says (a log without times goes as fast as it is read). The end of the file raises
  `SourceEnded`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from sitl_sim.ground.gps_bridge import Reading
from sitl_sim.ground.gpsd_client import SourceLost
from sitl_sim.ground.nmea import LineSplitter, NmeaReader

__all__ = ["SourceEnded", "NmeaPort", "NmeaFile", "is_url"]


class SourceEnded(EOFError):
    """A log file has been replayed to its end."""


def is_url(text: str) -> bool:
    return "://" in text


class NmeaPort:
    """NMEA from a serial device or a pyserial URL."""

    def __init__(self, target: str, reader: NmeaReader, *, baud: int = 9600,
                 clock: Callable[[], float] = time.time) -> None:
        self.target = target
        self.baud = baud
        self.reader = reader
        self.clock = clock
        self.dropped_bytes = 0
        self.connects = 0
        self._port = None
        self._lines = LineSplitter()

    @property
    def name(self) -> str:
        return self.target if is_url(self.target) else f"{self.target} at {self.baud} baud"

    def open(self) -> None:
        import serial

        try:
            self._port = serial.serial_for_url(self.target, baudrate=self.baud, timeout=0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise SourceLost(f"cannot open {self.name}: {exc}") from None
        self._lines.clear()
        self.connects += 1

    def close(self) -> None:
        if self._port is not None:
            try:
                self._port.close()
            except Exception:  # noqa: BLE001 - closing a port that is already gone
                pass
            self._port = None

    def read(self, timeout_s: float) -> list[Reading]:
        import serial

        port = self._port
        if port is None:
            raise SourceLost(f"{self.name}: not open")
        try:
            if port.timeout != timeout_s:
                port.timeout = timeout_s
            data = port.read(max(1, port.in_waiting))
            if data and port.in_waiting:
                data += port.read(port.in_waiting)
        except (serial.SerialException, OSError) as exc:
            raise SourceLost(f"{self.name}: {exc}") from None
        if not data:
            return []
        lines, dropped = self._lines.feed(data)
        self.dropped_bytes += dropped
        now = self.clock()
        return [r for r in (self.reader.feed(line, now) for line in lines) if r is not None]


class NmeaFile:
    """A recorded NMEA log, replayed at its recorded pace."""

    def __init__(self, path: str | Path, reader: NmeaReader, *,
                 clock: Callable[[], float] = time.monotonic,
                 unix_clock: Callable[[], float] = time.time) -> None:
        self.path = Path(path)
        self.reader = reader
        self.clock = clock
        self.unix_clock = unix_clock
        self.connects = 0
        self._file = None
        self._pending: tuple[float, Reading] | None = None  # (due, reading)
        self._start: tuple[float, float] | None = None  # (monotonic, first receiver time)

    @property
    def name(self) -> str:
        return str(self.path)

    def open(self) -> None:
        try:
            self._file = open(self.path, "rb")  # noqa: SIM115 - closed by close()
        except OSError as exc:
            raise SourceLost(f"cannot open {self.path}: {exc.strerror or exc}") from None
        self.connects += 1

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None

    def read(self, timeout_s: float) -> list[Reading]:
        if self._file is None:
            raise SourceLost(f"{self.path}: not open")
        if self._pending is None:
            self._pending = self._next()
        due, reading = self._pending
        wait = due - self.clock()
        if wait > 0:
            time.sleep(min(wait, timeout_s))
            if due > self.clock():
                return []
        self._pending = None
        return [reading]

    def _next(self) -> tuple[float, Reading]:
        """The next reading of the file and when it is due (monotonic)."""
        while True:
            line = self._file.readline(4096)
            if not line:
                raise SourceEnded(f"{self.path}: end of the log")
            reading = self.reader.feed(line, self.unix_clock())
            if reading is None:
                continue
            now = self.clock()
            t_rx = getattr(reading, "stamp_s", None)
            if t_rx is None:
                t_rx = self.reader.last_epoch_s
            if t_rx is None:
                return now, reading
            if self._start is None:
                self._start = (now, t_rx)
            t0, rx0 = self._start
            return t0 + max(0.0, t_rx - rx0), reading
