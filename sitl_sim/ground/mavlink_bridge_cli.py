"""`relay-mavlink-bridge`: a MAVLink ground robot's position onto Zenoh, as GroundFix.

    relay-mavlink-bridge --id g7 --mavlink URL [--system N] [--signing-key FILE]
                         [--max-rate-hz R] [--fleet NAME] [--zenoh-connect EP] ...

It follows one vehicle (ArduRover, a PX4 rover, anything speaking MAVLink 2) and
forwards its GLOBAL_POSITION_INT as GroundFix on relay/v1/<fleet>/ground/<id>/gps, at
most --max-rate-hz times a second. The accuracy comes from GPS_RAW_INT (h_acc, else
eph x UERE) when the vehicle sends it, else --accuracy-m; a GPS_RAW_INT fix_type below
3-D publishes nothing. With SYSTEM_TIME the stamp is the vehicle's time of the fix,
else the host's at reception. The vehicle is --system N (component 1), or the first
system heard sending a position.

The bridge only listens: it sends nothing to the vehicle, so it cannot disturb it (nor
count as a ground station in its failsafes). Set the vehicle's stream rates there
(ArduPilot: SRn_POSITION and SRn_EXT_STAT of the port; PX4 streams both by default).
--mavlink takes a pymavlink URL: udpin:0.0.0.0:14550 (the vehicle sends to us),
tcp:HOST:PORT, or a serial device /dev/ttyUSB0 with --baud.

With --signing-key FILE (the vehicle's 32-byte MAVLink 2 key, raw or 64 hex digits) only
validly signed, fresh frames are used; unsigned, MAVLink 1, wrongly signed and replayed
frames are counted and dropped. When the link breaks (a serial device unplugged, a TCP
peer gone) the bridge reopens it every --retry-s. SIGINT or SIGTERM stops it (exit 0);
a bad flag prints one line and exits 2. The wire format: docs/PROTOCOL.md.
"""

from __future__ import annotations

import argparse
import logging
import select
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import KW_ONLY, dataclass, field

from protocol.errors import ProtocolError
from protocol.links import cli as console
from protocol.links import mavlink
from protocol.links.signing import load_signing_key
from protocol.mavlink_input import FrameReader, WarnLimiter
from protocol.signing import SigningVerifier, TimestampClock
from sitl_sim.ground import gps_bridge_cli as bridge_cli
from sitl_sim.ground.gps_bridge import NoFix, Reading
from sitl_sim.ground.gpsd_client import SourceLost
from sitl_sim.ground.mavlink_bridge import DEFAULT_ACCURACY_M, MavlinkFixes
from sitl_sim.ground.nmea import DEFAULT_UERE_M

__all__ = ["build_parser", "check_url", "MavlinkSource", "run", "main"]

log = logging.getLogger(__name__)

_RX_BUDGET = 200  # reads per read() call
_SILENCE_S = 5.0


_system = console.int_in(1, 255)  # a MAVLink system or component id


def check_url(url: str) -> str:
    """``url`` if it is a network URL with a port or a serial device, else ProtocolError.
    The host need not resolve yet: the bridge retries a link that is not there."""
    mavlink.parse_mavlink_url(url, "--mavlink", resolve=False)
    return url


def build_parser() -> argparse.ArgumentParser:
    p = console.Parser(prog="relay-mavlink-bridge", description=__doc__,
                       epilog="examples:\n"
                              "  relay-mavlink-bridge --id g7 --mavlink udpin:0.0.0.0:14550\n"
                              "  relay-mavlink-bridge --id g8 --mavlink /dev/ttyUSB0 --baud "
                              "57600 --system 2 --signing-key rover.key")
    p.add_argument("--mavlink", required=True, metavar="URL",
                   help="pymavlink URL of the vehicle's link: udpin:HOST:PORT, tcp:HOST:PORT "
                        "or a serial device")
    p.add_argument("--baud", type=int, default=57600, metavar="N",
                   help="baud rate of a serial --mavlink (default 57600)")
    p.add_argument("--system", type=_system, default=None, metavar="N",
                   help="the vehicle's MAVLink system id (default: the first one heard)")
    p.add_argument("--component", type=_system, default=1, metavar="N",
                   help="its autopilot's component id (default 1)")
    p.add_argument("--max-rate-hz", type=float, default=2.0, metavar="R",
                   help="publish at most R fixes a second (default 2)")
    p.add_argument("--accuracy-m", type=float, default=DEFAULT_ACCURACY_M, metavar="M",
                   help="1-sigma accuracy stated when no GPS_RAW_INT gives one "
                        f"(default {DEFAULT_ACCURACY_M:g})")
    p.add_argument("--uere-m", type=float, default=DEFAULT_UERE_M, metavar="M",
                   help=f"UERE for GPS_RAW_INT's HDOP when it has no h_acc "
                        f"(default {DEFAULT_UERE_M:g})")
    console.add_signing_key(p, "with the vehicle", signs=False)
    bridge_cli.add_bridge_arguments(p)
    return p


