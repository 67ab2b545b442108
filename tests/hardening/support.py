"""Real processes over loopback for the hardening tests, and a timestamping UDP relay.

`Proc` runs one console script (relay-sitl, relay-companion) with its output in a
log file; `stop` sends SIGINT and measures the exit. `Relay` is a UDP man in the
middle: relay-sitl sends to its ``sitl_port`` (``--link udpout:127.0.0.1:PORT``), it
forwards to the companion's udpin port, and the companion answers the relay. Every
datagram is parsed (a key-less `protocol.mavlink_input.FrameReader`, which also reads
signed frames) and kept with its arrival time, so a test measures, on one clock,
when each command reached the autopilot and when the autopilot announced a mode.
The relay can switch to another companion, stop forwarding either way, and inject
datagrams towards the companion from the autopilot's side.
"""

from __future__ import annotations

import copy
import json
import os
import re
import select
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np

from protocol.links.zenoh_config import config_json5
from protocol.mavlink_input import FrameReader

BIN = Path(sys.executable).parent
RELAY_SITL = str(BIN / "relay-sitl")
RELAY_COMPANION = str(BIN / "relay-companion")
ROOT = Path(__file__).resolve().parents[2]

GUIDED, LOITER, RTL = 15, 12, 11

# A small city: one block, three ground vehicles around it, two UAVs at 100 m.
SCENARIO: dict = {
    "version": 1,
    "name": "hardening",
    "origin": {"lat_deg": 52.0116, "lon_deg": 4.3571, "alt_m": 0.0},
    "desired_weight": 20.0,
    "buildings": [{"box": [-40.0, -40.0, 0.0, 40.0, 40.0, 60.0]}],
    "ground": [
        {"id": "g1", "position_m": [-300.0, 0.0, 0.0]},
        {"id": "g2", "position_m": [300.0, 0.0, 0.0]},
        {"id": "g3", "position_m": [0.0, 300.0, 0.0]},
    ],
    "uavs": [
        {"id": 1, "position_m": [0.0, -200.0, 100.0], "heading_rad": 0.0},
        {"id": 2, "position_m": [0.0, 200.0, 100.0], "heading_rad": 3.14159},
    ],
}


def write_scenario(directory: Path, name: str = "scenario.json", *, sitl: dict | None = None,
                   planner: dict | None = None, airspace: dict | None = None) -> Path:
    data = copy.deepcopy(SCENARIO)
    if sitl:
        data["sitl"] = dict(sitl)
    if airspace:
        data["airspace"] = copy.deepcopy(airspace)
    if planner:
        data["planner"] = dict(planner)
    path = Path(directory) / name
    path.write_text(json.dumps(data))
    return path


def free_port(kind: int = socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def zenoh_listen() -> str:
    """A listen endpoint of its own, so that a companion needs no other Zenoh peer."""
    return f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"


# -- processes ------------------------------------------------------------------------
class Proc:
    def __init__(self, args: list[str], log_path: Path, name: str,
                 env: dict[str, str] | None = None) -> None:
        self.args = args
        self.log_path = Path(log_path)
        self.name = name
        env = dict(os.environ, PYTHONUNBUFFERED="1", **(env or {}))
        with open(self.log_path, "wb") as log_file:
            self.popen = subprocess.Popen(args, cwd=ROOT, env=env, stdout=log_file,
                                          stderr=subprocess.STDOUT)
        self.started_s = time.time()

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen.poll() is None

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def tail(self, n: int = 40) -> str:
        return f"--- {self.name} ---\n" + "\n".join(self.log().splitlines()[-n:])

    def wait_log(self, pattern: str, timeout_s: float) -> bool:
        rx = re.compile(pattern)
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if rx.search(self.log()):
                return True
            if not self.alive():
                return bool(rx.search(self.log()))
            time.sleep(0.05)
        return False

    def stop(self, timeout_s: float = 10.0) -> tuple[int | None, float]:
        """SIGINT; (exit code, seconds until it exited); None if it had to be killed."""
        if not self.alive():
            return self.popen.returncode, 0.0
        t0 = time.monotonic()
        self.popen.send_signal(signal.SIGINT)
        try:
            code = self.popen.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            return None, time.monotonic() - t0
        return code, time.monotonic() - t0

    def kill(self) -> None:
        if self.alive():
            self.popen.kill()
        self.popen.wait()

    def signal(self, sig: int) -> None:
        self.popen.send_signal(sig)


def sitl(tmp: Path, scenario: Path, links: list[str], *extra: str, uav_id: int = 1,
         name: str = "sitl") -> Proc:
    args = [RELAY_SITL, "--scenario", str(scenario), "--uav-id", str(uav_id), "-v"]
    for url in links:
        args += ["--link", url]
    return Proc(args + list(extra), tmp / f"{name}.log", name)


def companion(tmp: Path, scenario: Path, port: int | str, *extra: str, uav_id: int = 1,
              name: str = "companion", zenoh: tuple[str, ...] | None = None,
              env: dict[str, str] | None = None) -> Proc:
    """relay-companion listening on udpin:127.0.0.1:PORT (or on the URL ``port``)."""
    url = port if isinstance(port, str) else f"udpin:127.0.0.1:{port}"
    args = [RELAY_COMPANION, "--scenario", str(scenario), "--uav-id", str(uav_id),
            "--mavlink", url]
    args += list(zenoh) if zenoh is not None else ["--zenoh-listen", zenoh_listen()]
    return Proc(args + list(extra), tmp / f"{name}.log", name, env=env)


def stop_all(procs) -> None:
    for p in procs:
        if p is not None and p.alive():
            p.stop(timeout_s=5.0)


_STAMP = re.compile(r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3}) ")


