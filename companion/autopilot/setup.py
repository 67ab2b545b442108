"""What the companion does for its autopilot besides the turn commands, per autopilot type.

Pure (values in, MAVLink messages out, ``now_s`` passed in); `companion.core`
owns one `AutopilotSetup` and one `CommandEncoder`, feeds them from its link supervision,
and sends what they return. The same code runs in relay-companion and in fast time.

`AutopilotProfile` — the autopilot's modes and the command styles that fly it:

    ardupilot  GUIDED = 15; ``bank``: SET_ATTITUDE_TARGET roll only (type_mask 198),
               the command ArduPilot's developers recommend for steering a plane in
               GUIDED, once per control period
    px4        OFFBOARD = 393216; ``attitude``: roll, pitch and thrust (type_mask 7) or
               ``body_rate``: body rates and thrust from the companion's own attitude
               loop, streamed at ``setpoint_rate_hz`` (>= 10 Hz: PX4 wants more than 2 Hz
               and leaves OFFBOARD COM_OF_LOSS_T = 1 s after the last), pitch and thrust
               from `companion.autopilot.px4_offboard` (TECS-like)

`AutopilotSetup` — on every (re)connection:

* the geofence: the scenario's keep-in, no-fly zones and altitude band onto the
  autopilot (`companion.autopilot.fence_upload`), read back to verify; until it is confirmed the
  companion does not ask for GUIDED / OFFBOARD (unless ``fence_upload`` is off). The
  altitude band is above home there: home's height in the scenario frame is the
  telemetry's ENU height minus its height above home;
* ardupilot: GUIDED_TIMEOUT set (``guided_timeout_s``) or read; a release without it
  answers neither (`companion.autopilot.param_query`), and then its hard-coded 3 s is assumed.
  It is the lapse threshold: once the companion's own commands have been silent longer
  than that, ArduPlane has gone back to loitering about its guided point, which may be
  far away; on resuming, the companion first sends MAV_CMD_DO_REPOSITION to here with
  the change-mode flag (ArduPlane: set GUIDED, set_guided_WP(here)), so that the next
  lapse loiters where the aircraft is, not where GUIDED was once entered;
* px4: FW_THR_TRIM read, the energy loop's trim thrust.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

from companion.autopilot.fence_upload import FenceParam, FenceUpload
from companion.autopilot.param_query import ParamQuery, QueryState
from companion.autopilot.px4_offboard import OffboardController
from protocol.fence_items import fence_items
from protocol.geodesy import geodetic_from_enu
from protocol.mavlink_commands import PlaneMode, bank_command, mavlink2
from protocol.px4_offboard import OFFBOARD_CUSTOM_MODE, px4_mode_name
from protocol.scenario import Scenario
from protocol.telemetry import AircraftTelemetry, ned_yaw_from_enu_heading

__all__ = ["AUTOPILOTS", "STYLES", "AutopilotProfile", "profile_of", "fence_plan",
           "ardupilot_mode_name",
           "AutopilotSetup", "CommandEncoder", "RELEASE_GUIDED_TIMEOUT_S"]

log = logging.getLogger(__name__)
M = mavlink2
AUTOPILOTS = ("ardupilot", "px4")
STYLES = ("bank", "attitude", "body_rate")
RELEASE_GUIDED_TIMEOUT_S = 3.0  # ArduPlane releases without GUIDED_TIMEOUT hard-code 3 s


def ardupilot_mode_name(number: int | None) -> str:
    """ArduPlane's name of a custom mode (e.g. 15 -> "GUIDED")."""
    if number is None:
        return "unknown"
    try:
        return PlaneMode(number).name
    except ValueError:
        return f"custom mode {number}"


def _px4_mode_name(number: int | None) -> str:
    return "unknown" if number is None else px4_mode_name(number)


@dataclass(frozen=True)
class AutopilotProfile:
    name: str
    guided_mode: int  # HEARTBEAT.custom_mode of the mode that obeys us
    guided_name: str
    styles: tuple[str, ...]  # valid command styles, the default first
    streams: bool  # setpoints are streamed between ticks

    def mode_name(self, number: int | None) -> str:
        return (_px4_mode_name if self.name == "px4" else ardupilot_mode_name)(number)


_PROFILES = {
    "ardupilot": AutopilotProfile("ardupilot", int(PlaneMode.GUIDED), "GUIDED", ("bank",),
                                  streams=False),
    "px4": AutopilotProfile("px4", OFFBOARD_CUSTOM_MODE, "OFFBOARD", ("attitude", "body_rate"),
                            streams=True),
}


