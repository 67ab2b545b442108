"""The autopilot stand-in as a pure MAVLink state machine (no sockets, no clock).

`Autopilot.handle(msg, link)` takes one parsed message received on link ``link`` and
returns the messages to send; `Autopilot.advance(now_s)` runs the physics on its fixed
grid (t_k = k / rate_hz, rate_hz >= 50) up to the simulated time ``now_s`` and returns
the streamed telemetry and any announcements. A message is handled at the time of the
last physics step. Each `Outgoing` names the link to send on, or None for all links.

Per physics step, from t_(k-1) to t_k:
 1. the mode's guidance picks the turn-rate command u (GUIDED: the latest fresh turn
    command, and before the first one a circle about where GUIDED was entered, as
    ArduPlane's GUIDED loiters at its guided point; LOITER / RTL / AUTO:
    `guidance.orbit_turn_rate`; MANUAL, STABILIZE, FBWA, FBWB, CRUISE: wings level, as
    with centred sticks and no RC);
 2. `aircraft.step` integrates Eq. 18 with the lag, the limit and the wind;
 3. failsafes are checked at t_k:
    - GUIDED timeout: in GUIDED, once t_k - t_cmd > GUIDED_TIMEOUT, where t_cmd is the
      time of the last turn command (or of entering GUIDED if none came), switch to
      LOITER about the current position. A command is fresh only for GUIDED_TIMEOUT, so
      no command persists. (ArduPlane itself stops forcing the roll after
      GUIDED_TIMEOUT and loiters in GUIDED; the stand-in changes mode so that the
      companion sees it.)
    - companion heartbeat: in GUIDED with FS_GCS_ENABL = 1, once t_k - t_hb >
      FS_GCS_TIMEOUT, where t_hb is the later of the last HEARTBEAT from any (system,
      component) other than this autopilot's own and the time GUIDED was entered (so
      a companion that takes over after a silence gets a full FS_GCS_TIMEOUT for its
      first heartbeat), take FS_ACTION: 0 LOITER, 1 RTL.
    Both say so in a STATUSTEXT;
 4. the streams due at t_k are built from the state at t_k, per link.

Turn commands are SET_ATTITUDE_TARGET in either style of `protocol.mavlink_commands`
(bank: omega = -g tan(phi) / v with v = AIRSPEED_CRUISE; body_rate: omega =
-body_yaw_rate), obeyed only in GUIDED, as ArduPlane does. LOITER circles the point
where it was entered (at start: a circle through the start point, tangent to the start
heading), RTL and AUTO (whose mission is always empty) circle home, all clockwise at
radius AIRSPEED_CRUISE / TURN_RATE_MAX. Home is the start point on the ground (z = 0).

Bad input never raises: BAD_DATA frames (garbage, bad CRC), unknown message ids,
messages with invalid content and messages addressed to other systems are counted in
`Counters` and dropped. Every COMMAND_LONG / COMMAND_INT addressed to this vehicle is
answered by a COMMAND_ACK, MAV_RESULT_UNSUPPORTED for the commands not handled. Frames
the shell rejected before parsing them into a message (a datagram cut inside a frame,
and with MAVLink 2 signing the unsigned, MAVLink 1, wrongly signed, replayed and stale
frames of `protocol.mavlink_input`) are counted by `note_rejected` and never handled:
in particular a rejected HEARTBEAT does not hold off the companion-heartbeat failsafe.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, replace

from protocol.errors import MessageError, ProtocolError
from protocol.fields import check
from protocol.geodesy import enu_from_geodetic
from protocol.mavlink_commands import (
    FORCE_ARM_DISARM_MAGIC,
    PlaneMode,
    TurnCommand,
    decode_turn_command,
    mavlink2,
)
from protocol.params import FleetParams, SitlParams
from protocol.scenario import Origin, Scenario
from sitl_sim.autopilot import streams
from sitl_sim.autopilot.aircraft import AircraftCommand, AircraftParams, AircraftState, step
from sitl_sim.autopilot.guidance import CLOCKWISE, OrbitParams, orbit_turn_rate
from sitl_sim.autopilot.parameters import ParamTable, default_specs, wind_enu_from_speed_dir

__all__ = ["AutopilotConfig", "Outgoing", "Counters", "Autopilot", "SUPPORTED_MODES"]

log = logging.getLogger(__name__)
M = mavlink2

SUPPORTED_MODES = frozenset({
    PlaneMode.MANUAL, PlaneMode.STABILIZE, PlaneMode.FBWA, PlaneMode.FBWB, PlaneMode.CRUISE,
    PlaneMode.AUTO, PlaneMode.RTL, PlaneMode.LOITER, PlaneMode.GUIDED,
})
_WINGS_LEVEL_MODES = frozenset({PlaneMode.MANUAL, PlaneMode.STABILIZE, PlaneMode.FBWA,
                                PlaneMode.FBWB, PlaneMode.CRUISE})


@dataclass(frozen=True)
class AutopilotConfig:
    system_id: int
    origin: Origin
    start_enu_m: tuple[float, float, float]
    start_heading_rad: float  # ENU, Eq. 18's psi
    fleet: FleetParams = field(default_factory=FleetParams)
    sitl: SitlParams = field(default_factory=SitlParams)
    component_id: int = M.MAV_COMP_ID_AUTOPILOT1
    n_links: int = 1
    initial_mode: PlaneMode = PlaneMode.LOITER
    orbit: OrbitParams = field(default_factory=OrbitParams)

    def __post_init__(self) -> None:
        check(isinstance(self.system_id, int) and 1 <= self.system_id <= 255, "system_id",
              self.system_id, "must be an integer in 1..255")
        check(isinstance(self.component_id, int) and 1 <= self.component_id <= 255,
              "component_id", self.component_id, "must be an integer in 1..255")
        check(isinstance(self.n_links, int) and self.n_links >= 1, "n_links", self.n_links,
              "must be an integer >= 1")
        check(len(self.start_enu_m) == 3 and all(math.isfinite(c) for c in self.start_enu_m),
              "start_enu_m", self.start_enu_m, "must be three finite numbers")
        check(self.start_enu_m[2] > 0, "start_enu_m", self.start_enu_m,
              "must start airborne (z > 0)")
        check(math.isfinite(self.start_heading_rad), "start_heading_rad",
              self.start_heading_rad, "must be finite")
        check(self.initial_mode in SUPPORTED_MODES, "initial_mode", self.initial_mode,
              f"must be one of {sorted(m.name for m in SUPPORTED_MODES)}")

    @classmethod
    def from_scenario(cls, scenario: Scenario, uav_id: int, *, n_links: int = 1,
                      wind_enu_m_s: tuple[float, float] | None = None) -> AutopilotConfig:
        """The stand-in for UAV ``uav_id`` of ``scenario`` (system id = UAV id)."""
        uav = scenario.uav(uav_id)
        sitl = scenario.sitl
        if wind_enu_m_s is not None:
            sitl = replace(sitl, wind_enu_m_s=tuple(float(w) for w in wind_enu_m_s))
        return cls(system_id=uav.id, origin=scenario.origin,
                   start_enu_m=tuple(float(c) for c in uav.position_m),
                   start_heading_rad=float(uav.heading_rad), fleet=scenario.fleet, sitl=sitl,
                   n_links=n_links)


@dataclass(frozen=True)
class Outgoing:
    msg: object  # a pymavlink MAVLink_message
    link: int | None = None  # None: every link


@dataclass
class Counters:
    """What came in, by fate: every frame received has exactly one, so ``received`` ==
    `outcomes`. ``errors`` feeds SYS_STATUS.errors_comm."""

    received: int = 0
    handled: int = 0  # acted on or answered
    bad_frames: int = 0  # BAD_DATA: garbage, bad prefix, bad CRC, truncated frames
    bad_messages: int = 0  # valid frames with invalid content (NaN, bad quaternion, ...)
    unknown_messages: int = 0  # message ids outside the dialect
    not_for_us: int = 0  # addressed to another system or component
    ignored: int = 0  # well-formed but not acted on (e.g. a turn command outside GUIDED)
    turn_commands: int = 0  # accepted SET_ATTITUDE_TARGET turn commands
    truncated: int = 0  # datagrams that ended inside a frame
    # Rejected by MAVLink 2 signing (only with a key): see protocol.signing.
    unsigned: int = 0
    mavlink1: int = 0
    bad_signature: int = 0
    replayed: int = 0
    stale: int = 0
    internal_errors: int = 0  # a handler failed unexpectedly (the message is dropped)

    @property
    def errors(self) -> int:
        return (self.bad_frames + self.bad_messages + self.truncated + self.rejected
                + self.internal_errors)

    @property
    def outcomes(self) -> int:
        """The sum of the fates (all counters but ``received``)."""
        return sum(v for k, v in self.__dict__.items() if k != "received")

    @property
    def rejected(self) -> int:
        """Frames refused by signing."""
        return self.unsigned + self.mavlink1 + self.bad_signature + self.replayed + self.stale

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class Autopilot:
    """One simulated ArduPlane-like autopilot: modes, commands, failsafes, parameters."""

    def __init__(self, config: AutopilotConfig) -> None:
        self.config = config
        self.system_id = config.system_id
        self.component_id = config.component_id
        self.params = ParamTable(default_specs(config.system_id, config.fleet, config.sitl))
        self.counters = Counters()
        self._rate_hz = float(config.sitl.rate_hz)
        self._k = 0  # physics step index; now_s = k / rate_hz
        x0, y0, z0 = config.start_enu_m
        self.state = AircraftState(x0, y0, z0, config.start_heading_rad)
        self.home_enu_m = (x0, y0, 0.0)
        self.home_geodetic = streams.geodetic(self.home_enu_m, config.origin)
        self.target_alt_m = z0
        self.mode = config.initial_mode
        self.armed = True
        self._aircraft = self._aircraft_from_params()
        radius = self._aircraft.loiter_radius_m
        psi = config.start_heading_rad
        # Clockwise circle through the start point, tangent to the start heading: its
        # centre lies one radius to the right, (sin psi, -cos psi).
        self._orbit_centre = (x0 + radius * math.sin(psi), y0 - radius * math.cos(psi))
        if self.mode in (PlaneMode.RTL, PlaneMode.AUTO):
            self._orbit_centre = self.home_enu_m[:2]
        self._turn: TurnCommand | None = None
        self._turn_ref_s = 0.0  # time of the last turn command, or of entering GUIDED
        self._guided_since_s = 0.0
        self._last_heartbeat_s: float | None = None
        self._schedules = [streams.StreamSchedule(0.0) for _ in range(config.n_links)]
        self._pending: list[Outgoing] = []

    # -- read-only views -------------------------------------------------------------
    @property
    def now_s(self) -> float:
        return self._k / self._rate_hz

    @property
    def dt_s(self) -> float:
        return 1.0 / self._rate_hz

    @property
    def aircraft(self) -> AircraftParams:
        return self._aircraft

    @property
    def orbit_centre_enu_m(self) -> tuple[float, float]:
        return self._orbit_centre

    @property
    def turn_command(self) -> TurnCommand | None:
        """The turn command being obeyed (GUIDED only), None if there is none."""
        return self._turn if self.mode == PlaneMode.GUIDED else None

    def snapshot(self) -> streams.VehicleSnapshot:
        return streams.VehicleSnapshot(
            time_s=self.now_s, state=self.state, aircraft=self._aircraft,
            origin=self.config.origin, home_enu_m=self.home_enu_m,
            home_geodetic=self.home_geodetic, mode=self.mode,
            armed=self.armed, system_id=self.system_id, errors_comm=self.counters.errors)

    def stream_interval_s(self, message_id: int, link: int = 0) -> float | None:
        return self._schedules[link].interval_s(message_id)

    # -- time ------------------------------------------------------------------------
    def startup(self) -> list[Outgoing]:
        """The banner and a first heartbeat, to send when the links open."""
        log.info("sysid %d: %s at ENU (%.1f, %.1f, %.1f) m, heading %.3f rad, %d link(s)",
                 self.system_id, self.mode.name, *self.state.pos_enu_m,
                 self.state.heading_rad, self.config.n_links)
        self._announce(M.MAV_SEVERITY_INFO,
                       f"relay-sitl ArduPlane stand-in, sysid {self.system_id}")
        self._pending.append(Outgoing(streams.build(streams.HEARTBEAT, self.snapshot())))
        return self._take_pending()

    def advance(self, now_s: float) -> list[Outgoing]:
        """Step the physics up to simulated time ``now_s``; the messages to send."""
        target_k = math.floor(now_s * self._rate_hz + 1e-9)
        out = self._take_pending()
        while self._k < target_k:
            self.state = step(self.state, self._control(), self.dt_s, self._aircraft)
            self._k += 1
            self._check_failsafes()
            out.extend(self._take_pending())
            out.extend(self._due_streams())
        return out

    def _due_streams(self) -> list[Outgoing]:
        out: list[Outgoing] = []
        snap = None
        now = self.now_s
        for link, schedule in enumerate(self._schedules):
            for mid in schedule.due(now):
                snap = snap or self.snapshot()
                out.append(Outgoing(streams.build(mid, snap), link))
        return out

    def _take_pending(self) -> list[Outgoing]:
        out, self._pending = self._pending, []
        return out

    # -- guidance and failsafes ------------------------------------------------------
    def _control(self) -> AircraftCommand:
        radius = self._aircraft.loiter_radius_m
        mode = self.mode
        if mode == PlaneMode.GUIDED and self._turn is not None:
            u = self._turn.turn_rate_rad_s
        elif mode in _WINGS_LEVEL_MODES:
            u = 0.0
        else:  # LOITER, RTL, AUTO, GUIDED before its first command
            u = orbit_turn_rate(self.state, self._orbit_centre, radius, CLOCKWISE,
                                self._aircraft, self.config.orbit)
        return AircraftCommand(u, self.target_alt_m, motor_on=self.armed)

    def _check_failsafes(self) -> None:
        if self.mode != PlaneMode.GUIDED:
            return
        now = self.now_s
        timeout = self.params["GUIDED_TIMEOUT"]
        if now - self._turn_ref_s > timeout:
            what = "turn command" if self._turn is not None else "turn command since GUIDED"
            log.warning("sysid %d: GUIDED timeout: no %s for %.1f s", self.system_id, what,
                        timeout)
            self._announce(M.MAV_SEVERITY_WARNING,
                           f"GUIDED timeout {timeout:.1f}s: no turn cmd, LOITER")
            self._set_mode(PlaneMode.LOITER, "GUIDED timeout")
            return
        if self.params["FS_GCS_ENABL"] == 1:
            fs_timeout = self.params["FS_GCS_TIMEOUT"]
            ref = self._guided_since_s if self._last_heartbeat_s is None else \
                max(self._last_heartbeat_s, self._guided_since_s)
            if now - ref > fs_timeout:
                action = PlaneMode.RTL if self.params["FS_ACTION"] == 1 else PlaneMode.LOITER
                log.warning("sysid %d: failsafe: no companion heartbeat for %.1f s, %s",
                            self.system_id, fs_timeout, action.name)
                self._announce(M.MAV_SEVERITY_CRITICAL,
                               f"Failsafe: no GCS heartbeat {fs_timeout:.1f}s, {action.name}")
                self._set_mode(action, "heartbeat failsafe")

    def _set_mode(self, mode: PlaneMode, reason: str) -> bool:
        if mode not in SUPPORTED_MODES:
            return False
        if mode == self.mode:
            return True
        now = self.now_s
        x, y = self.state.x_m, self.state.y_m
        if mode in (PlaneMode.LOITER, PlaneMode.GUIDED):
            self._orbit_centre = (x, y)
        elif mode in (PlaneMode.RTL, PlaneMode.AUTO):
            self._orbit_centre = self.home_enu_m[:2]
        if mode == PlaneMode.GUIDED:
            self._turn = None
            self._turn_ref_s = now
            self._guided_since_s = now
        log.info("sysid %d: mode %s -> %s (%s) at t=%.2f s", self.system_id, self.mode.name,
                 mode.name, reason, now)
        self.mode = mode
        self._pending.append(Outgoing(streams.build(streams.HEARTBEAT, self.snapshot())))
        return True

    def _announce(self, severity: int, text: str) -> None:
        self._pending.append(Outgoing(streams.statustext(severity, text)))

    def _aircraft_from_params(self) -> AircraftParams:
        p = self.params
        return AircraftParams(
            airspeed_m_s=p["AIRSPEED_CRUISE"], tau_s=p["TURN_RATE_TAU"],
            max_turn_rate_rad_s=p["TURN_RATE_MAX"],
            wind_enu_m_s=wind_enu_from_speed_dir(p["SIM_WIND_SPD"], p["SIM_WIND_DIR"]))

    # -- input -----------------------------------------------------------------------
    def note_bad_frame(self) -> None:
        """Count input the shell could not even parse into a message."""
        self.counters.bad_frames += 1

    REJECTIONS = ("truncated", "unsigned", "mavlink1", "bad_signature", "replayed", "stale",
                  "internal_errors")

    def note_rejected(self, kind: str) -> None:
        """Count one frame the shell refused (``kind`` one of `REJECTIONS`)."""
        if kind not in self.REJECTIONS:
            raise ValueError(f"kind: must be one of {list(self.REJECTIONS)}, got {kind!r}")
        if kind != "internal_errors":  # a failed handler's message was counted received
            self.counters.received += 1
        setattr(self.counters, kind, getattr(self.counters, kind) + 1)

    def handle(self, msg, link: int = 0) -> list[Outgoing]:
        """React to one parsed message received on ``link``; the messages to send."""
        if not 0 <= link < self.config.n_links:
            raise ValueError(f"link: must be in 0..{self.config.n_links - 1} (got {link})")
        self.counters.received += 1
        kind = msg.get_type()
        if kind == "BAD_DATA":
            self.counters.bad_frames += 1
            return []
        if kind.startswith("UNKNOWN_"):
            self.counters.unknown_messages += 1
            return []
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if src == (self.system_id, self.component_id):
            self.counters.ignored += 1  # our own traffic echoed back
            return []
        handler = getattr(self, "_on_" + kind.lower(), None)
        if handler is None:
            self.counters.ignored += 1
            return self._take_pending()
        before = self.counters.outcomes
        try:
            replies = handler(msg, link, src)
        except (MessageError, ProtocolError, ValueError, TypeError, AttributeError,
                OverflowError, KeyError) as exc:
            self.counters.bad_messages += 1
            log.debug("sysid %d: bad %s from %s: %s", self.system_id, kind, src, exc)
            replies = []
        if self.counters.outcomes == before:  # the handler counted no other fate
            self.counters.handled += 1
        return replies + self._take_pending()

    def _for_us(self, target_system: int, target_component: int | None = None) -> bool:
        ok = target_system in (0, self.system_id) and (
            target_component is None or target_component in (0, self.component_id))
        if not ok:
            self.counters.not_for_us += 1
        return ok

    def _on_heartbeat(self, msg, link, src):
        self._last_heartbeat_s = self.now_s
        return []

    def _on_set_attitude_target(self, msg, link, src):
        if not self._for_us(msg.target_system, msg.target_component):
            return []
        if self.mode != PlaneMode.GUIDED:
            self.counters.ignored += 1  # ArduPlane obeys attitude targets in GUIDED only
            return []
        cmd = decode_turn_command(msg, self._aircraft.airspeed_m_s)
        if cmd is None:
            self.counters.ignored += 1
            return []
        self._turn = cmd
        self._turn_ref_s = self.now_s
        self.counters.turn_commands += 1
        return []

    def _on_set_position_target_global_int(self, msg, link, src):
        if not self._for_us(msg.target_system, msg.target_component):
            return []
        if self.mode != PlaneMode.GUIDED or msg.type_mask & M.POSITION_TARGET_TYPEMASK_Z_IGNORE:
            self.counters.ignored += 1  # like ArduPlane: only the altitude, only in GUIDED
            return []
        if not math.isfinite(msg.alt):
            raise MessageError("SET_POSITION_TARGET_GLOBAL_INT.alt", f"not finite: {msg.alt}")
        lat, lon, _ = self.snapshot().geodetic
        if msg.coordinate_frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
            alt_msl = msg.alt
        elif msg.coordinate_frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT,
                                      M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            alt_msl = self.home_geodetic[2] + msg.alt
        else:
            self._announce(M.MAV_SEVERITY_WARNING, "Invalid frame in SET_POSITION_TARGET")
            raise MessageError("SET_POSITION_TARGET_GLOBAL_INT.coordinate_frame",
                               f"unsupported frame {msg.coordinate_frame}")
        _, _, z = enu_from_geodetic(lat, lon, alt_msl, self.config.origin)
        if not float(z) > 0:
            raise MessageError("SET_POSITION_TARGET_GLOBAL_INT.alt", "target below ground")
        self.target_alt_m = float(z)
        log.info("sysid %d: GUIDED altitude target %.1f m", self.system_id, self.target_alt_m)
        return []

    def _on_set_mode(self, msg, link, src):
        if not self._for_us(msg.target_system):
            return []
        result = self._mode_command(msg.base_mode, msg.custom_mode, "SET_MODE")
        # ArduPilot acks SET_MODE with a COMMAND_ACK whose command is the message id 11.
        return [self._ack(M.MAVLINK_MSG_ID_SET_MODE, result, src, link)]

    def _mode_command(self, base: float, custom: float, reason: str) -> int:
        if not int(base) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED or custom != int(custom):
            return M.MAV_RESULT_FAILED
        try:
            mode = PlaneMode(int(custom))
        except ValueError:
            return M.MAV_RESULT_FAILED
        return M.MAV_RESULT_ACCEPTED if self._set_mode(mode, reason) else M.MAV_RESULT_FAILED

    def _on_command_long(self, msg, link, src):
        if not self._for_us(msg.target_system, msg.target_component):
            return []
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                  msg.param7)
        return self._command(msg.command, params, link, src)

    def _on_command_int(self, msg, link, src):
        if not self._for_us(msg.target_system, msg.target_component):
            return []
        params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y),
                  msg.z)
        return self._command(msg.command, params, link, src)

    def _ack(self, command: int, result: int, src, link: int) -> Outgoing:
        return Outgoing(M.MAVLink_command_ack_message(command, result, 0, 0, src[0], src[1]),
                        link)

    def _command(self, command: int, p: tuple[float, ...], link: int, src) -> list[Outgoing]:
        extra: list[Outgoing] = []
        try:
            result = self._run_command(command, p, link, extra)
        except (ValueError, OverflowError):  # NaN or absurd parameters
            self.counters.bad_messages += 1
            result, extra = M.MAV_RESULT_DENIED, []
        return [self._ack(command, result, src, link)] + extra

    def _run_command(self, command: int, p: tuple[float, ...], link: int,
                     extra: list[Outgoing]) -> int:
        if command == M.MAV_CMD_DO_SET_MODE:
            return self._mode_command(p[0], p[1], "DO_SET_MODE")
        if command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            self._set_mode(PlaneMode.RTL, "NAV_RETURN_TO_LAUNCH")
            return M.MAV_RESULT_ACCEPTED
        if command == M.MAV_CMD_NAV_LOITER_UNLIM:
            self._set_mode(PlaneMode.LOITER, "NAV_LOITER_UNLIM")
            return M.MAV_RESULT_ACCEPTED
        if command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm_disarm(p[0], p[1])
        if command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_message_interval(int(p[0]), p[1], link)
        if command == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0])
            interval = self._schedules[link].interval_s(mid)
            if not streams.StreamSchedule.streamable(mid):
                interval_us = 0  # not available
            else:
                interval_us = -1 if interval is None else int(round(interval * 1e6))
            extra.append(Outgoing(M.MAVLink_message_interval_message(mid, interval_us), link))
            return M.MAV_RESULT_ACCEPTED
        if command == M.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p[0])
            if mid not in streams.BUILDABLE:
                return M.MAV_RESULT_FAILED
            extra.append(Outgoing(streams.build(mid, self.snapshot()), link))
            return M.MAV_RESULT_ACCEPTED
        if command == M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            extra.append(Outgoing(streams.build(streams.AUTOPILOT_VERSION, self.snapshot()),
                                  link))
            return M.MAV_RESULT_ACCEPTED
        if command == M.MAV_CMD_GET_HOME_POSITION:
            extra.append(Outgoing(streams.build(streams.HOME_POSITION, self.snapshot()), link))
            return M.MAV_RESULT_ACCEPTED
        return M.MAV_RESULT_UNSUPPORTED

    def _arm_disarm(self, p1: float, p2: float) -> int:
        if p1 == 1.0:
            if not self.armed:
                self.armed = True
                log.info("sysid %d: armed", self.system_id)
                self._pending.append(Outgoing(streams.build(streams.HEARTBEAT, self.snapshot())))
            return M.MAV_RESULT_ACCEPTED
        if p1 != 0.0:
            return M.MAV_RESULT_UNSUPPORTED
        if self.armed:
            if not self.state.on_ground and p2 != FORCE_ARM_DISARM_MAGIC:
                self._announce(M.MAV_SEVERITY_WARNING, "Disarm refused: flying (force: 21196)")
                return M.MAV_RESULT_FAILED
            self.armed = False
            log.warning("sysid %d: disarmed%s", self.system_id,
                        "" if self.state.on_ground else " in flight: motor off, gliding")
            self._pending.append(Outgoing(streams.build(streams.HEARTBEAT, self.snapshot())))
        return M.MAV_RESULT_ACCEPTED

    def _set_message_interval(self, mid: int, interval_us: float, link: int) -> int:
        schedule = self._schedules[link]
        if not schedule.streamable(mid):
            return M.MAV_RESULT_FAILED
        if not math.isfinite(interval_us) or interval_us < -1:
            return M.MAV_RESULT_DENIED
        if interval_us == 0:
            schedule.reset(mid, self.now_s)
        elif interval_us == -1:
            schedule.set_interval(mid, None, self.now_s)
        else:
            schedule.set_interval(mid, interval_us * 1e-6, self.now_s)
        return M.MAV_RESULT_ACCEPTED

    def _on_request_data_stream(self, msg, link, src):
        if not self._for_us(msg.target_system, msg.target_component):
            return []
        if msg.req_stream_id == M.MAV_DATA_STREAM_ALL:
            groups = list(streams.DATA_STREAM_GROUPS.values())
        elif msg.req_stream_id in streams.DATA_STREAM_GROUPS:
            groups = [streams.DATA_STREAM_GROUPS[msg.req_stream_id]]
        else:
            self.counters.ignored += 1
            return []
        rate = msg.req_message_rate if msg.start_stop == 1 else 0
        for group in groups:
            for mid in group:
                self._schedules[link].set_interval(mid, 1.0 / rate if rate > 0 else None,
                                                   self.now_s)
        return []

    def _param_value(self, index: int, link: int | None) -> Outgoing:
        spec = self.params.spec(index)
        return Outgoing(M.MAVLink_param_value_message(
            spec.name.encode("ascii"), self.params.value(index), spec.param_type,
            self.params.count, index), link)

    def _on_param_request_list(self, msg, link, src):
        if not self._for_us(msg.target_system, msg.target_component):
            return []
        return [self._param_value(i, link) for i in range(self.params.count)]

    def _on_param_request_read(self, msg, link, src):
        if not self._for_us(msg.target_system, msg.target_component):
            return []
        if msg.param_index >= 0:
            index = msg.param_index if msg.param_index < self.params.count else None
        else:
            index = self.params.index(msg.param_id)
        if index is None:
            self.counters.ignored += 1  # ArduPilot does not answer an unknown parameter
            return []
        return [self._param_value(index, link)]

    def _on_param_set(self, msg, link, src):
        if not self._for_us(msg.target_system, msg.target_component):
            return []
        result = self.params.set(msg.param_id, msg.param_value)
        if result is None:
            self.counters.ignored += 1  # unknown name: no answer, as ArduPilot
            log.debug("sysid %d: PARAM_SET of unknown parameter %r ignored", self.system_id,
                     msg.param_id)
            return []
        if not result.accepted:
            self.counters.bad_messages += 1
            self._announce(M.MAV_SEVERITY_WARNING, f"{result.name}: {result.reason}"[:50])
            return [self._param_value(result.index, link)]
        log.info("sysid %d: %s = %g", self.system_id, result.name, result.value)
        self._aircraft = self._aircraft_from_params()
        return [self._param_value(result.index, None)]  # PARAM_VALUE to every link

    def _on_mission_request_list(self, msg, link, src):
        if not self._for_us(msg.target_system, msg.target_component):
            return []
        return [Outgoing(M.MAVLink_mission_count_message(src[0], src[1], 0, msg.mission_type),
                         link)]

    def _on_mission_count(self, msg, link, src):
        if not self._for_us(msg.target_system, msg.target_component):
            return []
        result = M.MAV_MISSION_ACCEPTED if msg.count == 0 else M.MAV_MISSION_UNSUPPORTED
        return [Outgoing(M.MAVLink_mission_ack_message(src[0], src[1], result,
                                                       msg.mission_type), link)]

    def _on_mission_clear_all(self, msg, link, src):
        if not self._for_us(msg.target_system, msg.target_component):
            return []
        return [Outgoing(M.MAVLink_mission_ack_message(src[0], src[1], M.MAV_MISSION_ACCEPTED,
                                                       msg.mission_type), link)]

    def _on_timesync(self, msg, link, src):
        if msg.tc1 != 0:
            return []  # a reply to someone else's request
        return [Outgoing(M.MAVLink_timesync_message(int(round(self.now_s * 1e9)), msg.ts1),
                         link)]
