"""Planner time per NMPC iteration: Table 4 and Fig. 18 (T1), and past them (beyond-scale).

Theory of operation. One iteration is what one companion does every 0.5 s control
period: build the planning problem (`companion.control.planning.build_problem`: the candidate
tree, every link's in-building length, the trees and metrics of Eqs. 9-16) and run the
planner (GA, Table 2), timed by `sitl_sim.harness.bench.planner.iteration_ms` on a
frozen scene: the ground vehicles predicted at constant velocity along their streets,
the other UAVs on their shared loiter circles.

- Table 4: ten sample scenarios (seeds S..S+9) of the paper's dynamic setting
  (`bench_planner.make_scene`: 3 UAVs, one of them planning, 12 ground vehicles, 30
  buildings), with the buildings and in open space; a scenario's figure is the mean of
  its timed iterations, the table gives mean ± std over the scenarios, against the
  paper's Matlab 0.29 ± 0.0088 s and 8.9 ± 0.55 s. Two timings of ours:
  - table-based (our planner): the candidate tree is scored once per iteration and
    the GA looks each chromosome's J_d up in that table;
  - paper-faithful: the same GA, every chromosome scored on its own, its whole network
    at every horizon point built anew (`sitl_sim.harness.bench.faithful_ga`). This is the
    paper's algorithm, so it is the one compared with Matlab's times.
- Fig. 18: one UAV and 30 buildings, 5..50 ground vehicles.
- beyond-scale: one UAV, 5..200 ground vehicles, in open space, with 30 buildings
  (1 km city) and with 3,000 (2 km city).

For Fig. 18 and beyond-scale a scenario's city is generated once with the most vehicles
and the first k of them are used, so a curve varies k alone.

Timing runs in this process on one thread (numba set to one thread; every kernel is
serial), after warm-up iterations that load or compile the kernels, and while no
worker pool runs. The machine is shared, so the report gives the load average.
"""

from __future__ import annotations

import logging
import math
import os
import time

import numpy as np

from sitl_sim.harness.experiments.report import Claim, ExperimentReport, Table, write_csv
from sitl_sim.harness.experiments.runner import Context
from sitl_sim.harness.experiments.stats import Power, paired_difference, paired_power, summarize

__all__ = ["PAPER_TABLE4_S", "CONTROL_PERIOD_S", "frozen_scene", "time_iterations",
           "time_faithful_iterations", "compute_time", "beyond_scale"]

log = logging.getLogger(__name__)

PAPER_TABLE4_S = {"without": (0.29, 0.0088), "with": (8.9, 0.55)}  # mean, std (Table 4)
CONTROL_PERIOD_S = 0.5  # T_s (PAPER-NOTES)
_WARMUP = 2


def frozen_scene(scenario, n_ground: int, obstructs: bool, seed: int):
    """A `bench_planner.BenchScene` of the first ``n_ground`` vehicles of ``scenario``.

    Built as `bench_planner.make_scene` builds its scenes
    (`bench_planner.scene_from_scenario`); UAV 1 plans.
    """
    import dataclasses

    from sitl_sim.harness.bench.planner import scene_from_scenario

    if not 1 <= n_ground <= len(scenario.ground):
        raise ValueError(f"n_ground: must be in 1..{len(scenario.ground)}, got {n_ground!r}")
    sc = dataclasses.replace(scenario, ground=scenario.ground[:n_ground])
    rng = np.random.default_rng(np.random.SeedSequence([seed, n_ground, 0x7E]))
    return scene_from_scenario(sc, rng, obstructs)


def time_iterations(scene, iterations: int, seed: int, *, planner: str = "ga",
                    max_s: float | None = None) -> np.ndarray:
    """Wall times (ms) of ``iterations`` whole iterations after `_WARMUP` untimed ones.

    ``max_s`` stops early (after at least 3 timed iterations) once that much time passed.
    """
    import numba

    from sitl_sim.harness.bench.planner import iteration_ms

    numba.set_num_threads(1)
    rng = np.random.default_rng(seed)
    for _ in range(_WARMUP):
        iteration_ms(scene, planner, rng)
    out = []
    t0 = time.perf_counter()
    for _ in range(iterations):
        out.append(iteration_ms(scene, planner, rng))
        if max_s is not None and len(out) >= 3 and time.perf_counter() - t0 > max_s:
            break
    return np.array(out)


