"""The MAVLink link to the autopilot: a thin shell over one transport, checked input only.

`AutopilotLink` owns one transport (the small `Transport` interface):

    UdpTransport      udpin: / udp: (listen) and udpout: (send to), one datagram per read
    MavutilTransport  tcp:, tcpin: and serial devices, through pymavlink's mavutil
    MemoryTransport   in-process, for tests

and speaks MAVLink 2 (ardupilotmega dialect) as system = the UAV id, component 191
(onboard computer). `receive` drains what has arrived without ever blocking (at most a
budget of reads, so a flood cannot stall the loop) and hands back only the messages
`protocol.mavlink_input.FrameReader` accepts: garbage, truncated datagrams, unknown
ids and, with MAVLink 2 signing, unsigned, MAVLink 1, wrongly signed, replayed and
stale frames are counted by kind (`LinkCounters`) and logged as a WARNING at most once
per kind per ``warn_interval_s``, with the count since. `send` packs (and signs) one
message; `heartbeat` keeps our own 1 Hz HEARTBEAT as MAV_TYPE_ONBOARD_CONTROLLER on a
fixed grid of the clock it is given, so it neither drifts nor bursts after a stall.
`wait` sleeps in ``select`` until data arrives or the timeout ends.

The autopilot's address (UDP). pymavlink's udpin link answers every address it ever
heard from, so one stray datagram would receive our commands from then on. Here the
link pins the address of the first accepted HEARTBEAT of the autopilot (system = UAV
id, component = ``autopilot_component``): datagrams from any other address are
counted (``foreign``) and dropped unread, and commands go to the pinned address only
(udpout: always to its fixed destination). The pin lapses after ``pin_timeout_s``
without an accepted autopilot heartbeat from it (the companion's link supervision has
declared the autopilot lost by then), so an autopilot restarted on another port is
found again. Until the first pin a udpin link cannot send; what is written is counted
``unsent``. Without signing the pin is only as good as the first heartbeat heard; with
it, only a key holder can pin.

MAVLink 2 signing (``signing``, `protocol.links.signing.LinkSigning`): outgoing frames
are signed with link id 0 and timestamps from a `protocol.signing.TimestampClock`
persisted beside the key (``KEYFILE.<uav id>-191.timestamp``), incoming frames are
verified by the guarded `protocol.signing.SigningVerifier`.

`open` validates the URL before anything is opened (`protocol.links.mavlink`), raising
`AutopilotLinkError` naming ``--mavlink``. A ``udpin:`` port already bound on this host
is such an error too: the socket is bound without ``SO_REUSEADDR``, so a second process
cannot share the port and take the autopilot's datagrams.
"""

from __future__ import annotations

import errno
import logging
import math
import select
import socket
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Protocol

from protocol.links.logs import DropWarner
from protocol.links.mavlink import (
    LinkError,
    check_mavlink_url,
    drain,
    open_connection,
    open_mavutil,
    parse_mavlink_url,
)
from protocol.links.signing import LinkSigning
from protocol.mavlink_commands import companion_heartbeat, mavlink2
from protocol.mavlink_input import FrameReader, Verdict

__all__ = ["AutopilotLinkError", "LinkCounters", "Transport", "UdpTransport",
           "MavutilTransport", "MemoryTransport", "LinkSigning", "AutopilotLink",
           "check_mavlink_url", "open_mavutil"]

log = logging.getLogger(__name__)

_RX_BUDGET = 500  # reads per receive() call, so a flood cannot stall the loop
_UDP_MAX = 65535
_CHUNK = 4096  # bytes per read of a stream transport

AutopilotLinkError = LinkError  # a --mavlink URL that cannot be used or opened


# -- transports -------------------------------------------------------------------------
Address = tuple[str, int]


class Transport(Protocol):
    """Bytes in and out. ``recv`` never blocks: (b"", None) when nothing is waiting."""

    datagrams: bool  # True: each recv() is one whole datagram with its source address

    def recv(self) -> tuple[bytes, Address | None]: ...

    def write(self, data: bytes) -> bool: ...  # False: no destination known yet

    def set_peer(self, address: Address) -> None: ...  # where write() sends (udpin)

    def fileno(self) -> int | None: ...

    def close(self) -> None: ...


