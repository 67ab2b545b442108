"""Past the paper: better search and longer horizons (beyond-search), and faults
(beyond-robustness), in the dynamic setting of Sec. 5.2.

Theory of operation. The three experiments fly the common mission of `dynamic` (3 UAVs,
12 ground vehicles, 30 buildings, 120 s, `common.DYNAMIC_SCENARIOS` = 30 scenarios: the
paper's ten would leave most of these differences open, see common) and compare each
variant with the paper's GA-NMPC on the same scenarios (paired differences of the
mission-mean J_mGMC); a directional claim's power is `stats.paired_power`.

beyond-search. The planning problem scores its whole candidate tree when it is built
(`companion.control.nmpc_cost.PlanningProblem`: every feasible prefix, at most 3^k at depth k),
so after the build every sequence's J_d is a lookup and the exhaustive search costs
about what the GA costs: it is the exact optimum of the same problem in the same time.
The variants: the exhaustive search at the paper's N = 5 (Table 3, 20 s), and N = 7
and 8 steps over the same 20 s (the first step the 0.5 s control period, the others
equal), with the GA and exhaustively. The tree grows about 2.7x per step on the
5-level grid, so N = 8 scores ~3,300 leaves and N = 10 ~23,000: N = 10 is timed on the
frozen paper scene only (`timing.frozen_scene`), since flying it in closed loop costs
too much experiment time. A beam search would score fewer nodes, but the problem is
built in full before any planner runs, so it would save nothing here. Whether a variant
fits the 0.5 s period is read from its measured iteration times (median and 95th
percentile of every companion step in the missions).

beyond-beta. With beta = 0 (no tree link above W_d in the current network) J_mGMC is 0
for every candidate, the cost is flat in position and only the control term of Eq. 31
is left: it is smallest for u = 0, so the GA flies straight on, often out of the area,
and is far away when weak links appear again. `PlannerParams.min_beta` (ours) is a
floor on the planner's beta: with 2 the worst tree link always counts. Variants: the
paper (0), 2 and 4, with the loiter baseline for reference.

beyond-robustness. The faults of `missions.MissionSpec`: 30 % loss of GPS fixes and
peer plans per receiver, GPS outliers (5 % of fixes 100 m off), a steady 5 m/s wind
the planner does not model, and UAV 1 lost halfway through. References: the nominal
mission, two UAVs from the start, and no UAVs (the ground-only network).
"""

from __future__ import annotations

import dataclasses
import logging
import time

import numpy as np

from sitl_sim.harness.experiments.common import (
    directional_verdict,
    dynamic_sizes,
    stack,
    write_curves_csv,
    write_runs_csv,
)
from sitl_sim.harness.experiments.missions import (
    DEFAULT_HORIZON_S,
    MissionSpec,
    fly_mission,
    uniform_horizon_s,
)
from sitl_sim.harness.experiments.report import Claim, ExperimentReport, Table
from sitl_sim.harness.experiments.runner import Context
from sitl_sim.harness.experiments.stats import (
    Power,
    paired_difference,
    paired_power,
    summarize,
)
from sitl_sim.harness.experiments.timing import CONTROL_PERIOD_S

__all__ = ["SEARCH_VARIANTS", "TIMED_ONLY_STEPS", "FAULTS", "MIN_BETAS", "beyond_search",
           "beyond_robustness", "beyond_beta"]

log = logging.getLogger(__name__)

# label: (planner, horizon steps)
SEARCH_VARIANTS: dict[str, tuple[str, tuple[float, ...]]] = {
    "GA, N = 5 (paper)": ("ga", DEFAULT_HORIZON_S),
    "exhaustive, N = 5": ("exhaustive", DEFAULT_HORIZON_S),
    "GA, N = 7": ("ga", uniform_horizon_s(7)),
    "exhaustive, N = 7": ("exhaustive", uniform_horizon_s(7)),
    "exhaustive, N = 8": ("exhaustive", uniform_horizon_s(8)),
}
REDUCED_VARIANTS = ("GA, N = 5 (paper)", "exhaustive, N = 5", "exhaustive, N = 7")
TIMED_ONLY_STEPS = 10  # N timed on the frozen scene, not flown
REDUCED_TIMED_ONLY_STEPS = 8
PAPER_LABEL = "GA, N = 5 (paper)"

