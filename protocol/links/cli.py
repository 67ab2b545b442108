"""The console scripts' shell: one parser, the options they share, logging, the exit-2 line.

Every console script (relay-companion, relay-sitl, relay-ground, relay-gps-bridge,
relay-mavlink-bridge, relay-sim and its subcommands) is built from these pieces, so that
all of them parse, report and log the same way:

- `Parser`: argparse that refuses abbreviated options (``allow_abbrev=False``: no
  prefix reaches a flag it was not meant for) and reports a bad flag in one line,
  ``PROG: error: MESSAGE (see --help)``, exit 2. argparse makes a subcommand's parser
  of its parent's class, so relay-sim's subcommands behave the same;
  `add_subcommand` gives one its module docstring as the description, laid out as
  written.
- `int_in`: an argparse type, an integer in a range (`mavlink_id`: 1..255, the
  MAVLink system id), its error naming the range.
- The shared options: `add_scenario_uav` (``--scenario FILE --uav-id N``),
  `add_fleet`, `add_zenoh_options` (the endpoints, the mode, the JSON5 file; read by
  `zenoh_from_args` into the ``zenoh.Config`` of `protocol.links.zenoh_config`),
  `add_signing_key` (a MAVLink 2 key file, `protocol.links.signing`) and
  `add_verbosity` (read by `log_level`).
- `setup_logging`: the one log line format of every program.
- `run_main(prog, fn, *args)`: ``fn(*args)``; a `ProtocolError` (bad input: a
  scenario, a flag's value, a URL, a key file) is printed as one line
  ``PROG: error: ...`` and the exit code is 2, never a traceback.
- `stop_on_signals(stop)`: SIGINT or SIGTERM sets the event (the service finishes
  what it is doing and closes its links); a second one exits at once, code 130.
- `serve_main(parser, run, argv)`: the whole ``main`` of a service that runs until
  signalled: parse, `setup_logging`, `stop_on_signals`, then ``run(args, stop)``
  under `run_main`.

Importing this module opens nothing (Zenoh is imported by `zenoh_from_args`).
"""

from __future__ import annotations

import argparse
import logging
import signal
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path

from protocol.errors import ProtocolError
from protocol.keys import DEFAULT_FLEET

__all__ = ["LOG_FORMAT", "Parser", "add_subcommand", "int_in", "mavlink_id",
           "add_scenario_uav", "add_fleet", "add_zenoh_options", "zenoh_from_args",
           "add_signing_key", "add_verbosity", "log_level", "setup_logging", "run_main",
           "stop_on_signals", "serve_main"]

log = logging.getLogger(__name__)

LOG_FORMAT = "%(asctime)s %(levelname)s %(name)s: %(message)s"
ZENOH_MODES = ("peer", "client")  # what a program's own session may be (a router is relay-sim's)


