"""`relay-sim run [SCENARIO] [--duration S] [--out DIR] [--seed S] [--planner P]
[--autopilot ardupilot|px4]`: a whole mission over localhost, as real processes
(`sitl_sim.harness.live_mission` runs it)."""

from __future__ import annotations

import argparse
from pathlib import Path

from protocol.links.cli import add_fleet, add_subcommand
from sitl_sim.harness.foxglove_sink import add_scene_arguments, with_scene
from sitl_sim.harness.live_mission import RunConfig, run_mission
from sitl_sim.harness.mission import add_common_arguments, check_out_dir, default_out_dir

__all__ = ["add_parser", "run"]


RUN_DESCRIPTION = """\
Run a whole mission over localhost as real processes: an embedded Zenoh router (or the
routers of --zenoh-router), relay-ground, and one relay-companion and one relay-sitl per
UAV. A recorder follows the ground truth over Zenoh and every aircraft over a second
MAVLink link, and scores the true network (GMC, WCC, mGMC, beta, weak links) every control
period, with and without the UAVs. A live progress line shows on stderr; Ctrl-C stops
every child.

DIR receives summary.json, timeseries.csv, map.png, metrics.png, the tlogs (uav<N>.tlog),
every process's log (logs/) and each companion's flight record (companion-<N>.mcap, for
`relay-sim replay`; --no-record: none). --mcap FILE / --live: the mission as a Foxglove
scene.
"""


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_subcommand(sub, "run",
                       "run a whole mission over localhost as real processes",
                       RUN_DESCRIPTION)
    add_common_arguments(p, default_duration_s=60.0)
    p.add_argument("--zenoh-router", action="append", default=[], metavar="EP",
                   help="use this external zenohd router (e.g. tcp/10.0.0.1:7447) instead of "
                        "the embedded one; repeat to spread the companions over several")
    add_fleet(p)
    p.add_argument("--no-plots", action="store_true", help="skip map.png and metrics.png")
    add_scene_arguments(p)
    p.add_argument("--no-record", action="store_true", help="no flight records")
    return p


def run(args: argparse.Namespace) -> int:
    out = check_out_dir(args.out or default_out_dir("run"))
    config = RunConfig(scenario_path=Path(args.scenario), out_dir=Path(out),
                       duration_s=args.duration, seed=args.seed, planner=args.planner,
                       autopilot=args.autopilot, fleet=args.fleet,
                       zenoh_routers=tuple(args.zenoh_router), plots=not args.no_plots,
                       record=not args.no_record)
    result = with_scene(args, "run", lambda on_period: run_mission(config, on_period))
    if result is None or not result.records:
        return 1
    codes = result.extras.get("exit_codes", {})
    return 0 if all(c == 0 for c in codes.values()) else 1
