"""`relay-sitl`: the I/O shell around the pure autopilot state machine of one profile.

    relay-sitl --scenario FILE --uav-id N [--profile ardupilot|px4] [--release R]
               [--link URL ...] [--speedup K] [--tlog PATH] [--signing-key FILE]

`main` maps the command line onto a `SitlConfig`, then `SitlServer(config).run()` does
``startup()`` (open the links and the tlog), ``main_loop()`` and ``shutdown()`` (close
them). The loop keeps a steady clock: simulated time = (monotonic - t0) x speedup. Each
pass polls every link without blocking (at most a budget of datagrams or chunks, so a
flood cannot stall the physics), parses and classifies what arrived
(`protocol.mavlink_input.FrameReader`: one datagram at a time on UDP links), hands the
accepted messages to the autopilot, advances the physics to the simulated time and
sends what comes out, then waits in ``select`` on the links' descriptors until the next
physics step is due. If the process falls more than ``_MAX_LAG_S`` behind (suspended,
overloaded) the clock is re-based instead of replaying the backlog.

Bad input is counted by kind (`Autopilot.counters`) and logged as a WARNING at most
once per kind every ``_WARN_INTERVAL_S`` of wall time, with the number dropped since.
A handler that fails unexpectedly is counted (``internal_errors``) and the loop goes
on.

MAVLink 2 signing (``--signing-key FILE``, `protocol.signing`): every frame sent on
every link is signed (link id = the link's index), and only validly signed, fresh
frames are handed to the autopilot; the rest are counted and dropped. The outgoing
timestamps persist in ``FILE.<sysid>-1.timestamp`` beside the key. On a ``udpin:`` link
(pymavlink's UDP server answers every address it has heard from) an address becomes a
destination of the telemetry only once a frame signed with the key came from it: an
unsigned or wrongly signed sender hears nothing. A correctly signed frame refused as
replayed or stale counts (it proves the key; only an eavesdropper, who sees the
telemetry anyway, could replay one), so that a sender whose clock is behind ours still
hears the timestamps it has to catch up with.

Signal handlers only set a flag; the loop notices within one pass (< 50 ms) and exits
with code 0 after closing links and tlog. A second signal exits at once.

The tlog is pymavlink's format, a big-endian uint64 of UNIX microseconds before each
raw packet, with every packet sent or received on any link (one record per link for a
broadcast). Its stamps are the wall time at start plus the simulated time, so with
--speedup they stay consistent with time_boot_ms.
"""

from __future__ import annotations

import argparse
import errno
import logging
import math
import select
import signal
import struct
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

from protocol.errors import ProtocolError
from protocol.links import cli as console
from protocol.links import mavlink
from protocol.links.logs import DropWarner
from protocol.links.mavlink import LinkError
from protocol.links.signing import LinkSigning, load_signing_key
from protocol.mavlink_commands import mode_number
from protocol.mavlink_input import Frame, FrameReader, Verdict
from sitl_sim.autopilot.param_sets import ARDUPILOT_RELEASES, PROFILES, PX4_RELEASES

__all__ = ["SitlConfig", "SitlServer", "LinkError", "check_link_url", "build_parser", "main"]

log = logging.getLogger(__name__)

# Beyond the companion's URLs: UDP broadcast, and schemes handed to pymavlink unchecked.
_URL_RULES = {"extra_schemes": ("udpbcast",),
              "passthrough": ("mcast", "uds", "unix", "ws", "wss", "wsserver")}
_RX_BUDGET = 500  # datagrams (or stream chunks) per link per pass
_CHUNK = 4096  # bytes per read of a stream link
_WARN_INTERVAL_S = 5.0  # at most one warning per kind of bad input this often
_MAX_WAIT_S = 0.05  # longest select() wait, so signals are noticed quickly
_MAX_LAG_S = 2.0  # simulated seconds behind before the clock is re-based
_STATS_EVERY_S = 10.0
# Verdicts of a frame whose signature the verifier found correct (protocol.signing checks
# the signature before the timestamp): its sender holds the key.
_KEY_PROVEN = frozenset({Verdict.OK, Verdict.UNKNOWN, Verdict.REPLAYED, Verdict.STALE})


