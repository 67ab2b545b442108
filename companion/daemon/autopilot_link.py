"""The MAVLink link to the autopilot: a thin shell over one pymavlink connection.

`AutopilotLink` opens the connection (MAVLink 2, ardupilotmega dialect, our system id =
the UAV id, component 191 = onboard computer), receives without ever blocking
(`receive` drains what has arrived, up to a budget, and drops frames the parser
rejects), sends the messages the pure core builds, and keeps our own 1 Hz HEARTBEAT
as MAV_TYPE_ONBOARD_CONTROLLER (`heartbeat`: sent on a fixed grid of the clock it is
given, so it neither drifts nor bursts after a stall). `wait` sleeps in ``select`` on
the connection's descriptor until data arrives or the timeout ends.

With a ``udpin:`` URL the link learns the autopilot's address from its first packet;
until then nothing can be sent and pymavlink drops what is written.

`check_mavlink_url` validates a URL before pymavlink sees it (pymavlink would print
or raise something obscure), raising `AutopilotLinkError` naming ``--mavlink``.
"""

from __future__ import annotations

import logging
import math
import os
import select
import socket
import time
from dataclasses import dataclass

from protocol.errors import ProtocolError
from protocol.mavlink_commands import companion_heartbeat

__all__ = ["AutopilotLinkError", "LinkCounters", "AutopilotLink", "check_mavlink_url",
           "open_mavutil"]

log = logging.getLogger(__name__)

_NET_SCHEMES = ("udpin", "udpout", "udp", "tcpin", "tcp")
_RX_BUDGET = 500  # messages per receive() call, so a flood cannot stall the loop


class AutopilotLinkError(ProtocolError):
    """A --mavlink URL that cannot be used or opened."""


def check_mavlink_url(url: str) -> str:
    """``url`` if pymavlink can open it as a network link or a serial device."""
    if not isinstance(url, str) or not url:
        raise AutopilotLinkError("--mavlink", f"expected a URL, got {url!r}")
    scheme, sep, rest = url.partition(":")
    if scheme in _NET_SCHEMES and sep:
        host, sep2, port_text = rest.rpartition(":")
        if not sep2 or not host:
            raise AutopilotLinkError("--mavlink", f"{url!r}: expected {scheme}:HOST:PORT")
        try:
            port = int(port_text)
        except ValueError:
            raise AutopilotLinkError("--mavlink", f"{url!r}: port {port_text!r} is not a "
                                                  "number") from None
        listening = scheme in ("udpin", "udp", "tcpin")
        if not (0 if listening else 1) <= port <= 65535:
            raise AutopilotLinkError("--mavlink", f"{url!r}: port {port} out of range")
        try:
            socket.getaddrinfo(host, port)
        except OSError as exc:
            raise AutopilotLinkError("--mavlink", f"{url!r}: cannot resolve host {host!r} "
                                                  f"({exc})") from None
        return url
    device = url.split(",", 1)[0]
    if device.startswith("/dev/") or device.upper().startswith("COM"):
        baud = url.split(",", 1)[1] if "," in url else "115200"
        if not baud.isdigit() or int(baud) <= 0:
            raise AutopilotLinkError("--mavlink", f"{url!r}: baud {baud!r} is not a number")
        return url
    raise AutopilotLinkError("--mavlink", f"{url!r}: unsupported URL; use udpin:HOST:PORT, "
                             "udpout:HOST:PORT, tcp:HOST:PORT, tcpin:HOST:PORT or a serial "
                             "device such as /dev/ttyACM0,921600")


def open_mavutil():
    """pymavlink's mavutil set to MAVLink 2 and the ardupilotmega dialect."""
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    mavutil.set_dialect("ardupilotmega")
    return mavutil


@dataclass
class LinkCounters:
    received: int = 0
    bad_frames: int = 0  # garbage, bad CRC, unknown ids: dropped
    sent: int = 0
    send_errors: int = 0
    heartbeats: int = 0


class AutopilotLink:
    """One pymavlink connection to the autopilot; non-blocking receive, send, heartbeat."""

    def __init__(self, connection, *, url: str = "", heartbeat_period_s: float = 1.0) -> None:
        if not (math.isfinite(heartbeat_period_s) and heartbeat_period_s > 0):
            raise ValueError(f"heartbeat_period_s: must be > 0, got {heartbeat_period_s!r}")
        self.connection = connection
        self.url = url
        self.heartbeat_period_s = float(heartbeat_period_s)
        self.counters = LinkCounters()
        self._next_heartbeat_s: float | None = None
        self._closed = False

    @classmethod
    def open(cls, url: str, *, source_system: int, source_component: int,
             heartbeat_period_s: float = 1.0) -> AutopilotLink:
        """Open ``url`` (validated first); `AutopilotLinkError` if it cannot be opened."""
        check_mavlink_url(url)
        mavutil = open_mavutil()
        baud = 115200
        device = url
        if "," in url and not url.startswith(_NET_SCHEMES):
            device, baud_text = url.split(",", 1)
            baud = int(baud_text)
        try:
            conn = mavutil.mavlink_connection(device, baud=baud, source_system=source_system,
                                              source_component=source_component)
        except Exception as exc:  # pymavlink raises anything from OSError to SerialException
            raise AutopilotLinkError("--mavlink", f"{url!r}: cannot open: {exc}") from None
        log.info("MAVLink link %s open (system %d, component %d)", url, source_system,
                 source_component)
        return cls(conn, url=url, heartbeat_period_s=heartbeat_period_s)

    def fileno(self) -> int | None:
        fd = getattr(self.connection, "fd", None)
        return fd if isinstance(fd, int) and fd >= 0 else None

    def receive(self, budget: int = _RX_BUDGET) -> list:
        """The messages that have arrived (at most ``budget``), without blocking."""
        out = []
        for _ in range(budget):
            try:
                msg = self.connection.recv_match(blocking=False)
            except Exception as exc:  # the parser must never take the loop down
                self.counters.bad_frames += 1
                log.debug("MAVLink receive error: %s", exc)
                break
            if msg is None:
                break
            kind = msg.get_type()
            if kind == "BAD_DATA" or kind.startswith("UNKNOWN_"):
                self.counters.bad_frames += 1
                continue
            self.counters.received += 1
            out.append(msg)
        return out

    def send(self, msg) -> bool:
        """Send one message; False (and counted) if the transport refused it."""
        try:
            self.connection.mav.send(msg)
        except Exception as exc:  # a dead TCP peer or a full buffer: drop, keep running
            self.counters.send_errors += 1
            log.debug("MAVLink send error: %s", exc)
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
        try:
            self.connection.close()
        except OSError as exc:
            log.debug("closing the MAVLink link: %s", exc)
