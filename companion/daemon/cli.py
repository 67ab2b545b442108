"""`relay-companion`: one UAV's relay planner, between its autopilot and the fleet's bus.

    relay-companion --scenario FILE --uav-id N [--config FILE.toml] [--mavlink URL]
                    [--fleet NAME] [--zenoh-connect EP] [--zenoh-listen EP]
                    [--zenoh-config FILE] [--planner ga|exhaustive|random|loiter|none]
                    [--autopilot ardupilot|px4] [--command-style bank|attitude|body_rate]
                    [--no-fence-upload] [--seed S] [--signing-key FILE]
                    [--record FILE.mcap] [--record-max-mb MB]
                    [--takeover] [-v] [--log-level LEVEL]

`main` maps the command line onto a `DaemonConfig` (TOML file first, flags on top),
configures logging, then runs `CompanionService(config).run()`. A bad flag, file, URL,
signing key or value prints one line naming it and exits 2; SIGINT or SIGTERM stops
the service cleanly (exit 0), a second signal skips the waiting. A ``udpin:`` port
already bound on this host, and a UAV id whose liveliness token is already alive in
the fleet (another companion commands it; ``--takeover`` overrides), are errors too.
Options must be given in full: no abbreviations (``allow_abbrev=False``), so that no
prefix reaches a flag it was not meant for. See docs/COMPANION.md.

Test hook: the hidden flag ``--fault planner-hang-after=S[,hang-for=D][,hang-every=P]``
(not in --help) makes the planner hang on purpose (`service.FaultInjection`), for the
hardening tests; it logs a warning at startup and must never be used in flight.
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from pathlib import Path

from companion.autopilot.setup import AUTOPILOTS, STYLES
from companion.control.planners import PLANNERS
from companion.daemon.config import LOG_LEVELS, ConfigError, build_config, load_toml
from protocol.errors import ProtocolError
from protocol.links import cli as console
from protocol.links.mavlink import check_mavlink_url
from protocol.links.zenoh_config import zenoh_config
from protocol.signing import load_key

__all__ = ["build_parser", "config_from_args", "parse_fault", "main"]

log = logging.getLogger(__name__)

PROG = "relay-companion"


_FAULT_KEYS = {"planner-hang-after": "planner_hang_after_s",
               "hang-for": "planner_hang_for_s", "hang-every": "planner_hang_every_s"}


def parse_fault(text: str):
    """The `FaultInjection` of ``planner-hang-after=S[,hang-for=D][,hang-every=P]``."""
    from companion.daemon.fault import FaultInjection

    values: dict[str, float] = {}
    for part in text.split(","):
        key, sep, value = part.strip().partition("=")
        if not sep or key not in _FAULT_KEYS:
            raise argparse.ArgumentTypeError(
                f"expected planner-hang-after=S[,hang-for=D][,hang-every=P], got {text!r}")
        try:
            values[_FAULT_KEYS[key]] = float(value)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{key}: expected seconds, got {value!r}") from None
    if "planner_hang_after_s" not in values:
        raise argparse.ArgumentTypeError(f"planner-hang-after=S is required, got {text!r}")
    try:
        return FaultInjection(**values)
    except ProtocolError as exc:
        raise argparse.ArgumentTypeError(exc.message) from None


def build_parser() -> argparse.ArgumentParser:
    p = console.Parser(
        prog=PROG,
        description=(
            "The companion of one relay UAV: tracks the ground vehicles from their GPS\n"
            "fixes over Zenoh, plans its turn-rate commands with the GA-NMPC around its\n"
            "peers' shared trajectories, shares its own plan, and commands its autopilot\n"
            "over MAVLink: ArduPlane in GUIDED (--autopilot ardupilot, roll commands) or\n"
            "PX4 in OFFBOARD (--autopilot px4, attitude + thrust setpoints at 20 Hz). On\n"
            "connecting it uploads the scenario's airspace as the autopilot's geofence,\n"
            "reads it back, and asks for GUIDED / OFFBOARD only once it is confirmed.\n"
            "See docs/COMPANION.md."
        ),
        epilog=(
            "examples:\n"
            "  relay-companion --scenario s.json --uav-id 1\n"
            "  relay-companion --scenario s.json --uav-id 2 --mavlink udpin:0.0.0.0:14541 "
            "--zenoh-connect tcp/10.0.0.1:7447\n"
            "  relay-companion --scenario s.json --uav-id 1 --config companion.toml "
            "--planner exhaustive"
        ),
    )
    console.add_scenario_uav(p, required=False)  # or from the TOML file
    p.add_argument("--config", type=Path, metavar="FILE.toml",
                   help="TOML configuration (see companion/daemon/example.toml); the flags "
                        "override it")
    p.add_argument("--mavlink", metavar="URL",
                   help="autopilot link, a pymavlink URL (default udpin:127.0.0.1:<14540+N-1>, "
                        "where relay-sitl sends by default)")
    console.add_fleet(p, default=None)  # None: the TOML file's, else "default"
    console.add_zenoh_options(p, mode=False)
    p.add_argument("--planner", choices=sorted(PLANNERS), help="planner (default ga)")
    p.add_argument("--autopilot", choices=AUTOPILOTS,
                   help="the autopilot flown: ardupilot (ArduPlane, GUIDED; default) or px4 "
                        "(PX4 fixed wing, OFFBOARD)")
    p.add_argument("--command-style", choices=STYLES,
                   help="how turns are commanded: ardupilot takes bank (roll only, the "
                        "default); px4 takes attitude (roll, pitch, thrust; the default) or "
                        "body_rate (rates and thrust from the companion's attitude loop)")
    p.add_argument("--no-fence-upload", action="store_true",
                   help="do not upload the scenario's airspace as the autopilot's geofence "
                        "(and do not wait for it before asking for GUIDED / OFFBOARD)")
    p.add_argument("--seed", type=console.int_in(0), metavar="S",
                   help="planner random seed (default: the UAV id)")
    console.add_signing_key(p, "with the autopilot")
    p.add_argument("--record", type=Path, metavar="FILE.mcap",
                   help="flight record: every input the core took (Zenoh samples, MAVLink "
                        "frames, liveliness, the ticks) with its time and every output, in "
                        "an MCAP file that `relay-sim replay` re-runs; {uav_id} in the name "
                        "is replaced, an existing file is never overwritten (-1, -2, ...)")
    p.add_argument("--record-max-mb", type=float, metavar="MB",
                   help="the flight record stops growing at this size (default 1024)")
    p.add_argument("--takeover", action="store_true",
                   help="start even if this UAV's liveliness token is already alive in the "
                        "fleet (a deliberate restart while the old process is still "
                        "registered); without it that is an error, exit 2")
    p.add_argument("--fault", type=parse_fault, default=None, help=argparse.SUPPRESS)
    p.add_argument("--log-level", choices=LOG_LEVELS, help="logging level (default INFO)")
    p.add_argument("-v", "--verbose", action="store_true", help="DEBUG logging")
    return p


def config_from_args(args: argparse.Namespace):
    """The `DaemonConfig` of parsed arguments: the TOML file, then the flags."""
    file_values = load_toml(args.config) if args.config is not None else {}
    cli = {
        "scenario": args.scenario,
        "uav_id": args.uav_id,
        "mavlink": args.mavlink,
        "fleet": args.fleet,
        "zenoh_connect": tuple(args.zenoh_connect) if args.zenoh_connect else None,
        "zenoh_listen": tuple(args.zenoh_listen) if args.zenoh_listen else None,
        "zenoh_config": args.zenoh_config,
        "planner": args.planner,
        "autopilot": args.autopilot,
        "command_style": args.command_style,
        "fence_upload": False if args.no_fence_upload else None,
        "seed": args.seed,
        "signing_key": args.signing_key,
        "record": args.record,
        "record_max_mb": args.record_max_mb,
        "log_level": "DEBUG" if args.verbose else args.log_level,
    }
    return build_config(file_values, cli, file_name=str(args.config) if args.config else None)


def _checked_config(args: argparse.Namespace):
    """The configuration, its URL, Zenoh settings and key file checked before anything
    is opened (each a one-line error)."""
    config = config_from_args(args)
    check_mavlink_url(config.mavlink_url)
    zenoh_config(config.zenoh_config, config.zenoh_connect, config.zenoh_listen)
    if config.signing_key is not None:
        load_key(config.signing_key)  # a bad key file fails now, in one line
    if config.record is not None:
        folder = config.record.parent
        if not folder.is_dir() or not os.access(folder, os.W_OK):
            raise ConfigError("--record", f"{config.record}: {folder} is not a writable "
                                          "folder")
    return config


def _run(args: argparse.Namespace) -> int:
    from companion.daemon.service import CompanionService

    config = _checked_config(args)
    console.setup_logging(config.log_level)
    return CompanionService(config, fault=args.fault, takeover=args.takeover).run()


def main(argv: list[str] | None = None) -> int:
    return console.run_main(PROG, _run, build_parser().parse_args(argv))


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
