"""Process and log helpers of the tests that start real programs (relay-sitl, relay-companion)."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from datetime import datetime
from pathlib import Path

__all__ = ["ROOT", "free_port", "start", "stop", "Recorder", "mavutil", "log_lines",
           "counters_of", "companion_commands"]

ROOT = Path(__file__).resolve().parents[1]

_LINE = re.compile(r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3}) (\w+) ")


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start(args: list[str], log_path: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with open(log_path, "wb") as log_file:
        return subprocess.Popen([sys.executable, "-m", *args], cwd=ROOT, env=env,
                                stdout=log_file, stderr=subprocess.STDOUT)


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class Recorder:
    """A Zenoh callback that records (arrival time, key, kind, payload) and returns."""

    def __init__(self) -> None:
        self.items: list = []
        self.lock = threading.Lock()

    def __call__(self, sample) -> None:
        with self.lock:
            self.items.append((time.time(), str(sample.key_expr), sample.kind,
                               sample.payload.to_bytes()))

    def snapshot(self) -> list:
        with self.lock:
            return list(self.items)


def mavutil():
    """pymavlink's mavutil set to MAVLink 2 and the ardupilotmega dialect."""
    from protocol.links.mavlink import open_mavutil

    return open_mavutil()


def log_lines(path: Path) -> list[tuple[float, str, str]]:
    """(UNIX time, level, line) of each logging line of a process's output."""
    out = []
    for line in Path(path).read_text(errors="replace").splitlines():
        m = _LINE.match(line)
        if m:
            t = datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S,%f").timestamp()
            out.append((t, m.group(2), line))
    return out


def counters_of(path: Path) -> dict[str, int]:
    """The last ``counters:`` line of a companion log, as a dict (absent = 0)."""
    lines = [line for _, _, line in log_lines(path) if " counters: " in line]
    if not lines:
        raise AssertionError(f"no counters line in {path}")
    text = lines[-1].split(" counters: ", 1)[1]
    return {k: int(v) for k, v in re.findall(r"(\w+) (\d+)", text)}


def companion_commands(tlog: Path) -> list[float]:
    """Arrival times of the companion's SET_ATTITUDE_TARGET frames in a relay-sitl tlog."""
    mu = mavutil()
    log = mu.mavlink_connection(str(tlog))
    stamps = []
    while True:
        msg = log.recv_match()
        if msg is None:
            break
        if msg.get_type() == "SET_ATTITUDE_TARGET" and msg.get_srcComponent() == 191:
            stamps.append(msg._timestamp)
    log.close()
    return stamps
