"""The companion's configuration: one frozen `CompanionConfig`, from TOML and the CLI.

Theory of operation. The scenario file supplies the mission (map, radio, fleet,
planner and W_d); this configuration supplies how ONE companion process runs: which
UAV it is, where its autopilot and its Zenoh peers are, and the timings of its
control loop, link supervision and logging. Values come from three layers, later
ones winning:

    defaults (the dataclass)  <  TOML file (--config)  <  command-line flags

`load_toml` reads a TOML file strictly (unknown keys and wrong types are errors) and
resolves relative paths against the file's directory; `build_config` merges the
layers and validates once. Every error is a `ConfigError` whose path names where the
bad value came from: the flag (``--uav-id``) or the file and key
(``companion.toml: peer_timeout_s``), so the CLI prints one line and exits 2.

The TOML keys are the field names below (flat), plus one ``[tracker]`` table mapped
onto `companion.tracking.tracker.TrackerParams`. companion/daemon/example.toml documents each.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion.autopilot.setup import AUTOPILOTS, profile_of
from companion.control.planners import PLANNERS
from companion.tracking.tracker import TrackerParams
from protocol import keys
from protocol.errors import ProtocolError, fmt_value
from protocol.fields import params_from_mapping
from protocol.mavlink_commands import PlaneMode
from protocol.px4_offboard import OFFBOARD_CUSTOM_MODE

__all__ = [
    "VALID_STYLES",
    "ConfigError",
    "CompanionConfig",
    "default_mavlink_url",
    "load_toml",
    "build_config",
    "FLAGS",
]

# ArduPilot's component id of an onboard (companion) computer.
MAV_COMP_ID_ONBOARD_COMPUTER = 191


class ConfigError(ProtocolError):
    """A configuration value (TOML key or CLI flag) is missing, mistyped or out of range."""


def default_mavlink_url(uav_id: int) -> str:
    """``udpin:127.0.0.1:<14540 + N - 1>``: where relay-sitl's default link sends for UAV N."""
    return f"udpin:127.0.0.1:{14540 + uav_id - 1}"


