"""The experiments by name, and running a selection of them.

Theory of operation. Each `Experiment` maps a `Context` to an `ExperimentReport` and
writes its CSV and PNG files into DIR/<name>/; `run_experiments` adds claim.md to each
and, for more than one experiment (`all`), DIR/RESULTS.md gathering every table, claim
and figure (and, on request, a second copy elsewhere, e.g. docs/RESULTS.md, its links
rewritten relative to that file). A selection of experiments with a results file that
exists already is spliced into it (`report.splice_results_md`): their sections and
summary rows are replaced, the others kept, so one experiment can be rerun without
rerunning all. The order of EXPERIMENTS is the order of `all`: the timing
experiments measure in the main process while no worker pool is running.
"""

from __future__ import annotations

import logging
import os
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from sitl_sim.harness.experiments import airspace, beyond, dynamic, static, timing
from sitl_sim.harness.experiments.report import (
    ExperimentReport,
    splice_results_md,
    write_claim_md,
    write_results_md,
)
from sitl_sim.harness.experiments.runner import Context
from sitl_sim.harness.experiments.stats import SETTLE_CAP

__all__ = ["Experiment", "EXPERIMENTS", "ALL", "run_experiments"]

log = logging.getLogger(__name__)

ALL = "all"

READING_GUIDE = (
    "How to read the tables. Figures are mean ± std [95 % CI of the mean] over the runs "
    "(scenes or scenarios; run i uses seed S + i). Settings are compared on the same runs "
    "by paired differences. A claim **holds** (yes) when the criterion beside it is met "
    "with significance where it names a direction, **partly** when the direction is right "
    "but not significant or only part of the claim is met, **vacuous** when the data could "
    "not have contradicted it (every setting tied), **no** otherwise; a claim that "
    "does not hold keeps its verdict and a note on the likely reason.",
    "",
    "Power. Beside each verdict, in brackets, is what it rests on. For a directional claim "
    "(one about the sign of a paired difference) it is n, the runs compared, and whether the "
    "95 % CI of the difference excludes 0: \"**yes** (n = 30, CI excludes 0)\". Where the "
    "CI includes 0 the claim is not settled either way, whatever the sign of the mean, and "
    "the cell adds how many scenarios would settle it: the smallest n' at which the "
    "interval's half-width t_{0.975, n'-1} s / sqrt(n') falls below |mean|, for the "
    "observed mean and std s of the differences (\"**partly** (n = 30, CI includes 0; "
    "about 85 scenarios would settle it)\"). It is a planning figure, not a promise: if "
    "the observed mean and spread were the true ones, a run of n' scenarios would exclude "
    "0 about half the time, and more scenarios would make that likelier. It reads \"more "
    f"than {SETTLE_CAP:,}\" when the difference is tiny against its spread and \"cannot be "
    "settled\" when the mean difference is exactly 0. A claim that is not such a test (a "
    "count over UAV counts, a timing, a fraction of time, a count over missions) states "
    "only its n, with what n counts: \"**yes** (n = 30 scenes)\". The dynamic and beyond "
    "experiments fly 30 scenarios where the paper flies ten (Sec. 5.2): the interval is "
    "then about half as wide.",
    "",
    "What differs from the paper. The paper gives no city layout, traffic model or GPS "
    "noise: our scenes come from the seeded street-grid generator (`sitl_sim.citygen`, "
    "1 km, 30 box buildings 10-60 m tall, 12 ground vehicles driving its road graph) with "
    "Table 1's radio and W_pb = 1 per metre (PAPER-NOTES), so absolute metric values are "
    "not the paper's; orderings and trends are what the claims test. Dynamic missions run "
    "the whole system in fast time (`relay-sim fast`): traffic with GPS noise, Kalman "
    "tracking, decentralised GA-NMPC companions exchanging plans, and the autopilot "
    "stand-ins; the metrics are scored on the true positions.",
)


@dataclass(frozen=True)
class Experiment:
    name: str
    ids: str  # the paper's result IDs (PAPER-NOTES), or "beyond"
    help: str
    run: Callable[[Context], ExperimentReport]


