"""The daemon's configuration: one frozen `DaemonConfig`, from TOML and the CLI.

Theory of operation. The scenario file supplies the mission (map, radio, fleet,
planner and W_d); this configuration supplies how ONE companion process runs. It
holds the core's `CorePolicy` (`companion.core.policy`: which UAV it is, the planner,
the autopilot, the timeouts of the link supervision and the command policy, the
tracker) and what only the process needs: the scenario file, where its autopilot and
its Zenoh peers are, the signing key, the input budget of its control loop and its
logging. Values come from three layers, later ones winning:

    defaults (the dataclasses)  <  TOML file (--config)  <  command-line flags

The TOML keys and the flags are flat: the field names of both dataclasses, plus one
``[tracker]`` table mapped onto `companion.tracking.tracker.TrackerParams`;
`DaemonConfig.flat` sorts them into the two. `load_toml` reads a TOML file strictly
(unknown keys and wrong types are errors) and resolves relative paths against the
file's directory; `build_config` merges the layers and validates once. Every error is
a `ConfigError` whose path names where the bad value came from: the flag
(``--uav-id``) or the file and key (``companion.toml: peer_timeout_s``), so the CLI
prints one line and exits 2. companion/daemon/example.toml documents each key.
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from companion.core.policy import (
    VALID_STYLES,
    ConfigError,
    CorePolicy,
    check_integer,
    check_number,
    check_positive,
    check_string,
)
from companion.tracking.tracker import TrackerParams
from protocol.errors import ProtocolError, fmt_value
from protocol.fields import params_from_mapping

__all__ = [
    "VALID_STYLES",
    "ConfigError",
    "DaemonConfig",
    "default_mavlink_url",
    "load_toml",
    "build_config",
    "FLAGS",
]


def default_mavlink_url(uav_id: int) -> str:
    """``udpin:127.0.0.1:<14540 + N - 1>``: where relay-sitl's default link sends for UAV N."""
    return f"udpin:127.0.0.1:{14540 + uav_id - 1}"


def _endpoints(name: str, value: object) -> None:
    if not isinstance(value, tuple) or not all(isinstance(v, str) and v for v in value):
        raise ConfigError(name, f"expected a list of endpoint strings such as "
                                f"'tcp/127.0.0.1:7447', got {fmt_value(value)}")


LOG_LEVELS = ("DEBUG", "INFO", "WARNING", "ERROR")


@dataclass(frozen=True)
class DaemonConfig:
    """How one relay-companion process runs: its `CorePolicy` and its I/O."""

    scenario: Path  # scenario file (format v1)
    policy: CorePolicy  # what the core decides with (companion.core.policy)
    mavlink: str | None = None  # pymavlink URL; None: default_mavlink_url(uav_id)
    zenoh_connect: tuple[str, ...] = ()  # Zenoh endpoints to connect to
    zenoh_listen: tuple[str, ...] = ()  # Zenoh endpoints to listen on
    zenoh_config: Path | None = None  # Zenoh JSON5 config, the endpoints go on top
    signing_key: Path | None = None  # MAVLink 2 signing key file (protocol.signing)
    late_tick_fraction: float = 0.25  # a tick reached later than this is skipped (missed)
    # Input handling (decoding fixes, plans, tokens) per control period, at most: this
    # fraction of the period, and this many samples. The rest waits in the inbox, where
    # newer samples of the same key shed the older ones.
    input_budget_fraction: float = 0.25
    input_max_per_period: int = 2000
    # Logging.
    counters_period_s: float = 10.0  # counters are logged this often and at shutdown
    log_level: str = "INFO"
    # The flight record (companion.daemon.flight_recorder): an MCAP file of every input
    # the core took and every output, None: none. ``{uav_id}`` in the name is the id.
    record: Path | None = None
    record_max_mb: float = 1024.0  # the record stops growing at this size (MiB)

    def __post_init__(self) -> None:
        if not isinstance(self.scenario, Path):
            raise ConfigError("scenario", f"expected a path, got {fmt_value(self.scenario)}")
        if not isinstance(self.policy, CorePolicy):
            raise ConfigError("policy", f"expected a CorePolicy, got {fmt_value(self.policy)}")
        if self.mavlink is not None:
            check_string("mavlink", self.mavlink)
            if not self.mavlink.strip():
                raise ConfigError("mavlink", "empty URL")
        _endpoints("zenoh_connect", self.zenoh_connect)
        _endpoints("zenoh_listen", self.zenoh_listen)
        for name in ("zenoh_config", "signing_key", "record"):
            value = getattr(self, name)
            if value is not None and not isinstance(value, Path):
                raise ConfigError(name, f"expected a path, got {fmt_value(value)}")
        for name in ("late_tick_fraction", "input_budget_fraction"):
            value = check_number(name, getattr(self, name))
            if not 0.0 < value < 1.0:
                raise ConfigError(name, f"must be in (0, 1), got {value:g}")
        check_positive("counters_period_s", self.counters_period_s)
        if check_number("record_max_mb", self.record_max_mb) < 2.0:
            raise ConfigError("record_max_mb", f"must be >= 2, got {self.record_max_mb:g}")
        check_integer("input_max_per_period", self.input_max_per_period, 1, 10**6)
        if self.log_level not in LOG_LEVELS:
            raise ConfigError("log_level", f"must be one of {list(LOG_LEVELS)}, got "
                                           f"{fmt_value(self.log_level)}")

    @classmethod
    def flat(cls, **values: Any) -> DaemonConfig:
        """A config from flat keys (the TOML keys and flags): each goes to the
        `CorePolicy` or to the daemon by its name."""
        unknown = sorted(set(values) - set(_FIELDS))
        if unknown:
            raise ConfigError(unknown[0], "unknown configuration key")
        policy = CorePolicy(**{k: v for k, v in values.items() if k in _POLICY_FIELDS})
        return cls(policy=policy, **{k: v for k, v in values.items() if k in _DAEMON_FIELDS})

    @property
    def uav_id(self) -> int:
        return self.policy.uav_id

    @property
    def mavlink_url(self) -> str:
        return self.mavlink if self.mavlink is not None else default_mavlink_url(self.uav_id)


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
    "record": "--record",
    "record_max_mb": "--record-max-mb",
}

_POLICY_FIELDS = {f.name for f in dataclasses.fields(CorePolicy)}
_DAEMON_FIELDS = {f.name for f in dataclasses.fields(DaemonConfig)} - {"policy"}
_FIELDS = _POLICY_FIELDS | _DAEMON_FIELDS  # the flat keys
_PATH_FIELDS = ("scenario", "zenoh_config", "signing_key", "record")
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
) -> DaemonConfig:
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
        return DaemonConfig.flat(**merged)
    except ProtocolError as exc:
        head = exc.path.split(".", 1)[0].split("[", 1)[0]
        where = source.get(head, exc.path)
        if head != exc.path and where != exc.path:
            where = f"{where}{exc.path[len(head):]}"
        raise ConfigError(where, exc.message) from None

