"""`relay-sim bench comms|planner|input|pruning|fast [--json]`: benchmarks, medians over repeats.

Timings on a shared machine are noisy, so every figure is the median of several
repeats after a warm-up (numba compilation excluded), on one core (numba threads = 1).

comms    every figure times a production function (`comms_callables`):
         segment_box_tests_per_s     Obstruction.lengths_m: segment-building tests per
                                     second through the spatial index, 20,000 links in a
                                     generated 3,000-box city
         city3000_118k_segments_ms   Obstruction.lengths_m: ms for 118,000 links in that
                                     city
         tree_us_per_graph           companion.comms.metrics.tree_metrics: us per graph of the
                                     batched spanning tree + metrics (n = 15, 50, 100)
planner  companion.control.planning.build_problem, then the planner's plan (GaPlanner.plan,
         ExhaustivePlanner.plan): median ms of one UAV's whole NMPC iteration, in the
         paper's setting with and without buildings and at city scale
         (`planner_callables`)
pruning  the same iteration with the fixed-fixed link pruning never on, always on and
         as the code decides (companion.control.nmpc_cost._PRUNE_MIN_WORK), over 5..200
         ground vehicles and 0, 30, 300 and 3,000 buildings (`bench_pruning`; an hour)
input    ground fixes one companion ingests per second (decode, ENU conversion,
         tracker), ``fixes_per_s``; target >= 10,000 (docs/SAFETY.md)
fast     whole-process wall time of `relay-sim fast --duration D` on the default
         scenario (imports, kernels from numba's cache, the mission, the outputs and,
         unless --no-plots, the plots), each repeat a fresh process (`bench_fast`,
         --repeats 3 is the figure quoted); --against DIR times another checkout
         alternately with it, for a before / after ratio on one machine at one load
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable
from pathlib import Path

from protocol.links.cli import add_subcommand

SUITES = ("comms", "planner", "input", "pruning", "fast")


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = add_subcommand(sub, "bench",
                       "benchmark the hot kernels (medians over repeats, one core)",
                       __doc__)
    p.add_argument("suite", choices=SUITES, help="which benchmark suite to run")
    p.add_argument("--repeats", type=int, default=5, help="timed repeats per figure (default 5)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    p.add_argument("--duration", type=float, default=120.0, metavar="S",
                   help="fast: the mission's length in seconds (default 120)")
    p.add_argument("--no-plots", action="store_true", help="fast: without map.png, metrics.png")
    p.add_argument("--against", type=Path, default=None, metavar="DIR",
                   help="fast: also time the checkout in DIR, alternating with this one")
    return p


def _one_core() -> None:
    import numba

    numba.set_num_threads(1)


def comms_callables() -> dict[str, Callable]:
    """The production function each ``comms`` figure times, by figure key."""
    from companion.comms.metrics import tree_metrics
    from companion.comms.obstruction import Obstruction

    return {"segment_box_tests_per_s": Obstruction.lengths_m,
            "city3000_118k_segments_ms": Obstruction.lengths_m,
            "tree_us_per_graph": tree_metrics}


def planner_callables() -> dict[str, tuple[Callable, Callable]]:
    """(problem build, plan) that each ``planner`` figure times, by figure key."""
    from companion.control.planners.exhaustive import ExhaustivePlanner
    from companion.control.planners.ga import GaPlanner
    from companion.control.planning import build_problem

    return {"ga_ms": (build_problem, GaPlanner.plan),
            "exhaustive_ms": (build_problem, ExhaustivePlanner.plan)}


def run_comms(repeats: int) -> dict:
    from sitl_sim.harness.bench.geometry import (
        bench_city3000_118k_segments_ms,
        bench_segment_box_tests_per_s,
    )
    from sitl_sim.harness.bench.network import bench_tree_us_per_graph

    fn = comms_callables()
    return {
        "segment_box_tests_per_s": bench_segment_box_tests_per_s(
            repeats=repeats, lengths=fn["segment_box_tests_per_s"]),
        "city3000_118k_segments_ms": bench_city3000_118k_segments_ms(
            repeats=repeats, lengths=fn["city3000_118k_segments_ms"]),
        "tree_us_per_graph": bench_tree_us_per_graph(repeats=repeats,
                                                     kernel=fn["tree_us_per_graph"]),
    }


def run_planner(repeats: int) -> dict:
    from sitl_sim.harness.bench.planner import bench_planner

    return bench_planner(repeats=repeats, callables=planner_callables())


def run_pruning(repeats: int, progress: bool) -> dict:
    from tqdm import tqdm

    from sitl_sim.harness.bench.pruning import COUNTS, SETTINGS, pruning_table

    seeds = (0, 1, 2)
    with tqdm(total=len(SETTINGS) * len(seeds) * len(COUNTS), desc="pruning", unit="point",
              file=sys.stderr, disable=not progress, leave=False) as bar:
        table = pruning_table(seeds=seeds, repeats=repeats,
                              progress=lambda *_: bar.update(1))
    return {label: {str(k): v for k, v in rows.items()} for label, rows in table.items()}


def run_input(repeats: int) -> dict:
    from sitl_sim.harness.bench.input import bench_input

    return bench_input(repeats=repeats)


def run_fast_bench(args: argparse.Namespace) -> dict:
    from tqdm import tqdm

    from sitl_sim.harness.bench.fast import bench_fast, check_against

    if args.against is not None:
        check_against(args.against)
    runs = args.repeats * (2 if args.against is not None else 1)
    with tqdm(total=runs, desc="bench fast", unit="run", file=sys.stderr,
              disable=args.json, leave=False) as bar:
        return bench_fast(repeats=args.repeats, duration_s=args.duration,
                          plots=not args.no_plots, against=args.against,
                          progress=lambda: bar.update(1))


def _print_human(suite: str, result: dict) -> None:
    if suite == "pruning":
        from sitl_sim.harness.bench.pruning import markdown

        print("relay-sim bench pruning: ms per NMPC iteration (GA, 1 UAV; median of "
              "repeats, mean of 3 cities)")
        print(markdown({lab: {int(k): v for k, v in rows.items()}
                        for lab, rows in result.items()}))
        return
    print(f"relay-sim bench {suite} (medians, one core)")
    for key, value in result.items():
        if isinstance(value, list):
            print(f"  {key:28s} " + ", ".join(f"{v:.4g}" for v in value))
        elif isinstance(value, dict):
            inner = ", ".join(f"{k}: {v:.4g}" for k, v in value.items())
            print(f"  {key:28s} {inner}")
        else:
            print(f"  {key:28s} {value:.4g}")


def run(args: argparse.Namespace) -> int:
    if args.repeats < 1:
        print("relay-sim bench: error: --repeats must be >= 1", file=sys.stderr)
        return 2
    if not (math.isfinite(args.duration) and args.duration > 0):
        print("relay-sim bench: error: --duration must be a finite number > 0",
              file=sys.stderr)
        return 2
    if args.suite == "fast":
        try:
            result = run_fast_bench(args)
        except ValueError as exc:
            print(f"relay-sim bench: error: {exc}", file=sys.stderr)
            return 2
    elif args.suite == "comms":
        _one_core()
        result = run_comms(args.repeats)
    elif args.suite == "planner":
        _one_core()
        result = run_planner(args.repeats)
    elif args.suite == "input":
        _one_core()
        result = run_input(args.repeats)
    else:
        _one_core()
        result = run_pruning(args.repeats, progress=not args.json)
    if args.json:
        print(json.dumps(result))
    else:
        _print_human(args.suite, result)
    return 0