def profile_of(autopilot: str) -> AutopilotProfile:
    return _PROFILES[autopilot]


def fence_plan(scenario: Scenario, autopilot: str, home_height_m: float):
    """(fence items, parameters) of the scenario's airspace for ``autopilot``; heights
    above home, home at ``home_height_m`` in the scenario frame."""
    a = scenario.airspace
    if a is None:
        return (), ()
    items = fence_items(a, scenario.origin)
    params: list[FenceParam] = []
    band = a.altitude_band_m
    if autopilot == "ardupilot":
        types = 4 if items else 0  # AC_FENCE_TYPE_POLYGON
        if band is not None:
            params += [FenceParam("FENCE_ALT_MIN", band[0] - home_height_m),
                       FenceParam("FENCE_ALT_MAX", band[1] - home_height_m)]
            types |= 1 | 8  # ALT_MAX, ALT_MIN
        if types:
            params += [FenceParam("FENCE_TYPE", types, M.MAV_PARAM_TYPE_INT8),
                       FenceParam("FENCE_ENABLE", 1, M.MAV_PARAM_TYPE_INT8)]
    elif band is not None:  # PX4 has a ceiling, no floor
        params.append(FenceParam("GF_MAX_VER_DIST", band[1] - home_height_m))
    return items, tuple(params)


class AutopilotSetup:
    """Fence, GUIDED_TIMEOUT / FW_THR_TRIM and the lapse of one autopilot (module doc)."""

    def __init__(self, scenario: Scenario, uav_id: int, autopilot: str, *,
                 target_component: int = 1, fence_upload: bool = True,
                 guided_timeout_s: float | None = None) -> None:
        self.scenario = scenario
        self.uav_id = int(uav_id)
        self.profile = profile_of(autopilot)
        self.target = (self.uav_id, int(target_component) or 1)
        self.fence_wanted = bool(fence_upload) and scenario.airspace is not None
        self.guided_timeout_set_s = guided_timeout_s
        self.fence: FenceUpload | None = None
        self.queries: list[ParamQuery] = []
        self._started = False
        self._events: list[str] = []

    # -- what the core asks -------------------------------------------------------------
    @property
    def ready(self) -> bool:
        """Whether GUIDED / OFFBOARD may be requested (the fence is confirmed)."""
        if not self.fence_wanted:
            return True
        return self.fence is not None and self.fence.confirmed

    @property
    def fence_state(self) -> str:
        """"none" (no airspace), "off" (--no-fence-upload), "waiting" (for a position),
        else the upload's `FenceState`."""
        if not self.fence_wanted:
            return "none" if self.scenario.airspace is None else "off"
        return "waiting" if self.fence is None else str(self.fence.state)

    @property
    def guided_timeout_s(self) -> float:
        """ArduPlane's GUIDED timeout as the autopilot has it (3 s when it has none)."""
        for q in self.queries:
            if q.name == "GUIDED_TIMEOUT" and q.state is QueryState.ANSWERED and \
                    q.value is not None and q.value > 0:
                return q.value
        if self.guided_timeout_set_s is not None and any(
                q.name == "GUIDED_TIMEOUT" and q.state is QueryState.PENDING
                for q in self.queries):
            return min(self.guided_timeout_set_s, RELEASE_GUIDED_TIMEOUT_S)
        return RELEASE_GUIDED_TIMEOUT_S

    @property
    def thrust_trim(self) -> float | None:
        for q in self.queries:
            if q.name == "FW_THR_TRIM" and q.state is QueryState.ANSWERED and \
                    q.value is not None and 0 < q.value <= 1:
                return q.value
        return None

    def take_events(self) -> list[str]:
        out = list(self._events)
        if self.fence is not None:
            out += self.fence.events
            self.fence.events.clear()
        self._events.clear()
        return out

    # -- driving it -----------------------------------------------------------------------
    def restart(self, now_s: float) -> list:
        """The autopilot was (re)found: query its parameters; the fence once the position
        is known (`poll`)."""
        self._started = True
        self.fence = None
        if self.profile.name == "ardupilot":
            self.queries = [ParamQuery("GUIDED_TIMEOUT", self.guided_timeout_set_s,
                                       target_system=self.target[0],
                                       target_component=self.target[1])]
        else:
            self.queries = [ParamQuery("FW_THR_TRIM", target_system=self.target[0],
                                       target_component=self.target[1])]
        out = []
        for q in self.queries:
            out += q.start(now_s)
        return out

    def on_message(self, msg, now_s: float) -> list:
        out = []
        for q in self.queries:
            if q.on_message(msg):
                self._events.append(f"autopilot parameter {q.name} = {q.value:g}")
        if self.fence is not None:
            out += self.fence.on_message(msg, now_s)
        return out

    def poll(self, t: AircraftTelemetry, now_s: float) -> list:
        if not self._started:
            return []
        out = []
        for q in self.queries:
            was = q.state
            out += q.poll(now_s)
            if was is QueryState.PENDING and q.state is QueryState.ABSENT:
                self._events.append(f"the autopilot has no parameter {q.name} (unanswered)")
        if self.fence_wanted and self.fence is None and t.pos_enu_m is not None and \
                t.alt_rel_home_m is not None:
            home_height = float(t.pos_enu_m[2]) - float(t.alt_rel_home_m)
            items, params = fence_plan(self.scenario, self.profile.name, home_height)
            self.fence = FenceUpload(items, params, target_system=self.target[0],
                                     target_component=self.target[1])
            out += self.fence.start(now_s)
        elif self.fence is not None:
            out += self.fence.poll(now_s)
        return out

    def reposition_here(self, t: AircraftTelemetry):
        """COMMAND_INT MAV_CMD_DO_REPOSITION to the aircraft's position, changing to GUIDED
        (ArduPlane's handle_command_int_do_reposition); None without a position."""
        if t.pos_enu_m is None or t.alt_msl_m is None:
            return None
        lat, lon, _ = geodetic_from_enu(*t.pos_enu_m, self.scenario.origin)
        return M.MAVLink_command_int_message(
            *self.target, M.MAV_FRAME_GLOBAL_INT, M.MAV_CMD_DO_REPOSITION, 0, 0, -1.0,
            float(M.MAV_DO_REPOSITION_FLAGS_CHANGE_MODE), 0.0, 0.0,
            int(round(float(lat) * 1e7)), int(round(float(lon) * 1e7)), float(t.alt_msl_m))


