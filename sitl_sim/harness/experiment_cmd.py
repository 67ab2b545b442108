"""`relay-sim experiment NAME [--runs R] [--out DIR] [--seed S] [--reduced] [--jobs J]
[--executor local|dask] [--scheduler ADDRESS]`.

Reproduces the paper's results (Sec. 5; PAPER-NOTES IDs S1, S2, D1-D5, T1) and goes past
them. NAME is one of the experiments below, ``all`` for every one of them in order, or
several joined by commas (``horizon,baselines``), run in one invocation so that the
missions they share fly once. Each writes into DIR/<name>/ its raw per-run data
(runs.csv, and series.csv for the time plots), its figures in the paper's form (PNG) and
claim.md: the paper's claims, our figures with their spread (mean ± std [95 % CI] over
runs) and whether each claim holds, by the criterion stated beside it. ``all`` also
writes DIR/RESULTS.md gathering every table and figure, and --results-md FILE a copy of
it with its links relative to FILE (e.g. docs/RESULTS.md). A selection (one experiment
or several) regenerates its own sections and summary rows inside DIR/RESULTS.md and
--results-md FILE where those exist, and keeps the other experiments' as they are.

Runs: run i of an experiment uses seed S + i (scene, traffic and planner streams all
follow from it), so every figure can be rerun alone. --runs overrides the default
sizes: 30 static scenes as in the paper, and 30 scenarios for the dynamic and beyond
missions, where the paper flies ten, for power (each verdict states its n and, where
the 95 % CI of a difference still includes 0, how many scenarios would settle it).
--reduced (alias --quick) is the CI size: two runs, 5 s missions, small swarms. --jobs runs
that many worker processes (default 2, the machine's cores); results do not depend
on it. Missions shared by several experiments run once per invocation.

Executors: each run is one task. --executor local (the default) is a pool of --jobs
processes on this machine; --executor dask starts a Dask LocalCluster of --jobs
workers, and with --scheduler tcp://HOST:8786 uses an existing Dask cluster instead
(`dask scheduler` on one machine, `dask worker tcp://HOST:8786` on each of the others,
every one with relay-uav[cluster] installed). The results are the same, bit for bit,
whichever executor runs them.

Experiments:
  static-sample      S1   sample scene, 2 UAVs, PSO per metric (Fig. 9)
  static-mc          S2   30 scenes, 1..N UAVs (--max-uavs, default 4) (Fig. 10)
  horizon            D1   mean mGMC vs horizon 5..25 s (Fig. 12, Table 3)
  baselines          D2   GA-NMPC vs random vs loiter over time (Fig. 13)
  num-uavs           D3   1..N UAVs (--max-uavs, default 4) (Fig. 14)
  dynamics           D4   turn-rate limit 0.1-0.3 rad/s, speed 15-25 m/s (Figs. 15-16)
  with-without       D5   mGMC and weak links with and without UAVs (Fig. 17)
  compute-time       T1   time per iteration, Table 4 and Fig. 18
  beyond-search           exhaustive search, horizons of N = 7, 8 (10 timed) vs the GA
  beyond-robustness       30 % message loss, GPS outliers, wind, a UAV lost
  beyond-beta             a floor on beta in the NMPC cost (min_beta 0, 2, 4) vs loitering
  beyond-scale            time per iteration up to 200 vehicles and 3,000 buildings
  beyond-airspace         the cost of safety: separation, keep-in and no-fly zones, in a
                          crowded scene, a head-on encounter, Delft and 8 m/s of wind
"""

from __future__ import annotations

import argparse
import logging
import shlex
import sys
from pathlib import Path

from protocol.errors import ProtocolError
from protocol.links.cli import add_subcommand
from sitl_sim.harness.executors import EXECUTORS

__all__ = ["add_parser", "run", "NAMES"]

log = logging.getLogger(__name__)