WIND_ENU_M_S = (5.0, 0.0)  # from the west, a quarter of the airspeed (ours)
FAULTS = ("30 % message loss", "GPS outliers (5 %, 100 m)", "wind 5 m/s", "UAV 1 lost at "
          "half time")


def _fault_spec(label: str, seed: int, duration_s: float) -> MissionSpec:
    base = MissionSpec(seed, duration_s)
    changes = {
        "nominal": {},
        "30 % message loss": {"loss_prob": 0.3},
        "GPS outliers (5 %, 100 m)": {"gps_outlier_prob": 0.05},
        "wind 5 m/s": {"wind_enu_m_s": WIND_ENU_M_S},
        "UAV 1 lost at half time": {"uav_lost_at_s": 0.5 * duration_s},
        "2 UAVs from the start": {"n_uavs": 2},
    }[label]
    return dataclasses.replace(base, **changes)


def _frozen_times(ctx: Context, steps: tuple[float, ...], planner: str, seeds: list[int],
                  iterations: int) -> np.ndarray:
    """ms per iteration on frozen paper scenes with this horizon (timing.frozen_scene)."""
    from sitl_sim.harness.experiments.missions import generated_city
    from sitl_sim.harness.experiments.timing import frozen_scene, time_iterations

    out = []
    for s in seeds:
        sc = generated_city(s, 3).scenario
        sc = dataclasses.replace(sc, planner=dataclasses.replace(sc.planner,
                                                                 horizon_steps_s=steps))
        out.append(time_iterations(frozen_scene(sc, len(sc.ground), True, s), iterations, s,
                                   planner=planner, max_s=3.0))
    return np.concatenate(out)


