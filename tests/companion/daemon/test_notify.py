"""systemd notification (sd_notify(3)): the datagrams, and a real relay-companion under a
notify socket the test opens itself (no systemd needed): READY=1 once, WATCHDOG=1 at
the watchdog's cadence, and no more pings once the planner hangs (the --fault hook)."""

from __future__ import annotations

import os
import socket
import time
from pathlib import Path

import numpy as np
import pytest

from companion.daemon.notify import Notifier
from tests.hardening.support import companion, free_port, sitl, stop_all, write_scenario


def _listener(path: Path | str) -> socket.socket:
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(str(path) if isinstance(path, Path) else path)
    s.settimeout(0.2)
    return s


def _received(s: socket.socket) -> list[str]:
    out = []
    while True:
        try:
            out.append(s.recv(4096).decode())
        except (TimeoutError, BlockingIOError):
            return out


def test_ready_once_and_the_watchdog_at_half_its_timeout(tmp_path):
    path = tmp_path / "notify.sock"
    with _listener(path) as s:
        n = Notifier({"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "3000000"})
        assert n.enabled and n.watchdog_enabled and n.watchdog_interval_s == 1.5
        n.ready("UAV 1 ready")
        n.ready("again")  # READY=1 is sent once
        sent = [n.watchdog(t) for t in (10.0, 10.5, 11.4, 11.5, 12.0, 13.1)]
        n.stopping()
        n.close()
        assert sent == [True, False, False, True, False, True]
        assert _received(s) == ["READY=1\nSTATUS=UAV 1 ready\n", "WATCHDOG=1\n",
                                "WATCHDOG=1\n", "WATCHDOG=1\n", "STOPPING=1\n"]


def test_an_abstract_socket_name_and_the_watchdog_of_another_pid():
    name = f"relay-notify-test-{os.getpid()}"
    with _listener("\0" + name) as s:
        n = Notifier({"NOTIFY_SOCKET": "@" + name, "WATCHDOG_USEC": "1000000",
                      "WATCHDOG_PID": str(os.getpid() + 1)})
        assert n.enabled and not n.watchdog_enabled  # the watchdog is another process's
        assert not n.watchdog(0.0)
        n.ready()
        assert _received(s) == ["READY=1\n"]


def test_without_a_socket_nothing_is_sent_and_a_dead_socket_is_counted(tmp_path):
    quiet = Notifier({})
    assert not quiet.enabled and not quiet.notify("READY=1") and quiet.errors == 0
    gone = Notifier({"NOTIFY_SOCKET": str(tmp_path / "nobody-listens.sock"),
                     "WATCHDOG_USEC": "1000000"})
    gone.ready()
    assert not gone.watchdog(0.0)
    assert gone.errors == 2 and gone.sent == 0 and not gone.ready_sent


@pytest.mark.system
@pytest.mark.timeout(300)
def test_relay_companion_notifies_ready_pings_the_watchdog_and_stops_when_its_planner_hangs(
        tmp_path):
    path = tmp_path / "notify.sock"
    hang_after_s = 8.0
    scenario = write_scenario(tmp_path)
    port = free_port()
    with _listener(path) as s:
        s.settimeout(0.1)
        comp = companion(tmp_path, scenario, port, "--fault",
                         f"planner-hang-after={hang_after_s}",
                         env={"NOTIFY_SOCKET": str(path), "WATCHDOG_USEC": "1000000"})
        ap = sitl(tmp_path, scenario, [f"udpout:127.0.0.1:{port}"])
        got: list[tuple[float, str]] = []
        try:
            # READY waits for the planner's warm-up, which compiles the kernels when
            # numba's cache is cold (a fresh clone: this test took 62 s there, READY then
            # coming some 45 s in; under load it did not come within 60 s).
            end = time.monotonic() + 180.0
            while time.monotonic() < end and comp.alive():
                try:
                    got.append((time.monotonic(), s.recv(4096).decode()))
                except TimeoutError:
                    pass
                ready = [t for t, m in got if m.startswith("READY=1")]
                if ready and time.monotonic() > ready[0] + hang_after_s + 8.0:
                    break
        finally:
            stop_all([comp, ap])
        got += [(time.monotonic(), m) for m in _received(s)]
    log = comp.log()
    ready = [t for t, m in got if m.startswith("READY=1")]
    assert len(ready) == 1, (got, comp.tail())
    loop_start = ready[0]  # the main loop starts right after READY=1
    pings = [t - loop_start for t, m in got if m == "WATCHDOG=1\n"]
    assert "fault injection: the planner hangs for good" in log
    before = [t for t in pings if t < hang_after_s]
    # Every 0.5 s (half of WATCHDOG_USEC) while the planner works...
    assert len(before) >= 0.8 * hang_after_s / 0.5, pings
    gaps = np.diff(before)
    assert max(gaps) < 1.0, gaps  # never a gap that would let a 1 s watchdog fire
    # ... and none once the plan has been stuck for 4 control periods (2 s).
    assert pings and max(pings) < hang_after_s + 2.0 + 1.0, pings
    assert any(m == "STOPPING=1\n" for _, m in got)