class UdpTransport:
    """One UDP socket: ``udpin:``/``udp:`` binds HOST:PORT and answers the pinned peer;
    ``udpout:`` sends to HOST:PORT from an ephemeral port."""

    datagrams = True

    def __init__(self, url: str) -> None:
        scheme, _, rest = url.partition(":")
        host, _, port_text = rest.rpartition(":")
        family, _, _, _, address = socket.getaddrinfo(host, int(port_text),
                                                      type=socket.SOCK_DGRAM)[0]
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.listening = scheme in ("udpin", "udp")
        self._peer: Address | None = None
        if self.listening:
            # No SO_REUSEADDR: with it a second process could bind the same port and Linux
            # would hand it the autopilot's datagrams. A port in use is an error instead.
            try:
                self.sock.bind(address)
            except OSError as exc:
                self.sock.close()
                if exc.errno == errno.EADDRINUSE:
                    raise AutopilotLinkError(
                        "--mavlink", f"{url!r}: port {port_text} is already in use on this "
                        "host (another relay-companion for this autopilot?)") from None
                raise
        else:
            self._peer = address[:2]

    def recv(self) -> tuple[bytes, Address | None]:
        try:
            data, address = self.sock.recvfrom(_UDP_MAX)
        except (BlockingIOError, InterruptedError):
            return b"", None
        except OSError as exc:  # an ICMP port-unreachable echo on udpout: nothing to read
            if exc.errno in (errno.ECONNREFUSED, errno.EAGAIN):
                return b"", None
            raise
        return data, address[:2]

    def set_peer(self, address: Address) -> None:
        if self.listening:
            self._peer = address

    def write(self, data: bytes) -> bool:
        if self._peer is None:
            return False
        self.sock.sendto(data, self._peer)
        return True

    def fileno(self) -> int | None:
        return self.sock.fileno()

    def close(self) -> None:
        self.sock.close()


class MavutilTransport:
    """A pymavlink mavutil connection (TCP client or server, serial device) as a byte
    stream: MAVLink frames may span reads, so the parser keeps leftovers."""

    datagrams = False

    def __init__(self, connection) -> None:
        self.connection = connection

    def recv(self) -> tuple[bytes, Address | None]:
        data = self.connection.recv(_CHUNK)
        return (bytes(data) if data else b""), None

    def set_peer(self, address: Address) -> None:
        return None

    def write(self, data: bytes) -> bool:
        self.connection.write(data)
        return True

    def fileno(self) -> int | None:
        fd = getattr(self.connection, "fd", None)
        return fd if isinstance(fd, int) and fd >= 0 else None

    def close(self) -> None:
        self.connection.close()


class MemoryTransport:
    """In-process datagrams: `deliver` queues what the link will read, `written` keeps
    what it sent. ``peer`` None makes writes fail as an unpinned udpin link's do."""

    datagrams = True

    def __init__(self, peer: Address | None = ("autopilot", 1)) -> None:
        self.inbox: deque[tuple[bytes, Address | None]] = deque()
        self.written: list[bytes] = []
        self.peer = peer
        self.closed = False

    def deliver(self, data: bytes, address: Address | None = ("autopilot", 1)) -> None:
        self.inbox.append((bytes(data), address))

    def recv(self) -> tuple[bytes, Address | None]:
        return self.inbox.popleft() if self.inbox else (b"", None)

    def set_peer(self, address: Address) -> None:
        self.peer = address

    def write(self, data: bytes) -> bool:
        if self.peer is None:
            return False
        self.written.append(bytes(data))
        return True

    def fileno(self) -> int | None:
        return None

    def close(self) -> None:
        self.closed = True


