"""The recorder's live inputs in a real-time mission: ground truth over Zenoh, aircraft over UDP.

Theory of operation. Two thin adapters feed the pure `MissionRecorder`:

- `TruthFollower` subscribes, on the harness's `protocol.links.bus.Bus`, to
  ``keys.truth_ground_all`` (and, for the record, to the companions' plans, liveliness
  tokens and diagnostics). The bus's handlers never block: they decode nothing and only
  put ``(kind, key, payload)`` on a queue; `poll` drains it on the harness's thread,
  decodes strictly (a bad payload is counted and dropped), hands each companion's
  `CompanionReport` to its `sitl_sim.harness.diagnostics.ReportLog` and groups the truth
  by epoch. relay-ground stamps a truth sample of simulated time t with
  ``epoch_unix_s + t`` and numbers its samples per vehicle, so with the truth rate set
  to 1 / T_s, sample ``seq`` k of every vehicle is the ground at mission time k T_s. An
  epoch is complete when every vehicle's sample k has arrived (or a later epoch has
  completed, in which case a vehicle missing from it keeps its previous position).
- `AircraftListener` owns one UDP socket per UAV, the port each relay-sitl's second
  ``--link udpout`` sends to. Datagrams are parsed with pymavlink's pure parser and
  folded into `protocol.telemetry.AircraftTelemetry` snapshots. Every position is kept
  with its UNIX reception time, so the UAV position at a truth stamp is interpolated in
  UNIX time (both processes stamp with the same wall clock), which removes the start-up
  skew between relay-ground and the SITLs. Every HEARTBEAT's custom_mode is logged with
  its reception time: mode changes (GUIDED -> LOITER on a lost companion) are timed
  from there.
"""

from __future__ import annotations

import logging
import math
import queue
import select
import socket
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from protocol import keys
from protocol.errors import MessageError
from protocol.links.bus import Bus
from protocol.messages import CompanionReport, Oversized, Plan, TruthSample, decode
from protocol.scenario import Origin
from protocol.telemetry import AircraftTelemetry
from sitl_sim.harness.diagnostics import ReportLog

__all__ = ["TruthEpoch", "TruthFollower", "ModeChange", "AircraftListener"]

log = logging.getLogger(__name__)

_HISTORY_S = 10.0  # UAV positions kept for interpolation
_RX_BUDGET = 2000  # datagrams per socket per poll


@dataclass(frozen=True)
class TruthEpoch:
    seq: int  # truth sample number k; mission time k / truth_rate
    stamp_s: float  # UNIX stamp relay-ground gave it
    positions_m: np.ndarray  # (n_ground, 3) in the scenario's ground order
    complete: bool  # every vehicle's sample k arrived


