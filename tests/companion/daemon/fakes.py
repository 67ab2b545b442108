"""Test doubles for the companion daemon: a small scenario, payload builders, an ideal
autopilot that speaks just enough MAVLink, and a fake clock with a fake link."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from companion.control.fixed_wing import advance
from protocol import keys
from protocol.geodesy import geodetic_from_enu
from protocol.mavlink_commands import PlaneMode, decode_turn_command, mavlink2
from protocol.messages import GroundFix, Plan, encode
from protocol.scenario import parse_scenario
from protocol.telemetry import compass_cdeg_from_enu_heading, ned_yaw_from_enu_heading

M = mavlink2

SCENARIO_JSON = {
    "version": 1,
    "name": "daemon-test",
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


# A keep-in square, a no-fly zone and a band around the test scenario's UAVs.
AIRSPACE_JSON = {
    "keep_in_m": [[-1500.0, -1500.0], [1500.0, -1500.0], [1500.0, 1500.0], [-1500.0, 1500.0]],
    "altitude_band_m": [40.0, 160.0],
    "no_fly_m": [[[600.0, 600.0], [900.0, 600.0], [900.0, 900.0]]],
}


def scenario(airspace: dict | None = None):
    raw = json.loads(json.dumps(SCENARIO_JSON))
    if airspace is not None:
        raw["airspace"] = airspace
    return parse_scenario(raw)


def write_scenario(directory: Path) -> Path:
    path = Path(directory) / "scenario.json"
    path.write_text(json.dumps(SCENARIO_JSON))
    return path


def wire(msg, src_system: int = 1, src_component: int = 1):
    """``msg`` as a receiver would see it: packed by a sender, parsed back."""
    sender = M.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
    return M.MAVLink(None).parse_char(msg.pack(sender))


def fix_payload(origin, vehicle_id: str, e_m: float, n_m: float, stamp_s: float, seq: int,
                accuracy_m: float = 3.0, fleet: str = "default") -> tuple[str, bytes]:
    lat, lon, alt = geodetic_from_enu(e_m, n_m, 0.0, origin)
    fix = GroundFix(vehicle_id, float(lat), float(lon), float(alt), accuracy_m, seq, stamp_s)
    return keys.ground_gps(fleet, vehicle_id), encode(fix)


def plan_payload(uav_id: int, times_s, positions_m, seq: int, stamp_s: float,
                 fleet: str = "default") -> tuple[str, bytes]:
    n = len(times_s) - 1
    plan = Plan(uav_id, tuple(float(t) for t in times_s),
                tuple(tuple(float(c) for c in p) for p in positions_m),
                tuple(0.0 for _ in range(n)), 1.0, "mgmc", 2, seq, stamp_s)
    return keys.uav_plan(fleet, uav_id), encode(plan)


@dataclass
class IdealAutopilot:
    """An autopilot whose aircraft is exactly Eq. 18 (`companion.control.fixed_wing.advance`).

    It obeys turn commands in GUIDED only, flies u = omega (its turn rate held) in any
    other mode, switches mode on SET_MODE (custom mode), and streams HEARTBEAT at 1 Hz
    and GLOBAL_POSITION_INT / ATTITUDE at ``rate_hz`` (VFR_HUD with each position).
    ``silent`` windows (start_s, end_s) send nothing; nothing is sent before ``boot_s``.
    """

    origin: object
    fleet: object
    system_id: int = 1
    state: np.ndarray = field(default_factory=lambda: np.array([0.0, -200.0, 0.0, 0.0]))
    alt_m: float = 100.0
    mode: int = int(PlaneMode.LOITER)
    now_s: float = 0.0
    rate_hz: float = 10.0
    command: float | None = None
    silent: list = field(default_factory=list)
    boot_s: float = 0.0  # first heartbeat and telemetry
    received: list = field(default_factory=list)  # (time_s, msg)
    # Parameters it answers PARAM_SET / PARAM_REQUEST_READ of; others get no answer.
    params: dict = field(default_factory=dict)
    obeys_mode: int = int(PlaneMode.GUIDED)  # the mode it takes turn commands in

    def __post_init__(self) -> None:
        self._next_stream_s = self.boot_s
        self._next_heartbeat_s = self.boot_s
        self._outbox: list = []

    def _u(self) -> float:
        if self.mode == self.obeys_mode and self.command is not None:
            return self.command
        return float(self.state[3])

    def advance_to(self, t_s: float) -> None:
        """Fly to ``t_s``, streaming the telemetry due on the way (into the outbox)."""
        while True:
            nxt = min(self._next_stream_s, self._next_heartbeat_s)
            if nxt > t_s:
                break
            self._fly(nxt)
            if self._next_heartbeat_s <= nxt:
                self._emit(self.heartbeat())
                self._next_heartbeat_s += 1.0
            if self._next_stream_s <= nxt:
                for msg in self.telemetry():
                    self._emit(msg)
                self._next_stream_s += 1.0 / self.rate_hz
        self._fly(t_s)

    def _fly(self, t_s: float) -> None:
        if t_s > self.now_s + 1e-12:
            self.state = advance(self.state, self._u(), t_s - self.now_s, self.fleet)
        self.now_s = max(self.now_s, t_s)

    def _emit(self, msg) -> None:
        if not any(a <= self.now_s < b for a, b in self.silent):
            self._outbox.append((self.now_s, msg))

    def take(self) -> list:
        """(sample_time_s, message) sent since the last call."""
        out, self._outbox = self._outbox, []
        return out

    def heartbeat(self):
        base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED
        return wire(M.MAVLink_heartbeat_message(M.MAV_TYPE_FIXED_WING,
                                                M.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                                                self.mode, M.MAV_STATE_ACTIVE, 3),
                    self.system_id)

    def telemetry(self) -> list:
        x, y, psi, omega = (float(v) for v in self.state)
        lat, lon, alt = geodetic_from_enu(x, y, self.alt_m, self.origin)
        v = self.fleet.speed_m_s
        ms = int(round(self.now_s * 1e3))
        gpi = M.MAVLink_global_position_int_message(
            ms, int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)),
            int(round(float(alt) * 1e3)), int(round(self.alt_m * 1e3)),
            int(round(100 * v * math.sin(psi))), int(round(100 * v * math.cos(psi))), 0,
            compass_cdeg_from_enu_heading(psi))
        # Level attitude; the body yaw rate alone carries the turn (omega = -r).
        att = M.MAVLink_attitude_message(ms, 0.0, 0.0, ned_yaw_from_enu_heading(psi), 0.0, 0.0,
                                         -omega)
        hud = M.MAVLink_vfr_hud_message(v, v, 0, 50, self.alt_m, 0.0)
        return [wire(m, self.system_id) for m in (gpi, att, hud)]

    def handle(self, msg) -> None:
        """A message from the companion, at the current time."""
        self.received.append((self.now_s, msg))
        kind = msg.get_type()
        if kind == "SET_ATTITUDE_TARGET" and self.mode == self.obeys_mode:
            cmd = decode_turn_command(msg, self.fleet.speed_m_s)
            if cmd is not None:
                self.command = cmd.turn_rate_rad_s
        elif kind == "SET_MODE" and msg.target_system == self.system_id:
            self.set_mode(int(msg.custom_mode))
        elif kind in ("PARAM_SET", "PARAM_REQUEST_READ") and msg.param_id in self.params:
            if kind == "PARAM_SET":
                self.params[msg.param_id] = float(msg.param_value)
            self._emit(wire(M.MAVLink_param_value_message(
                msg.param_id.encode(), self.params[msg.param_id], M.MAV_PARAM_TYPE_REAL32,
                len(self.params), 0), self.system_id))

    def set_mode(self, mode: int) -> None:
        if mode != self.mode:
            self.mode = mode
            self.command = None
            self._emit(self.heartbeat())

    def sent_of(self, kind: str) -> list:
        return [(t, m) for t, m in self.received if m.get_type() == kind]


class FakeClock:
    def __init__(self, start_s: float = 1000.0) -> None:
        self.now_s = start_s

    def __call__(self) -> float:
        return self.now_s


class FakeLink:
    """The service's link over an `IdealAutopilot` on a `FakeClock`.

    ``wait`` advances the clock (the only place fake time passes), ``receive`` hands
    over what the autopilot streamed, ``send`` delivers to it (after a wire round trip).
    ``on_wait`` is called after each wait, e.g. to stop the service or publish on a bus.
    """

    def __init__(self, autopilot: IdealAutopilot, clock: FakeClock, t0_s: float) -> None:
        self.autopilot = autopilot
        self.clock = clock
        self.t0_s = t0_s  # clock time of the autopilot's boot
        self.sent: list = []  # (clock_s, msg)
        self.heartbeats: list = []
        self.on_wait = None
        self.closed = False
        self._next_hb = None

    def _sync(self) -> None:
        self.autopilot.advance_to(self.clock() - self.t0_s)

    def receive(self, budget: int = 500) -> list:
        self._sync()
        return [m for _, m in self.autopilot.take()]

    def send(self, msg) -> bool:
        self._sync()
        self.sent.append((self.clock(), msg))
        self.autopilot.handle(wire(msg, self.autopilot.system_id, 191))
        return True

    def heartbeat(self, now_s: float) -> bool:
        if self._next_hb is None or now_s >= self._next_hb:
            self._next_hb = (now_s if self._next_hb is None else self._next_hb) + 1.0
            self.heartbeats.append(now_s)
            return True
        return False

    def wait(self, timeout_s: float) -> None:
        self.clock.now_s += max(timeout_s, 0.0)
        if self.on_wait is not None:
            self.on_wait()

    def close(self) -> None:
        self.closed = True

    def sent_of(self, kind: str) -> list:
        return [(t, m) for t, m in self.sent if m.get_type() == kind]


def step(core, now_s: float):
    """One tick as fast time drives it: `poll`, then the `ControlCycle` inline (the plan
    for the next tick solved at once, with time frozen at ``now_s``)."""
    from companion.core import ControlCycle, StepOutput

    requests = core.poll(now_s)
    out = ControlCycle(core).tick(now_s, 0)
    return StepOutput(requests, out.tick, out.plan)
