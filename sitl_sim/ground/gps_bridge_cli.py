"""`relay-gps-bridge`: one ground vehicle's GPS receiver onto Zenoh, as GroundFix.

    relay-gps-bridge --id g1 (--gpsd HOST[:PORT] | --nmea DEVICE_FILE_OR_URL [--baud N])
                     [--fleet NAME] [--zenoh-connect EP] [--zenoh-config FILE] ...

Sources:
  --gpsd HOST[:PORT]   gpsd's JSON protocol (port 2947 by default), its TPV reports;
                       accuracy from gpsd's 95 % error estimates (epx/epy, else eph)
  --nmea DEVICE        a serial device speaking NMEA 0183 (GGA, RMC, GSA), at --baud
  --nmea URL           a pyserial URL, e.g. socket://192.168.4.1:10110 (NMEA over TCP)
  --nmea FILE          a recorded NMEA log, replayed at its recorded pace; the run ends
                       with the file. With --stamp host its fixes are stamped now.
  NMEA accuracy is HDOP x UERE / sqrt(2) per axis (--uere-m, 1 sigma, default 4 m).

One GroundFix per receiver epoch goes to relay/v1/<fleet>/ground/<id>/gps: seq +1 per
fix, stamp_s the receiver's time of the fix (or the host's, with --stamp host or when
the receiver gives none). No fix, a 2-D fix, or a fix stating an accuracy worse than
--max-accuracy-m publishes nothing and is logged (a repeat at most every
--warn-interval-s). Bad NMEA checksums and sentences are counted
in the summary lines. When gpsd or the device goes away, the bridge retries every
--retry-s seconds and carries on where it was when it comes back. SIGINT or SIGTERM
closes the source and the Zenoh session (exit 0; a second signal exits at once). A bad
flag prints one line and exits 2. The wire format: docs/PROTOCOL.md.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

from protocol import keys
from protocol.errors import ProtocolError
from protocol.links import cli as console
from protocol.links.bus import ZenohBus
from protocol.mavlink_input import WarnLimiter
from sitl_sim.ground.cli import BusSink
from sitl_sim.ground.gps_bridge import DEFAULT_MAX_ACCURACY_M, STAMP_SOURCES, GpsBridge
from sitl_sim.ground.gpsd_client import GpsdClient, SourceLost, parse_endpoint
from sitl_sim.ground.nmea import DEFAULT_UERE_M, NmeaReader
from sitl_sim.ground.nmea_port import NmeaFile, NmeaPort, SourceEnded, is_url

__all__ = ["build_parser", "make_source", "serve_source", "add_bridge_arguments",
           "check_bridge_args", "check_positive", "run_bridge", "run", "main"]

log = logging.getLogger(__name__)


def add_bridge_arguments(p: argparse.ArgumentParser) -> None:
    """The flags both bridges share: the vehicle id, timing, logging and Zenoh."""
    p.add_argument("--id", required=True, metavar="ID",
                   help="the ground vehicle's id in the keys and payloads, e.g. g1")
    p.add_argument("--max-accuracy-m", type=float, default=DEFAULT_MAX_ACCURACY_M,
                   metavar="M", help="a fix stating a worse 1-sigma accuracy is taken as no "
                                     f"fix (default {DEFAULT_MAX_ACCURACY_M:g})")
    p.add_argument("--retry-s", type=float, default=2.0, metavar="S",
                   help="seconds between attempts to reach a lost source (default 2)")
    p.add_argument("--warn-interval-s", type=float, default=10.0, metavar="S",
                   help="at most one repeated warning of a kind per S seconds (default 10)")
    p.add_argument("--summary-s", type=float, default=30.0, metavar="S",
                   help="seconds between summary log lines (default 30)")
    console.add_fleet(p)
    console.add_zenoh_options(p)
    console.add_verbosity(p, quiet=True)


def build_parser() -> argparse.ArgumentParser:
    p = console.Parser(prog="relay-gps-bridge", description=__doc__,
                       epilog="examples:\n"
                              "  relay-gps-bridge --id g1 --gpsd localhost\n"
                              "  relay-gps-bridge --id g2 --nmea /dev/ttyACM0 --baud 38400 "
                              "--zenoh-connect tcp/10.0.0.1:7447\n"
                              "  relay-gps-bridge --id g3 --nmea drive.nmea --stamp host")
    source = p.add_mutually_exclusive_group(required=True)
    source.add_argument("--gpsd", metavar="HOST[:PORT]", help="read gpsd's JSON reports")
    source.add_argument("--nmea", metavar="DEVICE_FILE_OR_URL",
                        help="read NMEA 0183 from a serial device, a pyserial URL or a file")
    p.add_argument("--baud", type=int, default=9600, metavar="N",
                   help="serial baud rate of --nmea DEVICE (default 9600)")
    p.add_argument("--gpsd-device", metavar="PATH", default=None,
                   help="with several receivers on one gpsd: only TPVs of this device")
    p.add_argument("--uere-m", type=float, default=DEFAULT_UERE_M, metavar="M",
                   help="NMEA: the receiver's 1-sigma range error, times HDOP / sqrt(2) "
                        f"gives the accuracy (default {DEFAULT_UERE_M:g})")
    p.add_argument("--stamp", choices=STAMP_SOURCES, default="receiver",
                   help="stamp_s from the receiver's time (default) or the host's clock")
    add_bridge_arguments(p)
    return p


def check_positive(flag: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0):
        raise ProtocolError(flag, f"must be a finite number > 0, got {value:g}")


def check_bridge_args(args: argparse.Namespace) -> None:
    keys.check_name(args.id, "--id")
    keys.check_name(args.fleet, "--fleet")
    for flag in ("retry_s", "warn_interval_s", "summary_s", "max_accuracy_m"):
        check_positive(f"--{flag.replace('_', '-')}", getattr(args, flag))


def make_source(args: argparse.Namespace):
    """The source the flags name (not opened yet); ProtocolError for a bad one."""
    if args.gpsd is not None:
        try:
            host, port = parse_endpoint(args.gpsd)
        except ValueError as exc:
            raise ProtocolError("--gpsd", str(exc)) from None
        return GpsdClient(host, port, device=args.gpsd_device)
    check_positive("--uere-m", args.uere_m)
    if args.baud <= 0:
        raise ProtocolError("--baud", f"must be > 0, got {args.baud}")
    reader = NmeaReader(args.uere_m)
    target = args.nmea
    if is_url(target):
        return NmeaPort(target, reader, baud=args.baud)
    path = Path(target)
    if path.is_file():
        return NmeaFile(path, reader)
    if not path.exists() and not target.startswith("/dev/"):
        raise ProtocolError("--nmea", f"no such file or device: {target}")
    return NmeaPort(target, reader, baud=args.baud)  # a device, or one not plugged in yet


def _source_counters(source) -> str:
    counters = getattr(source, "counters", None) or getattr(getattr(source, "reader", None),
                                                            "counters", None)
    if counters is None:
        return ""
    return ", ".join(f"{k} {v}" for k, v in counters.__dict__.items() if v)


def serve_source(source, bridge: GpsBridge, stop: threading.Event, *, retry_s: float = 2.0,
                 summary_s: float = 30.0, warn_interval_s: float = 10.0,
                 unix_clock: Callable[[], float] = time.time,
                 clock: Callable[[], float] = time.monotonic) -> str:
    """Open ``source``, hand its readings to ``bridge`` until ``stop``; reopen it when it
    is lost. Returns why it stopped: "signal" or "end" (a log file's end)."""
    warn = WarnLimiter(warn_interval_s)
    next_summary = clock() + summary_s
    while not stop.is_set():
        try:
            source.open()
        except SourceLost as exc:
            held = warn.due("open", clock())
            if held is not None:
                log.warning("%s; retrying every %g s%s", exc, retry_s,
                            f" ({held} failed attempts since the last warning)" if held else "")
            stop.wait(retry_s)
            continue
        log.info("reading %s", source.name)
        try:
            while not stop.is_set():
                for reading in source.read(0.2):
                    bridge.handle(reading, unix_clock())
                if clock() >= next_summary:
                    _summary(source, bridge)
                    next_summary = clock() + summary_s
        except SourceLost as exc:
            log.warning("%s; reconnecting", exc)
            stop.wait(retry_s)
        except SourceEnded as exc:
            log.info("%s", exc)
            return "end"
        finally:
            source.close()
    return "signal"


def _summary(source, bridge: GpsBridge) -> None:
    c = bridge.counters
    extra = _source_counters(source)
    log.info("published %d fixes (no fix %d, inaccurate %d, stale %d, invalid %d)%s",
             c.published, c.no_fix, c.inaccurate, c.stale, c.invalid,
             f"; {source.name}: {extra}" if extra else "")


def run_bridge(args: argparse.Namespace, source, stop: threading.Event, **bridge_kw) -> int:
    """Open the Zenoh bus and serve ``source`` through a `GpsBridge` until ``stop``."""
    bus = ZenohBus(console.zenoh_from_args(args))
    try:
        key = keys.ground_gps(args.fleet, args.id)
        bridge = GpsBridge(args.id, BusSink(bus), fleet=args.fleet,
                           max_accuracy_m=args.max_accuracy_m,
                           warn_interval_s=args.warn_interval_s, **bridge_kw)
        log.info("vehicle %s: %s -> %s (zenoh id %s)", args.id, source.name, key, bus.zid())
        serve_source(source, bridge, stop, retry_s=args.retry_s, summary_s=args.summary_s,
                     warn_interval_s=args.warn_interval_s)
    finally:
        bus.close()
    _summary(source, bridge)
    log.info("stopped")
    return 0


def run(args: argparse.Namespace, stop: threading.Event) -> int:
    check_bridge_args(args)
    source = make_source(args)
    return run_bridge(args, source, stop, stamp=args.stamp)


def main(argv: list[str] | None = None) -> int:
    return console.serve_main(build_parser(), run, argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
