"""`relay-sim fast [SCENARIO] [--duration S] [--out DIR] [--seed S] [--planner P]
[--autopilot ardupilot|px4]`: the mission of `relay-sim run`, in fast time, in one process.

The same ground traffic, autopilot state machine and aircraft model, and companion cores
as the real-time mission, wired in memory (`sitl_sim.harness.fast_time`); the same
recorder and outputs (`sitl_sim.harness.mission`): summary.json, timeseries.csv,
map.png and metrics.png in DIR. Deterministic for a seed: the planners get no wall-time
budget. Experiment options: --metric (J_z of Eq. 30), --horizon (a Table 3 row),
--speed and --max-turn-rate (fleet, Table 2), --uavs N (the first N UAVs), and
--aircraft-start S to replay a real-time run's start (its autopilots boot S seconds
after the traffic). --autopilot px4 flies relay-sitl's PX4 profile (OFFBOARD, streamed
attitude and thrust setpoints) instead of its ArduPlane profile. The scenario's airspace
is uploaded as each autopilot's geofence and verified before GUIDED / OFFBOARD, as
relay-companion does. --mcap FILE writes the mission as a Foxglove scene, --live streams
it (paced: --live-pace) over Foxglove's WebSocket server (docs/FOXGLOVE.md). --record:
each companion keeps a flight record in DIR (companion-<N>.mcap), which `relay-sim
replay` re-runs exactly. Each period's plans are solved in a worker process while the
aircraft fly (--plan-processes N; 0 keeps them in the mission's process), or on
--plan-threads N threads; the records do not depend on it
(`sitl_sim.harness.plan_pool`). Unless --no-plots, the plots are drawn by two worker
processes that warm up while the mission flies (`sitl_sim.harness.plot_workers`).
"""

from __future__ import annotations

import argparse
import gc
import logging
import os
import sys

from protocol.links.cli import add_subcommand
from protocol.params import HORIZON_PRESETS_S, METRICS
from sitl_sim.harness.foxglove_sink import add_scene_arguments, with_scene
from sitl_sim.harness.mission import add_common_arguments, check_out_dir, default_out_dir

__all__ = ["add_parser", "run"]

log = logging.getLogger(__name__)


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_subcommand(sub, "fast", "run a whole mission in fast time, in one process", __doc__)
    add_common_arguments(p, default_duration_s=120.0)
    p.add_argument("--metric", choices=METRICS, default=None,
                   help="planning metric J_z (default: the scenario's)")
    p.add_argument("--horizon", type=int, choices=sorted(HORIZON_PRESETS_S), default=None,
                   metavar="S", help="horizon preset in seconds, a Table 3 row "
                   f"({', '.join(str(k) for k in sorted(HORIZON_PRESETS_S))}; default: the "
                   "scenario's)")
    p.add_argument("--speed", type=float, default=None, metavar="M_S",
                   help="UAV airspeed v in m/s (default: the scenario's fleet)")
    p.add_argument("--max-turn-rate", type=float, default=None, metavar="RAD_S",
                   help="turn-rate limit omega_max in rad/s (default: the scenario's fleet)")
    p.add_argument("--uavs", type=int, default=None, metavar="N",
                   help="fly only the first N UAVs of the scenario")
    p.add_argument("--aircraft-start", type=float, default=0.0, metavar="S",
                   help="boot the autopilots S seconds after the traffic starts, as a real-time "
                        "run does (its summary.json's aircraft_start_s; default 0)")
    p.add_argument("--no-plots", action="store_true", help="skip map.png and metrics.png")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no summary")
    p.add_argument("--record", action="store_true",
                   help="a flight record per companion in DIR (companion-<N>.mcap), for "
                        "relay-sim replay")
    p.add_argument("--plan-processes", type=int, default=None, metavar="N",
                   help="solve each period's plans in N worker processes while the "
                        "aircraft fly (default: 1 on a machine of 2 or more cores, else 0: "
                        "in the mission's process); the results do not depend on it")
    p.add_argument("--plan-threads", type=int, default=None, metavar="N",
                   help="solve each period's plans on N threads instead (default 1); the "
                        "results do not depend on it")
    add_scene_arguments(p, pace=True)
    return p


