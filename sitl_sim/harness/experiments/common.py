"""Helpers the dynamic experiments share: sizes, verdicts, per-run rows and curve CSVs.

Theory of operation. A dynamic experiment flies `MissionSpec`s over R scenarios (seeds
S..S+R-1; 30 by default) for `DYNAMIC_DURATION_S` each (the paper's time plots run
about 100-120 s), reads each mission's mean true J_mGMC (Eq. 16) and compares settings
on the same scenarios with paired differences (`stats.paired_difference`).

The paper flies ten scenarios (Sec. 5.2, Fig. 12). We fly 30 for power: the 95 % CI's
half-width is t_{0.975, R-1} * s / sqrt(R), 0.72 s at R = 10 and 0.37 s at R = 30 (s the
std of the paired differences), so 30 scenarios halve the interval and settle
differences that ten leave open.

A directional claim ("A is lower than B") gets the verdict of `directional_verdict`:

    yes     the mean difference has the claimed sign and its 95 % CI excludes 0
    partly  the sign is right but the CI includes 0 (not significant over R scenarios)
    no      the sign is wrong

and its power from `stats.paired_power`: R, whether the CI excludes 0 and, where it does
not, how many scenarios would settle it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from sitl_sim.harness.experiments.missions import MissionOutcome
from sitl_sim.harness.experiments.report import write_csv
from sitl_sim.harness.experiments.runner import Context
from sitl_sim.harness.experiments.stats import Summary

__all__ = [
    "DYNAMIC_SCENARIOS",
    "DYNAMIC_DURATION_S",
    "REDUCED_SCENARIOS",
    "REDUCED_DURATION_S",
    "dynamic_sizes",
    "directional_verdict",
    "RUN_HEADER",
    "run_row",
    "write_runs_csv",
    "write_curves_csv",
    "stack",
]

DYNAMIC_SCENARIOS = 30  # the paper flies ten (Sec. 5.2, Fig. 12); 30 for power (module doc)
DYNAMIC_DURATION_S = 120.0  # ours: the span of the paper's time plots
REDUCED_SCENARIOS = 2
REDUCED_DURATION_S = 5.0


def dynamic_sizes(ctx: Context) -> tuple[list[int], float]:
    """(scenario seeds, mission duration) of a dynamic experiment."""
    seeds = ctx.seeds(full=DYNAMIC_SCENARIOS, reduced=REDUCED_SCENARIOS)
    return seeds, REDUCED_DURATION_S if ctx.settings.reduced else DYNAMIC_DURATION_S


def directional_verdict(diff: Summary, *, positive: bool) -> str:
    """"yes", "partly" or "no" for a claimed sign of a paired difference (module doc)."""
    right = diff.mean > 0 if positive else diff.mean < 0
    if not right:
        return "no"
    significant = diff.above_zero() if positive else diff.below_zero()
    return "yes" if significant else "partly"


RUN_HEADER = ("seed", "setting", "mean_mgmc_with_uavs", "mean_mgmc_ground_only",
              "mean_weak_links_with_uavs", "mean_weak_links_ground_only", "mean_gmc_with_uavs",
              "mean_wcc_with_uavs", "step_ms_median", "step_ms_p95", "wall_s")


def run_row(o: MissionOutcome, setting: str) -> tuple:
    steps = o.step_ms if len(o.step_ms) else np.array([np.nan])
    return (o.spec.seed, setting, o.mean_mgmc, o.mean_mgmc_ground, o.mean_weak,
            o.mean_weak_ground, float(np.mean(o.gmc_with)), float(np.mean(o.wcc_with)),
            float(np.median(steps)), float(np.percentile(steps, 95)), o.wall_s)


def write_runs_csv(path: Path, labelled: Sequence[tuple[str, MissionOutcome]]) -> Path:
    """runs.csv: one row per mission with its means (RUN_HEADER)."""
    return write_csv(path, RUN_HEADER, [run_row(o, label) for label, o in labelled])


def stack(outcomes: Sequence[MissionOutcome], attr: str | Callable[[MissionOutcome], np.ndarray]
          ) -> np.ndarray:
    """(runs, periods) of one series of every outcome (all of one duration)."""
    get = attr if callable(attr) else (lambda o: getattr(o, attr))
    return np.stack([np.asarray(get(o), dtype=np.float64) for o in outcomes])


def write_curves_csv(path: Path, t_s: np.ndarray, curves: dict[str, np.ndarray]) -> Path:
    """series.csv: t_s and, per curve (runs x periods), its mean over the runs."""
    header = ["t_s"] + [f"mean_{k}" for k in curves]
    means = [np.asarray(v, dtype=np.float64).mean(axis=0) for v in curves.values()]
    rows = [(float(t),) + tuple(float(m[i]) for m in means) for i, t in enumerate(t_s)]
    return write_csv(path, header, rows)
