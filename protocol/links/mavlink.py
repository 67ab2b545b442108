"""MAVLink links: URLs checked before anything is opened, mavutil set to MAVLink 2, and
the budgeted receive loop every MAVLink shell runs.

URLs. `parse_mavlink_url` reads a pymavlink connection URL the way the project's
programs accept it, and raises `LinkError` naming the flag (``--mavlink``, ``--link``)
with the reason, before pymavlink would print or raise something obscure:

    udpin:HOST:PORT  udp:HOST:PORT  tcpin:HOST:PORT     listen (port 0 picks one)
    udpout:HOST:PORT tcp:HOST:PORT                      send to, connect to (port >= 1)
    /dev/ttyACM0[,BAUD]  COM3[,BAUD]                    a serial device (baud > 0)

The host must resolve (``resolve=False`` skips that, for a program that retries a link
that is not there yet). A program may accept more network schemes (``extra_schemes``,
e.g. ``udpbcast``) and schemes it hands to pymavlink unchecked (``passthrough``, e.g.
``mcast``).

mavutil. `open_mavutil` sets ``MAVLINK20`` in the environment before pymavlink's mavutil
is first imported (mavutil picks its protocol version from it then) and selects the
ardupilotmega dialect; `open_connection` opens a checked URL through it, splitting a
serial URL's ``,BAUD``, a failure being a `LinkError` naming the flag.

Receiving. `drain` is the loop of every MAVLink receive shell: at most ``budget`` reads
(so that a flood cannot stall the caller's loop), ending at the first read with nothing
waiting; a read that fails (a reset TCP peer, an unplugged serial device) ends it too,
logged at DEBUG, or handed to ``on_error``, which may raise.
"""

from __future__ import annotations

import logging
import os
import socket
from collections.abc import Callable, Iterator
from dataclasses import dataclass

from protocol.errors import ProtocolError

__all__ = ["NET_SCHEMES", "LinkError", "MavlinkUrl", "parse_mavlink_url", "check_mavlink_url",
           "open_mavutil", "open_connection", "is_datagram_link", "drain"]

log = logging.getLogger(__name__)

NET_SCHEMES = ("udpin", "udpout", "udp", "tcpin", "tcp")
_LISTENING = ("udpin", "udp", "tcpin")
_DEFAULT_BAUD = 115200


class LinkError(ProtocolError):
    """A MAVLink link URL that cannot be used or opened."""


@dataclass(frozen=True)
class MavlinkUrl:
    url: str  # as given
    scheme: str  # a network scheme, "serial", or a passthrough scheme
    device: str  # what mavutil opens: the URL, or a serial device without its ",BAUD"
    baud: int | None = None  # a serial URL's ",BAUD"; None if it has none
    host: str | None = None
    port: int | None = None


def _is_serial(device: str) -> bool:
    return device.startswith("/dev/") or device.upper().startswith("COM")


def parse_mavlink_url(url: str, flag: str = "--mavlink", *, extra_schemes: tuple = (),
                      passthrough: tuple = (), resolve: bool = True) -> MavlinkUrl:
    """The parts of ``url`` (module docstring); `LinkError` naming ``flag`` if it is bad."""
    if not isinstance(url, str) or not url:
        raise LinkError(flag, f"expected a URL, got {url!r}")
    scheme, sep, rest = url.partition(":")
    if sep and (scheme in NET_SCHEMES or scheme in extra_schemes):
        host, sep2, port_text = rest.rpartition(":")
        if not sep2 or not host:
            raise LinkError(flag, f"{url!r}: expected {scheme}:HOST:PORT")
        try:
            port = int(port_text)
        except ValueError:
            raise LinkError(flag, f"{url!r}: port {port_text!r} is not a number") from None
        if not (0 if scheme in _LISTENING else 1) <= port <= 65535:
            raise LinkError(flag, f"{url!r}: port {port} out of range")
        if resolve:
            try:
                socket.getaddrinfo(host, port)
            except OSError as exc:
                raise LinkError(flag, f"{url!r}: cannot resolve host {host!r} ({exc})"
                                ) from None
        return MavlinkUrl(url, scheme, url, host=host, port=port)
    if sep and scheme in passthrough:
        return MavlinkUrl(url, scheme, url)
    device, comma, baud_text = url.partition(",")
    if _is_serial(device):
        baud = None
        if comma:
            if not baud_text.isdigit() or int(baud_text) <= 0:
                raise LinkError(flag, f"{url!r}: baud rate {baud_text!r} is not a positive "
                                      "integer")
            baud = int(baud_text)
        return MavlinkUrl(url, "serial", device, baud=baud)
    raise LinkError(flag, f"{url!r}: unsupported URL; use udpin:HOST:PORT, udpout:HOST:PORT, "
                          "tcp:HOST:PORT, tcpin:HOST:PORT or a serial device such as "
                          "/dev/ttyACM0,921600")


def check_mavlink_url(url: str, flag: str = "--mavlink", **rules) -> str:
    """``url`` if `parse_mavlink_url` accepts it (with the same ``rules``)."""
    parse_mavlink_url(url, flag, **rules)
    return url


def open_mavutil():
    """pymavlink's mavutil set to MAVLink 2 and the ardupilotmega dialect."""
    os.environ["MAVLINK20"] = "1"
    from pymavlink import mavutil

    mavutil.set_dialect("ardupilotmega")
    return mavutil


def open_connection(url: MavlinkUrl, flag: str = "--mavlink", *, baud: int = _DEFAULT_BAUD,
                    **kwargs):
    """``mavutil.mavlink_connection`` of a parsed URL (its own baud before ``baud``);
    ``kwargs`` go to pymavlink (source_system, ...). `LinkError` if it cannot be opened."""
    mavutil = open_mavutil()
    try:
        return mavutil.mavlink_connection(url.device, baud=url.baud or baud, **kwargs)
    except ModuleNotFoundError as exc:  # serial links need pyserial
        raise LinkError(flag, f"{url.url!r}: cannot open: {exc} (install pyserial for serial "
                              "links)") from None
    except Exception as exc:  # pymavlink raises anything from OSError to SerialException
        raise LinkError(flag, f"{url.url!r}: cannot open: {exc}") from None


def is_datagram_link(conn) -> bool:
    """Whether a mavutil connection reads whole datagrams (UDP keeps message boundaries,
    so each is parsed on its own) rather than a byte stream."""
    mavutil = open_mavutil()
    return isinstance(conn, mavutil.mavudp | mavutil.mavmcast)


def drain(recv: Callable[[], tuple[bytes, object]], budget: int, *, what: str = "MAVLink",
          on_error: Callable[[Exception], None] | None = None
          ) -> Iterator[tuple[bytes, object]]:
    """``(data, address)`` of at most ``budget`` reads of ``recv``, until one is empty.

    A read that raises ends the loop: logged at DEBUG (``what`` names the link), or
    passed to ``on_error`` (which may raise instead)."""
    for _ in range(budget):
        try:
            data, address = recv()
        except Exception as exc:  # a reset TCP peer, a serial error: try on the next pass
            if on_error is not None:
                on_error(exc)
            else:
                log.debug("%s: receive error: %s", what, exc)
            return
        if not data:
            return
        yield data, address
