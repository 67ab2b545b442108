"""`relay-sim`: one entry point for evaluating, planning, generating and running missions.

Each subcommand lives in its own module, which provides ``add_parser(subparsers)``
and ``run(args) -> int``. Modules import their heavy dependencies (numba kernels,
Zenoh) inside ``run`` so that ``relay-sim --help`` stays instant.

Errors in user input (a malformed scenario, a bad flag value) are `ProtocolError`s:
they print one line on stderr and exit with code 2, never a traceback. Options must be
given in full, in every subcommand: abbreviations are refused (``allow_abbrev=False``).
"""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from protocol.errors import ProtocolError

# Subcommand modules, in the order --help lists them.
SUBCOMMANDS: tuple[str, ...] = (
    "sitl_sim.harness.evaluate",
    "sitl_sim.harness.place",
    "sitl_sim.harness.scenario_cmd",
    "sitl_sim.harness.bench",
    "sitl_sim.harness.run_cmd",
    "sitl_sim.harness.fast_cmd",
    "sitl_sim.harness.router_cmd",
    "sitl_sim.harness.experiment_cmd",
    "sitl_sim.harness.safety_report",
)


class _Parser(argparse.ArgumentParser):
    """argparse without abbreviated options; the subcommands' parsers are of this class
    too (argparse makes them with the class of their parent)."""

    def __init__(self, *args, **kwargs) -> None:
        kwargs.setdefault("allow_abbrev", False)
        super().__init__(*args, **kwargs)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="relay-sim",
        description=(
            "Communication-relay UAVs over a city. Evaluate a scenario's network, place "
            "relays statically (PSO), generate cities, run whole missions over localhost "
            "or in fast time, reproduce the paper's experiments, and benchmark the kernels."
        ),
    )
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more logging (-v INFO, -vv DEBUG)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module_name in SUBCOMMANDS:
        module = importlib.import_module(module_name)
        p = module.add_parser(sub)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level={0: logging.WARNING, 1: logging.INFO}.get(args.verbose, logging.DEBUG),
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return int(args._run(args) or 0)
    except ProtocolError as exc:
        print(f"relay-sim {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"relay-sim {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
