"""The PX4 fixed-wing profile: custom modes, OFFBOARD setpoints, offboard loss, geofence.

Modes (`Px4Mode`, custom_mode as protocol.px4_offboard packs it). The stand-in has no RC,
so the modes that need manual control (MANUAL, ALTCTL, POSCTL, STABILIZED, ACRO) are
refused, as PX4 refuses a mode whose requirements fail; AUTO_MISSION has no mission.
What it flies:

    AUTO_LOITER (Hold)  circles where it was entered (at start: through the start point),
                        radius NAV_LOITER_RAD, TECS holding altitude and airspeed (Eq. 18)
    AUTO_RTL            flies home and circles it
    OFFBOARD            the offboard setpoints below

OFFBOARD is entered only while the offboard signal is fresh (now - last signal <=
COM_OF_LOSS_T; mode requirement mode_req_offboard_signal), else the request is
TEMPORARILY_REJECTED (Commander.cpp, VEHICLE_CMD_DO_SET_MODE). SET_MODE is answered with
the COMMAND_ACK of MAV_CMD_DO_SET_MODE, into which PX4's receiver converts it.

Offboard setpoints (mavlink_receiver.cpp, offboard.md "Fixed-wing"):
* SET_ATTITUDE_TARGET, attitude with thrust: the roll and pitch are tracked with FW_R_TC
  and FW_P_TC, the thrust drives the point-mass model of `offboard_flight` (TECS is off);
* SET_ATTITUDE_TARGET, body rates with thrust: the rate controller only, roll and pitch
  integrate the rates, a yaw rate with wings level skids (`offboard_flight`);
* SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT position setpoints: the position controller
  (TECS on) loiters around the point (type 12288; any other type flies there and then
  loiters, a simplification of PX4's path following) at its altitude.
A setpoint without thrust (THROTTLE_IGNORE) is taken with thrust 0 and refreshes the
offboard signal in release "1.16"; in release "main" (after PR #27627) it is ignored
entirely, so it neither keeps nor enables OFFBOARD.

Offboard loss (failsafe/failsafe.cpp, fromOffboardLossActParam): COM_OF_LOSS_T after the
last signal, COM_OBL_RC_ACT: 3 return, 5 hold; 0-2 (position, altitude, stabilized) need
RC, so without it NAV_RCL_ACT decides (1 hold, 2 return). Data link loss (NAV_DLL_ACT,
off by default): COM_DL_LOSS_T after the last heartbeat of type MAV_TYPE_GCS, once one
was seen. Geofence (navigator/geofence.cpp, GF_ACTION: 0 none, 1 warning, 2 hold,
3 return): the uploaded polygons, GF_MAX_HOR_DIST about home, GF_MAX_VER_DIST above home.
"""

from __future__ import annotations

import enum
import logging
import math

from protocol.errors import MessageError
from protocol.geodesy import enu_from_geodetic
from protocol.mavlink_commands import mavlink2
from protocol.px4_offboard import LOITER_SETPOINT_TYPE, PX4_MODES, decode_attitude_target
from protocol.telemetry import wrap_pi
from sitl_sim.autopilot import offboard_flight as of
from sitl_sim.autopilot import streams
from sitl_sim.autopilot.aircraft import AircraftCommand, AircraftParams
from sitl_sim.autopilot.base import AutopilotBase, AutopilotConfig, Outgoing
from sitl_sim.autopilot.fence import ALT_MAX, CIRCLE, POLYGON, FenceLimits
from sitl_sim.autopilot.guidance import CLOCKWISE, orbit_turn_rate
from sitl_sim.autopilot.param_sets import px4_specs
from sitl_sim.autopilot.parameters import BYTEWISE, wind_enu_from_speed_dir

__all__ = ["Px4Mode", "Px4Autopilot", "px4_base_mode"]

log = logging.getLogger(__name__)
M = mavlink2

Px4Mode = enum.IntEnum("Px4Mode", PX4_MODES)
Px4Mode.__doc__ = "PX4 custom modes (HEARTBEAT.custom_mode)."
FLOWN = frozenset({Px4Mode.AUTO_LOITER, Px4Mode.AUTO_RTL, Px4Mode.OFFBOARD})
_AUTO_LIKE = frozenset({Px4Mode.AUTO_LOITER, Px4Mode.AUTO_RTL, Px4Mode.AUTO_MISSION,
                        Px4Mode.AUTO_TAKEOFF, Px4Mode.AUTO_LAND, Px4Mode.AUTO_READY,
                        Px4Mode.OFFBOARD})