class CommandEncoder:
    """The turn command u as the autopilot's message (`AutopilotProfile`)."""

    def __init__(self, scenario: Scenario, uav_id: int, autopilot: str, style: str, *,
                 target_component: int = 1) -> None:
        profile = profile_of(autopilot)
        if style not in profile.styles:
            raise ValueError(f"command style {style!r} does not fly {autopilot}")
        self.profile, self.style = profile, style
        self.target = dict(target_system=int(uav_id), target_component=int(target_component))
        self.fleet = scenario.fleet
        self.controller = OffboardController(scenario.uav(uav_id).position_m[2],
                                             scenario.fleet.speed_m_s) \
            if profile.streams else None

    def _airspeed(self, t: AircraftTelemetry) -> float:
        v = t.airspeed_m_s
        return float(v) if v is not None and v > 1.0 else self.fleet.speed_m_s

    def message(self, u: float, t: AircraftTelemetry, now_s: float, boot_ms: int):
        """The command of turn rate ``u`` at ``now_s`` from the latest telemetry."""
        v = self._airspeed(t)
        if self.controller is None:
            return bank_command(u, v, time_boot_ms=boot_ms, **self.target)
        c = self.controller
        height = t.pos_enu_m[2] if t.pos_enu_m is not None else c.height_m
        climb = t.vel_enu_m_s[2] if t.vel_enu_m_s is not None else 0.0
        pitch = t.pitch_rad if t.pitch_rad is not None else 0.0
        d = c.demand(u, height_m=height, climb_m_s=climb, airspeed_m_s=v, pitch_rad=pitch,
                     now_s=now_s)
        if self.style == "body_rate":
            return c.rates_message(d, roll_rad=t.roll_rad or 0.0, pitch_rad=pitch,
                                   airspeed_m_s=v, time_boot_ms=boot_ms, **self.target)
        yaw = ned_yaw_from_enu_heading(t.heading_rad) if t.heading_rad is not None else 0.0
        return c.attitude_message(d, yaw, time_boot_ms=boot_ms, **self.target)

    def engage(self, thrust_trim: float | None) -> None:
        """Commanding (re)starts: a bumpless start of the energy loop."""
        if self.controller is not None:
            if thrust_trim is not None and math.isfinite(thrust_trim):
                self.controller.set_thrust_trim(thrust_trim)
            self.controller.reset()