def time_faithful_iterations(scene, iterations: int, seed: int) -> np.ndarray:
    """Wall times (ms) of paper-faithful GA iterations (`faithful_ga.faithful_iteration_ms`)
    after one untimed one."""
    import numba

    from sitl_sim.harness.bench.faithful_ga import faithful_iteration_ms

    numba.set_num_threads(1)
    rng = np.random.default_rng(seed)
    faithful_iteration_ms(scene, rng)
    return np.array([faithful_iteration_ms(scene, rng) for _ in range(iterations)])


def _load() -> str:
    if not hasattr(os, "getloadavg"):
        return "load average unknown"
    one, five, _ = os.getloadavg()
    return f"load average {one:.2f} (1 min), {five:.2f} (5 min) when the timing ended"


# -- T1 -------------------------------------------------------------------------------
def compute_time(ctx: Context) -> ExperimentReport:
    """T1: Table 4 (with / without buildings) and Fig. 18 (time vs ground vehicles)."""
    from sitl_sim.citygen import CityParams, generate_city
    from sitl_sim.harness.bench.planner import make_scene
    from sitl_sim.harness.experiments.plotting import errorbar_panel, pyplot, save

    name = "compute-time"
    t0 = time.perf_counter()
    out = ctx.exp_dir(name)
    reduced = ctx.settings.reduced
    seeds = ctx.seeds(full=10, reduced=2)
    iterations = 3 if reduced else 20
    faithful_iterations = 1 if reduced else 5
    counts = [5, 20] if reduced else list(range(5, 55, 5))

    rows, per_scene = [], {"without": [], "with": []}
    faithful = {"without": [], "with": []}
    for s in seeds:
        for key, setting in (("without", "paper_no_buildings"), ("with", "paper")):
            scene = make_scene(setting, s)
            ms = time_iterations(scene, iterations, s)
            per_scene[key].append(float(ms.mean()))
            rows += [(s, key, 12, i, float(v)) for i, v in enumerate(ms)]
            ms = time_faithful_iterations(scene, faithful_iterations, s)
            faithful[key].append(float(ms.mean()))
            rows += [(s, f"{key}_faithful", 12, i, float(v)) for i, v in enumerate(ms)]
    cells: dict[int, list[float]] = {k: [] for k in counts}
    for s in seeds:
        sc = generate_city(CityParams(n_uavs=1, n_ground=max(counts)),
                           np.random.default_rng(s), seed=s).scenario
        for k in counts:
            ms = time_iterations(frozen_scene(sc, k, True, s), iterations, s)
            cells[k].append(float(ms.mean()))
            rows += [(s, "fig18", k, i, float(v)) for i, v in enumerate(ms)]
    fig18 = {k: summarize(v) for k, v in cells.items()}
    load = _load()
    csv_path = write_csv(out / "runs.csv", ("seed", "setting", "n_ground", "iteration",
                                            "ms"), rows)

    summ = {k: summarize(np.array(v) / 1e3) for k, v in per_scene.items()}
    summ_f = {k: summarize(np.array(v) / 1e3) for k, v in faithful.items()}
    ratio = summ["with"].mean / summ["without"].mean
    ratio_f = summ_f["with"].mean / summ_f["without"].mean
    paper_ratio = PAPER_TABLE4_S["with"][0] / PAPER_TABLE4_S["without"][0]

    def ours(label: str, sm: dict, r: float) -> tuple[str, ...]:
        return (label, f"{sm['without'].fmt('.3g', ci=False)} ({1e3 * sm['without'].mean:.3g} ms)",
                f"{sm['with'].fmt('.3g', ci=False)} ({1e3 * sm['with'].mean:.3g} ms)", f"{r:.1f}x")

    table = Table(f"Table 4: seconds per iteration, mean ± std over {len(seeds)} sample "
                  "scenarios (GA, one planning UAV of three, 12 ground vehicles)",
                  ("", "without buildings", "with buildings", "with / without"),
                  (("paper (Matlab): each GA individual scored on its own",
                    f"{PAPER_TABLE4_S['without'][0]:g} ± {PAPER_TABLE4_S['without'][1]:g}",
                    f"{PAPER_TABLE4_S['with'][0]:g} ± {PAPER_TABLE4_S['with'][1]:g}",
                    f"{paper_ratio:.1f}x"),
                   ours("ours, paper-faithful (Python + numba): each individual scored on "
                        "its own, the paper's algorithm", summ_f, ratio_f),
                   ours("ours, table-based (Python + numba): the candidate tree scored "
                        "once, costs looked up (our planner)", summ, ratio)))
    fig_table = Table("Fig. 18: ms per iteration by number of ground vehicles (one UAV, 30 "
                      "buildings; mean ± std [95 % CI] over scenarios)",
                      ("ground vehicles", "ms per iteration"),
                      tuple((str(k), fig18[k].fmt(".3g")) for k in counts))

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4))
    errorbar_panel(ax, counts, {"GA-NMPC, 1 UAV, 30 buildings": [fig18[k] for k in counts]},
                   xlabel="number of ground vehicles", ylabel="ms per iteration",
                   title=f"Fig. 18 form: mean over {len(seeds)} scenarios, 95 % CI")
    fig_path = save(fig, out / "fig18_time_vs_ground.png")

    d = paired_difference(faithful["with"], faithful["without"])
    d_table = paired_difference(per_scene["with"], per_scene["without"])
    means = [fig18[k].mean for k in counts]
    from scipy.stats import spearmanr

    rho = float(spearmanr(counts, means).statistic) if len(counts) > 2 else \
        (1.0 if means[-1] > means[0] else -1.0)
    all_ms = np.array([r[4] for r in rows if r[1] == "with"])
    p99 = float(np.percentile(all_ms, 99))
    faithful_with_ms = [r[4] for r in rows if r[1] == "with_faithful"]
    p99_f = float(np.percentile(faithful_with_ms, 99))
    claims = [
        Claim("T1-a", "LOS obstruction dominates the iteration time: buildings multiply it",
              f"Table 4: {paper_ratio:.1f}x",
              f"paper-faithful {ratio_f:.2f}x, with minus without {d.fmt('.3g')} ms; "
              f"table-based {ratio:.2f}x ({d_table.fmt('.3g')} ms)",
              "yes" if d.above_zero() and ratio_f > 2 else ("partly" if d.mean > 0 else "no"),
              "paper-faithful with-building iterations are significantly slower (paired CI "
              "> 0) and by more than 2x (partly: slower, not 2x)",
              "exact in-building lengths over a grid index (Eq. 6) keep the buildings "
              "cheaper than the paper's; the tree table scores each reachable position once"
              if ratio_f < paper_ratio else "", power=paired_power(d)),
        Claim("T1-b", "time grows with the number of ground vehicles", "Fig. 18",
              f"{counts[0]} -> {counts[-1]} vehicles: {means[0]:.3g} -> {means[-1]:.3g} ms; "
              f"Spearman rho {rho:.2f}",
              "yes" if rho > 0.8 else ("partly" if means[-1] > means[0] else "no"),
              "rank correlation of mean time with vehicle count above 0.8 (partly: the "
              "largest count is slower than the smallest)", power=Power(len(seeds))),
        Claim("T1-c", "an iteration must fit the 0.5 s control period; Matlab misses it by "
                      "18x with buildings (the paper suggests a compiled implementation)",
              "Table 4: 8.9 s > 0.5 s",
              f"with buildings, paper-faithful {summ_f['with'].mean * 1e3:.3g} ms mean, p99 "
              f"{p99_f:.3g} ms; table-based {summ['with'].mean * 1e3:.3g} ms mean, p99 "
              f"{p99:.3g} ms",
              "yes" if p99_f < CONTROL_PERIOD_S * 1e3 else "no",
              "the 99th percentile of the paper-faithful with-building iterations is below "
              "500 ms", load, power=Power(len(faithful_with_ms), "iterations")),
    ]
    return ExperimentReport(
        name=name, title="computation time", paper_ref="Sec. 5.2, Table 4, Fig. 18",
        command=ctx.command(name), out_dir=out,
        setup=[f"Seeds {seeds[0]}..{seeds[-1]}; {iterations} timed table-based and "
               f"{faithful_iterations} paper-faithful iterations per scenario after warm-up "
               "ones; GA with Table 2's M = 15, N_g = 15, N = 5, 20 s horizon.",
               "Table-based (our planner): each iteration builds the whole planning problem "
               "from the frozen scene, scoring its candidate tree once, then the GA looks "
               "costs up (`bench_planner.iteration_ms`).",
               "Paper-faithful: the same GA scores every individual on its own, every "
               "network built anew, nothing shared (`faithful_ga.faithful_iteration_ms`); "
               "this is the algorithm the paper timed.",
               "Fig. 18 and T1-b time the table-based planner.", load],
        tables=[table, fig_table], claims=claims, figures=[fig_path], csvs=[csv_path],
        wall_time_s=time.perf_counter() - t0)