# -- the link ---------------------------------------------------------------------------
@dataclass
class LinkCounters:
    received: int = 0  # accepted messages, handed to the core
    bad_frames: int = 0  # garbage, bad CRC or prefix, undecodable payloads
    truncated: int = 0  # datagrams that ended inside a frame
    unknown: int = 0  # message ids outside the dialect
    foreign: int = 0  # datagrams from another address than the pinned autopilot
    unsigned: int = 0  # signing: MAVLink 2 frames without a signature
    mavlink1: int = 0  # signing: MAVLink 1 frames
    bad_signature: int = 0  # signing: another key, or altered
    replayed: int = 0  # signing: timestamp not newer than the stream's last
    stale: int = 0  # signing: a new stream more than a minute behind our clock
    sent: int = 0
    unsent: int = 0  # no autopilot address known yet (udpin before the first heartbeat)
    send_errors: int = 0
    heartbeats: int = 0

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


_BAD_KINDS = ("bad_frames", "truncated", "unknown", "foreign", "unsigned", "mavlink1",
              "bad_signature", "replayed", "stale")
_VERDICT_COUNTER = {Verdict.BAD_DATA: "bad_frames", Verdict.TRUNCATED: "truncated",
                    Verdict.UNKNOWN: "unknown", Verdict.MAVLINK1: "mavlink1",
                    Verdict.UNSIGNED: "unsigned", Verdict.BAD_SIGNATURE: "bad_signature",
                    Verdict.REPLAYED: "replayed", Verdict.STALE: "stale"}


class _TransportWriter:
    """The file-like object pymavlink's MAVLink.send writes the packed frame to."""

    def __init__(self, link: AutopilotLink) -> None:
        self._link = link

    def write(self, data: bytes) -> None:
        self._link._last_write_ok = self._link.transport.write(data)