def default_link(uav_id: int) -> str:
    """``udpout:127.0.0.1:<14540 + N - 1>``, where a companion listens for UAV N."""
    return f"udpout:127.0.0.1:{14540 + uav_id - 1}"


def check_link_url(url: str) -> str:
    """Validate a pymavlink connection URL; raise `LinkError` naming ``--link`` if bad."""
    return mavlink.check_mavlink_url(url, "--link", **_URL_RULES)


def _wind(text: str) -> tuple[float, float]:
    try:
        e, n = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected E,N in m/s, got {text!r}") from None
    if not (math.isfinite(e) and math.isfinite(n)):
        raise argparse.ArgumentTypeError(f"wind must be finite, got {text!r}")
    return (e, n)


def _speedup(text: str) -> float:
    try:
        k = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(k) and 0 < k <= 1000):
        raise argparse.ArgumentTypeError(f"must be in (0, 1000], got {text!r}")
    return k


def initial_mode(profile: str, text: str):
    """The ``--mode`` of ``profile``: an ArduPlane mode flown here, or PX4's AUTO_LOITER /
    AUTO_RTL. `ProtocolError` naming ``--mode`` otherwise."""
    if profile == "px4":
        from sitl_sim.autopilot.px4 import Px4Mode

        key = text.strip().upper()
        if key not in ("AUTO_LOITER", "AUTO_RTL"):
            raise ProtocolError("--mode", f"{text!r}: the px4 profile starts in AUTO_LOITER or "
                                          "AUTO_RTL")
        return Px4Mode[key]
    from sitl_sim.autopilot.autopilot import SUPPORTED_MODES

    try:
        mode = mode_number(text)
    except ProtocolError as exc:
        raise ProtocolError("--mode", exc.message) from None
    if mode not in SUPPORTED_MODES:
        raise ProtocolError("--mode", f"{mode.name} is not simulated; use one of "
                                      f"{sorted(m.name for m in SUPPORTED_MODES)}")
    return mode


def build_parser() -> argparse.ArgumentParser:
    p = console.Parser(
        prog="relay-sitl",
        description=(
            "Fixed-wing autopilot stand-in that speaks MAVLink 2 like ArduPlane (--profile\n"
            "ardupilot, default) or a PX4 fixed wing (--profile px4); system id = UAV id,\n"
            "component 1. It starts airborne at the scenario UAV's position, heading and\n"
            "altitude, armed, loitering. ardupilot: in GUIDED it obeys SET_ATTITUDE_TARGET\n"
            "roll commands through Eq. 18's lag and limit; GUIDED_TIMEOUT after the last one\n"
            "it loiters again about its guided point, still in GUIDED. px4: OFFBOARD with\n"
            "attitude + thrust, body rates + thrust or position setpoints; COM_OF_LOSS_T\n"
            "after they stop, COM_OBL_RC_ACT. Both take a geofence over the mission\n"
            "protocol and stream the fence status. See docs/SITL.md."
        ),
        epilog=(
            "examples:\n"
            "  relay-sitl --scenario s.json --uav-id 1\n"
            "  relay-sitl --scenario s.json --uav-id 2 --link udpout:127.0.0.1:14541 "
            "--link udpout:127.0.0.1:14550\n"
            "  relay-sitl --scenario s.json --uav-id 1 --speedup 10 --tlog uav1.tlog\n"
            "A link udpout:127.0.0.1:14550 is what QGroundControl listens for; with MAVProxy\n"
            "use mavproxy.py --master udpin:127.0.0.1:14550."
        ),
    )
    console.add_scenario_uav(p)
    p.add_argument("--link", action="append", metavar="URL", default=None,
                   help="pymavlink connection URL (udpin:, udpout:, tcpin:, tcp:, serial "
                        "device); repeat for several links, e.g. one for the companion and "
                        "one for a ground station. Default: udpout:127.0.0.1:<14540+N-1>")
    p.add_argument("--speedup", type=_speedup, default=1.0, metavar="K",
                   help="run K times faster than real time (default 1); MAVLink timestamps "
                        "follow simulated time")
    p.add_argument("--tlog", type=Path, metavar="PATH",
                   help="write every packet sent and received to a telemetry log")
    p.add_argument("--wind", type=_wind, metavar="E,N",
                   help="steady wind (east, north) in m/s, overriding sitl.wind_enu_m_s")
    p.add_argument("--profile", choices=PROFILES, default="ardupilot",
                   help="which autopilot to behave as: ardupilot (ArduPlane, default) or px4 "
                        "(PX4 fixed wing); see docs/SITL.md")
    p.add_argument("--release", default=None, metavar="R",
                   help=f"the autopilot release to follow: ardupilot {'|'.join(ARDUPILOT_RELEASES)}"
                        f" (default {ARDUPILOT_RELEASES[0]}; 4.5 has no GUIDED_TIMEOUT), px4 "
                        f"{'|'.join(PX4_RELEASES)} (default {PX4_RELEASES[0]}, after PX4 PR "
                        "#27627; 1.16 takes setpoints without thrust)")
    p.add_argument("--mode", default=None, metavar="MODE",
                   help="flight mode at start (default LOITER; px4: AUTO_LOITER or AUTO_RTL)")
    console.add_signing_key(p, "on every link")
    console.add_verbosity(p)
    return p