def beyond_search(ctx: Context) -> ExperimentReport:
    """Exhaustive search and longer horizons against the paper's GA, same 0.5 s period."""
    from sitl_sim.harness.experiments.plotting import errorbar_panel, pyplot, save

    name = "beyond-search"
    t0 = time.perf_counter()
    out = ctx.exp_dir(name)
    seeds, duration = dynamic_sizes(ctx)
    reduced = ctx.settings.reduced
    variants = {k: v for k, v in SEARCH_VARIANTS.items() if not reduced or k in
                REDUCED_VARIANTS}
    timed_n = REDUCED_TIMED_ONLY_STEPS if reduced else TIMED_ONLY_STEPS
    specs = {label: [MissionSpec(s, duration, planner=p, horizon_steps_s=h) for s in seeds]
             for label, (p, h) in variants.items()}
    res = ctx.cached_groups(fly_mission, specs, desc=name)
    csv_path = write_runs_csv(out / "runs.csv", [(label, o) for label, v in res.items()
                                                 for o in v])
    m = {label: np.array([o.mean_mgmc for o in v]) for label, v in res.items()}
    steps = {label: np.concatenate([o.step_ms for o in v]) for label, v in res.items()}
    timing_seeds = seeds[:1] if reduced else seeds[:3]
    frozen_iters = 2 if reduced else 5
    timed_only = _frozen_times(ctx, uniform_horizon_s(timed_n), "exhaustive", timing_seeds,
                               frozen_iters)
    frozen = {label: _frozen_times(ctx, h, p, timing_seeds, frozen_iters)
              for label, (p, h) in variants.items()}

    base = m[PAPER_LABEL]
    rows, claims = [], []
    for label in variants:
        d = paired_difference(m[label], base)
        st = steps[label]
        rows.append((label, summarize(m[label]).fmt(".4g"),
                     "–" if label == PAPER_LABEL else d.fmt(".3g"),
                     "–" if label == PAPER_LABEL else f"{100 * d.mean / base.mean():+.1f} %",
                     f"{np.median(st):.3g} / {np.percentile(st, 95):.3g}",
                     f"{np.mean(frozen[label]):.3g}"))
        if label == PAPER_LABEL:
            continue
        fits = float(np.percentile(st, 95)) < CONTROL_PERIOD_S * 1e3
        verdict = directional_verdict(d, positive=False)
        claims.append(Claim(
            f"X-search-{len(claims) + 1}",
            f"(beyond the paper) {label} lowers the closed-loop J_mGMC below the paper's GA "
            f"within the 0.5 s period", "–",
            f"{label} minus GA N = 5: {d.fmt('.3g')} ({100 * d.mean / base.mean():+.1f} %), "
            f"lower in {int(np.sum(m[label] < base))}/{len(seeds)} scenarios; step p95 "
            f"{np.percentile(st, 95):.3g} ms",
            verdict if fits else "no",
            "paired difference of mission means < 0 (yes: CI below 0; partly: mean only) "
            "and the 95th percentile of its steps below 500 ms",
            "" if fits else "over the 0.5 s period on this machine", power=paired_power(d)))
    rows.append((f"exhaustive, N = {timed_n}", "not flown", "–", "–", "–",
                 f"{np.mean(timed_only):.3g}"))
    claims.append(Claim(
        "X-search-time", f"(beyond the paper) an exhaustive N = {timed_n} search "
                         "fits the 0.5 s period", "–",
        f"{np.mean(timed_only):.3g} ms mean, {np.max(timed_only):.3g} ms max per iteration on "
        f"the frozen paper scene", "yes" if np.max(timed_only) < CONTROL_PERIOD_S * 1e3
        else "no", "every timed iteration below 500 ms",
        "one of three UAVs planning; the companion daemon plans within 0.6 T_s = 300 ms "
        "(planning_fraction), which it " + ("also meets" if np.max(timed_only) < 300.0
                                            else "exceeds"),
        power=Power(len(timed_only), "iterations")))
    table = Table("Closed-loop mean J_mGMC (mean ± std [95 % CI] over scenarios) and "
                  "iteration times",
                  ("planner", "mean J_mGMC", "minus GA N = 5 (paired)", "relative",
                   "mission step ms (median / p95)", "frozen-scene ms per iteration"),
                  tuple(rows))

    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5))
    labels = list(variants)
    summ = [summarize(m[k]) for k in labels]
    rel = [summarize(m[k] / base) for k in labels]
    x = list(range(len(labels)))
    errorbar_panel(ax1, x, {"relative to GA, N = 5 (per scenario)": rel},
                   xlabel="", ylabel="mean J_mGMC / paper's GA", title="(a) closed-loop "
                                                                      "J_mGMC, 95 % CI",
                   lines=False)
    ax1.set_xticks(x, [k.replace(", ", "\n") for k in labels], fontsize=7)
    for i, k in enumerate(labels):
        ax2.boxplot(steps[k], positions=[i], widths=0.6, showfliers=False)
    ax2.axhline(CONTROL_PERIOD_S * 1e3, color="k", ls="--", lw=0.8, label="T_s = 0.5 s")
    ax2.set_yscale("log")
    ax2.set_xticks(x, [k.replace(", ", "\n") for k in labels], fontsize=7)
    ax2.set_ylabel("ms per companion step")
    ax2.set_title("(b) iteration times in the missions", fontsize=10)
    ax2.legend(fontsize=7)
    ax2.grid(True, lw=0.3, alpha=0.5)
    fig.suptitle(f"beyond-search: {len(seeds)} scenarios, mean J_mGMC "
                 f"{', '.join(f'{k}: {s.mean:.3g}' for k, s in zip(labels, summ, strict=True))}",
                 fontsize=7)
    fig_path = save(fig, out / "search.png")
    return ExperimentReport(
        name=name, title="search and horizon beyond the paper's GA", paper_ref="beyond Sec. 5.2",
        command=ctx.command(name), out_dir=out,
        setup=[f"{len(seeds)} scenarios, {duration:g} s, 3 UAVs; N = 7 and 8 use the steps "
               f"{uniform_horizon_s(7)[1]:.3g} s and {uniform_horizon_s(8)[1]:.3g} s after "
               "the 0.5 s first one (20 s in all).",
               "The planners run without a deadline (fast time is deterministic); their "
               "measured step times decide whether they fit the 0.5 s period.",
               f"Frozen-scene times: {frozen_iters} iterations on each of "
               f"{len(timing_seeds)} paper scenes (one of three UAVs planning), measured in "
               "this process after the missions."],
        tables=[table], claims=claims, figures=[fig_path], csvs=[csv_path],
        wall_time_s=time.perf_counter() - t0)