@dataclass(eq=False)
class MavlinkSource:
    """One MAVLink link, checked frames in, `Reading`s out (the bridge's source shape)."""

    url: str
    fixes: MavlinkFixes
    _: KW_ONLY
    baud: int = 57600
    verifier: SigningVerifier | None = None
    warn_interval_s: float = 10.0
    unix_clock: Callable[[], float] = time.time
    clock: Callable[[], float] = time.monotonic
    rejected: Counter = field(default_factory=Counter, init=False)  # dropped, by verdict
    _conn: object = field(default=None, init=False, repr=False)
    _reader: FrameReader | None = field(default=None, init=False, repr=False)
    _last_position_s: float = field(default=0.0, init=False, repr=False)
    _silence_reported_s: float = field(default=0.0, init=False, repr=False)

    def __post_init__(self) -> None:
        self._warn = WarnLimiter(self.warn_interval_s)

    @property
    def name(self) -> str:
        return f"MAVLink {self.url}"

    @property
    def counters(self):
        return self.fixes.counters

    def open(self) -> None:
        try:
            url = mavlink.parse_mavlink_url(self.url, resolve=False)
            self._conn = mavlink.open_connection(url, baud=self.baud, source_system=255,
                                                 autoreconnect=False)
        except mavlink.LinkError as exc:  # pymavlink's OSError, SerialException, ValueError
            raise SourceLost(exc.message) from None
        self._reader = FrameReader(self.verifier, datagrams=mavlink.is_datagram_link(self._conn))
        self._last_position_s = self._silence_reported_s = self.clock()

    def close(self) -> None:
        if self._conn is not None:
            try:
                self._conn.close()
            except Exception:  # noqa: BLE001 - a link that is already gone
                pass
            self._conn = None

    def read(self, timeout_s: float) -> list[Reading]:
        conn = self._conn
        if conn is None:
            raise SourceLost(f"{self.url}: not open")
        try:
            ready, _, _ = select.select([conn.fd], [], [], timeout_s)
        except (OSError, ValueError) as exc:
            raise SourceLost(f"{self.url}: {exc}") from None

        def lost(exc: Exception) -> None:  # a serial device unplugged, a socket reset
            raise SourceLost(f"{self.url}: {exc}") from None

        out: list[Reading] = []
        reads = 0
        for data, _ in mavlink.drain(lambda: (conn.recv(), None), _RX_BUDGET if ready else 0,
                                     on_error=lost):
            reads += 1
            out += self._frames(bytes(data))
        if ready and reads == 0 and self.url.startswith("tcp"):
            raise SourceLost(f"{self.url}: the peer closed the connection")
        now = self.clock()
        if any(not isinstance(r, NoFix) for r in out):
            self._last_position_s = now
        elif now - self._last_position_s > _SILENCE_S and \
                now - self._silence_reported_s > _SILENCE_S:
            self._silence_reported_s = now
            out.append(NoFix(f"no position from the vehicle for "
                             f"{now - self._last_position_s:.0f} s"))
        return out

    def _frames(self, data: bytes) -> list[Reading]:
        unix_s = self.unix_clock()
        out = []
        for frame in self._reader.feed(data, unix_s):
            if not frame.accepted:
                self.rejected[frame.verdict.value] += 1
                held = self._warn.due(frame.verdict.value, self.clock())
                if held is not None:
                    log.warning("MAVLink frame dropped: %s%s", frame.verdict.value,
                                f" ({held} more since the last warning)" if held else "")
                continue
            reading = self.fixes.apply(frame.msg, unix_s)
            if reading is not None:
                out.append(reading)
        return out


def run(args: argparse.Namespace, stop: threading.Event) -> int:
    bridge_cli.check_bridge_args(args)
    check_url(args.mavlink)
    for flag in ("max_rate_hz", "accuracy_m", "uere_m"):
        bridge_cli.check_positive(f"--{flag.replace('_', '-')}", getattr(args, flag))
    if args.baud <= 0:
        raise ProtocolError("--baud", f"must be > 0, got {args.baud}")
    verifier = None
    if args.signing_key is not None:
        verifier = SigningVerifier(load_signing_key(args.signing_key), TimestampClock())
    fixes = MavlinkFixes(args.system, component_id=args.component,
                         max_rate_hz=args.max_rate_hz, uere_m=args.uere_m,
                         default_accuracy_m=args.accuracy_m)
    source = MavlinkSource(args.mavlink, fixes, baud=args.baud, verifier=verifier,
                           warn_interval_s=args.warn_interval_s)
    code = bridge_cli.run_bridge(args, source, stop)
    if source.rejected:
        log.info("frames dropped: %s", ", ".join(f"{k} {v}" for k, v in
                                                 sorted(source.rejected.items())))
    return code


def main(argv: list[str] | None = None) -> int:
    return console.serve_main(build_parser(), run, argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