class TruthFollower:
    """Ground truth, plans, companion tokens and reports, from one bus."""

    def __init__(self, bus: Bus, ground_ids: list[str], fleet: str = keys.DEFAULT_FLEET) -> None:
        self.ground_ids = list(ground_ids)
        self._index = {gid: k for k, gid in enumerate(self.ground_ids)}
        self._q: queue.SimpleQueue = queue.SimpleQueue()
        self._pending: dict[int, dict[int, tuple[float, tuple]]] = {}
        self._last = np.full((len(self.ground_ids), 3), np.nan)
        self._next_seq = 0  # the first epoch not yet emitted
        self.invalid = 0
        self.unknown_ids = 0
        self.plans: dict[int, int] = {}  # UAV id -> plans seen
        self.last_plan: dict[int, Plan] = {}
        self.alive: dict[int, bool] = {}  # UAV id -> token alive
        self.alive_events: list[tuple[float, int, bool]] = []  # (monotonic, uav, alive)
        self.reports: dict[int, ReportLog] = {}  # UAV id -> its CompanionReports
        put = self._q.put
        self._subs = [
            bus.subscribe(keys.truth_ground_all(fleet),
                          lambda key, payload: put(("truth", key, payload))),
            bus.subscribe(keys.uav_plan_all(fleet),
                          lambda key, payload: put(("plan", key, payload))),
            bus.subscribe_liveliness(keys.alive_uav_all(fleet),
                                     lambda key, alive: put(("alive", key, alive)),
                                     history=True),
            bus.subscribe(keys.uav_diag_all(fleet),
                          lambda key, payload: put(("diag", key, payload))),
        ]

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._subs = []

    def poll(self) -> list[TruthEpoch]:
        """Handle everything received so far; the truth epochs completed, in order."""
        while True:
            try:
                kind, key, data = self._q.get_nowait()
            except queue.Empty:
                break
            if kind == "alive":
                self._on_alive(key, data)
                continue
            if isinstance(data, Oversized):  # too large for any message: not copied
                self.invalid += 1
                log.debug("invalid %s payload on %s: %d bytes", kind, key, data.size_bytes)
                continue
            try:
                msg = decode(data)
            except MessageError as exc:
                self.invalid += 1
                log.debug("invalid %s payload on %s: %s", kind, key, exc)
                continue
            if kind == "plan" and isinstance(msg, Plan):
                self.plans[msg.uav_id] = self.plans.get(msg.uav_id, 0) + 1
                self.last_plan[msg.uav_id] = msg
            elif kind == "truth" and isinstance(msg, TruthSample):
                self._on_truth(msg)
            elif kind == "diag" and isinstance(msg, CompanionReport) and \
                    key.split("/")[-2] == str(msg.uav_id):
                self.reports.setdefault(msg.uav_id, ReportLog(msg.uav_id)).add(msg)
            else:
                self.invalid += 1
        return self._complete_epochs()

    def _on_alive(self, key: str, alive: bool) -> None:
        try:
            _, kind, uav = keys.parse_key(key)
            uid = int(uav)
        except (MessageError, ValueError):
            self.invalid += 1
            return
        self.alive[uid] = alive
        self.alive_events.append((time.monotonic(), uid, alive))
        log.info("companion %d token %s", uid, "alive" if alive else "withdrawn")

    def _on_truth(self, msg: TruthSample) -> None:
        k = self._index.get(msg.id)
        if k is None:
            self.unknown_ids += 1
            return
        if msg.seq < self._next_seq:
            return  # an epoch already emitted
        self._pending.setdefault(msg.seq, {})[k] = (msg.stamp_s, msg.position_m)

    def _complete_epochs(self) -> list[TruthEpoch]:
        out: list[TruthEpoch] = []
        n = len(self.ground_ids)
        full = [s for s, got in self._pending.items() if len(got) == n]
        if not full:
            return out
        newest_full = max(full)
        for seq in sorted(s for s in self._pending if s <= newest_full):
            got = self._pending.pop(seq)
            for k, (_, pos) in got.items():
                self._last[k] = pos
            stamp = min(st for st, _ in got.values())
            complete = len(got) == n
            if not np.all(np.isfinite(self._last)):
                continue  # some vehicle never seen yet: nothing to score
            out.append(TruthEpoch(seq, stamp, self._last.copy(), complete))
            self._next_seq = seq + 1
        self._next_seq = max(self._next_seq, newest_full + 1)
        return out


@dataclass(frozen=True)
class ModeChange:
    recv_unix_s: float
    recv_mono_s: float
    mode_number: int


@dataclass
class _Aircraft:
    uav_id: int
    sock: socket.socket
    parser: object
    telemetry: AircraftTelemetry
    positions: deque = field(default_factory=deque)  # (recv_unix_s, (x, y, z))
    modes: list[ModeChange] = field(default_factory=list)
    heartbeats: int = 0
    bad: int = 0
    boot_unix_s: float | None = None  # UNIX time of the autopilot's time_boot_ms = 0