NAMES = ("all", "static-sample", "static-mc", "horizon", "baselines", "num-uavs", "dynamics",
         "with-without", "compute-time", "beyond-search", "beyond-robustness", "beyond-beta",
         "beyond-scale", "beyond-airspace")


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_subcommand(sub, "experiment",
                       "reproduce the paper's results (Sec. 5) and go past them",
                       __doc__)
    p.add_argument("name", metavar="NAME",
                   help=f"one of: {', '.join(NAMES)}; or several, comma-separated")
    p.add_argument("--runs", type=int, default=None, metavar="R",
                   help="runs (scenes / scenarios) per setting (default: each "
                        "experiment's, 30 scenarios for the missions)")
    p.add_argument("--out", type=Path, default=Path("results"), metavar="DIR",
                   help="output folder (default ./results)")
    p.add_argument("--seed", type=int, default=0, metavar="S",
                   help="base seed: run i uses S + i (default 0)")
    p.add_argument("--reduced", "--quick", action="store_true", dest="reduced",
                   help="the CI size: 2 runs, 5 s missions, small swarms")
    p.add_argument("--jobs", type=int, default=2, metavar="J",
                   help="worker processes (default 2)")
    p.add_argument("--max-uavs", type=int, default=None, metavar="N",
                   help="static-mc and num-uavs: 1..N UAVs (default 4)")
    p.add_argument("--results-md", type=Path, default=None, metavar="FILE",
                   help="also write the gathered results here, links relative to it")
    p.add_argument("--executor", choices=EXECUTORS, default="local",
                   help="where the runs execute: local processes (default) or a Dask "
                        "cluster (needs relay-uav[cluster])")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="with --executor dask: an existing cluster's scheduler, e.g. "
                        "tcp://host:8786 (default: start a LocalCluster of --jobs workers)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def experiment_names(value: str) -> list[str]:
    """NAME: one experiment, ``all``, or several joined by commas (run in one invocation,
    so that the missions they share fly once)."""
    names = [n.strip() for n in value.split(",")]
    if any(not n for n in names):
        raise ProtocolError("NAME", f"an empty name in {value!r}")
    if ALL_NAME in names and len(names) > 1:
        raise ProtocolError("NAME", f"'all' runs every experiment; list no others, got {value!r}")
    return names


ALL_NAME = "all"


def _settings(args: argparse.Namespace):
    from sitl_sim.harness.executors import check_executor
    from sitl_sim.harness.experiments.runner import Settings

    for name in experiment_names(args.name):
        if name not in NAMES:
            raise ProtocolError("NAME", f"unknown experiment {name!r}; choose one of "
                                        f"{list(NAMES)}")
    checks = (("--runs", args.runs, 1, None), ("--seed", args.seed, 0, None),
              ("--jobs", args.jobs, 1, 64), ("--max-uavs", args.max_uavs, 1, 8))
    for flag, value, lo, hi in checks:
        if value is None:
            continue
        if value < lo or (hi is not None and value > hi):
            bound = f">= {lo}" if hi is None else f"in {lo}..{hi}"
            raise ProtocolError(flag, f"must be {bound}, got {value}")
    check_executor(args.executor, args.scheduler)
    return Settings(out_dir=args.out, seed=args.seed, runs=args.runs, reduced=args.reduced,
                    jobs=args.jobs, max_uavs=args.max_uavs, progress=not args.no_progress,
                    executor=args.executor, scheduler=args.scheduler)


def run(args: argparse.Namespace) -> int:
    from sitl_sim.harness.experiments.registry import run_experiments
    from sitl_sim.harness.experiments.runner import Context

    settings = _settings(args)
    if settings.scheduler is not None:  # a bad address fails now, not after the first runs
        from sitl_sim.harness.executors import connect

        with connect(settings.scheduler) as client:
            log.info("Dask scheduler %s: %d workers", settings.scheduler,
                     len(client.scheduler_info().get("workers", {})))
    argv = ["relay-sim", *sys.argv[1:]] if sys.argv and Path(sys.argv[0]).name == \
        "relay-sim" else []
    with Context(settings, argv_command=shlex.join(argv) if argv else "") as ctx:
        reports = run_experiments(experiment_names(args.name), ctx, results_md=args.results_md)
    for r in reports:
        verdicts = ", ".join(f"{c.id} {c.holds}" for c in r.claims)
        print(f"{r.name}: {r.wall_time_s:.0f} s; {verdicts}; {r.out_dir / 'claim.md'}")
    if len(reports) > 1:
        print(f"results: {Path(settings.out_dir) / 'RESULTS.md'}")
    return 0
