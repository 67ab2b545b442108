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
import sys

from protocol.links.cli import Parser, add_verbosity, log_level, run_main, setup_logging

# Subcommand modules, in the order --help lists them.
SUBCOMMANDS: tuple[str, ...] = (
    "sitl_sim.harness.evaluate",
    "sitl_sim.harness.place",
    "sitl_sim.harness.scenario_cmd",
    "sitl_sim.harness.bench.cmd",
    "sitl_sim.harness.run_cmd",
    "sitl_sim.harness.fast_cmd",
    "sitl_sim.harness.replay_cmd",
    "sitl_sim.harness.router_cmd",
    "sitl_sim.harness.experiment_cmd",
    "sitl_sim.harness.safety_report",
)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(
        prog="relay-sim",
        description=(
            "Communication-relay UAVs over a city. Evaluate a scenario's network, place "
            "relays statically (PSO), generate cities, run whole missions over localhost "
            "or in fast time, reproduce the paper's experiments, and benchmark the kernels."
        ),
        formatter_class=argparse.HelpFormatter,
    )
    add_verbosity(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for module_name in SUBCOMMANDS:
        module = importlib.import_module(module_name)
        p = module.add_parser(sub)
        p.set_defaults(_run=module.run)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(log_level(args))
    if not getattr(args, "_run", None):
        parser.print_help()
        return 2
    try:
        return run_main(f"relay-sim {args.command}", lambda: int(args._run(args) or 0))
    except KeyboardInterrupt:
        print(f"relay-sim {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