def log_lines(text: str, pattern: str) -> list[tuple[float, re.Match]]:
    """(UNIX time, match) of each log line matching ``pattern`` (logging's asctime)."""
    rx = re.compile(pattern)
    out = []
    for line in text.splitlines():
        stamp = _STAMP.match(line)
        m = rx.search(line)
        if stamp and m:
            t = datetime.strptime(stamp.group(1), "%Y-%m-%d %H:%M:%S,%f").timestamp()
            out.append((t, m))
    return out


def final_counters(text: str) -> dict[str, int]:
    """The companion's last ``counters: name value, ...`` line as a dict."""
    lines = [line for line in text.splitlines() if "counters:" in line]
    if not lines or "all zero" in lines[-1]:
        return {}
    body = lines[-1].split("counters:", 1)[1]
    out = {}
    for part in body.split(","):
        name, value = part.split()
        out[name] = int(value)
    return out


def sitl_input_counters(text: str) -> dict[str, int]:
    """relay-sitl's ``stopping at t=...; input {...}`` line as a dict."""
    m = re.findall(r"stopping at t=\S+ s; input (\{.*\})", text)
    if not m:
        return {}
    return json.loads(m[-1].replace("'", '"'))


# -- the relay ----------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Seen:
    t_s: float  # time.time() at arrival in the relay
    up: bool  # True: companion -> autopilot
    kind: str
    src: tuple[int, int]
    msg: object
    forwarded: bool


class Relay:
    """relay-sitl <-> this relay <-> relay-companion, recording every frame."""

    def __init__(self, companion_port: int) -> None:
        self.sitl_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sitl_sock.bind(("127.0.0.1", 0))
        self.comp_sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.comp_sock.bind(("127.0.0.1", 0))
        self.companion_addr = ("127.0.0.1", companion_port)
        self.sitl_addr: tuple[str, int] | None = None
        self.forward_up = True
        self.forward_down = True
        self.block_up: set[str] = set()  # message kinds never forwarded to the autopilot
        self.seen: list[Seen] = []
        self.datagrams = {"up": 0, "down": 0}
        self._readers = {True: FrameReader(None), False: FrameReader(None)}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="relay", daemon=True)
        self._thread.start()

    @property
    def sitl_port(self) -> int:
        return self.sitl_sock.getsockname()[1]

    @property
    def link(self) -> str:
        """The relay-sitl ``--link`` towards this relay."""
        return f"udpout:127.0.0.1:{self.sitl_port}"

    def _record(self, frames, up: bool, forwarded: bool, now: float) -> None:
        for frame in frames:
            msg = frame.msg
            if msg is None:
                continue
            src = (msg.get_srcSystem(), msg.get_srcComponent()) if frame.accepted else (0, 0)
            self.seen.append(Seen(now, up, msg.get_type(), src, msg, forwarded))

    def _run(self) -> None:
        socks = [self.sitl_sock, self.comp_sock]
        while not self._stop.is_set():
            ready, _, _ = select.select(socks, [], [], 0.05)
            for sock in ready:
                try:
                    data, addr = sock.recvfrom(65535)
                except OSError:
                    continue
                now = time.time()
                with self._lock:
                    if sock is self.sitl_sock:
                        self.sitl_addr = addr
                        self.datagrams["down"] += 1
                        fwd = self.forward_down
                        if fwd:
                            self.comp_sock.sendto(data, self.companion_addr)
                        self._record(self._readers[False].feed(data), False, fwd, now)
                    else:
                        self.datagrams["up"] += 1
                        frames = self._readers[True].feed(data)
                        blocked = any(f.msg is not None and f.msg.get_type() in self.block_up
                                      for f in frames)
                        fwd = self.forward_up and self.sitl_addr is not None and not blocked
                        if fwd:
                            self.sitl_sock.sendto(data, self.sitl_addr)
                        self._record(frames, True, fwd, now)

    def inject_down(self, data: bytes) -> None:
        """Send ``data`` to the companion from the relay's address (the autopilot's)."""
        self.comp_sock.sendto(data, self.companion_addr)

    def switch(self, companion_port: int) -> None:
        with self._lock:
            self.companion_addr = ("127.0.0.1", companion_port)

    def snapshot(self) -> list[Seen]:
        with self._lock:
            return list(self.seen)

    def commands(self, since_s: float = 0.0, until_s: float = float("inf")) -> np.ndarray:
        """Arrival times of the turn commands forwarded to the autopilot."""
        return np.array([s.t_s for s in self.snapshot() if s.up and s.forwarded
                         and s.kind == "SET_ATTITUDE_TARGET" and since_s <= s.t_s < until_s])

    def modes(self, system_id: int = 1, since_s: float = 0.0) -> list[tuple[float, int]]:
        """(arrival time, custom_mode) of the autopilot's HEARTBEATs."""
        return [(s.t_s, s.msg.custom_mode) for s in self.snapshot()
                if not s.up and s.kind == "HEARTBEAT" and s.src == (system_id, 1)
                and s.t_s >= since_s]

    def times_of(self, kind: str, up: bool, since_s: float = 0.0) -> np.ndarray:
        return np.array([s.t_s for s in self.snapshot() if s.up == up and s.kind == kind
                         and s.t_s >= since_s])

    def wait_for(self, predicate: Callable[[], object], timeout_s: float,
                 procs=()) -> object:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            value = predicate()
            if value:
                return value
            for p in procs:
                assert p.alive(), p.tail()
            time.sleep(0.01)
        return predicate()

    def mode_after(self, since_s: float, mode: int) -> float | None:
        """Arrival time of the first HEARTBEAT in ``mode`` at or after ``since_s``."""
        for t, m in self.modes(since_s=since_s):
            if m == mode:
                return t
        return None

    def close(self) -> None:
        self._stop.set()
        self._thread.join(1.0)
        self.sitl_sock.close()
        self.comp_sock.close()