def plan_runners(processes: int | None, threads: int | None) -> tuple[int, int]:
    """--plan-processes and --plan-threads: (processes >= 0, threads >= 1). Unset, the
    plans go to one worker process on a machine of two or more cores (the mission's
    own process holds the GIL; plan threads gain nothing: plan_pool), else they stay in
    the mission's process."""
    from protocol.errors import ProtocolError

    if processes is not None and processes < 0:
        raise ProtocolError("--plan-processes", f"must be an integer >= 0, got {processes}")
    if threads is not None and threads < 1:
        raise ProtocolError("--plan-threads", f"must be an integer >= 1, got {threads}")
    if processes and threads is not None and threads > 1:
        raise ProtocolError("--plan-threads", "give --plan-processes or --plan-threads, "
                                              "not both")
    if processes is None:
        processes = 0 if (threads or 1) > 1 or (os.cpu_count() or 1) < 2 else 1
    return processes, threads or 1


def run(args: argparse.Namespace) -> int:
    from protocol.scenario import load_scenario
    from sitl_sim.harness.plot_workers import start_plot_workers

    # Loading (numpy, scipy, numba, the city and its roads) makes some 140,000 objects
    # that live as long as the process, and the collector's full passes over them while
    # loading cost about 0.15 s to find nothing. So it is paused until the first period,
    # when what was loaded is frozen out of its reach (`_collector_back`), as the daemon
    # does once it has loaded (companion.daemon.service); then it runs as before, over
    # what the mission allocates.
    gc.disable()
    try:
        processes, threads = plan_runners(args.plan_processes, args.plan_threads)
        if threads > 1:
            # A plan thread leaving a compiled kernel waits for the GIL until the thread
            # holding it reaches a kernel of its own or the switch interval ends (5 ms by
            # default, a whole plan): 0.1 ms lets the threads interleave.
            sys.setswitchinterval(1e-4)
        scenario = load_scenario(args.scenario)
        out = check_out_dir(args.out or default_out_dir("fast"))
        # The plot worker imports matplotlib on what the mission leaves; the plan
        # workers start once the world is built (FastWorld).
        plotter = None if args.no_plots else start_plot_workers()
        try:
            return _fly(args, scenario, out, processes, threads, plotter)
        finally:
            if plotter is not None:
                plotter.close()
    finally:
        gc.enable()


def _collector_back(on_period):
    """``on_period`` (or nothing) after, at the first period, the loaded objects are
    frozen and the collector paused by `run` runs again."""
    def hook(world, record):
        if not gc.isenabled():
            gc.freeze()
            gc.enable()
        if on_period is not None:
            on_period(world, record)
    return hook


def _fly(args, scenario, out, processes: int, threads: int, plotter) -> int:
    from sitl_sim.harness.fast_mission import run_fast
    from sitl_sim.harness.mission import format_summary, write_outputs

    result = with_scene(args, "fast", lambda on_period: run_fast(
        scenario, args.duration, args.seed, args.planner, metric=args.metric,
        horizon_s=args.horizon, speed_m_s=args.speed, max_turn_rate_rad_s=args.max_turn_rate,
        n_uavs=args.uavs, aircraft_start_s=args.aircraft_start, progress=not args.quiet,
        autopilot=args.autopilot, on_period=_collector_back(on_period),
        record_dir=out if args.record else None, plan_threads=threads,
        plan_processes=processes), scenario)
    summ = write_outputs(result, out, plots=not args.no_plots, plotter=plotter)
    if not args.quiet:
        print(format_summary(summ, out), file=sys.stderr)
        print(f"  wall time {result.extras['wall_time_s']:.2f} s", file=sys.stderr)
    return 0
