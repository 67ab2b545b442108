"""The ArduPlane profile: modes, GUIDED commands, failsafes and the fence, as ArduPlane.

Per physics step, from t_(k-1) to t_k (`base` runs the grid and the streams):
 1. the mode's guidance picks the turn-rate command u. GUIDED: the roll of the latest
    SET_ATTITUDE_TARGET while it is fresh (ArduPlane/mode_guided.cpp, ModeGuided::update:
    ``millis() - last_forced_rpy_ms.x < GUIDED_TIMEOUT``); otherwise, and before the
    first one, the loiter about the guided point, which ModeGuided::_enter sets to where
    GUIDED was entered (``set_guided_WP(current_loc)``) and MAV_CMD_DO_REPOSITION moves.
    LOITER / RTL / AUTO: `guidance.orbit_turn_rate`; MANUAL, STABILIZE, FBWA, FBWB,
    CRUISE: wings level, as with centred sticks and no RC;
 2. `aircraft.step` integrates Eq. 18 with the lag, the limit and the wind;
 3. at t_k:
    - the GUIDED timeout is no event at all: ArduPlane just stops forcing the roll and
      keeps loitering about its guided point, in GUIDED (custom_mode 15), without a
      STATUSTEXT. A release build without GUIDED_TIMEOUT (``release="4.5"``) uses 3 s;
    - the GCS failsafe (ArduPlane/system.cpp, check_long_failsafe): with FS_GCS_ENABL
      1 or 2 (3: in AUTO only), once t_k - t_gcs > FS_LONG_TIMEOUT, where t_gcs is the
      last HEARTBEAT from the ground station's system id (MAV_GCS_SYSID, SYSID_MYGCS in
      4.5; GCS_Common.cpp handle_heartbeat) and boot counts as one (system.cpp seeds it
      "so we don't trigger failsafe on slow startup"); a companion's heartbeat, with
      the vehicle's own system id, never counts. The action is ArduPlane/events.cpp's
      failsafe_long_on_event: in GUIDED / AUTO FS_LONG_ACTN 0 continues and 1 is RTL; in
      LOITER, CIRCLE and the manual modes both are RTL; in RTL nothing. "GCS Failsafe
      On: switched to <mode>"; "GCS Failsafe Cleared" when the GCS is heard again;
    - the fence (ArduPlane/fence.cpp, fence_check; `fence.Geofence`): on a new breach
      while flying, "Fence Breached" and FENCE_ACTION: 0 report only, 1 (and 8) RTL, 6 and
      7 GUIDED to the fence return point (home here, there are no return-point items)
      at the middle of the altitude band. Once breached, the action is not repeated in
      GUIDED or RTL (or when report-only) until the breach clears;
 4. the streams due at t_k are built from the state at t_k, per link.

SET_ATTITUDE_TARGET (ArduPlane/GCS_MAVLink_Plane.cpp, handle_set_attitude_target) is
obeyed in GUIDED only. ArduPlane inverts the mask and forces the roll of the quaternion
whenever the inverted mask keeps bit 0 or is exactly 0b10000000: the roll-only mask 198
is a bank command, and a body-rate mask such as 192 forces roll, pitch and yaw from the
quaternion, i.e. a wings-level command for the identity quaternion. Body rates are never
used. The forced roll becomes the turn rate omega = -g tan(phi) / v at v = AIRSPEED_CRUISE.

Command results, as ArduPilot answers: SET_MODE and DO_SET_MODE without
CUSTOM_MODE_ENABLED are DENIED, with a mode it cannot enter FAILED (GCS_Common.cpp,
_set_mode_common); DO_REPOSITION with a bad location DENIED, outside GUIDED without the
change-mode flag FAILED; anything not handled UNSUPPORTED. LOITER circles the point
where it was entered (at start: a circle through the start point, tangent to the start
heading), RTL and AUTO (whose mission is always empty) circle home, all clockwise at
radius AIRSPEED_CRUISE / omega_max. Home is the start point on the ground (z = 0).
"""

from __future__ import annotations

import logging
import math

