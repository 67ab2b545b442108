"""What both autopilot profiles share: the physics grid, the streams, parameters, the
fence transfers and the checked message dispatch. Pure (no sockets, no clock).

`AutopilotBase.handle(msg, link)` takes one parsed message received on link ``link`` and
returns the messages to send; `AutopilotBase.advance(now_s)` runs the physics on its
fixed grid (t_k = k / rate_hz, rate_hz >= 50) up to the simulated time ``now_s`` and
returns the streamed telemetry and any announcements. A message is handled at the time
of the last physics step. Each `Outgoing` names the link to send on, or None for all.

Per physics step, from t_(k-1) to t_k, the profile (`autopilot.Autopilot` for ArduPlane,
`px4.Px4Autopilot`) flies its flight model (`_physics_step`), then checks its failsafes
and its geofence at t_k (`_after_step`), and the streams due at t_k are built from the
state at t_k, per link.

Bad input never raises: BAD_DATA frames (garbage, bad CRC), unknown message ids,
messages with invalid content and messages addressed to other systems are counted in
`Counters` and dropped. Every COMMAND_LONG / COMMAND_INT addressed to this vehicle is
answered by a COMMAND_ACK, MAV_RESULT_UNSUPPORTED for the commands not handled. Frames
the shell rejected before parsing them into a message (a datagram cut inside a frame,
and with MAVLink 2 signing the unsigned, MAVLink 1, wrongly signed, replayed and stale
frames of `protocol.mavlink_input`) are counted by `note_rejected` and never handled:
in particular a rejected HEARTBEAT does not count for any failsafe.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import NamedTuple

from protocol.errors import MessageError, ProtocolError
from protocol.mavlink_commands import FORCE_ARM_DISARM_MAGIC, mavlink2
from sitl_sim.autopilot import streams
from sitl_sim.autopilot.aircraft import (
    AircraftCommand,
    AircraftParams,
    AircraftState,
    attitude,
    ground_velocity_enu_m_s,
    step,
)
from sitl_sim.autopilot.config import PROFILES, AutopilotConfig
from sitl_sim.autopilot.fence import FenceLimits, Geofence
from sitl_sim.autopilot.parameters import ParamSpec, ParamTable

__all__ = ["PROFILES", "AutopilotConfig", "Outgoing", "Counters", "AutopilotBase"]

log = logging.getLogger(__name__)
M = mavlink2
class Outgoing(NamedTuple):  # a tuple: several are built every tenth of a second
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
    turn_commands: int = 0  # accepted turn commands / offboard setpoints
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
        return sum(self.__dict__.values()) - self.received

    @property
    def rejected(self) -> int:
        """Frames refused by signing."""
        return self.unsigned + self.mavlink1 + self.bad_signature + self.replayed + self.stale

    def as_dict(self) -> dict[str, int]:
        return dict(self.__dict__)


class AutopilotBase:
    """The machinery of one simulated autopilot; profiles fill in modes and control."""

    profile = ""
    autopilot_type = M.MAV_AUTOPILOT_ARDUPILOTMEGA
    flight_sw_version = streams.FLIGHT_SW_VERSION
    capabilities = streams.CAPABILITIES
    banner = "relay-sitl"
    stream_rates_hz = streams.DEFAULT_RATES_HZ

    def __init__(self, config: AutopilotConfig, specs: tuple[ParamSpec, ...],
                 encoding: str) -> None:
        self.config = config
        self.system_id = config.system_id
        self.component_id = config.component_id
        self.release = config.release_name
        self.params = ParamTable(specs, encoding)
        self.counters = Counters()
        self._rate_hz = float(config.sitl.rate_hz)
        self._dt_s = 1.0 / self._rate_hz
        self._k = 0  # physics step index; now_s = k / rate_hz
        x0, y0, z0 = config.start_enu_m
        self.state = AircraftState(x0, y0, z0, config.start_heading_rad)
        self.home_enu_m = (x0, y0, 0.0)
        self.home_geodetic = streams.geodetic(self.home_enu_m, config.origin)
        self.target_alt_m = z0
        self.armed = True
        self.fence = Geofence(config.origin)
        self._derived: dict = {}  # build method -> its value, see `_from_params`
        self._derived_version = self.params.version
        self._aircraft = self._aircraft_from_params()
        self._schedules = [streams.StreamSchedule(0.0, self.stream_rates_hz)
                           for _ in range(config.n_links)]
        self._pending: list[Outgoing] = []

    # -- profile hooks ------------------------------------------------------------------
    def _aircraft_from_params(self) -> AircraftParams:
        raise NotImplementedError

    def _control(self) -> AircraftCommand:
        raise NotImplementedError

    def _after_step(self) -> None:
        """Failsafes and the fence at the new step time."""

    def _base_mode(self) -> int:
        raise NotImplementedError

    def _custom_mode(self) -> int:
        raise NotImplementedError

    def _fence_limits_from_params(self) -> FenceLimits:
        return FenceLimits()

    def _fence_report(self) -> streams.FenceReport | None:
        return None

    def _note_heartbeat(self, msg, src) -> None:
        """A HEARTBEAT from another system or component arrived."""

    def _run_command(self, command: int, p: tuple[float, ...], link: int, src,
                     extra: list[Outgoing], frame: int | None) -> int:
        return self._common_command(command, p, link, extra)

    def _on_params_changed(self) -> None:
        self._aircraft = self._aircraft_from_params()
        self._derived.clear()  # some derive from the aircraft too

    # -- values derived from the parameters ---------------------------------------------
    def _from_params(self, build):
        """``build()``, a value computed from the parameters alone, built once per version
        of the parameter table rather than at every step: any accepted set, by PARAM_SET
        or otherwise, bumps the version, so the next use sees the new value exactly as
        if it were rebuilt every time."""
        if self._derived_version != self.params.version:
            self._derived.clear()
            self._derived_version = self.params.version
        try:
            return self._derived[build]
        except KeyError:
            value = self._derived[build] = build()
            return value

    def _fence_limits(self) -> FenceLimits:
        """What the parameters switch on of the fence."""
        return self._from_params(self._fence_limits_from_params)

    # -- read-only views ------------------------------------------------------------------
    @property
    def now_s(self) -> float:
        return self._k / self._rate_hz

    @property
    def dt_s(self) -> float:
        return self._dt_s

    @property
    def aircraft(self) -> AircraftParams:
        return self._aircraft

    def stream_interval_s(self, message_id: int, link: int = 0) -> float | None:
        return self._schedules[link].interval_s(message_id)

    def _flight_view(self) -> tuple:
        """(pos, attitude, ground velocity, airspeed, on_ground, throttle %) now."""
        s, a = self.state, self._aircraft
        vu = s.climb_rate_m_s
        # Throttle for show: cruise at 50 %, more in a climb.
        throttle = max(0, min(100, round(50 + 50 * vu / a.max_climb_rate_m_s)))
        return (s.pos_enu_m, attitude(s, a), ground_velocity_enu_m_s(s, a),
                0.0 if s.on_ground else a.airspeed_m_s, s.on_ground, throttle)

    def snapshot(self) -> streams.VehicleSnapshot:
        pos, att, vel, airspeed, on_ground, throttle = self._flight_view()
        status = M.MAV_STATE_ACTIVE if self.armed or not on_ground else M.MAV_STATE_STANDBY
        return streams.VehicleSnapshot(
            time_s=self.now_s, pos_enu_m=pos, attitude=att, vel_enu_m_s=vel,
            airspeed_m_s=airspeed, on_ground=on_ground, origin=self.config.origin,
            home_enu_m=self.home_enu_m, home_geodetic=self.home_geodetic,
            base_mode=self._base_mode(), custom_mode=self._custom_mode(), armed=self.armed,
            system_id=self.system_id, autopilot=self.autopilot_type, system_status=status,
            errors_comm=self.counters.errors, throttle_pct=throttle,
            wind_enu_m_s=self._aircraft.wind_enu_m_s, fence=self._fence_report(),
            flight_sw_version=self.flight_sw_version, capabilities=self.capabilities)

    # -- time -----------------------------------------------------------------------------
    def startup(self) -> list[Outgoing]:
        """The banner and a first heartbeat, to send when the links open."""
        log.info("sysid %d: %s %s, %s at ENU (%.1f, %.1f, %.1f) m, heading %.3f rad, %d "
                 "link(s)", self.system_id, self.profile, self.release, self._mode_name(),
                 *self.state.pos_enu_m, self.state.heading_rad, self.config.n_links)
        self._announce(M.MAV_SEVERITY_INFO, f"{self.banner}, sysid {self.system_id}")
        self._heartbeat_now()
        return self._take_pending()

    def _mode_name(self) -> str:
        return str(self._custom_mode())

    def advance(self, now_s: float) -> list[Outgoing]:
        """Step the physics up to simulated time ``now_s``; the messages to send."""
        target_k = math.floor(now_s * self._rate_hz + 1e-9)
        out = self._take_pending()
        transfer = self.fence.transfer
        while self._k < target_k:
            self._physics_step()
            self._k += 1
            self._after_step()
            if transfer.receiving:  # an upload's re-sent requests and timeout
                for reply in transfer.poll(self.now_s):
                    self._pending.append(Outgoing(reply.msg, reply.link))
            if transfer.announcements:
                self._fence_announcements()
            if self._pending:
                out.extend(self._take_pending())
            streamed = self._due_streams()
            if streamed:
                out.extend(streamed)
        return out

    def _physics_step(self) -> None:
        self.state = step(self.state, self._control(), self._dt_s, self._aircraft)

    def _due_streams(self) -> list[Outgoing]:
        out: list[Outgoing] = []
        snap = None
        now = self.now_s
        for link, schedule in enumerate(self._schedules):
            for mid in schedule.due(now):
                if snap is None:
                    snap = self.snapshot()
                msg = streams.build(mid, snap)
                if msg is not None:
                    out.append(Outgoing(msg, link))
        return out

    def _take_pending(self) -> list[Outgoing]:
        out, self._pending = self._pending, []
        return out

    def _switch_mode(self, mode, reason: str) -> None:
        """Enter ``mode`` (already checked): logged, and announced at once by a HEARTBEAT."""
        log.info("sysid %d: mode %s -> %s (%s) at t=%.2f s", self.system_id, self.mode.name,
                 mode.name, reason, self.now_s)
        self.mode = mode
        self._heartbeat_now()

    def _heartbeat_now(self) -> None:
        self._pending.append(Outgoing(streams.build(streams.HEARTBEAT, self.snapshot())))

    def _announce(self, severity: int, text: str) -> None:
        self._pending.append(Outgoing(streams.statustext(severity, text)))

    def _fence_announcements(self) -> None:
        texts = self.fence.transfer.announcements
        while texts:
            self._announce(M.MAV_SEVERITY_WARNING, texts.pop(0))

    # -- input ----------------------------------------------------------------------------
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
        self._fence_announcements()
        return replies + self._take_pending()

    def _for_us(self, target_system: int, target_component: int | None = None) -> bool:
        ok = target_system in (0, self.system_id) and (
            target_component is None or target_component in (0, self.component_id))
        if not ok:
            self.counters.not_for_us += 1
        return ok

    def _on_heartbeat(self, msg, link, src):
        self._note_heartbeat(msg, src)
        return []

    def _on_command_long(self, msg, link, src):
        if not self._for_us(msg.target_system, msg.target_component):
            return []
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6,
                  msg.param7)
        return self._command(msg.command, params, link, src, None)

    def _on_command_int(self, msg, link, src):
        if not self._for_us(msg.target_system, msg.target_component):
            return []
        params = (msg.param1, msg.param2, msg.param3, msg.param4, float(msg.x), float(msg.y),
                  msg.z)
        return self._command(msg.command, params, link, src, msg.frame)

    def _ack(self, command: int, result: int, src, link: int) -> Outgoing:
        return Outgoing(M.MAVLink_command_ack_message(command, result, 0, 0, src[0], src[1]),
                        link)

    def _command(self, command: int, p: tuple[float, ...], link: int, src,
                 frame: int | None) -> list[Outgoing]:
        extra: list[Outgoing] = []
        try:
            result = self._run_command(command, p, link, src, extra, frame)
        except (ValueError, OverflowError):  # NaN or absurd parameters
            self.counters.bad_messages += 1
            result, extra = M.MAV_RESULT_DENIED, []
        return [self._ack(command, result, src, link)] + extra

    def _common_command(self, command: int, p: tuple[float, ...], link: int,
                        extra: list[Outgoing]) -> int:
        if command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            return self._arm_disarm(p[0], p[1])
        if command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_message_interval(int(p[0]), p[1], link)
        if command == M.MAV_CMD_GET_MESSAGE_INTERVAL:
            mid = int(p[0])
            schedule = self._schedules[link]
            interval = schedule.interval_s(mid)
            if not schedule.streamable(mid):
                interval_us = 0  # not available
            else:
                interval_us = -1 if interval is None else int(round(interval * 1e6))
            extra.append(Outgoing(M.MAVLink_message_interval_message(mid, interval_us), link))
            return M.MAV_RESULT_ACCEPTED
        if command == M.MAV_CMD_REQUEST_MESSAGE:
            mid = int(p[0])
            msg = streams.build(mid, self.snapshot()) if mid in streams.BUILDABLE else None
            if msg is None:
                return M.MAV_RESULT_FAILED
            extra.append(Outgoing(msg, link))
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
                self._heartbeat_now()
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
            self._heartbeat_now()
        return M.MAV_RESULT_ACCEPTED

    def _set_message_interval(self, mid: int, interval_us: float, link: int) -> int:
        """As GCS_MAVLINK::set_message_interval: 0 default, -1 stop, below 1 ms 1 ms."""
        schedule = self._schedules[link]
        if not schedule.streamable(mid):
            return M.MAV_RESULT_FAILED
        if not math.isfinite(interval_us):
            return M.MAV_RESULT_DENIED
        us = int(interval_us)
        if us == 0:
            schedule.reset(mid, self.now_s)
        elif us == -1:
            schedule.set_interval(mid, None, self.now_s)
        else:
            schedule.set_interval(mid, min(max(us, 1000), 60_000_000) * 1e-6, self.now_s)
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
        schedule = self._schedules[link]
        for group in groups:
            for mid in group:
                if schedule.streamable(mid):
                    schedule.set_interval(mid, 1.0 / rate if rate > 0 else None, self.now_s)
        return []

    # -- parameters -----------------------------------------------------------------------
    def _param_value(self, index: int, link: int | None) -> Outgoing:
        spec = self.params.spec(index)
        return Outgoing(M.MAVLink_param_value_message(
            spec.name.encode("ascii"), self.params.wire_value(index), spec.param_type,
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
            self.counters.ignored += 1  # an unknown parameter is not answered
            return []
        return [self._param_value(index, link)]

    def _on_param_set(self, msg, link, src):
        if not self._for_us(msg.target_system, msg.target_component):
            return []
        value = self.params.from_wire(msg.param_id, msg.param_value, msg.param_type)
        result = self.params.set(msg.param_id, value)
        if result is None:
            self.counters.ignored += 1  # unknown name: no answer, as ArduPilot and PX4
            log.debug("sysid %d: PARAM_SET of unknown parameter %r ignored", self.system_id,
                      msg.param_id)
            return []
        if not result.accepted:
            self.counters.bad_messages += 1
            self._announce(M.MAV_SEVERITY_WARNING, f"{result.name}: {result.reason}"[:50])
            return [self._param_value(result.index, link)]
        log.info("sysid %d: %s = %g", self.system_id, result.name, result.value)
        self._on_params_changed()
        return [self._param_value(result.index, None)]  # PARAM_VALUE to every link

    # -- mission protocol: the fence is stored, missions and rally points are empty -------
    def _mission(self, msg, link, src, fence, empty_result: int | None):
        """The fence transfer's replies (``fence()``) for MAV_MISSION_TYPE_FENCE; missions
        and rally points are always empty: MISSION_ACK ``empty_result`` (None: a count 0)."""
        if not self._for_us(msg.target_system, msg.target_component):
            return []
        if msg.mission_type == M.MAV_MISSION_TYPE_FENCE:
            return [Outgoing(r.msg, r.link) for r in fence()]
        if empty_result is None:
            return [Outgoing(M.MAVLink_mission_count_message(src[0], src[1], 0,
                                                             msg.mission_type), link)]
        return [Outgoing(M.MAVLink_mission_ack_message(src[0], src[1], empty_result,
                                                       msg.mission_type), link)]

    def _on_mission_request_list(self, msg, link, src):
        t = self.fence.transfer
        return self._mission(msg, link, src, lambda: t.on_request_list(msg, link, src), None)

    def _on_mission_count(self, msg, link, src):
        t = self.fence.transfer
        result = M.MAV_MISSION_ACCEPTED if msg.count == 0 else M.MAV_MISSION_UNSUPPORTED
        return self._mission(msg, link, src, lambda: t.on_count(msg, link, src, self.now_s),
                             result)

    def _on_mission_item_int(self, msg, link, src):
        t = self.fence.transfer
        return self._mission(msg, link, src, lambda: t.on_item(msg, link, src, self.now_s),
                             M.MAV_MISSION_ERROR)

    def _on_mission_request_int(self, msg, link, src):
        t = self.fence.transfer
        return self._mission(msg, link, src, lambda: t.on_request(msg, link, src, False),
                             M.MAV_MISSION_INVALID_SEQUENCE)

    def _on_mission_request(self, msg, link, src):
        t = self.fence.transfer
        return self._mission(msg, link, src, lambda: t.on_request(msg, link, src, True),
                             M.MAV_MISSION_INVALID_SEQUENCE)

    def _on_mission_clear_all(self, msg, link, src):
        t = self.fence.transfer
        return self._mission(msg, link, src, lambda: t.on_clear_all(link, src),
                             M.MAV_MISSION_ACCEPTED)

    def _on_mission_ack(self, msg, link, src):
        return []  # a client's ack of a download: nothing to do

    def _on_timesync(self, msg, link, src):
        if msg.tc1 != 0:
            return []  # a reply to someone else's request
        return [Outgoing(M.MAVLink_timesync_message(int(round(self.now_s * 1e9)), msg.ts1),
                         link)]
