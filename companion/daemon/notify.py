"""systemd's service notification protocol (sd_notify(3)), spoken without libsystemd.

A unit with ``Type=notify`` hands the service ``$NOTIFY_SOCKET``: the address of an
AF_UNIX datagram socket, a file path, or a Linux abstract name when it begins with
``@`` (the ``@`` stands for the leading NUL byte). Each notification is one datagram of
newline-separated ``KEY=VALUE`` lines: ``READY=1`` when start-up is done,
``WATCHDOG=1`` to keep the watchdog from firing, ``STOPPING=1`` at shutdown, and
``STATUS=...`` for ``systemctl status``. With ``WatchdogSec=`` systemd also sets
``$WATCHDOG_USEC``, the timeout in microseconds (and ``$WATCHDOG_PID``, the process it
is meant for): without a ``WATCHDOG=1`` for that long it kills the service with
SIGABRT and ``Restart=`` starts it again. sd_watchdog_enabled(3) advises pinging at
half the timeout, which `Notifier.watchdog` does.

Notification is best effort: an unset ``$NOTIFY_SOCKET`` (a start from a shell) makes
every call a no-op, and a send that fails is logged once and counted, never raised, so
the control loop cannot be stopped by its supervisor's socket.
"""

from __future__ import annotations

import logging
import math
import os
import socket
from collections.abc import Mapping

__all__ = ["Notifier"]

log = logging.getLogger(__name__)


class Notifier:
    """The service's side of sd_notify (module docstring)."""

    def __init__(self, environ: Mapping[str, str] | None = None) -> None:
        env = os.environ if environ is None else environ
        address = env.get("NOTIFY_SOCKET", "")
        self.address: str | bytes | None = None
        if address:
            # "@name" is an abstract socket: its address begins with a NUL byte.
            self.address = b"\0" + address[1:].encode() if address.startswith("@") else address
        self.watchdog_interval_s = math.inf  # never, without WatchdogSec=
        usec, pid = env.get("WATCHDOG_USEC", ""), env.get("WATCHDOG_PID", "")
        for_us = not pid or (pid.isdigit() and int(pid) == os.getpid())
        if usec.isdigit() and int(usec) > 0 and for_us:
            self.watchdog_interval_s = int(usec) / 2e6  # half the timeout
        self._sock: socket.socket | None = None
        self._last_watchdog_s = -math.inf
        self.sent = 0
        self.errors = 0
        self.ready_sent = False

    @property
    def enabled(self) -> bool:
        return self.address is not None

    @property
    def watchdog_enabled(self) -> bool:
        return self.enabled and math.isfinite(self.watchdog_interval_s)

    def notify(self, *lines: str) -> bool:
        """Send one datagram of ``lines``; False when disabled or the send failed."""
        if self.address is None:
            return False
        try:
            if self._sock is None:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
                self._sock.setblocking(False)  # a full socket drops, never blocks a tick
            self._sock.sendto("\n".join(lines).encode() + b"\n", self.address)
        except OSError as exc:
            self.errors += 1
            if self.errors == 1:
                log.warning("systemd notification to %r failed: %s", self.address, exc)
            return False
        self.sent += 1
        return True

    def ready(self, status: str = "") -> None:
        """READY=1, once: the links are up and the first tick can run."""
        if self.ready_sent:
            return
        self.ready_sent = self.notify("READY=1", *([f"STATUS={status}"] if status else []))

    def watchdog(self, now_s: float) -> bool:
        """WATCHDOG=1 if half the watchdog timeout has passed since the last one (call it
        only when the loop is healthy); whether one was sent."""
        if not self.watchdog_enabled or now_s - self._last_watchdog_s < \
                self.watchdog_interval_s:
            return False
        if self.notify("WATCHDOG=1"):
            self._last_watchdog_s = now_s
            return True
        return False

    def stopping(self) -> None:
        self.notify("STOPPING=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
