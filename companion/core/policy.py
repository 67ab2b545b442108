"""What the companion's core decides with: one frozen `CorePolicy` per UAV.

The scenario supplies the mission (map, radio, fleet, planner and W_d); the policy
supplies how ONE companion decides: which UAV it is, the planner, the autopilot and its
command style, the timeouts of the link supervision and the command policy (fallback,
startup hold), the stream rates it asks for, the diagnostics period and the tracker's
parameters. It holds no endpoint, file or clock: the daemon's `DaemonConfig`
(`companion.daemon.config`) holds one, with the Zenoh and MAVLink endpoints, the
signing key and the logging around it. Every bad value is a `ConfigError` naming the
field.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from companion.autopilot.setup import AUTOPILOTS, profile_of
from companion.control.planners import PLANNERS
from companion.tracking.tracker import TrackerParams
from protocol import keys
from protocol.errors import ProtocolError, fmt_value
from protocol.mavlink_commands import PlaneMode
from protocol.px4_offboard import OFFBOARD_CUSTOM_MODE

__all__ = ["ConfigError", "CorePolicy", "VALID_STYLES", "MAV_COMP_ID_ONBOARD_COMPUTER",
           "check_number", "check_positive", "check_integer", "check_string"]

# ArduPilot's component id of an onboard (companion) computer.
MAV_COMP_ID_ONBOARD_COMPUTER = 191
# The command styles that fly each autopilot, its default first.
VALID_STYLES = {a: profile_of(a).styles for a in AUTOPILOTS}


class ConfigError(ProtocolError):
    """A configuration value (TOML key or CLI flag) is missing, mistyped or out of range."""


def check_number(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(name, f"expected a number, got {fmt_value(value)}")
    x = float(value)
    if not math.isfinite(x):
        raise ConfigError(name, f"must be finite, got {fmt_value(value)}")
    return x


def check_positive(name: str, value: object) -> None:
    if check_number(name, value) <= 0:
        raise ConfigError(name, f"must be > 0, got {fmt_value(value)}")


def check_integer(name: str, value: object, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(name, f"expected an integer, got {fmt_value(value)}")
    if not lo <= value <= hi:
        raise ConfigError(name, f"must be in {lo}..{hi}, got {value}")


def check_string(name: str, value: object) -> str:
    if not isinstance(value, str):
        raise ConfigError(name, f"expected a string, got {fmt_value(value)}")
    return value


@dataclass(frozen=True)
class CorePolicy:
    """How one companion decides (the mission itself is in the scenario)."""

    uav_id: int  # which UAV of the scenario; also the MAVLink system id
    fleet: str = keys.DEFAULT_FLEET  # fleet name in the Zenoh keys
    planner: str = "ga"  # registry name (companion.control.planners)
    # The autopilot flown: "ardupilot" (ArduPlane, GUIDED) or "px4" (PX4 fixed wing,
    # OFFBOARD); companion.autopilot.setup says what each gets.
    autopilot: str = "ardupilot"
    # None: the autopilot's default. ardupilot: "bank" only; px4: "attitude" (default)
    # or "body_rate" (rates + thrust from the companion's own attitude loop).
    command_style: str | None = None
    setpoint_rate_hz: float = 20.0  # px4: setpoints streamed between ticks (>= 10 Hz)
    # ardupilot: GUIDED_TIMEOUT to set on the autopilot; None reads it. A release without
    # the parameter answers neither and hard-codes 3 s.
    guided_timeout_s: float | None = None
    fence_upload: bool = True  # upload and verify the scenario's airspace as the fence
    seed: int | None = None  # planner RNG seed; None: the UAV id
    # The planner's deadline, as a fraction of the control period after its tick (the
    # period itself is the scenario's planner.control_period_s).
    planning_fraction: float = 0.6
    # No fresh plan: the latest plan's later commands stand in for at most this long
    # after the tick it was planned for; then commanding stops (heartbeats go on) and
    # the autopilot's GUIDED timeout takes over. Keep it well below GUIDED_TIMEOUT.
    fallback_horizon_s: float = 1.0
    # Before the first plan, the hold command (measured turn rate) stands in for at
    # most this long after commanding starts.
    startup_hold_s: float = 5.0
    # Peers.
    peer_timeout_s: float = 2.0  # a peer whose latest plan is older is dropped
    # Autopilot link.
    heartbeat_timeout_s: float = 3.0  # autopilot heartbeat silence that stops commanding
    heartbeat_period_s: float = 1.0  # our own HEARTBEAT
    guided_retry_s: float = 1.0  # re-send the GUIDED request this often until it takes
    # HEARTBEAT.custom_mode of the mode that obeys our commands (and that we request);
    # None: the autopilot's, ArduPlane GUIDED = 15, PX4 OFFBOARD = 6 << 16 = 393216.
    guided_custom_mode: int | None = None
    target_component: int = 1  # the autopilot's MAVLink component id
    source_component: int = MAV_COMP_ID_ONBOARD_COMPUTER  # ours
    position_rate_hz: float = 10.0  # GLOBAL_POSITION_INT
    attitude_rate_hz: float = 10.0  # ATTITUDE
    vfr_hud_rate_hz: float = 2.0  # VFR_HUD
    stream_retry_s: float = 5.0  # re-request streams this often while they are missing
    telemetry_timeout_s: float = 2.0  # older position / attitude is not planned from
    # Diagnostics: a CompanionReport (protocol.messages) on uav/<id>/diag every this many
    # control ticks, and one at shutdown. Every tick (1) by default: about 1.4 kB per
    # period, and a receiver sees which peers each plan used, period by period.
    diag_every_ticks: int = 1
    invalid_log_interval_s: float = 5.0  # at most one warning per kind of bad input
    tracker: TrackerParams = field(default_factory=TrackerParams)

    def __post_init__(self) -> None:
        check_integer("uav_id", self.uav_id, 1, 255)
        try:
            keys.check_name(self.fleet, "fleet")
        except ProtocolError as exc:
            raise ConfigError("fleet", exc.message) from None
        if self.planner not in PLANNERS:
            raise ConfigError("planner", f"must be one of {sorted(PLANNERS)}, got "
                                         f"{fmt_value(self.planner)}")
        if self.autopilot not in AUTOPILOTS:
            raise ConfigError("autopilot", f"must be one of {list(AUTOPILOTS)}, got "
                                           f"{fmt_value(self.autopilot)}")
        if self.command_style is not None:
            valid = VALID_STYLES[self.autopilot]
            if self.command_style not in valid:
                why = {"body_rate": "ArduPlane reads a body-rate mask as wings level",
                       "bank": "PX4 takes no roll-only setpoint: it needs thrust",
                       "attitude": "ArduPlane is steered by its roll only (bank)"}.get(
                    self.command_style, f"expected one of {list(valid)}")
                raise ConfigError("command_style", f"{fmt_value(self.command_style)} does "
                                  f"not fly {self.autopilot} ({why}); use "
                                  f"{' or '.join(valid)}")
        if check_number("setpoint_rate_hz", self.setpoint_rate_hz) < 10.0:
            raise ConfigError("setpoint_rate_hz", f"must be >= 10 (PX4 leaves OFFBOARD "
                              f"COM_OF_LOSS_T after the last setpoint), got "
                              f"{self.setpoint_rate_hz:g}")
        if self.guided_timeout_s is not None:
            check_positive("guided_timeout_s", self.guided_timeout_s)
        if not isinstance(self.fence_upload, bool):
            raise ConfigError("fence_upload", f"expected true or false, got "
                                              f"{fmt_value(self.fence_upload)}")
        if self.seed is not None:
            check_integer("seed", self.seed, 0, 2**63 - 1)
        value = check_number("planning_fraction", self.planning_fraction)
        if not 0.0 < value < 1.0:
            raise ConfigError("planning_fraction", f"must be in (0, 1), got {value:g}")
        for name in ("fallback_horizon_s", "startup_hold_s", "peer_timeout_s",
                     "heartbeat_timeout_s", "heartbeat_period_s", "guided_retry_s",
                     "position_rate_hz", "attitude_rate_hz", "vfr_hud_rate_hz",
                     "stream_retry_s", "telemetry_timeout_s", "invalid_log_interval_s"):
            check_positive(name, getattr(self, name))
        check_integer("diag_every_ticks", self.diag_every_ticks, 1, 10**6)
        if self.guided_custom_mode is not None:
            check_integer("guided_custom_mode", self.guided_custom_mode, 0, 2**32 - 1)
        check_integer("target_component", self.target_component, 0, 255)
        check_integer("source_component", self.source_component, 1, 255)
        if not isinstance(self.tracker, TrackerParams):
            raise ConfigError("tracker", f"expected TrackerParams, got {fmt_value(self.tracker)}")

    @property
    def style(self) -> str:
        """The command style flown: the one given, or the autopilot's default."""
        return self.command_style or VALID_STYLES[self.autopilot][0]

    @property
    def guided_mode(self) -> int:
        """The custom mode that obeys the commands: the one given, or the autopilot's."""
        if self.guided_custom_mode is not None:
            return self.guided_custom_mode
        return OFFBOARD_CUSTOM_MODE if self.autopilot == "px4" else int(PlaneMode.GUIDED)

    @property
    def rng_seed(self) -> int:
        """The planner's seed: --seed, else the UAV id (distinct UAVs, repeatable runs)."""
        return self.uav_id if self.seed is None else self.seed