def beyond_robustness(ctx: Context) -> ExperimentReport:
    """Message loss, GPS outliers, wind and a lost UAV: mGMC against the nominal mission."""
    from sitl_sim.harness.experiments.plotting import (
        errorbar_panel,
        pyplot,
        save,
        time_series_panel,
    )

    name = "beyond-robustness"
    t0 = time.perf_counter()
    out = ctx.exp_dir(name)
    seeds, duration = dynamic_sizes(ctx)
    labels = ("nominal", *FAULTS, "2 UAVs from the start")
    specs = {label: [_fault_spec(label, s, duration) for s in seeds] for label in labels}
    res = ctx.cached_groups(fly_mission, specs, desc=name)
    csv_path = write_runs_csv(out / "runs.csv", [(label, o) for label, v in res.items()
                                                 for o in v])
    t_s = res["nominal"][0].t_s
    series_path = write_curves_csv(out / "series.csv", t_s,
                                   {k: stack(v, "mgmc_with") for k, v in res.items()})
    m = {label: np.array([o.mean_mgmc for o in v]) for label, v in res.items()}
    ground = np.array([o.mean_mgmc_ground for o in res["nominal"]])
    nominal = m["nominal"]

    rows = [("no UAVs (ground only)", summarize(ground).fmt(".4g"), "–", "–")]
    claims = []
    for label in labels:
        d = paired_difference(m[label], nominal)
        rows.append((label, summarize(m[label]).fmt(".4g"),
                     "–" if label == "nominal" else d.fmt(".3g"),
                     "–" if label == "nominal" else f"{100 * d.mean / nominal.mean():+.1f} %"))
    for label in FAULTS:
        d = paired_difference(m[label], nominal)
        vs_ground = paired_difference(m[label], ground)
        degr = 100 * d.mean / nominal.mean()
        if label.startswith("UAV 1 lost"):
            two = m["2 UAVs from the start"]
            ok = nominal.mean() <= m[label].mean() <= two.mean()
            claims.append(Claim(
                f"X-robust-{len(claims) + 1}", "(beyond the paper) losing one of three UAVs "
                "halfway leaves the network between the 3-UAV and the 2-UAV missions", "–",
                f"{m[label].mean():.4g} vs nominal {nominal.mean():.4g} and 2 UAVs "
                f"{two.mean():.4g} ({degr:+.1f} % vs nominal)", "yes" if ok else "no",
                "nominal mean <= lost-UAV mean <= 2-UAV mean",
                "" if ok else "the survivors' re-planning differs from a 2-UAV start",
                power=Power(len(seeds))))
            continue
        ok = vs_ground.below_zero()
        claims.append(Claim(
            f"X-robust-{len(claims) + 1}", f"(beyond the paper) under {label} the relays "
                                           "still beat no relays", "–",
            f"{degr:+.1f} % vs nominal ({d.fmt('.3g')}); minus ground only "
            f"{vs_ground.fmt('.3g')}", "yes" if ok else ("partly" if vs_ground.mean < 0
                                                         else "no"),
            "paired difference to the ground-only network's mean J_mGMC has its CI below 0; "
            "the degradation vs nominal is reported", "", power=paired_power(vs_ground)))
    table = Table("Mean J_mGMC under faults (mean ± std [95 % CI] over scenarios)",
                  ("condition", "mean J_mGMC", "minus nominal (paired)", "relative"),
                  tuple(rows))

    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5),
                                   gridspec_kw={"width_ratios": [1, 1.3]})
    x = list(range(len(labels)))
    errorbar_panel(ax1, x, {"relative to nominal (per scenario)":
                            [summarize(m[k] / nominal) for k in labels]},
                   xlabel="", ylabel="mean J_mGMC / nominal", title="(a) mission means, 95 % CI",
                   lines=False)
    ax1.set_xticks(x, [k.replace(" (", "\n(").replace(" at ", "\nat ") for k in labels],
                   fontsize=6)
    time_series_panel(ax2, t_s, {k: stack(res[k], "mgmc_with")
                                 for k in ("nominal", "UAV 1 lost at half time",
                                           "2 UAVs from the start")},
                      ylabel="J_mGMC (mean over scenarios)", band=False,
                      title="(b) a UAV lost halfway")
    ax2.axvline(0.5 * duration, color="k", ls=":", lw=0.8)
    fig_path = save(fig, out / "robustness.png")
    return ExperimentReport(
        name=name, title="faults and degradation", paper_ref="beyond Sec. 5.2",
        command=ctx.command(name), out_dir=out,
        setup=[f"{len(seeds)} scenarios, {duration:g} s, GA-NMPC, 3 UAVs.",
               "Loss: each fix and each peer plan dropped independently per receiver with "
               "probability 0.3. Outliers: the traffic model's, 5 % of fixes displaced "
               "100 m. Wind: 5 m/s towards the east in the aircraft model, not in the "
               "planner's. Lost UAV: UAV 1 stops at half time; its peers drop it when its "
               "plans stop (2 s timeout)."],
        tables=[table], claims=claims, figures=[fig_path], csvs=[csv_path, series_path],
        wall_time_s=time.perf_counter() - t0)


