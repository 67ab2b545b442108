"""`relay-sim bench comms|planner|input [--json]`: benchmarks, medians over repeats.

Timings on a shared machine are noisy, so every figure is the median of several
repeats after a warm-up (numba compilation excluded), on one core (numba threads = 1).

comms    segment-box slab tests per second; 118,000 segments against a generated
         3,000-building city; batched spanning tree + metrics per graph (n = 15, 50, 100)
planner  median wall time of one UAV's NMPC iteration (problem build + plan) for the GA
         and the exhaustive planner, in the paper's setting with and without buildings
         and at city scale
input    ground fixes one companion ingests per second (decode, ENU conversion,
         tracker), ``fixes_per_s``; target >= 10,000 (docs/SAFETY.md)
"""

from __future__ import annotations

import argparse
import json
import sys

SUITES = ("comms", "planner", "input")


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = sub.add_parser(
        "bench",
        help="benchmark the hot kernels (medians over repeats, one core)",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("suite", choices=SUITES, help="which benchmark suite to run")
    p.add_argument("--repeats", type=int, default=5, help="timed repeats per figure (default 5)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    return p


def _one_core() -> None:
    import numba

    numba.set_num_threads(1)


def run_comms(repeats: int) -> dict:
    from sitl_sim.harness.bench_geometry import (
        bench_city3000_118k_segments_ms,
        bench_segment_box_tests_per_s,
    )
    from sitl_sim.harness.bench_network import bench_tree_us_per_graph

    return {
        "segment_box_tests_per_s": bench_segment_box_tests_per_s(repeats=repeats),
        "city3000_118k_segments_ms": bench_city3000_118k_segments_ms(repeats=repeats),
        "tree_us_per_graph": bench_tree_us_per_graph(repeats=repeats),
    }


def run_planner(repeats: int) -> dict:
    from sitl_sim.harness.bench_planner import bench_planner

    return bench_planner(repeats=repeats)


def run_input(repeats: int) -> dict:
    from sitl_sim.harness.bench_input import bench_input

    return bench_input(repeats=repeats)


def _print_human(suite: str, result: dict) -> None:
    print(f"relay-sim bench {suite} (medians, one core)")
    for key, value in result.items():
        if isinstance(value, dict):
            inner = ", ".join(f"{k}: {v:.4g}" for k, v in value.items())
            print(f"  {key:28s} {inner}")
        else:
            print(f"  {key:28s} {value:.4g}")


def run(args: argparse.Namespace) -> int:
    if args.repeats < 1:
        print("relay-sim bench: error: --repeats must be >= 1", file=sys.stderr)
        return 2
    _one_core()
    result = {"comms": run_comms, "planner": run_planner, "input": run_input}[args.suite](
        args.repeats)
    if args.json:
        print(json.dumps(result))
    else:
        _print_human(args.suite, result)
    return 0