def mavlink_client(url: str, system: int = 250, component: int = 191):
    """A pymavlink connection (MAVLink 2, ardupilotmega) playing a companion or a GCS."""
    from protocol.links.mavlink import open_mavutil

    return open_mavutil().mavlink_connection(url, source_system=system,
                                             source_component=component)


# -- Zenoh: the test plays the ground vehicles --------------------------------------
def zenoh_session(listen: str):
    """A Zenoh router session of the test, listening on ``listen``, scouting off."""
    import zenoh

    from protocol.links.zenoh_config import zenoh_config

    return zenoh.open(zenoh_config(listen=[listen], mode="router"))


def client_config(directory: Path, connect: str) -> Path:
    """A relay-companion ``--zenoh-config``: a client of the test's router."""
    path = Path(directory) / "zenoh-client.json5"
    path.write_text(config_json5([connect], mode="client"))
    return path


class FixPublisher(threading.Thread):
    """GroundFixes of the scenario's vehicles at ``rate_hz``, each moving east or west at
    5 m/s (real UNIX stamps, sequence numbers from 0)."""

    def __init__(self, session, rate_hz: float = 2.0, fleet: str = "default") -> None:
        super().__init__(daemon=True)
        from protocol import keys
        from protocol.scenario import parse_scenario

        self.scenario = parse_scenario(copy.deepcopy(SCENARIO))
        self.period_s = 1.0 / rate_hz
        self.pubs = {g.id: session.declare_publisher(keys.ground_gps(fleet, g.id))
                     for g in self.scenario.ground}
        self.stop_event = threading.Event()
        self.sent = 0

    def run(self) -> None:
        from protocol.geodesy import geodetic_from_enu
        from protocol.messages import GroundFix, encode

        t0 = time.monotonic()
        seq = 0
        while not self.stop_event.is_set():
            dt = time.monotonic() - t0
            for i, g in enumerate(self.scenario.ground):
                e = g.position_m[0] + 5.0 * dt * (1 if i % 2 else -1)
                lat, lon, alt = geodetic_from_enu(e, g.position_m[1], 0.0,
                                                  self.scenario.origin)
                fix = GroundFix(g.id, float(lat), float(lon), float(alt), 3.0, seq,
                                time.time())
                self.pubs[g.id].put(encode(fix))
            seq += 1
            self.sent += 1
            self.stop_event.wait(max(0.0, t0 + seq * self.period_s - time.monotonic()))

    def stop(self) -> None:
        self.stop_event.set()
        self.join(2.0)
        for pub in self.pubs.values():
            pub.undeclare()