# -- beyond-scale ---------------------------------------------------------------------
def beyond_scale(ctx: Context) -> ExperimentReport:
    """Time per iteration against 5..200 ground vehicles, up to 3,000 buildings."""
    from sitl_sim.citygen import CityParams, generate_city
    from sitl_sim.harness.experiments.plotting import pyplot, save

    name = "beyond-scale"
    t0 = time.perf_counter()
    out = ctx.exp_dir(name)
    reduced = ctx.settings.reduced
    seeds = ctx.seeds(full=3, reduced=1)
    counts = [5, 20] if reduced else [5, 10, 20, 50, 100, 200]
    # label: (buildings, city side m, buildings obstruct)
    settings = ({"open space": (30, 1000.0, False), "30 buildings, 1 km": (30, 1000.0, True),
                 "300 buildings, 1 km": (300, 1000.0, True)} if reduced else
                {"open space": (30, 1000.0, False), "30 buildings, 1 km": (30, 1000.0, True),
                 "3,000 buildings, 2 km": (3000, 2000.0, True)})
    iterations, max_s = (3, 1.0) if reduced else (10, 4.0)
    rows, cells = [], {}
    for label, (n_b, size, obstructs) in settings.items():
        for s in seeds:
            sc = generate_city(CityParams(size_m=size, n_buildings=n_b, n_ground=max(counts),
                                          n_uavs=1), np.random.default_rng(s), seed=s).scenario
            for k in counts:
                ms = time_iterations(frozen_scene(sc, k, obstructs, s), iterations, s,
                                     max_s=max_s)
                cells.setdefault((label, k), []).append(float(ms.mean()))
                rows += [(label, s, k, i, float(v)) for i, v in enumerate(ms)]
    load = _load()
    csv_path = write_csv(out / "runs.csv", ("setting", "seed", "n_ground", "iteration", "ms"),
                         rows)
    summ = {key: summarize(v) for key, v in cells.items()}

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    for label in settings:
        mean = np.array([summ[(label, k)].mean for k in counts])
        std = np.array([summ[(label, k)].std if math.isfinite(summ[(label, k)].std) else 0.0
                        for k in counts])
        ax.errorbar(counts, mean, yerr=std, marker="o", ms=4, capsize=3, label=label)
    ax.axhline(CONTROL_PERIOD_S * 1e3, color="k", ls="--", lw=0.8, label="T_s = 0.5 s")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("number of ground vehicles")
    ax.set_ylabel("ms per iteration (GA, 1 UAV)")
    ax.set_title(f"Fig. 18 extended: mean ± std over {len(seeds)} cities", fontsize=10)
    ax.grid(True, which="both", lw=0.3, alpha=0.5)
    ax.legend(fontsize=7)
    fig_path = save(fig, out / "scale_time_vs_ground.png")

    header = ("ground vehicles", *settings)
    table = Table("ms per iteration (mean ± std over cities)", header,
                  tuple((str(k), *(summ[(label, k)].fmt(".3g", ci=False) for label in settings))
                        for k in counts))
    claims = []
    biggest = list(settings)[-1]
    for label in settings:
        fits = [k for k in counts if summ[(label, k)].mean < CONTROL_PERIOD_S * 1e3]
        lo_k, hi_k = counts[-2], counts[-1]
        slope = math.log(summ[(label, hi_k)].mean / summ[(label, lo_k)].mean) / \
            math.log(hi_k / lo_k)
        ok = len(fits) == len(counts)
        claims.append(Claim(
            f"X-scale-{list(settings).index(label) + 1}",
            f"(beyond the paper) one iteration fits the 0.5 s period up to {counts[-1]} "
            f"ground vehicles: {label}", "–",
            f"{summ[(label, counts[-1])].mean:.3g} ms at {counts[-1]} vehicles; fits up to "
            f"{max(fits) if fits else 'none'}; growth ~ n^{slope:.2f} between {lo_k} and "
            f"{hi_k}", "yes" if ok else "no",
            "mean time per iteration below 500 ms at every vehicle count",
            load if label == biggest else "", power=Power(len(seeds), "cities")))
    return ExperimentReport(
        name=name, title="iteration time at city scale", paper_ref="beyond Fig. 18",
        command=ctx.command(name), out_dir=out,
        setup=[f"One planning UAV (as Fig. 18), GA with Table 2's settings; {len(seeds)} "
               f"generated cities per setting, the first k of {max(counts)} ground vehicles; "
               f"up to {iterations} timed iterations per point (at most {max_s:g} s) after "
               f"{_WARMUP} warm-up ones.", load],
        tables=[table], claims=claims, figures=[fig_path], csvs=[csv_path],
        wall_time_s=time.perf_counter() - t0)

