"""Built-in scenarios shipped with the package, and the optional SCENARIO argument that
defaults to one."""

import argparse
from pathlib import Path

SCENARIO_DIR = Path(__file__).resolve().parent
DEFAULT_SCENARIO = SCENARIO_DIR / "default.json"
DELFT_SCENARIO = SCENARIO_DIR / "delft.json"


def add_scenario_argument(p: argparse.ArgumentParser) -> None:
    """The positional ``scenario`` of relay-sim's subcommands, default `DEFAULT_SCENARIO`."""
    p.add_argument("scenario", nargs="?", default=str(DEFAULT_SCENARIO),
                   help=f"scenario file (default: the built-in {DEFAULT_SCENARIO.name})")