class AircraftListener:
    """One UDP socket per UAV receiving its SITL's telemetry; positions and mode changes."""

    def __init__(self, uav_ids: list[int], origin: Origin, host: str = "127.0.0.1") -> None:
        from protocol.mavlink_commands import mavlink2

        self.origin = origin
        self._aircraft: dict[int, _Aircraft] = {}
        try:
            for uid in uav_ids:
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                sock.bind((host, 0))
                sock.setblocking(False)
                parser = mavlink2.MAVLink(None)
                parser.robust_parsing = True
                self._aircraft[uid] = _Aircraft(uid, sock, parser,
                                                AircraftTelemetry(origin, system_id=uid))
        except OSError:
            self.close()
            raise
        self.host = host

    def port(self, uav_id: int) -> int:
        return int(self._aircraft[uav_id].sock.getsockname()[1])

    def link_url(self, uav_id: int) -> str:
        """The relay-sitl ``--link`` that sends to this listener."""
        return f"udpout:{self.host}:{self.port(uav_id)}"

    def close(self) -> None:
        for a in self._aircraft.values():
            a.sock.close()

    def wait(self, timeout_s: float) -> None:
        """Block until a datagram is waiting or ``timeout_s`` passes."""
        socks = [a.sock for a in self._aircraft.values()]
        if socks and timeout_s > 0:
            select.select(socks, [], [], timeout_s)
        elif timeout_s > 0:
            time.sleep(timeout_s)

    def poll(self) -> None:
        for a in self._aircraft.values():
            for _ in range(_RX_BUDGET):
                try:
                    data = a.sock.recv(65535)
                except BlockingIOError:
                    break
                except OSError as exc:
                    log.debug("UAV %d socket: %s", a.uav_id, exc)
                    break
                self._handle(a, data, time.time(), time.monotonic())

    def _handle(self, a: _Aircraft, data: bytes, unix_s: float, mono_s: float) -> None:
        try:
            msgs = a.parser.parse_buffer(data) or []
        except Exception as exc:  # pymavlink raises its own MAVError on garbage
            a.bad += 1
            log.debug("UAV %d: unparsable datagram: %s", a.uav_id, exc)
            return
        for msg in msgs:
            if msg.get_type() == "BAD_DATA":
                a.bad += 1
                continue
            try:
                t = a.telemetry.apply(msg, unix_s)
            except MessageError as exc:
                a.bad += 1
                log.debug("UAV %d: %s", a.uav_id, exc)
                continue
            if t is a.telemetry:
                continue
            kind = msg.get_type()
            if kind == "HEARTBEAT" and t.mode_number is not None:
                a.heartbeats += 1
                if not a.modes or a.modes[-1].mode_number != t.mode_number:
                    a.modes.append(ModeChange(unix_s, mono_s, t.mode_number))
                    log.info("UAV %d mode %s", a.uav_id, t.mode_name)
            elif kind == "GLOBAL_POSITION_INT" and t.pos_enu_m is not None:
                # Each message bounds the boot from above by its latency; keep the least.
                boot = unix_s - msg.time_boot_ms * 1e-3
                if a.boot_unix_s is None or boot < a.boot_unix_s:
                    a.boot_unix_s = boot
                a.positions.append((unix_s, t.pos_enu_m))
                while a.positions and a.positions[0][0] < unix_s - _HISTORY_S:
                    a.positions.popleft()
            a.telemetry = t

    def telemetry(self, uav_id: int) -> AircraftTelemetry:
        return self._aircraft[uav_id].telemetry

    def modes(self, uav_id: int) -> list[ModeChange]:
        return list(self._aircraft[uav_id].modes)

    def mode_number(self, uav_id: int) -> int | None:
        return self._aircraft[uav_id].telemetry.mode_number

    def position_at(self, uav_id: int, unix_s: float) -> np.ndarray | None:
        """Position at UNIX time ``unix_s``: linear between receptions, held at the ends."""
        pts = self._aircraft[uav_id].positions
        if not pts:
            return None
        t = np.fromiter((p[0] for p in pts), dtype=float, count=len(pts))
        xyz = np.array([p[1] for p in pts], dtype=float)
        if not math.isfinite(unix_s):
            return xyz[-1]
        return np.array([np.interp(unix_s, t, xyz[:, a]) for a in range(3)])

    def boot_unix_s(self, uav_id: int) -> float | None:
        """UNIX time at which the autopilot's simulated clock started: the least
        (reception time - time_boot_ms) over its GLOBAL_POSITION_INTs, each an upper
        bound by its latency (about a millisecond on localhost when the harness reads
        promptly)."""
        return self._aircraft[uav_id].boot_unix_s

    def counts(self) -> dict[int, dict[str, int]]:
        return {uid: {"heartbeats": a.heartbeats, "bad": a.bad, "positions": len(a.positions)}
                for uid, a in self._aircraft.items()}