from protocol.errors import MessageError
from protocol.geodesy import enu_from_geodetic
from protocol.mavlink_commands import PlaneMode, decode_turn_command, mavlink2
from sitl_sim.autopilot import streams
from sitl_sim.autopilot.aircraft import AircraftCommand, AircraftParams
from sitl_sim.autopilot.base import AutopilotBase, AutopilotConfig, Counters, Outgoing
from sitl_sim.autopilot.fence import ALT_MAX, ALT_MIN, CIRCLE, POLYGON, FenceLimits
from sitl_sim.autopilot.guidance import CLOCKWISE, orbit_turn_rate
from sitl_sim.autopilot.param_sets import ardupilot_specs, turn_rate_limit_rad_s
from sitl_sim.autopilot.parameters import C_CAST, wind_enu_from_speed_dir

__all__ = ["AutopilotConfig", "Outgoing", "Counters", "Autopilot", "SUPPORTED_MODES",
           "RELEASE_GUIDED_TIMEOUT_S"]

log = logging.getLogger(__name__)
M = mavlink2

SUPPORTED_MODES = frozenset({
    PlaneMode.MANUAL, PlaneMode.STABILIZE, PlaneMode.FBWA, PlaneMode.FBWB, PlaneMode.CRUISE,
    PlaneMode.AUTO, PlaneMode.RTL, PlaneMode.LOITER, PlaneMode.GUIDED,
})
_WINGS_LEVEL_MODES = frozenset({PlaneMode.MANUAL, PlaneMode.STABILIZE, PlaneMode.FBWA,
                                PlaneMode.FBWB, PlaneMode.CRUISE})
_GUIDED_MODES = frozenset({PlaneMode.GUIDED, PlaneMode.AVOID_ADSB})  # is_guided_mode()
RELEASE_GUIDED_TIMEOUT_S = 3.0  # the 3000 ms of ModeGuided::update before GUIDED_TIMEOUT
_FS_CONTINUE_MODES = frozenset({PlaneMode.GUIDED, PlaneMode.AUTO, PlaneMode.AVOID_ADSB})