class AutopilotLink:
    """One MAVLink link to the autopilot: checked receive, signed send, heartbeat."""

    def __init__(
        self,
        transport: Transport,
        *,
        system_id: int = 1,
        component_id: int = 191,
        autopilot_component: int = 1,
        url: str = "",
        heartbeat_period_s: float = 1.0,
        pin_timeout_s: float = 3.0,
        warn_interval_s: float = 5.0,
        signing: LinkSigning | None = None,
        clock: Callable[[], float] = time.monotonic,
        unix_clock: Callable[[], float] = time.time,
    ) -> None:
        for name, value in (("heartbeat_period_s", heartbeat_period_s),
                            ("pin_timeout_s", pin_timeout_s),
                            ("warn_interval_s", warn_interval_s)):
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: must be > 0, got {value!r}")
        self.transport = transport
        self.url = url
        self.system_id = int(system_id)
        self.autopilot = (int(system_id), int(autopilot_component) or 1)
        self.heartbeat_period_s = float(heartbeat_period_s)
        self.pin_timeout_s = float(pin_timeout_s)
        self.signing = signing
        self.counters = LinkCounters()
        self._clock = clock
        self._unix_clock = unix_clock
        self._mav = mavlink2.MAVLink(_TransportWriter(self), srcSystem=self.system_id,
                                     srcComponent=int(component_id))
        verifier = None
        if signing is not None:
            signing.sign_outgoing(self._mav, link_id=0)
            verifier = signing.verifier()
        self._reader = FrameReader(verifier, datagrams=transport.datagrams)
        self._pinned: Address | None = None
        self._pinned_heard_s = -math.inf
        self._drops = DropWarner(log, "MAVLink input", warn_interval_s)
        self._next_heartbeat_s: float | None = None
        self._last_write_ok = True
        self._closed = False

    @classmethod
    def open(cls, url: str, *, source_system: int, source_component: int,
             heartbeat_period_s: float = 1.0, autopilot_component: int = 1,
             signing_key: str | Path | None = None, pin_timeout_s: float = 3.0,
             warn_interval_s: float = 5.0) -> AutopilotLink:
        """Open ``url`` (validated first); `AutopilotLinkError` if it cannot be opened,
        `protocol.signing.SigningKeyError` for a bad key file."""
        parsed = parse_mavlink_url(url)
        signing = None
        if signing_key is not None:
            signing = LinkSigning.from_key_file(signing_key, source_system, source_component)
        try:
            if parsed.scheme in ("udpin", "udp", "udpout"):
                transport: Transport = UdpTransport(url)
            else:
                transport = MavutilTransport(open_connection(
                    parsed, source_system=source_system, source_component=source_component))
        except AutopilotLinkError:
            raise
        except Exception as exc:  # OSError, SerialException, pymavlink's own errors
            raise AutopilotLinkError("--mavlink", f"{url!r}: cannot open: {exc}") from None
        log.info("MAVLink link %s open (system %d, component %d%s)", url, source_system,
                 source_component, ", MAVLink 2 signing" if signing else "")
        return cls(transport, system_id=source_system, component_id=source_component,
                   autopilot_component=autopilot_component, url=url,
                   heartbeat_period_s=heartbeat_period_s, pin_timeout_s=pin_timeout_s,
                   warn_interval_s=warn_interval_s, signing=signing)

    @property
    def peer(self) -> Address | None:
        """The pinned autopilot address (UDP), None before the first heartbeat."""
        return self._pinned

    def fileno(self) -> int | None:
        return self.transport.fileno()

    # -- input ------------------------------------------------------------------------
    def _accepts(self, address: Address | None, now_s: float) -> bool:
        if address is None or self._pinned is None:
            return True
        return address == self._pinned or now_s - self._pinned_heard_s > self.pin_timeout_s

    def _pin(self, address: Address | None, now_s: float) -> None:
        if address is None:
            return
        if address != self._pinned:
            if self._pinned is None:
                log.info("autopilot heard at %s:%d", *address)
            else:
                log.warning("autopilot now heard at %s:%d (was %s:%d, silent for %.1f s)",
                            *address, *self._pinned, now_s - self._pinned_heard_s)
            self._pinned = address
            self.transport.set_peer(address)
            self._next_heartbeat_s = None  # introduce ourselves at once
        self._pinned_heard_s = now_s

    def receive(self, budget: int = _RX_BUDGET) -> list:
        """The accepted messages that have arrived (at most ``budget`` reads)."""
        out = []
        c = self.counters
        for data, address in drain(self.transport.recv, budget):
            now_s = self._clock()
            if not self._accepts(address, now_s):
                c.foreign += 1
                continue
            for frame in self._reader.feed(data, self._unix_clock()):
                if not frame.accepted:
                    name = _VERDICT_COUNTER[frame.verdict]
                    setattr(c, name, getattr(c, name) + 1)
                    continue
                msg = frame.msg
                c.received += 1
                if msg.get_type() == "HEARTBEAT" and \
                        (msg.get_srcSystem(), msg.get_srcComponent()) == self.autopilot:
                    self._pin(address, now_s)
                out.append(msg)
        self._drops.warn(c.as_dict(), _BAD_KINDS, self._clock())
        return out

    # -- output -----------------------------------------------------------------------
    def send(self, msg) -> bool:
        """Send one message; False (and counted) if it could not be sent."""
        try:
            if self.signing is not None:
                self.signing.stamp(self._mav, self._unix_clock())
            self._mav.send(msg)
        except Exception as exc:  # a dead TCP peer, a full buffer, a bad field: drop
            self.counters.send_errors += 1
            log.debug("MAVLink send error: %s", exc)
            return False
        if not self._last_write_ok:
            self.counters.unsent += 1
            return False
        self.counters.sent += 1
        return True

    def heartbeat(self, now_s: float) -> bool:
        """Send our HEARTBEAT if one is due at ``now_s`` (1 Hz grid); True if sent."""
        if self._next_heartbeat_s is not None and now_s < self._next_heartbeat_s:
            return False
        if self._next_heartbeat_s is None:
            self._next_heartbeat_s = now_s
        periods = math.floor((now_s - self._next_heartbeat_s) / self.heartbeat_period_s)
        self._next_heartbeat_s += (periods + 1) * self.heartbeat_period_s
        sent = self.send(companion_heartbeat())
        if sent:
            self.counters.heartbeats += 1
        return sent

    def wait(self, timeout_s: float) -> None:
        """Sleep until the link has data or ``timeout_s`` has passed."""
        timeout_s = max(0.0, float(timeout_s))
        fd = self.fileno()
        if fd is None:
            time.sleep(timeout_s)
            return
        try:
            select.select([fd], [], [], timeout_s)
        except (OSError, ValueError):
            time.sleep(timeout_s)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self.signing is not None:
            self.signing.close()
        try:
            self.transport.close()
        except OSError as exc:
            log.debug("closing the MAVLink link: %s", exc)