@dataclass(frozen=True)
class SitlConfig:
    scenario_path: Path
    uav_id: int
    links: tuple[str, ...]
    speedup: float = 1.0
    tlog_path: Path | None = None
    wind_enu_m_s: tuple[float, float] | None = None
    initial_mode: object = None  # None: the profile's default (LOITER, AUTO_LOITER)
    signing_key: Path | None = None  # MAVLink 2 signing key file
    profile: str = "ardupilot"
    release: str | None = None

    @classmethod
    def from_args(cls, args: argparse.Namespace) -> SitlConfig:
        """The config of parsed flags; `ProtocolError` naming a bad --mode or --release."""
        links = tuple(args.link) if args.link else (default_link(args.uav_id),)
        releases = ARDUPILOT_RELEASES if args.profile == "ardupilot" else PX4_RELEASES
        if args.release is not None and args.release not in releases:
            raise ProtocolError("--release", f"{args.release!r}: the {args.profile} profile "
                                             f"follows {' or '.join(releases)}")
        mode = None if args.mode is None else initial_mode(args.profile, args.mode)
        return cls(scenario_path=args.scenario, uav_id=args.uav_id, links=links,
                   speedup=args.speedup, tlog_path=args.tlog, wind_enu_m_s=args.wind,
                   initial_mode=mode, signing_key=args.signing_key, profile=args.profile,
                   release=args.release)


class _Tlog:
    def __init__(self, path: Path) -> None:
        self._file = open(path, "wb")  # closed by SitlServer.shutdown

    def write(self, stamp_s: float, buf: bytes) -> None:
        self._file.write(struct.pack(">Q", int(stamp_s * 1e6)) + bytes(buf))

    def close(self) -> None:
        self._file.close()


