"""`relay-companion`: one UAV's relay planner, between its autopilot and the fleet's bus.

    relay-companion --scenario FILE --uav-id N [--config FILE.toml] [--mavlink URL]
                    [--fleet NAME] [--zenoh-connect EP] [--zenoh-listen EP]
                    [--zenoh-config FILE] [--planner ga|exhaustive|random|loiter|none]
                    [--autopilot ardupilot|px4] [--command-style bank|attitude|body_rate]
                    [--no-fence-upload] [--seed S] [--signing-key FILE]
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
import sys
from pathlib import Path

from companion.autopilot.setup import AUTOPILOTS, STYLES
from companion.control.planners import PLANNERS
from companion.daemon.config import LOG_LEVELS, build_config, load_toml
from protocol.errors import ProtocolError
from protocol.links.mavlink import check_mavlink_url
from protocol.links.zenoh_config import zenoh_config
from protocol.signing import load_key

__all__ = ["build_parser", "config_from_args", "parse_fault", "main"]

log = logging.getLogger(__name__)


class _OneLineParser(argparse.ArgumentParser):
    """argparse that reports a bad flag in one line (and exits 2)."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def _uav_id(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if not 1 <= n <= 255:
        raise argparse.ArgumentTypeError(f"must be in 1..255 (the MAVLink system id), got {n}")
    return n


def _seed(text: str) -> int:
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {n}")
    return n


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
    p = _OneLineParser(
        prog="relay-companion",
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
        formatter_class=argparse.RawDescriptionHelpFormatter,
        allow_abbrev=False,
    )
    p.add_argument("--scenario", type=Path, metavar="FILE",
                   help="scenario JSON file (format v1): map, radio, fleet, planner")
    p.add_argument("--uav-id", type=_uav_id, metavar="N",
                   help="which UAV of the scenario this is; also its MAVLink system id")
    p.add_argument("--config", type=Path, metavar="FILE.toml",
                   help="TOML configuration (see companion/daemon/example.toml); the flags "
                        "override it")
    p.add_argument("--mavlink", metavar="URL",
                   help="autopilot link, a pymavlink URL (default udpin:127.0.0.1:<14540+N-1>, "
                        "where relay-sitl sends by default)")
    p.add_argument("--fleet", metavar="NAME", help="fleet name in the Zenoh keys (default "
                                                   "'default')")
    p.add_argument("--zenoh-connect", action="append", metavar="EP",
                   help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--zenoh-listen", action="append", metavar="EP",
                   help="Zenoh endpoint to listen on (repeatable)")
    p.add_argument("--zenoh-config", type=Path, metavar="FILE",
                   help="Zenoh JSON5 configuration; the endpoint flags are inserted on top")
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
    p.add_argument("--seed", type=_seed, metavar="S",
                   help="planner random seed (default: the UAV id)")
    p.add_argument("--signing-key", type=Path, metavar="FILE",
                   help="MAVLink 2 signing with the autopilot: a file with the shared 32-byte "
                        "key (raw, or 64 hex characters). Everything sent is signed; "
                        "unsigned, MAVLink 1, wrongly signed and replayed frames are dropped")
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
        "log_level": "DEBUG" if args.verbose else args.log_level,
    }
    return build_config(file_values, cli, file_name=str(args.config) if args.config else None)


def main(argv: list[str] | None = None) -> int:
    from companion.daemon.service import CompanionService

    args = build_parser().parse_args(argv)
    try:
        config = config_from_args(args)
        check_mavlink_url(config.mavlink_url)
        zenoh_config(config.zenoh_config, config.zenoh_connect, config.zenoh_listen)
        if config.signing_key is not None:
            load_key(config.signing_key)  # a bad key file fails now, in one line
    except ProtocolError as exc:
        print(f"relay-companion: error: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(level=getattr(logging, config.log_level),
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        return CompanionService(config, fault=args.fault, takeover=args.takeover).run()
    except ProtocolError as exc:
        print(f"relay-companion: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