class Parser(argparse.ArgumentParser):
    """argparse without abbreviated options, reporting a bad flag in one line (exit 2)."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("allow_abbrev", False)
        kwargs.setdefault("formatter_class", argparse.RawDescriptionHelpFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def add_subcommand(sub: argparse._SubParsersAction, name: str, help: str,
                   description: str | None) -> argparse.ArgumentParser:
    """The parser of subcommand ``name``: ``help`` in the parent's list, ``description``
    (the module docstring) in its own --help, laid out as written."""
    return sub.add_parser(name, help=help, description=description,
                          formatter_class=argparse.RawDescriptionHelpFormatter)


def int_in(low: int, high: int | None = None, note: str = "") -> Callable[[str], int]:
    """An argparse type: an integer >= ``low`` (and <= ``high``); ``note`` says why."""
    def integer(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if n < low or (high is not None and n > high):
            span = f">= {low}" if high is None else f"in {low}..{high}"
            raise argparse.ArgumentTypeError(f"must be {span}{f' ({note})' if note else ''}, "
                                             f"got {n}")
        return n

    return integer


mavlink_id = int_in(1, 255, "the MAVLink system id")


def add_scenario_uav(p: argparse.ArgumentParser, *, required: bool = True) -> None:
    """``--scenario FILE --uav-id N``: the program is UAV N of the scenario (not
    ``required``: a configuration file may give them)."""
    p.add_argument("--scenario", required=required, type=Path, metavar="FILE",
                   help="scenario JSON file (format v1): map, radio, fleet, planner")
    p.add_argument("--uav-id", required=required, type=mavlink_id, metavar="N",
                   help="which UAV of the scenario this is; also its MAVLink system id")


def add_fleet(p: argparse.ArgumentParser, default: str | None = DEFAULT_FLEET) -> None:
    """``--fleet NAME`` (``default`` None: a configuration file's, else DEFAULT_FLEET)."""
    p.add_argument("--fleet", default=default, metavar="NAME",
                   help=f"fleet name in the Zenoh keys (default {DEFAULT_FLEET!r})")


def add_zenoh_options(p: argparse.ArgumentParser, *, mode: bool = True) -> None:
    """``--zenoh-connect``, ``--zenoh-listen`` (repeatable), ``--zenoh-mode`` (with
    ``mode``) and ``--zenoh-config``; each None when not given."""
    p.add_argument("--zenoh-connect", action="append", metavar="EP",
                   help="Zenoh endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--zenoh-listen", action="append", metavar="EP",
                   help="Zenoh endpoint to listen on (repeatable)")
    if mode:
        p.add_argument("--zenoh-mode", choices=ZENOH_MODES, default=None,
                       help="Zenoh session mode (default: the config's, else peer)")
    p.add_argument("--zenoh-config", type=Path, metavar="FILE",
                   help=f"Zenoh JSON5 configuration file; the {'mode and ' if mode else ''}"
                        "endpoint flags are inserted on top")


def zenoh_from_args(args: argparse.Namespace):
    """The ``zenoh.Config`` of `add_zenoh_options`' flags (`protocol.links.zenoh_config`)."""
    from protocol.links.zenoh_config import zenoh_config

    return zenoh_config(args.zenoh_config, args.zenoh_connect or (), args.zenoh_listen or (),
                        mode=getattr(args, "zenoh_mode", None))


def add_signing_key(p: argparse.ArgumentParser, where: str, *, signs: bool = True) -> None:
    """``--signing-key FILE``: MAVLink 2 signing ``where`` (e.g. "with the autopilot");
    with ``signs``, what is sent is signed too."""
    sent = "Every frame sent is signed; unsigned" if signs else "Unsigned"
    p.add_argument("--signing-key", type=Path, metavar="FILE",
                   help=f"MAVLink 2 signing {where}: a file with the shared 32-byte key "
                        f"(raw, or 64 hex characters). {sent}, MAVLink 1, wrongly signed and "
                        "replayed frames are counted and dropped")


def add_verbosity(p: argparse.ArgumentParser, *, quiet: bool = False) -> None:
    """``-v``: WARNING, -v INFO, -vv DEBUG; or with ``quiet``: INFO, -v DEBUG, -q WARNING."""
    if quiet:
        p.add_argument("-v", "--verbose", action="count", default=0,
                       help="DEBUG logging (INFO is the default)")
        p.add_argument("-q", "--quiet", action="store_true", help="warnings and errors only")
    else:
        p.add_argument("-v", "--verbose", action="count", default=0,
                       help="more logging (-v INFO, -vv DEBUG)")


def log_level(args: argparse.Namespace) -> int:
    """The logging level of `add_verbosity`'s flags."""
    quiet = getattr(args, "quiet", None)
    if quiet is None:
        return {0: logging.WARNING, 1: logging.INFO}.get(args.verbose, logging.DEBUG)
    return logging.WARNING if quiet else (logging.DEBUG if args.verbose else logging.INFO)


def setup_logging(level: int | str) -> None:
    """The root logger at ``level`` (a number or a name such as "INFO"), in `LOG_FORMAT`."""
    logging.basicConfig(level=level, format=LOG_FORMAT)


def run_main(prog: str, fn: Callable[..., int], *args: object) -> int:
    """``fn(*args)``; a `ProtocolError` is one line ``PROG: error: ...`` on stderr, exit 2."""
    try:
        return fn(*args)
    except ProtocolError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 2


def stop_on_signals(stop: threading.Event) -> None:
    """SIGINT / SIGTERM set ``stop``; a second one exits at once (code 130)."""
    def handler(signum, frame):  # noqa: ARG001 - the signal API's signature
        if stop.is_set():
            log.warning("second %s: exiting now", signal.Signals(signum).name)
            raise SystemExit(130)
        log.info("%s: stopping", signal.Signals(signum).name)
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


def serve_main(parser: argparse.ArgumentParser,
               run: Callable[[argparse.Namespace, threading.Event], int],
               argv: Sequence[str] | None) -> int:
    """Parse ``argv``, set up logging (`log_level`) and the stop signals, then
    ``run(args, stop)`` under `run_main`."""
    args = parser.parse_args(argv)
    setup_logging(log_level(args))
    stop = threading.Event()
    stop_on_signals(stop)
    return run_main(parser.prog, run, args, stop)