class SitlServer:
    """Links + tlog + clock around one `Autopilot`."""

    def __init__(self, config: SitlConfig) -> None:
        self.config = config
        self.should_exit = False
        self.force_exit = False
        self.autopilot = None
        self._links: list = []
        self._readers: list[FrameReader] = []
        self._tlog: _Tlog | None = None
        self._unix0 = time.time()
        self._key: bytes | None = None
        self._signing: LinkSigning | None = None
        self._drops = DropWarner(log, "input", _WARN_INTERVAL_S)

    # -- lifecycle -------------------------------------------------------------------
    def run(self) -> int:
        self._install_signal_handlers()
        try:
            self.startup()
            self.main_loop()
        finally:
            self.shutdown()
        return 0

    def startup(self) -> None:
        from protocol.scenario import load_scenario
        from sitl_sim.autopilot import AutopilotConfig, make_autopilot

        cfg = self.config
        for url in cfg.links:
            check_link_url(url)
        if cfg.signing_key is not None:  # first, so that a bad key file fails at once
            self._key = load_signing_key(cfg.signing_key)
        scenario = load_scenario(cfg.scenario_path)
        ap_config = AutopilotConfig.from_scenario(scenario, cfg.uav_id, n_links=len(cfg.links),
                                                  wind_enu_m_s=cfg.wind_enu_m_s,
                                                  profile=cfg.profile, release=cfg.release)
        if cfg.initial_mode is not None:
            ap_config = replace(ap_config, initial_mode=cfg.initial_mode)
        self.autopilot = make_autopilot(ap_config)
        verifier = None
        if self._key is not None:
            self._signing = LinkSigning.from_key(self._key, cfg.signing_key, cfg.uav_id,
                                                 ap_config.component_id)
            log.info("MAVLink 2 signing on every link; timestamps persist in %s",
                     self._signing.timestamp_file)
            verifier = self._signing.verifier()
        for url in cfg.links:
            parsed = mavlink.parse_mavlink_url(url, "--link", **_URL_RULES)
            conn = mavlink.open_connection(parsed, "--link", source_system=cfg.uav_id,
                                           source_component=ap_config.component_id)
            if self._signing is not None:
                self._signing.sign_outgoing(conn.mav, link_id=len(self._links))
            self._links.append(conn)
            self._readers.append(FrameReader(verifier, datagrams=mavlink.is_datagram_link(conn)))
            log.info("link %d: %s", len(self._links) - 1, url)
        if cfg.tlog_path is not None:
            try:
                self._tlog = _Tlog(cfg.tlog_path)
            except OSError as exc:
                raise ProtocolError("--tlog", f"cannot write {cfg.tlog_path}: {exc.strerror}") \
                    from None
        log.info("relay-sitl: UAV %d from %s, %g Hz physics, speedup %g%s", cfg.uav_id,
                 cfg.scenario_path, scenario.sitl.rate_hz, cfg.speedup,
                 ", MAVLink 2 signing" if self._key is not None else "")
        self._send(self.autopilot.startup())

    def main_loop(self) -> None:
        ap = self.autopilot
        speedup = self.config.speedup
        t0 = time.monotonic()
        next_stats = t0 + _STATS_EVERY_S
        last_counts: dict = {}
        while not self.should_exit:
            for i, conn in enumerate(self._links):
                for frame in self._poll(i, conn):
                    if frame.msg is not None:  # a cut datagram's bytes would break the tlog
                        self._log_packet(frame.raw)
                    self._dispatch(frame, i)
            self._warn_bad_input()
            sim_now = (time.monotonic() - t0) * speedup
            if sim_now - ap.now_s > _MAX_LAG_S:
                log.warning("fell %.1f s behind simulated time; re-basing the clock",
                            sim_now - ap.now_s)
                t0 = time.monotonic() - ap.now_s / speedup
                sim_now = ap.now_s
            self._send(ap.advance(sim_now))
            wall = time.monotonic()
            if wall >= next_stats:
                counts = ap.counters.as_dict()
                if counts != last_counts:
                    log.info("input: %s", ", ".join(f"{k} {v}" for k, v in counts.items()))
                    last_counts = counts
                next_stats = wall + _STATS_EVERY_S
            next_step_wall = t0 + (ap.now_s + ap.dt_s) / speedup
            self._wait(min(_MAX_WAIT_S, max(0.0, next_step_wall - time.monotonic())))

    def shutdown(self) -> None:
        if self.autopilot is not None:
            log.info("relay-sitl: stopping at t=%.2f s; input %s", self.autopilot.now_s,
                     self.autopilot.counters.as_dict())
        if self._signing is not None:
            self._signing.close()
        for conn in self._links:
            try:
                conn.close()
            except OSError:
                pass
        self._links = []
        if self._tlog is not None:
            self._tlog.close()
            self._tlog = None

    def _install_signal_handlers(self) -> None:
        def handle(signum, frame):
            if self.should_exit:
                self.force_exit = True
                raise SystemExit(0)
            self.should_exit = True

        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, handle)

    # -- I/O -------------------------------------------------------------------------
    def _poll(self, i: int, conn) -> list[Frame]:
        out: list[Frame] = []
        reader = self._readers[i]
        signed_server = self._key is not None and getattr(conn, "udp_server", False)
        if signed_server:
            def recv():
                return _recv_datagram(conn)
        else:
            def recv():
                return conn.recv(_CHUNK), None
        for data, address in mavlink.drain(recv, _RX_BUDGET, what=f"link {i}"):
            frames = reader.feed(bytes(data), time.time())
            if signed_server and any(f.verdict in _KEY_PROVEN for f in frames):
                # Signed with the key: this address may hear the telemetry from now on.
                conn.clients.add(address)
                conn.clients_last_alive[address] = time.time()
            out.extend(frames)
        return out

    def _dispatch(self, frame: Frame, link: int) -> None:
        ap = self.autopilot
        if frame.verdict in (Verdict.OK, Verdict.BAD_DATA, Verdict.UNKNOWN):
            try:
                self._send(ap.handle(frame.msg, link))
            except Exception:  # a bug in one handler must not stop the autopilot
                ap.note_rejected("internal_errors")
                log.debug("link %d: handling %s failed", link, frame.msg.get_type(),
                          exc_info=True)
        else:
            ap.note_rejected(frame.verdict.value)

    def _warn_bad_input(self) -> None:
        """One WARNING per kind of bad input per interval, with the count since."""
        self._drops.warn(self.autopilot.counters.as_dict(),
                         ("bad_frames", "bad_messages", "unknown_messages",
                          *self.autopilot.REJECTIONS), time.monotonic())

    def _send(self, outgoing) -> None:
        for item in outgoing:
            targets = self._links if item.link is None else [self._links[item.link]]
            for conn in targets:
                if self._signing is not None:
                    self._signing.stamp(conn.mav, time.time())
                try:
                    conn.mav.send(item.msg)
                except Exception as exc:  # a dead TCP peer or a full buffer: drop
                    log.debug("send error: %s", exc)
                    continue
                self._log_packet(item.msg.get_msgbuf())

    def _log_packet(self, buf) -> None:
        if self._tlog is not None and buf:
            self._tlog.write(self._unix0 + self.autopilot.now_s, buf)

    def _wait(self, timeout_s: float) -> None:
        fds = [c.fd for c in self._links if getattr(c, "fd", None) is not None]
        if not fds:
            time.sleep(timeout_s)
            return
        try:
            select.select(fds, [], [], timeout_s)
        except (OSError, ValueError):
            time.sleep(timeout_s)


def _recv_datagram(conn) -> tuple[bytes, tuple | None]:
    """One datagram of a pymavlink UDP server link and its sender, without the link's
    own ``recv``, which would make every sender a destination of what is sent."""
    try:
        data, address = conn.port.recvfrom(65535)
    except (BlockingIOError, InterruptedError):
        return b"", None
    except OSError as exc:
        if exc.errno in (errno.EAGAIN, errno.EWOULDBLOCK, errno.ECONNREFUSED):
            return b"", None
        raise
    return data, address


def _run(args: argparse.Namespace) -> int:
    return SitlServer(SitlConfig.from_args(args)).run()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    console.setup_logging(console.log_level(args))
    return console.run_main("relay-sitl", _run, args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