_VERSIONS = {"main": (1 << 24) | (17 << 16) | (0 << 8) | M.FIRMWARE_VERSION_TYPE_DEV,
             "1.16": (1 << 24) | (16 << 16) | (2 << 8) | M.FIRMWARE_VERSION_TYPE_OFFICIAL}
_PX4_CAPABILITIES = (
    M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | M.MAV_PROTOCOL_CAPABILITY_MISSION_FENCE | M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT)


def px4_base_mode(mode: int, armed: bool) -> int:
    """HEARTBEAT.base_mode as PX4 sets it (commander get_mavlink_mode_state)."""
    flags = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if mode in _AUTO_LIKE:
        flags |= (M.MAV_MODE_FLAG_AUTO_ENABLED | M.MAV_MODE_FLAG_STABILIZE_ENABLED
                  | M.MAV_MODE_FLAG_GUIDED_ENABLED)
    if armed:
        flags |= M.MAV_MODE_FLAG_SAFETY_ARMED
    return flags


class Px4Autopilot(AutopilotBase):
    """One simulated PX4 fixed wing (module docstring)."""

    profile = "px4"
    autopilot_type = M.MAV_AUTOPILOT_PX4
    banner = "relay-sitl PX4 fixed-wing stand-in"
    stream_rates_hz = streams.PX4_RATES_HZ
    capabilities = _PX4_CAPABILITIES

    def __init__(self, config: AutopilotConfig) -> None:
        if config.profile != "px4":
            raise ValueError(f"profile: Px4Autopilot needs profile 'px4', got {config.profile!r}")
        self.mode = Px4Mode.AUTO_LOITER if config.initial_mode is None else \
            Px4Mode(int(config.initial_mode))
        if self.mode not in FLOWN - {Px4Mode.OFFBOARD}:
            raise ValueError(f"initial_mode: must be AUTO_LOITER or AUTO_RTL, got {self.mode!r}")
        self.flight_sw_version = _VERSIONS[config.release_name]
        trim = of.FlightParams().thrust_trim
        super().__init__(config, px4_specs(config.system_id, config.fleet, config.sitl,
                                           thrust_trim=trim), BYTEWISE)
        x0, y0, _ = config.start_enu_m
        radius = self._loiter_radius_m()
        psi = config.start_heading_rad
        self._orbit_centre = (x0 + radius * math.sin(psi), y0 - radius * math.cos(psi))
        if self.mode == Px4Mode.AUTO_RTL:
            self._orbit_centre = self.home_enu_m[:2]
        self._signal_s = -math.inf  # last offboard signal
        self._setpoint = None  # the latest offboard setpoint (Px4Setpoint) or a position
        self._position_sp: tuple[float, float, bool] | None = None  # (x, y, loiter)
        self._flight: of.FlightState | None = None  # while attitude / rates are flown
        self._gcs_seen_s: float | None = None
        self._dl_lost = False
        self._fence_triggered = False
        self._last_thrust = 0.5

    # -- views ----------------------------------------------------------------------------
    @property
    def orbit_centre_enu_m(self) -> tuple[float, float]:
        return self._orbit_centre

    @property
    def flight(self) -> of.FlightState | None:
        return self._flight

    @property
    def offboard_signal_s(self) -> float:
        return self._signal_s

    def _mode_name(self) -> str:
        return self.mode.name

    def _base_mode(self) -> int:
        return px4_base_mode(self.mode, self.armed)

    def _custom_mode(self) -> int:
        return int(self.mode)

    def _loiter_radius_m(self) -> float:
        return max(self.params["NAV_LOITER_RAD"], self._aircraft.loiter_radius_m)

    def _aircraft_from_params(self) -> AircraftParams:
        p = self.params
        return AircraftParams(
            airspeed_m_s=p["FW_AIRSPD_TRIM"], tau_s=p["FW_R_TC"],
            max_turn_rate_rad_s=self.config.fleet.max_turn_rate_rad_s,
            max_climb_rate_m_s=p["FW_T_CLMB_MAX"],
            wind_enu_m_s=wind_enu_from_speed_dir(p["SIM_WIND_SPD"], p["SIM_WIND_DIR"]))

    def flight_params(self) -> of.FlightParams:
        """The offboard flight model's parameters (from the parameters and the wind)."""
        return self._from_params(self._flight_params_from_params)

    def _flight_params_from_params(self) -> of.FlightParams:
        p = self.params
        return of.FlightParams(
            trim_airspeed_m_s=p["FW_AIRSPD_TRIM"], thrust_trim=p["FW_THR_TRIM"],
            roll_tau_s=p["FW_R_TC"], pitch_tau_s=p["FW_P_TC"],
            roll_limit_rad=math.radians(p["FW_R_LIM"]),
            pitch_max_rad=math.radians(p["FW_P_LIM_MAX"]),
            pitch_min_rad=math.radians(min(p["FW_P_LIM_MIN"], -0.1)),
            wind_enu_m_s=self._aircraft.wind_enu_m_s)

    def _flight_view(self) -> tuple:
        f = self._flight
        if f is None:
            return super()._flight_view()
        return (f.pos_enu_m, of.attitude(f), of.ground_velocity_enu_m_s(f, self.flight_params()),
                f.airspeed_m_s, f.on_ground, round(100 * self._last_thrust))

    # -- flight ---------------------------------------------------------------------------
    def _attitude_control(self) -> bool:
        sp = self._setpoint
        return self.mode == Px4Mode.OFFBOARD and sp is not None and self._position_sp is None

    def _physics_step(self) -> None:
        if not self._attitude_control():
            if self._flight is not None:  # back to TECS: hold the altitude reached
                self._flight = None
                self.target_alt_m = self.state.z_m
            super()._physics_step()
            return
        params = self.flight_params()
        if self._flight is None:
            self._flight = of.from_kinematic(self.state, self._aircraft, params)
        sp = self._setpoint
        thrust = 0.0 if sp.thrust is None or not self.armed else sp.thrust
        self._last_thrust = thrust
        if sp.kind == "attitude":
            demand = of.AttitudeDemand(sp.roll_rad, sp.pitch_rad, thrust)
        else:
            demand = of.RateDemand(sp.roll_rate_rad_s, sp.pitch_rate_rad_s, sp.yaw_rate_rad_s,
                                   thrust)
        self._flight = of.step(self._flight, demand, self._dt_s, params)
        self.state = of.to_kinematic(self._flight)

    def _control(self) -> AircraftCommand:
        radius = self._loiter_radius_m()
        if self.mode == Px4Mode.OFFBOARD and self._position_sp is not None:
            x, y, loiter = self._position_sp
            d = math.hypot(x - self.state.x_m, y - self.state.y_m)
            if loiter or d <= radius:
                u = orbit_turn_rate(self.state, (x, y), radius, CLOCKWISE, self._aircraft,
                                    self.config.orbit)
            else:  # head for the point
                bearing = math.atan2(y - self.state.y_m, x - self.state.x_m)
                u = self.config.orbit.k_course_1_s * wrap_pi(bearing - self.state.heading_rad)
        else:
            u = orbit_turn_rate(self.state, self._orbit_centre, radius, CLOCKWISE,
                                self._aircraft, self.config.orbit)
        return AircraftCommand(u, self.target_alt_m, self.armed)  # motor_on: armed

    # -- failsafes and fence ----------------------------------------------------------------
    def _after_step(self) -> None:
        now = self.now_s
        if self.mode == Px4Mode.OFFBOARD and now - self._signal_s > self.params["COM_OF_LOSS_T"]:
            act = int(self.params["COM_OBL_RC_ACT"])
            if act in (0, 1, 2):  # need RC; there is none: the RC loss action
                act = 5 if int(self.params["NAV_RCL_ACT"]) == 1 else 3
            mode = Px4Mode.AUTO_RTL if act == 3 else Px4Mode.AUTO_LOITER
            log.warning("sysid %d: offboard signal lost for %.2f s: %s", self.system_id,
                        now - self._signal_s, mode.name)
            self._announce(M.MAV_SEVERITY_CRITICAL, f"Failsafe: offboard lost, {mode.name}")
            self._set_mode(mode, "offboard loss")
        dll = int(self.params["NAV_DLL_ACT"])
        if self._gcs_seen_s is not None and dll and not self._dl_lost and \
                now - self._gcs_seen_s > self.params["COM_DL_LOSS_T"]:
            self._dl_lost = True
            mode = Px4Mode.AUTO_LOITER if dll == 1 else Px4Mode.AUTO_RTL
            self._announce(M.MAV_SEVERITY_CRITICAL, f"Failsafe: data link lost, {mode.name}")
            self._set_mode(mode, "data link loss")
        self._check_fence()

    def _note_heartbeat(self, msg, src) -> None:
        if msg.type == M.MAV_TYPE_GCS:
            self._gcs_seen_s = self.now_s
            self._dl_lost = False

    def _fence_limits_from_params(self) -> FenceLimits:
        p = self.params
        if int(p["GF_ACTION"]) == 0:
            return FenceLimits()
        return FenceLimits(polygons=True,
                           alt_max_m=p["GF_MAX_VER_DIST"] if p["GF_MAX_VER_DIST"] > 0 else None,
                           radius_m=p["GF_MAX_HOR_DIST"] if p["GF_MAX_HOR_DIST"] > 0 else None)

    def _fence_report(self) -> streams.FenceReport:
        f = self.fence
        lim = self._fence_limits()
        present = f.has_polygons or lim.alt_max_m is not None or lim.radius_m is not None
        kind = M.FENCE_BREACH_NONE
        if f.breaches & ALT_MAX:
            kind = M.FENCE_BREACH_MAXALT
        if f.breaches & (CIRCLE | POLYGON):
            kind = M.FENCE_BREACH_BOUNDARY
        return streams.FenceReport(present=present, enabled=int(self.params["GF_ACTION"]) > 1,
                                   breached=bool(f.breaches), streaming=present,
                                   breach_count=f.breach_count, breach_type=kind,
                                   breach_time_ms=int(round(f.breach_time_s * 1000)))

    def _check_fence(self) -> None:
        fresh = self.fence.check(self.state.pos_enu_m, self.home_enu_m, self._fence_limits(),
                                 self.now_s)
        if not self.fence.breaches:
            self._fence_triggered = False
            return
        if not fresh or self._fence_triggered or self.state.on_ground:
            return
        self._fence_triggered = True
        action = int(self.params["GF_ACTION"])
        log.warning("sysid %d: geofence violation, GF_ACTION %d", self.system_id, action)
        self._announce(M.MAV_SEVERITY_CRITICAL, "Geofence violation")
        if action == 2:
            self._set_mode(Px4Mode.AUTO_LOITER, "geofence")
        elif action == 3:
            self._set_mode(Px4Mode.AUTO_RTL, "geofence")

    def _set_mode(self, mode, reason: str) -> bool:
        if mode not in FLOWN:
            return False
        if mode == Px4Mode.OFFBOARD and self.now_s - self._signal_s > \
                self.params["COM_OF_LOSS_T"]:
            return False  # mode_req_offboard_signal
        if mode == self.mode:
            return True
        if mode == Px4Mode.AUTO_LOITER:
            self._orbit_centre = (self.state.x_m, self.state.y_m)
        elif mode == Px4Mode.AUTO_RTL:
            self._orbit_centre = self.home_enu_m[:2]
        if self.mode == Px4Mode.OFFBOARD:
            self.target_alt_m = self.state.z_m
        self._switch_mode(mode, reason)
        return True

    # -- input ----------------------------------------------------------------------------
    def _on_set_attitude_target(self, msg, link, src):
        if not self._for_us(msg.target_system, msg.target_component):
            return []
        sp = decode_attitude_target(msg)
        if sp is None or (sp.thrust is None and self.release == "main"):
            self.counters.ignored += 1  # no setpoint; after PR #27627 none without thrust
            return []
        self._signal_s = self.now_s
        self._setpoint = sp
        self._position_sp = None
        self.counters.turn_commands += 1
        return []

    def _position_setpoint(self, x: float, y: float, z: float, type_mask: int) -> None:
        if not all(math.isfinite(c) for c in (x, y, z)):
            raise MessageError("SET_POSITION_TARGET", "position not finite")
        self._signal_s = self.now_s
        self._setpoint = None
        self._position_sp = (x, y, (type_mask & LOITER_SETPOINT_TYPE) == LOITER_SETPOINT_TYPE)
        if z > 0:
            self.target_alt_m = z
        self.counters.turn_commands += 1

    def _on_set_position_target_local_ned(self, msg, link, src):
        if not self._for_us(msg.target_system, msg.target_component):
            return []
        if msg.coordinate_frame != M.MAV_FRAME_LOCAL_NED or \
                msg.type_mask & M.POSITION_TARGET_TYPEMASK_X_IGNORE:
            self.counters.ignored += 1  # fixed wing needs a position in the local frame
            return []
        hx, hy, _ = self.home_enu_m  # the local origin is home
        self._position_setpoint(hx + msg.y, hy + msg.x, -msg.z, msg.type_mask)
        return []

    def _on_set_position_target_global_int(self, msg, link, src):
        if not self._for_us(msg.target_system, msg.target_component):
            return []
        if msg.type_mask & M.POSITION_TARGET_TYPEMASK_X_IGNORE:
            self.counters.ignored += 1
            return []
        if msg.coordinate_frame == M.MAV_FRAME_GLOBAL_INT:
            alt = msg.alt
        elif msg.coordinate_frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                      M.MAV_FRAME_GLOBAL_TERRAIN_ALT_INT):
            alt = self.home_geodetic[2] + msg.alt
        else:
            self.counters.ignored += 1
            return []
        e, n, u = enu_from_geodetic(msg.lat_int * 1e-7, msg.lon_int * 1e-7, alt,
                                    self.config.origin)
        self._position_setpoint(float(e), float(n), float(u), msg.type_mask)
        return []

    def _on_set_mode(self, msg, link, src):
        if not self._for_us(msg.target_system):
            return []
        main, sub = (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF
        result = self._mode_command(msg.base_mode, main, sub)
        return [self._ack(M.MAV_CMD_DO_SET_MODE, result, src, link)]

    def _mode_command(self, base: float, main: float, sub: float) -> int:
        if not int(base) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            # Base-mode flags: only AUTO maps to a mode here (AUTO_MISSION: no mission).
            return M.MAV_RESULT_TEMPORARILY_REJECTED if int(base) & \
                M.MAV_MODE_FLAG_AUTO_ENABLED else M.MAV_RESULT_ACCEPTED
        main_i, sub_i = int(main), int(sub)
        custom = (main_i << 16) | ((sub_i if main_i == 4 else 0) << 24)
        if main_i == 4 and sub_i == 0:
            custom = int(Px4Mode.AUTO_MISSION)
        try:
            mode = Px4Mode(custom)
        except ValueError:
            return M.MAV_RESULT_TEMPORARILY_REJECTED
        return M.MAV_RESULT_ACCEPTED if self._set_mode(mode, "mode command") \
            else M.MAV_RESULT_TEMPORARILY_REJECTED

    def _run_command(self, command: int, p: tuple[float, ...], link: int, src,
                     extra: list[Outgoing], frame: int | None) -> int:
        if command == M.MAV_CMD_DO_SET_MODE:
            return self._mode_command(p[0], p[1], p[2])
        if command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return M.MAV_RESULT_ACCEPTED if self._set_mode(Px4Mode.AUTO_RTL, "RTL command") \
                else M.MAV_RESULT_TEMPORARILY_REJECTED
        if command == M.MAV_CMD_DO_REPOSITION:
            return self._reposition(p, frame)
        if command == M.MAV_CMD_NAV_LOITER_UNLIM:
            return M.MAV_RESULT_UNSUPPORTED
        return self._common_command(command, p, link, extra)

    def _reposition(self, p: tuple[float, ...], frame: int | None) -> int:
        """Commander: with param2 bit 0 switch to AUTO_LOITER; the navigator then loiters
        at the point (x, y degE7 from COMMAND_INT, param5/6 degrees from COMMAND_LONG)."""
        lat, lon = (p[4] * 1e-7, p[5] * 1e-7) if frame is not None else (p[4], p[5])
        if not (math.isfinite(lat) and math.isfinite(lon) and -90 <= lat <= 90):
            return M.MAV_RESULT_DENIED
        if math.isfinite(p[1]) and int(p[1]) & 1:
            if not self._set_mode(Px4Mode.AUTO_LOITER, "DO_REPOSITION"):
                return M.MAV_RESULT_TEMPORARILY_REJECTED
        if self.mode == Px4Mode.AUTO_LOITER:
            e, n, _ = enu_from_geodetic(lat, lon, self.home_geodetic[2], self.config.origin)
            self._orbit_centre = (float(e), float(n))
        return M.MAV_RESULT_ACCEPTED