def _number(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(name, f"expected a number, got {fmt_value(value)}")
    x = float(value)
    if not math.isfinite(x):
        raise ConfigError(name, f"must be finite, got {fmt_value(value)}")
    return x


def _positive(name: str, value: object) -> None:
    if _number(name, value) <= 0:
        raise ConfigError(name, f"must be > 0, got {fmt_value(value)}")


def _integer(name: str, value: object, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(name, f"expected an integer, got {fmt_value(value)}")
    if not lo <= value <= hi:
        raise ConfigError(name, f"must be in {lo}..{hi}, got {value}")


def _string(name: str, value: object) -> str:
    if not isinstance(value, str):
        raise ConfigError(name, f"expected a string, got {fmt_value(value)}")
    return value


def _endpoints(name: str, value: object) -> None:
    if not isinstance(value, tuple) or not all(isinstance(v, str) and v for v in value):
        raise ConfigError(name, f"expected a list of endpoint strings such as "
                                f"'tcp/127.0.0.1:7447', got {fmt_value(value)}")


LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")
# The command styles that fly each autopilot, its default first.
VALID_STYLES = {a: profile_of(a).styles for a in AUTOPILOTS}


@dataclass(frozen=True)
class CompanionConfig:
    """How one relay-companion process runs (the mission itself is in the scenario)."""

    scenario: Path  # scenario file (format v1)
    uav_id: int  # which UAV of the scenario; also the MAVLink system id
    mavlink: str | None = None  # pymavlink URL; None: default_mavlink_url(uav_id)
    fleet: str = keys.DEFAULT_FLEET  # fleet name in the Zenoh keys
    zenoh_connect: tuple[str, ...] = ()  # Zenoh endpoints to connect to
    zenoh_listen: tuple[str, ...] = ()  # Zenoh endpoints to listen on
    zenoh_config: Path | None = None  # Zenoh JSON5 config, the endpoints go on top
    signing_key: Path | None = None  # MAVLink 2 signing key file (protocol.signing)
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
    # Control loop (the period itself is the scenario's planner.control_period_s).
    planning_fraction: float = 0.6  # planner deadline, as a fraction of the period
    late_tick_fraction: float = 0.25  # a tick reached later than this is skipped (missed)
    # Input handling (decoding fixes, plans, tokens) per control period, at most: this
    # fraction of the period, and this many samples. The rest waits in the inbox, where
    # newer samples of the same key shed the older ones.
    input_budget_fraction: float = 0.25
    input_max_per_period: int = 2000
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
    # Logging.
    counters_period_s: float = 10.0  # counters are logged this often and at shutdown
    invalid_log_interval_s: float = 5.0  # at most one warning per kind of bad input
    log_level: str = "INFO"
    tracker: TrackerParams = field(default_factory=TrackerParams)

    def __post_init__(self) -> None:
        if not isinstance(self.scenario, Path):
            raise ConfigError("scenario", f"expected a path, got {fmt_value(self.scenario)}")
        _integer("uav_id", self.uav_id, 1, 255)
        if self.mavlink is not None:
            _string("mavlink", self.mavlink)
            if not self.mavlink.strip():
                raise ConfigError("mavlink", "empty URL")
        try:
            keys.check_name(self.fleet, "fleet")
        except ProtocolError as exc:
            raise ConfigError("fleet", exc.message) from None
        _endpoints("zenoh_connect", self.zenoh_connect)
        _endpoints("zenoh_listen", self.zenoh_listen)
        for name in ("zenoh_config", "signing_key"):
            value = getattr(self, name)
            if value is not None and not isinstance(value, Path):
                raise ConfigError(name, f"expected a path, got {fmt_value(value)}")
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
        if _number("setpoint_rate_hz", self.setpoint_rate_hz) < 10.0:
            raise ConfigError("setpoint_rate_hz", f"must be >= 10 (PX4 leaves OFFBOARD "
                              f"COM_OF_LOSS_T after the last setpoint), got "
                              f"{self.setpoint_rate_hz:g}")
        if self.guided_timeout_s is not None:
            _positive("guided_timeout_s", self.guided_timeout_s)
        if not isinstance(self.fence_upload, bool):
            raise ConfigError("fence_upload", f"expected true or false, got "
                                              f"{fmt_value(self.fence_upload)}")
        if self.seed is not None:
            _integer("seed", self.seed, 0, 2**63 - 1)
        for name in ("planning_fraction", "late_tick_fraction", "input_budget_fraction"):
            value = _number(name, getattr(self, name))
            if not 0.0 < value < 1.0:
                raise ConfigError(name, f"must be in (0, 1), got {value:g}")
        for name in ("fallback_horizon_s", "startup_hold_s", "peer_timeout_s",
                     "heartbeat_timeout_s",
                     "heartbeat_period_s", "guided_retry_s", "position_rate_hz",
                     "attitude_rate_hz", "vfr_hud_rate_hz", "stream_retry_s",
                     "telemetry_timeout_s", "counters_period_s", "invalid_log_interval_s"):
            _positive(name, getattr(self, name))
        _integer("input_max_per_period", self.input_max_per_period, 1, 10**6)
        _integer("diag_every_ticks", self.diag_every_ticks, 1, 10**6)
        if self.guided_custom_mode is not None:
            _integer("guided_custom_mode", self.guided_custom_mode, 0, 2**32 - 1)
        _integer("target_component", self.target_component, 0, 255)
        _integer("source_component", self.source_component, 1, 255)
        if self.log_level not in LOG_LEVELS:
            raise ConfigError("log_level", f"must be one of {list(LOG_LEVELS)}, got "
                                           f"{fmt_value(self.log_level)}")
        if not isinstance(self.tracker, TrackerParams):
            raise ConfigError("tracker", f"expected TrackerParams, got {fmt_value(self.tracker)}")

    @property
    def mavlink_url(self) -> str:
        return self.mavlink if self.mavlink is not None else default_mavlink_url(self.uav_id)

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


# CLI flag of each field that has one (for error messages and overrides).
FLAGS: dict[str, str] = {
    "scenario": "--scenario",
    "uav_id": "--uav-id",
    "mavlink": "--mavlink",
    "fleet": "--fleet",
    "zenoh_connect": "--zenoh-connect",
    "zenoh_listen": "--zenoh-listen",
    "zenoh_config": "--zenoh-config",
    "signing_key": "--signing-key",
    "planner": "--planner",
    "autopilot": "--autopilot",
    "command_style": "--command-style",
    "fence_upload": "--no-fence-upload",
    "seed": "--seed",
    "log_level": "--log-level",
}

_FIELDS = {f.name: f for f in dataclasses.fields(CompanionConfig)}
_PATH_FIELDS = ("scenario", "zenoh_config", "signing_key")
_TUPLE_FIELDS = ("zenoh_connect", "zenoh_listen")


def load_toml(path: str | Path) -> dict[str, Any]:
    """The values of a TOML config file, keyed by field name, paths made absolute.

    Raises `ConfigError` (path ``FILE: key``) for an unreadable file, invalid TOML, an
    unknown key or a value of the wrong kind; ranges are checked by `build_config`.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError("--config", f"cannot read {p}: {exc.strerror}") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(p), f"invalid TOML: {exc}") from None
    out: dict[str, Any] = {}
    for name, value in raw.items():
        where = f"{p}: {name}"
        if name not in _FIELDS:
            raise ConfigError(where, f"unknown key; expected one of {sorted(_FIELDS)}")
        if name == "tracker":
            try:
                out[name] = params_from_mapping(TrackerParams, value, "tracker", ConfigError)
            except ProtocolError as exc:
                raise ConfigError(f"{p}: {exc.path}", exc.message) from None
        elif name in _PATH_FIELDS:
            text_value = value
            if not isinstance(text_value, str) or not text_value.strip():
                raise ConfigError(where, f"expected a file path, got {fmt_value(value)}")
            q = Path(text_value).expanduser()
            out[name] = q if q.is_absolute() else (p.resolve().parent / q)
        elif name in _TUPLE_FIELDS:
            if not isinstance(value, list):
                raise ConfigError(where, f"expected a list of endpoints, got {fmt_value(value)}")
            out[name] = tuple(value)
        elif isinstance(value, dict | list):
            raise ConfigError(where, f"expected a single value, got {fmt_value(value)}")
        else:
            out[name] = value
    return out


def build_config(
    file_values: dict[str, Any] | None = None,
    cli_values: dict[str, Any] | None = None,
    *,
    file_name: str | None = None,
) -> CompanionConfig:
    """Defaults < ``file_values`` (from `load_toml`) < ``cli_values`` (non-None flags).

    The error of a bad value names its source: the flag, or ``file_name: key``.
    """
    merged: dict[str, Any] = {}
    source: dict[str, str] = {}
    for values, is_cli in ((file_values or {}, False), (cli_values or {}, True)):
        for name, value in values.items():
            if name not in _FIELDS:
                raise ConfigError(name, "unknown configuration key")
            if value is None:
                continue
            if name in _PATH_FIELDS and not isinstance(value, Path):
                value = Path(value) if isinstance(value, str) else value
            if name in _TUPLE_FIELDS and isinstance(value, list):
                value = tuple(value)
            merged[name] = value
            source[name] = FLAGS.get(name, f"--{name.replace('_', '-')}") if is_cli else (
                f"{file_name}: {name}" if file_name else name)
    for name in ("scenario", "uav_id"):
        if name not in merged:
            raise ConfigError(FLAGS[name], f"required: give {FLAGS[name]} or set {name!r} "
                                           "in the --config file")
    try:
        return CompanionConfig(**merged)
    except ProtocolError as exc:
        head = exc.path.split(".", 1)[0].split("[", 1)[0]
        where = source.get(head, exc.path)
        if head != exc.path and where != exc.path:
            where = f"{where}{exc.path[len(head):]}"
        raise ConfigError(where, exc.message) from None