EXPERIMENTS: dict[str, Experiment] = {e.name: e for e in (
    Experiment("static-sample", "S1", "sample scene, 2 UAVs, PSO per metric (Fig. 9)",
               static.static_sample),
    Experiment("static-mc", "S2", "Monte Carlo scenes, 1..N UAVs, PSO per metric (Fig. 10)",
               static.static_mc),
    Experiment("horizon", "D1", "mean mGMC vs NMPC horizon length (Fig. 12, Table 3)",
               dynamic.horizon),
    Experiment("baselines", "D2", "GA-NMPC vs random vs loiter over time (Fig. 13)",
               dynamic.baselines),
    Experiment("num-uavs", "D3", "mean mGMC vs number of UAVs (Fig. 14)", dynamic.num_uavs),
    Experiment("dynamics", "D4", "turn-rate limit and speed (Figs. 15-16)", dynamic.dynamics),
    Experiment("with-without", "D5", "mGMC and weak links with and without UAVs (Fig. 17)",
               dynamic.with_without),
    Experiment("compute-time", "T1", "planner time per iteration (Table 4, Fig. 18)",
               timing.compute_time),
    Experiment("beyond-search", "beyond", "exhaustive search and longer horizons vs the GA",
               beyond.beyond_search),
    Experiment("beyond-robustness", "beyond", "message loss, GPS outliers, wind, a lost UAV",
               beyond.beyond_robustness),
    Experiment("beyond-beta", "beyond", "a floor on beta in the NMPC cost vs the paper's",
               beyond.beyond_beta),
    Experiment("beyond-scale", "beyond", "iteration time up to 200 vehicles, 3,000 buildings",
               timing.beyond_scale),
    Experiment("beyond-airspace", "beyond", "the cost of safety: separation, keep-in, no-fly",
               airspace.beyond_airspace),
)}


def _machine() -> str:
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    return (f"Machine: {platform.machine()}, {os.cpu_count()} cores, Python "
            f"{platform.python_version()}; 1-min load average {load:.2f} at the end.")


def run_experiments(names: Sequence[str], ctx: Context, *,
                    results_md: Path | None = None) -> list[ExperimentReport]:
    """Run ``names`` (or every experiment for ["all"]) in registry order.

    ``all`` writes DIR/RESULTS.md (and ``results_md``); a selection (one experiment or
    several) splices its reports into DIR/RESULTS.md and ``results_md`` where those
    exist."""
    wanted = list(EXPERIMENTS) if list(names) == [ALL] else list(names)
    for n in wanted:
        if n not in EXPERIMENTS:
            raise ValueError(f"experiment: unknown {n!r}; choose one of "
                             f"{[ALL, *EXPERIMENTS]}")
    reports = []
    t0 = time.perf_counter()
    for n in wanted:
        log.info("experiment %s", n)
        report = EXPERIMENTS[n].run(ctx)
        write_claim_md(report)
        reports.append(report)
        log.info("experiment %s done in %.0f s", n, report.wall_time_s)
    total_s = time.perf_counter() - t0
    if list(names) == [ALL]:
        preamble = [f"Every experiment with its defaults (`--runs` unset: the paper's "
                    f"sizes, but 30 scenarios for the dynamic and beyond missions where "
                    f"the paper flies ten), base seed {ctx.settings.seed}, "
                    f"{ctx.settings.workers}{', reduced CI size' if ctx.settings.reduced else ''}; "
                    f"elapsed {total_s / 60.0:.1f} min.", "", _machine(), "", *READING_GUIDE]
        command = ctx.argv_command or ctx.command(ALL)
        write_results_md(reports, Path(ctx.settings.out_dir) / "RESULTS.md", command=command,
                         preamble=preamble)
        if results_md is not None:
            write_results_md(reports, results_md, command=command, preamble=preamble)
    else:
        command = ctx.argv_command or " ; ".join(ctx.command(n) for n in wanted)
        for target in (Path(ctx.settings.out_dir) / "RESULTS.md", results_md):
            if target is not None and Path(target).exists():
                splice_results_md(reports, target, command=command)
            elif target is not None and target == results_md:
                write_results_md(reports, target, command=command)
    return reports