MIN_BETAS = (0, 2, 4)  # PlannerParams.min_beta; 0 is the paper


def beyond_beta(ctx: Context) -> ExperimentReport:
    """A floor on beta in the NMPC cost against the paper's beta (and loitering)."""
    from sitl_sim.harness.experiments.plotting import errorbar_panel, pyplot, save

    name = "beyond-beta"
    t0 = time.perf_counter()
    out = ctx.exp_dir(name)
    seeds, duration = dynamic_sizes(ctx)
    labels = [f"GA, min_beta = {b}" + (" (paper)" if b == 0 else "") for b in MIN_BETAS]
    specs = {label: [MissionSpec(s, duration, min_beta=b) for s in seeds]
             for label, b in zip(labels, MIN_BETAS, strict=True)}
    specs["loiter"] = [MissionSpec(s, duration, planner="loiter") for s in seeds]
    res = ctx.cached_groups(fly_mission, specs, desc=name)
    csv_path = write_runs_csv(out / "runs.csv", [(label, o) for label, v in res.items()
                                                 for o in v])
    m = {label: np.array([o.mean_mgmc for o in v]) for label, v in res.items()}
    weak = {label: np.array([o.mean_weak for o in v]) for label, v in res.items()}
    paper = m["GA, min_beta = 0 (paper)"]
    rows, claims = [], []
    for label in res:
        d = paired_difference(m[label], paper)
        rows.append((label, summarize(m[label]).fmt(".4g"), summarize(weak[label]).fmt(".3g"),
                     "–" if label.endswith("(paper)") else d.fmt(".3g"),
                     "–" if label.endswith("(paper)") else
                     f"{100 * d.mean / paper.mean():+.1f} %"))
    for label in list(res)[1:len(MIN_BETAS)]:
        d = paired_difference(m[label], paper)
        claims.append(Claim(
            f"X-beta-{len(claims) + 1}", f"(beyond the paper) {label} lowers the closed-loop "
                                         "J_mGMC below the paper's GA", "–",
            f"{label} minus paper: {d.fmt('.3g')} ({100 * d.mean / paper.mean():+.1f} %), "
            f"lower in {int(np.sum(m[label] < paper))}/{len(seeds)} scenarios",
            directional_verdict(d, positive=False),
            "paired difference of mission means < 0 (yes: CI below 0; partly: mean only)",
            "", power=paired_power(d)))
        vs_loiter = paired_difference(m[label], m["loiter"])
        claims.append(Claim(
            f"X-beta-{len(claims) + 1}", f"(beyond the paper) {label} beats loitering", "–",
            f"{label} minus loiter: {vs_loiter.fmt('.3g')}, lower in "
            f"{int(np.sum(m[label] < m['loiter']))}/{len(seeds)} scenarios",
            directional_verdict(vs_loiter, positive=False),
            "paired difference of mission means < 0 (yes: CI below 0; partly: mean only)",
            "", power=paired_power(vs_loiter)))
    table = Table("Closed-loop mean J_mGMC and weak links (mean ± std [95 % CI] over "
                  "scenarios)",
                  ("planner", "mean J_mGMC", "mean weak links", "minus paper (paired)",
                   "relative"), tuple(rows))

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    keys = list(res)
    x = list(range(len(keys)))
    errorbar_panel(ax, x, {"mean J_mGMC": [summarize(m[k]) for k in keys]}, xlabel="",
                   ylabel="mission-mean J_mGMC", title="min_beta: mission means, 95 % CI",
                   lines=False)
    ax.set_xticks(x, [k.replace(", ", "\n") for k in keys], fontsize=7)
    fig_path = save(fig, out / "min_beta.png")
    return ExperimentReport(
        name=name, title="a floor on beta in the NMPC cost", paper_ref="beyond Sec. 4.2.4",
        command=ctx.command(name), out_dir=out,
        setup=[f"{len(seeds)} scenarios, {duration:g} s, GA-NMPC (Table 2), 3 UAVs; the "
               "planner's beta is max(current beta, min_beta); the scoring of the true "
               "network is unchanged (its own beta each period).",
               "Loiter: circling at omega_max from the start, as in Fig. 13."],
        tables=[table], claims=claims, figures=[fig_path], csvs=[csv_path],
        wall_time_s=time.perf_counter() - t0)
