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
import gc
import importlib
import sys

from protocol.links.cli import Parser, add_verbosity, log_level, run_main, setup_logging

# Subcommands and their modules, in the order --help lists them.
SUBCOMMANDS: tuple[tuple[str, str], ...] = (
    ("evaluate", "sitl_sim.harness.evaluate"),
    ("place", "sitl_sim.harness.place"),
    ("scenario", "sitl_sim.harness.scenario_cmd"),
    ("bench", "sitl_sim.harness.bench.cmd"),
    ("run", "sitl_sim.harness.run_cmd"),
    ("fast", "sitl_sim.harness.fast_cmd"),
    ("replay", "sitl_sim.harness.replay_cmd"),
    ("router", "sitl_sim.harness.router_cmd"),
    ("experiment", "sitl_sim.harness.experiment_cmd"),
    ("safety-report", "sitl_sim.harness.safety_report"),
)


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of every subcommand, or of ``command`` alone: then only its module is
    imported (``relay-sim fast`` does not load the real-time harness)."""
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
    for name, module_name in SUBCOMMANDS:
        if command is not None and name != command:
            continue
        module = importlib.import_module(module_name)
        p = module.add_parser(sub)
        p.set_defaults(_run=module.run)
    return parser


def _command_of(argv: list[str]) -> str | None:
    """The subcommand ``argv`` names (its first word that is no option), if it is one."""
    names = {name for name, _ in SUBCOMMANDS}
    for word in argv:
        if not word.startswith("-"):
            return word if word in names else None
    return None


def main(argv: list[str] | None = None) -> int:
    """The console script (``argv`` None: the process's own) or a call with ``argv``."""
    try:
        return _main(argv)
    finally:
        if argv is None:
            # The process ends next, and the interpreter's last collection would walk
            # every object numpy, scipy and numba loaded (0.25-0.3 s after a fast-time
            # mission) to find no garbage: they are frozen out of its reach. Every
            # command has closed its outputs by now; atexit handlers and reference
            # counts still run as before.
            gc.freeze()


def _main(argv: list[str] | None) -> int:
    words = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(_command_of(words))
    args = parser.parse_args(words)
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
