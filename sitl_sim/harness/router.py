"""The mission's Zenoh fabric: an embedded router and the client configs of its children.

Theory of operation. A mission over localhost needs one Zenoh router, and installing
``zenohd`` should not be a prerequisite, so the harness opens one inside its own process
(`EmbeddedRouter`: ``zenoh.open`` with mode ``router``, listening on a free localhost TCP
port, multicast scouting off, so that it never joins whatever else runs on the machine).
Every child (ground publisher, companions) and the harness's own recorder session are
Zenoh *clients* of a router: a client talks to its router only, never directly to another
client, so with two routers connected to each other the traffic between companions on
different routers provably crosses the router link (the scale-out case).

`client_config_json5` writes the JSON5 text the children get through ``--zenoh-config``:
mode client, the router endpoint(s), scouting off, and an explicit transport lease
(`LEASE_S`). The lease is how long a router waits, without hearing from a client whose
connection is still open, before it declares it dead and withdraws its liveliness
tokens; a killed process closes its TCP connection, so its tokens usually go at once.
`session_config` is the same for a session of this process. Both come from the one
builder, `protocol.links.zenoh_config`.

`free_tcp_port` / `free_udp_port` ask the kernel for an unused port by binding port 0.
"""

from __future__ import annotations

import logging
import socket
import time
from collections.abc import Sequence

from protocol.errors import ProtocolError
from protocol.links.zenoh_config import check_endpoint, config_json5, zenoh_config

__all__ = [
    "LEASE_S",
    "free_tcp_port",
    "free_udp_port",
    "tcp_endpoint",
    "check_endpoint",
    "session_config",
    "client_config_json5",
    "EmbeddedRouter",
]

log = logging.getLogger(__name__)

LEASE_S = 4.0  # transport lease of every client the harness configures (ours)
_OPEN_ATTEMPTS = 5


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port on ``host`` that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port on ``host`` that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def tcp_endpoint(port: int, host: str = "127.0.0.1") -> str:
    """Zenoh locator ``tcp/HOST:PORT``."""
    return f"tcp/{host}:{int(port)}"


def session_config(mode: str, *, listen: Sequence[str] = (), connect: Sequence[str] = (),
                   lease_s: float = LEASE_S):
    """A ``zenoh.Config`` of ``mode`` (router, peer, client) with scouting off."""
    return zenoh_config(None, connect, listen, mode=mode, lease_s=lease_s, scouting="off")


def client_config_json5(connect: Sequence[str], lease_s: float = LEASE_S) -> str:
    """The ``--zenoh-config`` text of a child: a client of the routers ``connect``."""
    if not connect:
        raise ValueError("connect: a client needs at least one router endpoint")
    for ep in connect:
        check_endpoint(ep, "connect")
    return config_json5(connect, mode="client", lease_s=lease_s, scouting="off")


class EmbeddedRouter:
    """A Zenoh router inside this process, listening on localhost.

    ``EmbeddedRouter(port=None, connect=())``: port None picks a free one (retrying if
    another process grabs it first); ``connect`` joins other routers (scale-out). Use as
    a context manager, or call `open` and `close`.
    """

    def __init__(self, port: int | None = None, *, host: str = "127.0.0.1",
                 connect: Sequence[str] = (), lease_s: float = LEASE_S) -> None:
        self.host = host
        self.port = port
        self.connect = tuple(check_endpoint(ep, "connect") for ep in connect)
        self.lease_s = lease_s
        self.session = None

    @property
    def endpoint(self) -> str:
        if self.port is None:
            raise RuntimeError("the router is not open yet")
        return tcp_endpoint(self.port, self.host)

    def open(self) -> EmbeddedRouter:
        import zenoh

        fixed = self.port is not None
        last: Exception | None = None
        for _ in range(1 if fixed else _OPEN_ATTEMPTS):
            port = self.port if fixed else free_tcp_port(self.host)
            conf = session_config("router", listen=[tcp_endpoint(port, self.host)],
                                  connect=self.connect, lease_s=self.lease_s)
            try:
                self.session = zenoh.open(conf)
            except zenoh.ZError as exc:  # the port was taken between the probe and here
                last = exc
                time.sleep(0.05)
                continue
            self.port = port
            log.info("zenoh router %s listening on %s%s", self.session.zid(), self.endpoint,
                     f", connected to {list(self.connect)}" if self.connect else "")
            return self
        raise ProtocolError("zenoh router", f"cannot listen on {self.host}: {last}")

    def close(self) -> None:
        if self.session is not None:
            self.session.close()
            self.session = None

    def __enter__(self) -> EmbeddedRouter:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()