class Autopilot(AutopilotBase):
    """One simulated ArduPlane: modes, GUIDED, failsafes, fence, parameters."""

    profile = "ardupilot"
    autopilot_type = M.MAV_AUTOPILOT_ARDUPILOTMEGA
    banner = "relay-sitl ArduPlane stand-in"

    def __init__(self, config: AutopilotConfig) -> None:
        if config.profile != "ardupilot":
            raise ValueError(f"profile: Autopilot is the ArduPlane profile, got "
                             f"{config.profile!r} (use sitl_sim.autopilot.make_autopilot)")
        specs = ardupilot_specs(config.system_id, config.fleet, config.sitl,
                                config.release_name)
        self.mode = PlaneMode.LOITER if config.initial_mode is None else config.initial_mode
        if self.mode not in SUPPORTED_MODES:
            raise ValueError(f"initial_mode: must be one of "
                             f"{sorted(m.name for m in SUPPORTED_MODES)}, got {self.mode!r}")
        super().__init__(config, specs, C_CAST)
        x0, y0, _ = config.start_enu_m
        radius = self._aircraft.loiter_radius_m
        psi = config.start_heading_rad
        # Clockwise circle through the start point, tangent to the start heading: its
        # centre lies one radius to the right, (sin psi, -cos psi).
        self._orbit_centre = (x0 + radius * math.sin(psi), y0 - radius * math.cos(psi))
        if self.mode in (PlaneMode.RTL, PlaneMode.AUTO):
            self._orbit_centre = self.home_enu_m[:2]
        self._turn = None  # the latest turn command (TurnCommand)
        self._turn_s = -math.inf  # when it came
        self._released = True  # the GUIDED timeout released the latest command (logged)
        self._guided_since_s = 0.0 if self.mode == PlaneMode.GUIDED else -math.inf
        self._gcs_seen_s = 0.0  # boot counts as seen (ArduPlane/system.cpp)
        self._gcs_failsafe = False
        self._fence_mode_reason = ""

    # -- views ---------------------------------------------------------------------------
    @property
    def orbit_centre_enu_m(self) -> tuple[float, float]:
        """Where the aircraft loiters now (in GUIDED: the guided point)."""
        return self._orbit_centre

    @property
    def guided_timeout_s(self) -> float:
        return self.params.get("GUIDED_TIMEOUT", RELEASE_GUIDED_TIMEOUT_S)

    @property
    def gcs_sysid(self) -> int:
        return int(self.params.get("MAV_GCS_SYSID") or self.params.get("SYSID_MYGCS"))

    @property
    def turn_command(self):
        """The turn command being obeyed now (GUIDED, while fresh), None if there is none."""
        if self.mode == PlaneMode.GUIDED and self._turn is not None and \
                self.now_s - self._turn_s <= self.guided_timeout_s + 1e-9:
            return self._turn
        return None

    def _mode_name(self) -> str:
        return self.mode.name

    def _base_mode(self) -> int:
        return streams.base_mode(self.mode, self.armed)

    def _custom_mode(self) -> int:
        return int(self.mode)

    def _aircraft_from_params(self) -> AircraftParams:
        p = self.params
        v = p["AIRSPEED_CRUISE"]
        return AircraftParams(
            airspeed_m_s=v, tau_s=p["RLL2SRV_TCONST"],
            max_turn_rate_rad_s=turn_rate_limit_rad_s(p["ROLL_LIMIT_DEG"], v),
            wind_enu_m_s=wind_enu_from_speed_dir(p["SIM_WIND_SPD"], p["SIM_WIND_DIR"]))

    # -- guidance, failsafes, fence -----------------------------------------------------------
    def _control(self) -> AircraftCommand:
        mode = self.mode
        turn = self.turn_command
        if turn is not None:
            u = turn.turn_rate_rad_s
        elif mode in _WINGS_LEVEL_MODES:
            u = 0.0
        else:  # LOITER, RTL, AUTO, GUIDED without a fresh command
            u = orbit_turn_rate(self.state, self._orbit_centre, self._aircraft.loiter_radius_m,
                                CLOCKWISE, self._aircraft, self.config.orbit)
        return AircraftCommand(u, self.target_alt_m, self.armed)  # motor_on: armed

    def _after_step(self) -> None:
        if not self._released and self.mode == PlaneMode.GUIDED and \
                self.now_s - self._turn_s > self.guided_timeout_s + 1e-9:
            # No MAVLink event (ArduPlane sends none): the log says it, for diagnosis.
            self._released = True
            log.info("sysid %d: GUIDED: no attitude command for %.2f s (GUIDED_TIMEOUT "
                     "%g s): loitering about the guided point ENU (%.1f, %.1f)",
                     self.system_id, self.now_s - self._turn_s, self.guided_timeout_s,
                     *self._orbit_centre)
        self._check_gcs_failsafe()
        self._check_fence()

    def _note_heartbeat(self, msg, src) -> None:
        if src[0] == self.gcs_sysid:
            self._gcs_seen_s = self.now_s

    def _check_gcs_failsafe(self) -> None:
        enabled = int(self.params["FS_GCS_ENABL"])
        now = self.now_s
        timeout = self.params["FS_LONG_TIMEOUT"]
        if self._gcs_failsafe:
            if now - self._gcs_seen_s < timeout:
                self._gcs_failsafe = False
                log.warning("sysid %d: GCS failsafe cleared", self.system_id)
                self._announce(M.MAV_SEVERITY_WARNING, "GCS Failsafe Cleared")
            return
        if enabled in (1, 2) or (enabled == 3 and self.mode == PlaneMode.AUTO):
            if now - self._gcs_seen_s > timeout:
                self._gcs_failsafe = True
                continue_ = self.mode in _FS_CONTINUE_MODES and self.params["FS_LONG_ACTN"] == 0
                if self.mode != PlaneMode.RTL and not continue_:
                    self._set_mode(PlaneMode.RTL, "GCS failsafe")
                log.warning("sysid %d: GCS failsafe: no heartbeat from system %d for %.1f s, "
                            "%s", self.system_id, self.gcs_sysid, timeout, self.mode.name)
                self._announce(M.MAV_SEVERITY_WARNING,
                               f"GCS Failsafe On: switched to {self.mode.name}")

    def _fence_limits_from_params(self) -> FenceLimits:
        p = self.params
        if p["FENCE_ENABLE"] != 1:
            return FenceLimits()
        types = int(p["FENCE_TYPE"])
        return FenceLimits(
            polygons=bool(types & POLYGON), union=bool(int(p["FENCE_OPTIONS"]) & 2),
            alt_max_m=p["FENCE_ALT_MAX"] if types & ALT_MAX else None,
            alt_min_m=p["FENCE_ALT_MIN"] if types & ALT_MIN else None,
            radius_m=p["FENCE_RADIUS"] if types & CIRCLE else None,
            margin_m=p["FENCE_MARGIN"])

    def _fence_present(self) -> int:
        types = int(self.params["FENCE_TYPE"])
        mask = CIRCLE | ALT_MIN | ALT_MAX | (POLYGON if self.fence.has_polygons else 0)
        return types & mask

    def _fence_report(self) -> streams.FenceReport:
        f = self.fence
        enabled = self.params["FENCE_ENABLE"] == 1
        breach_type = M.FENCE_BREACH_NONE
        if f.breaches & ALT_MIN:
            breach_type = M.FENCE_BREACH_MINALT
        if f.breaches & ALT_MAX:
            breach_type = M.FENCE_BREACH_MAXALT
        if f.breaches & (CIRCLE | POLYGON):
            breach_type = M.FENCE_BREACH_BOUNDARY
        return streams.FenceReport(
            present=bool(self._fence_present()),
            enabled=enabled and self.params["FENCE_ACTION"] != 0, breached=bool(f.breaches),
            streaming=enabled, breach_count=f.breach_count, breach_type=breach_type,
            breach_time_ms=int(round(f.breach_time_s * 1000)))

    def _check_fence(self) -> None:
        f = self.fence
        orig = f.breaches
        limits = self._fence_limits()
        fresh = f.check(self.state.pos_enu_m, self.home_enu_m, limits, self.now_s)
        if self.params["FENCE_ENABLE"] != 1 or not self.armed or self.state.on_ground:
            return
        if not orig and fresh:
            log.warning("sysid %d: fence breached (types %d) at ENU (%.1f, %.1f, %.1f)",
                        self.system_id, f.breaches, *self.state.pos_enu_m)
            self._announce(M.MAV_SEVERITY_NOTICE, "Fence Breached")
            status = streams.build(streams.FENCE_STATUS, self.snapshot())
            if status is not None:  # AC_Fence::record_breach sends it at once
                self._pending.append(Outgoing(status))
        if not f.breaches:
            return
        action = int(self.params["FENCE_ACTION"])
        if action == 0:
            return
        if orig and (self.mode in _GUIDED_MODES or self.mode == PlaneMode.RTL):
            return  # already triggered: not again until the breach clears
        if action in (1, 8):
            self._set_mode(PlaneMode.RTL, "fence breach")
        else:  # 6, 7: GUIDED to the fence return point (home) mid-band
            self._set_mode(PlaneMode.GUIDED, "fence breach")
            self._orbit_centre = self.home_enu_m[:2]
            lo, hi = limits.alt_min_m, limits.alt_max_m
            if self.params["FENCE_RET_ALT"] > 0:
                self.target_alt_m = self.params["FENCE_RET_ALT"]
            elif lo is not None and hi is not None and lo < hi:
                self.target_alt_m = max(1.0, 0.5 * (lo + hi))

    def _set_mode(self, mode: PlaneMode, reason: str) -> bool:
        if mode not in SUPPORTED_MODES:
            return False
        if mode == self.mode:
            return True  # Plane::set_mode: already in it, nothing happens
        now = self.now_s
        x, y = self.state.x_m, self.state.y_m
        if mode in (PlaneMode.LOITER, PlaneMode.GUIDED):
            self._orbit_centre = (x, y)
        elif mode in (PlaneMode.RTL, PlaneMode.AUTO):
            self._orbit_centre = self.home_enu_m[:2]
        if mode == PlaneMode.GUIDED:
            self._turn, self._turn_s, self._released = None, -math.inf, True
            self._guided_since_s = now
        self._switch_mode(mode, reason)
        return True

    # -- input ---------------------------------------------------------------------------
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
        self._turn, self._turn_s, self._released = cmd, self.now_s, False
        self.counters.turn_commands += 1
        return []

    def _on_set_position_target_global_int(self, msg, link, src):
        if not self._for_us(msg.target_system, msg.target_component):
            return []
        if self.mode != PlaneMode.GUIDED or msg.type_mask & M.POSITION_TARGET_TYPEMASK_Z_IGNORE:
            self.counters.ignored += 1  # like ArduPlane: only the altitude, only in GUIDED
            return []
        alt_msl = self._alt_msl(msg.alt, msg.coordinate_frame, "SET_POSITION_TARGET")
        self._set_target_altitude(alt_msl)
        return []

    def _alt_msl(self, alt: float, frame: int, what: str) -> float:
        if not math.isfinite(alt):
            raise MessageError(f"{what}.alt", f"not finite: {alt}")
        if frame in (M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT):
            return alt
        if frame in (M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT):
            return self.home_geodetic[2] + alt
        self._announce(M.MAV_SEVERITY_WARNING, f"Invalid frame in {what}")
        raise MessageError(f"{what}.frame", f"unsupported frame {frame}")

    def _set_target_altitude(self, alt_msl: float) -> None:
        lat, lon, _ = self.snapshot().geodetic
        _, _, z = enu_from_geodetic(lat, lon, alt_msl, self.config.origin)
        if not float(z) > 0:
            raise MessageError("alt", "target below ground")
        self.target_alt_m = float(z)
        log.info("sysid %d: GUIDED altitude target %.1f m", self.system_id, self.target_alt_m)

    def _on_set_mode(self, msg, link, src):
        if not self._for_us(msg.target_system):
            return []
        result = self._mode_command(msg.base_mode, msg.custom_mode, "SET_MODE")
        # ArduPilot acks SET_MODE with a COMMAND_ACK whose command is the message id 11.
        return [self._ack(M.MAVLINK_MSG_ID_SET_MODE, result, src, link)]

    def _mode_command(self, base: float, custom: float, reason: str) -> int:
        if not int(base) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return M.MAV_RESULT_DENIED
        if custom != int(custom):
            return M.MAV_RESULT_FAILED
        try:
            mode = PlaneMode(int(custom))
        except ValueError:
            return M.MAV_RESULT_FAILED
        return M.MAV_RESULT_ACCEPTED if self._set_mode(mode, reason) else M.MAV_RESULT_FAILED

    def _run_command(self, command: int, p: tuple[float, ...], link: int, src,
                     extra: list[Outgoing], frame: int | None) -> int:
        if command == M.MAV_CMD_DO_SET_MODE:
            return self._mode_command(p[0], p[1], "DO_SET_MODE")
        if command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return M.MAV_RESULT_ACCEPTED if self._set_mode(PlaneMode.RTL, "RTL command") \
                else M.MAV_RESULT_FAILED
        if command == M.MAV_CMD_NAV_LOITER_UNLIM:
            return M.MAV_RESULT_ACCEPTED if self._set_mode(PlaneMode.LOITER, "LOITER command") \
                else M.MAV_RESULT_FAILED
        if command == M.MAV_CMD_DO_REPOSITION and frame is not None:
            return self._reposition(p, frame)
        return self._common_command(command, p, link, extra)

    def _reposition(self, p: tuple[float, ...], frame: int) -> int:
        """COMMAND_INT MAV_CMD_DO_REPOSITION, as GCS_MAVLINK_Plane::
        handle_command_int_do_reposition: x, y degE7, z the altitude in ``frame``."""
        lat, lon = p[4] * 1e-7, p[5] * 1e-7
        if not (math.isfinite(p[6]) and -90 <= lat <= 90 and -180 <= lon <= 180) or \
                (lat == 0.0 and lon == 0.0):
            return M.MAV_RESULT_DENIED
        try:
            alt_msl = self._alt_msl(p[6], frame, "DO_REPOSITION")
        except MessageError:
            return M.MAV_RESULT_DENIED
        change_mode = int(p[1]) & M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE if math.isfinite(p[1]) \
            else 0
        if not (change_mode or self.mode == PlaneMode.GUIDED):
            return M.MAV_RESULT_FAILED
        if not self._set_mode(PlaneMode.GUIDED, "DO_REPOSITION"):
            return M.MAV_RESULT_FAILED
        e, n, _ = enu_from_geodetic(lat, lon, alt_msl, self.config.origin)
        self._orbit_centre = (float(e), float(n))
        try:
            self._set_target_altitude(alt_msl)
        except MessageError:
            return M.MAV_RESULT_DENIED
        log.info("sysid %d: guided point moved to ENU (%.1f, %.1f)", self.system_id,
                 *self._orbit_centre)
        return M.MAV_RESULT_ACCEPTED
