"""Dynamic experiments, Sec. 5.2: horizon (D1), baselines (D2), UAV count (D3), aircraft
dynamics (D4) and the network with and without relays (D5).

Theory of operation. Every mission is a fast-time run of the whole system
(`sitl_sim.harness.experiments.missions`): 12 ground vehicles driving the street graph
of a generated 1 km city with 30 buildings, 3 UAVs (unless varied) starting on the
city's edge, GA-NMPC planning in each companion (Table 2: M = 15, N_g = 15, N = 5,
Table 3's 20 s horizon unless varied) from Kalman-filtered GPS fixes, the autopilot
stand-ins flying the commands. The figure of merit is the paper's: the true J_mGMC
(Eq. 16, "the sum of beta connections", beta recomputed every period) averaged over the
mission, then over the scenarios (Figs. 12-16); Fig. 17 adds the weak-link count.
Settings are compared on the same scenarios (paired), and each claim's verdict follows
`common.directional_verdict`, its power `stats.paired_power`. The paper flies ten
scenarios; we fly `common.DYNAMIC_SCENARIOS` = 30 for power (see common).
"""

from __future__ import annotations

import logging
import time

import numpy as np

from protocol.params import HORIZON_PRESETS_S
from sitl_sim.harness.experiments.common import (
    directional_verdict,
    dynamic_sizes,
    stack,
    write_curves_csv,
    write_runs_csv,
)
from sitl_sim.harness.experiments.missions import MissionSpec, fly_mission
from sitl_sim.harness.experiments.report import Claim, ExperimentReport, Table
from sitl_sim.harness.experiments.runner import Context
from sitl_sim.harness.experiments.stats import (
    Power,
    fraction_lowest,
    is_monotone,
    paired_difference,
    paired_power,
    summarize,
)

__all__ = ["HORIZONS_S", "TURN_RATES_RAD_S", "SPEEDS_M_S", "PAPER_WEAK_LINKS", "horizon",
           "baselines", "num_uavs", "dynamics", "with_without"]

log = logging.getLogger(__name__)

HORIZONS_S = tuple(sorted(HORIZON_PRESETS_S))  # Table 3: 5, 10, 15, 20, 25
BASELINE_PLANNERS = ("ga", "random", "loiter")  # Fig. 13
TURN_RATES_RAD_S = (0.1, 0.2, 0.3)  # Fig. 15 (ours: the paper does not list its values)
SPEEDS_M_S = (15.0, 20.0, 25.0)  # Fig. 16 (ours)
PAPER_WEAK_LINKS = (1.6, 4.4)  # Sec. 5.2, with and without UAVs
PLANNER_LABELS = {"ga": "GA-NMPC", "random": "random", "loiter": "loiter"}


def _setup(seeds: list[int], duration_s: float, extra: str = "") -> list[str]:
    lines = [f"{len(seeds)} scenarios (seeds {seeds[0]}..{seeds[-1]}), each a generated 1 km "
             f"city with 30 box buildings and 12 ground vehicles on its streets; "
             f"{duration_s:g} s missions in fast time, T_s = 0.5 s.",
             "Metric: the true J_mGMC (Eq. 16) every control period, beta recomputed each "
             "period from the true network; a run's figure is its mean over the mission."]
    if extra:
        lines.append(extra)
    return lines


def _means(outcomes) -> np.ndarray:
    return np.array([o.mean_mgmc for o in outcomes])


# -- D1 -------------------------------------------------------------------------------
def horizon(ctx: Context) -> ExperimentReport:
    """D1: mean mGMC against the NMPC horizon length (Fig. 12, Table 3)."""
    from sitl_sim.harness.experiments.plotting import errorbar_panel, pyplot, save

    name = "horizon"
    t0 = time.perf_counter()
    out = ctx.exp_dir(name)
    seeds, duration = dynamic_sizes(ctx)
    specs = {h: [MissionSpec(s, duration, horizon_steps_s=HORIZON_PRESETS_S[h]) for s in seeds]
             for h in HORIZONS_S}
    res = ctx.cached_groups(fly_mission, specs, desc=name)
    means = {h: _means(res[h]) for h in HORIZONS_S}
    summ = {h: summarize(means[h]) for h in HORIZONS_S}
    ratio = {h: summarize(means[h] / means[20]) for h in HORIZONS_S}
    csv_path = write_runs_csv(out / "runs.csv", [(f"horizon_{h}s", o) for h in HORIZONS_S
                                                 for o in res[h]])

    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    errorbar_panel(ax1, list(HORIZONS_S), {"GA-NMPC, 3 UAVs": [summ[h] for h in HORIZONS_S]},
                   xlabel="total horizon length (s)", ylabel="mean J_mGMC",
                   title="(a) averaged sum of beta connections")
    errorbar_panel(ax2, list(HORIZONS_S), {"per scenario, / 20 s": [ratio[h] for h in
                                                                    HORIZONS_S]},
                   xlabel="total horizon length (s)", ylabel="mean J_mGMC relative to 20 s",
                   title="(b) paired: each scenario against its own 20 s run")
    fig.suptitle(f"Fig. 12 form: {len(seeds)} scenarios, bars 95 % CI", fontsize=9)
    fig_path = save(fig, out / "fig12_horizon.png")

    rows = tuple((f"{h}", ", ".join(f"{x:g}" for x in HORIZON_PRESETS_S[h]),
                  f"{sum(HORIZON_PRESETS_S[h]):g}", summ[h].fmt(".4g"), ratio[h].fmt(".3g"))
                 for h in HORIZONS_S)
    table = Table("Table 3 horizons and the mean J_mGMC (mean ± std [95 % CI] over "
                  "scenarios)", ("horizon (s)", "steps (s)", "sum (s)", "mean J_mGMC",
                                 "relative to 20 s"), rows)
    best = min(HORIZONS_S, key=lambda h: summ[h].mean)
    mid = min((15, 20), key=lambda h: summ[h].mean)  # the paper's best range
    d5 = paired_difference(means[5], means[mid])
    d25 = paired_difference(means[25], means[20])
    helps = "yes" if best in (15, 20) and d5.above_zero() else \
        ("partly" if best in (15, 20) or d5.mean > 0 else "no")
    claims = [
        Claim("D1-a", "a longer horizon helps, up to 15-20 s", "Fig. 12: best at 20 s, large "
              "gain up to 15 s", f"lowest mean at {best} s; 5 s minus {mid} s: "
              f"{d5.fmt('.3g')}", helps,
              "the lowest mean J_mGMC is at 15 or 20 s and the 5 s horizon is significantly "
              "worse than the better of 15 and 20 s (paired CI > 0); partly: one of the two",
              "" if helps == "yes" else
              "the horizons differ little against the spread between scenarios",
              power=paired_power(d5)),
        Claim("D1-b", "a 25 s horizon hurts again", "Fig. 12: 25 s above 20 s",
              f"25 s minus 20 s: {d25.fmt('.3g')}", directional_verdict(d25, positive=True),
              "paired difference of the 25 s runs against the 20 s runs is > 0 (yes: CI "
              "above 0; partly: mean only)",
              "" if d25.mean > 0 else "the 25 s horizon is no worse than 20 s here",
              power=paired_power(d25)),
    ]
    return ExperimentReport(
        name=name, title="NMPC horizon length", paper_ref="Sec. 5.2, Fig. 12, Table 3",
        command=ctx.command(name), out_dir=out,
        setup=_setup(seeds, duration, "GA-NMPC (Table 2), 3 UAVs, horizons from Table 3 "
                                      "(20 s read as 0.5, 4.5, 5, 5, 5; 10 s kept as printed, "
                                      "summing to 9 s)."),
        tables=[table], claims=claims, figures=[fig_path], csvs=[csv_path],
        wall_time_s=time.perf_counter() - t0)


# -- D2 -------------------------------------------------------------------------------
def baselines(ctx: Context) -> ExperimentReport:
    """D2: GA-NMPC against random motion and loitering (Fig. 13)."""
    from sitl_sim.harness.experiments.plotting import pyplot, save, time_series_panel

    name = "baselines"
    t0 = time.perf_counter()
    out = ctx.exp_dir(name)
    seeds, duration = dynamic_sizes(ctx)
    specs = {p: [MissionSpec(s, duration, planner=p) for s in seeds] for p in BASELINE_PLANNERS}
    res = ctx.cached_groups(fly_mission, specs, desc=name)
    t_s = res["ga"][0].t_s
    curves = {PLANNER_LABELS[p]: stack(res[p], "mgmc_with") for p in BASELINE_PLANNERS}
    csv_path = write_runs_csv(out / "runs.csv", [(p, o) for p in BASELINE_PLANNERS
                                                 for o in res[p]])
    series_path = write_curves_csv(out / "series.csv", t_s, curves)

    plt = pyplot()
    fig, ax = plt.subplots(figsize=(9, 4.5))
    time_series_panel(ax, t_s, curves, ylabel="J_mGMC (mean over scenarios)",
                      title=f"Fig. 13 form: {len(seeds)} scenarios, shaded 95 % CI")
    fig_path = save(fig, out / "fig13_baselines.png")

    mean_curves = {k: v.mean(axis=0) for k, v in curves.items()}
    frac = fraction_lowest(mean_curves, "GA-NMPC")
    first_half = fraction_lowest({k: v[: len(t_s) // 2] for k, v in mean_curves.items()},
                                 "GA-NMPC")
    second_half = fraction_lowest({k: v[len(t_s) // 2:] for k, v in mean_curves.items()},
                                  "GA-NMPC")
    m = {p: _means(res[p]) for p in BASELINE_PLANNERS}
    d_rand = paired_difference(m["random"], m["ga"])
    d_loit = paired_difference(m["loiter"], m["ga"])
    table = Table("Mean J_mGMC over the mission (mean ± std [95 % CI] over scenarios)",
                  ("planner", "mean J_mGMC", "minus GA-NMPC (paired)"),
                  tuple((PLANNER_LABELS[p], summarize(m[p]).fmt(".4g"),
                         "–" if p == "ga" else paired_difference(m[p], m["ga"]).fmt(".3g"))
                        for p in BASELINE_PLANNERS))
    claims = [
        Claim("D2-a", "GA-NMPC beats random motion and loitering for most of the run",
              "Fig. 13 (loiter better around 30-40 s)",
              f"GA's mean curve is the lowest at {100 * frac:.0f} % of the time steps "
              f"({100 * first_half:.0f} % in the first half, {100 * second_half:.0f} % in the "
              f"second)", "yes" if frac > 0.5 else "no",
              "GA-NMPC's scenario-mean J_mGMC is below both baselines' at more than half of "
              "the control periods", "" if frac > 0.5 else
              "GA-NMPC is clearly ahead of random motion; against loitering the curves "
              "cross (see the halves and D2-c)", power=Power(len(seeds))),
        Claim("D2-b", "GA-NMPC's mean over the run is lower than random motion's",
              "Fig. 13", f"random minus GA: {d_rand.fmt('.3g')}; GA lower in "
                         f"{int(np.sum(m['ga'] < m['random']))}/{len(seeds)} scenarios",
              directional_verdict(d_rand, positive=True),
              "paired difference of mission means > 0 (yes: CI above 0)",
              power=paired_power(d_rand)),
        Claim("D2-c", "GA-NMPC's mean over the run is lower than loitering's", "Fig. 13",
              f"loiter minus GA: {d_loit.fmt('.3g')}; GA lower in "
              f"{int(np.sum(m['ga'] < m['loiter']))}/{len(seeds)} scenarios",
              directional_verdict(d_loit, positive=True),
              "paired difference of mission means > 0 (yes: CI above 0)",
              "" if d_loit.mean > 0 else
              "with Eq. 16 as printed, beta is 0 whenever no link is above W_d, the cost "
              "is flat and the UAVs fly straight on, away from where weak links come back, "
              "while circling keeps them over the city (the paper saw loitering ahead for "
              "part of the run as well, 30-40 s); a floor on beta beats loitering: see "
              "beyond-beta", power=paired_power(d_loit)),
    ]
    return ExperimentReport(
        name=name, title="GA-NMPC against random motion and loitering",
        paper_ref="Sec. 5.2, Fig. 13", command=ctx.command(name), out_dir=out,
        setup=_setup(seeds, duration, "Random: each UAV's command is a random walk on the "
                                      "turn-rate grid; loiter: a left circle at omega_max "
                                      "from the start; both from the same starts as the "
                                      "GA."),
        tables=[table], claims=claims, figures=[fig_path], csvs=[csv_path, series_path],
        wall_time_s=time.perf_counter() - t0)


# -- D3 -------------------------------------------------------------------------------
def num_uavs(ctx: Context) -> ExperimentReport:
    """D3: 1..N UAVs (Fig. 14)."""
    from sitl_sim.harness.experiments.plotting import (
        errorbar_panel,
        pyplot,
        save,
        time_series_panel,
    )

    name = "num-uavs"
    t0 = time.perf_counter()
    out = ctx.exp_dir(name)
    seeds, duration = dynamic_sizes(ctx)
    counts = list(range(1, (ctx.settings.max_uavs or (3 if ctx.settings.reduced else 4)) + 1))
    specs = {k: [MissionSpec(s, duration, n_uavs=k) for s in seeds] for k in counts}
    res = ctx.cached_groups(fly_mission, specs, desc=name)
    t_s = res[counts[0]][0].t_s
    curves = {f"{k} UAV{'s' if k > 1 else ''}": stack(res[k], "mgmc_with") for k in counts}
    curves["no UAVs (ground only)"] = stack(res[counts[0]], "mgmc_ground")
    csv_path = write_runs_csv(out / "runs.csv", [(f"{k}_uavs", o) for k in counts
                                                 for o in res[k]])
    series_path = write_curves_csv(out / "series.csv", t_s, curves)
    m = {k: _means(res[k]) for k in counts}
    summ = {k: summarize(m[k]) for k in counts}

    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.5), gridspec_kw={"width_ratios": [2, 1]})
    time_series_panel(ax1, t_s, curves, ylabel="J_mGMC (mean over scenarios)", band=False,
                      title="(a) over time")
    errorbar_panel(ax2, counts, {"GA-NMPC": [summ[k] for k in counts]},
                   xlabel="number of UAVs", ylabel="mean J_mGMC", title="(b) mission means, "
                                                                       "95 % CI")
    fig.suptitle(f"Fig. 14 form: {len(seeds)} scenarios", fontsize=9)
    fig_path = save(fig, out / "fig14_num_uavs.png")

    ground = summarize([o.mean_mgmc_ground for o in res[counts[0]]])
    rows = [("0 (ground only)", ground.fmt(".4g"), "–")]
    rows += [(str(k), summ[k].fmt(".4g"), "–" if k == counts[0] else
              paired_difference(m[k - 1], m[k]).fmt(".3g")) for k in counts]
    table = Table("Mean J_mGMC by number of UAVs (mean ± std [95 % CI] over scenarios)",
                  ("UAVs", "mean J_mGMC", "gain over one UAV fewer (paired)"), tuple(rows))
    gains = [paired_difference(m[k - 1], m[k]) for k in counts[1:]]
    mono = is_monotone([summ[k].mean for k in counts], decreasing=True)
    all_sig = all(g.above_zero() for g in gains)
    claims = [Claim("D3-a", "more UAVs give a lower mGMC", "Fig. 14",
                    "gains per added UAV: " + "; ".join(
                        f"{k - 1}->{k}: {g.fmt('.3g')}" for k, g in zip(counts[1:], gains,
                                                                         strict=True)),
                    "yes" if mono and all_sig else ("partly" if mono else "no"),
                    "mean J_mGMC strictly decreases with each added UAV (yes: every paired "
                    "gain's CI above 0)",
                    power=paired_power(*gains) if gains else Power(len(seeds)))]
    if 3 in counts:
        g12, g23 = gains[0].mean, gains[1].mean
        ok = g23 < g12
        claims.append(Claim(
            "D3-b", "saturation: two and three UAVs are close", "Fig. 14",
            f"gain 1->2 {g12:.3g}, gain 2->3 {g23:.3g} "
            f"({100 * g23 / summ[2].mean:+.1f} % of the 2-UAV mean)",
            "yes" if ok else "no", "the mean gain of the third UAV is below that of the "
                                   "second", "" if ok else "the third UAV still helps more "
                                                           "than the second in our city",
            power=Power(len(seeds))))
    return ExperimentReport(
        name=name, title="number of UAVs", paper_ref="Sec. 5.2, Fig. 14",
        command=ctx.command(name), out_dir=out,
        setup=_setup(seeds, duration, "The same city, traffic and seeds for every UAV count; "
                                      "the UAVs start evenly spread on the city's edge."),
        tables=[table], claims=claims, figures=[fig_path], csvs=[csv_path, series_path],
        wall_time_s=time.perf_counter() - t0)


# -- D4 -------------------------------------------------------------------------------
def dynamics(ctx: Context) -> ExperimentReport:
    """D4: turn-rate limit (Fig. 15) and airspeed (Fig. 16)."""
    from sitl_sim.harness.experiments.plotting import pyplot, save, time_series_panel

    name = "dynamics"
    t0 = time.perf_counter()
    out = ctx.exp_dir(name)
    seeds, duration = dynamic_sizes(ctx)
    specs = {("turn", w): [MissionSpec(s, duration, max_turn_rate_rad_s=w) for s in seeds]
             for w in TURN_RATES_RAD_S}
    specs |= {("speed", v): [MissionSpec(s, duration, speed_m_s=v) for s in seeds]
              for v in SPEEDS_M_S}
    res = ctx.cached_groups(fly_mission, specs, desc=name)
    res_t = {w: res[("turn", w)] for w in TURN_RATES_RAD_S}
    res_v = {v: res[("speed", v)] for v in SPEEDS_M_S}
    t_s = res_t[TURN_RATES_RAD_S[0]][0].t_s
    labelled = [(f"turn_{w:g}_rad_s", o) for w in TURN_RATES_RAD_S for o in res_t[w]]
    labelled += [(f"speed_{v:g}_m_s", o) for v in SPEEDS_M_S for o in res_v[v]]
    csv_path = write_runs_csv(out / "runs.csv", labelled)

    plt = pyplot()
    figs, claims, rows = [], [], []
    for fig_no, group, unit, label, vals, better_high in (
            (15, res_t, "rad/s", "omega_max", TURN_RATES_RAD_S, True),
            (16, res_v, "m/s", "v", SPEEDS_M_S, False)):
        curves = {f"{label} = {x:g} {unit}": stack(group[x], "mgmc_with") for x in vals}
        fig, ax = plt.subplots(figsize=(9, 4.5))
        time_series_panel(ax, t_s, curves, ylabel="J_mGMC (mean over scenarios)", band=False,
                          title=f"Fig. {fig_no} form: {len(seeds)} scenarios")
        key = "turn_rate" if fig_no == 15 else "speed"
        figs.append(save(fig, out / f"fig{fig_no}_{key}.png"))
        m = {x: _means(group[x]) for x in vals}
        for x in vals:
            rows.append((f"{label} = {x:g} {unit}", summarize(m[x]).fmt(".4g")))
        means = [float(m[x].mean()) for x in vals]
        # Better = lower J_mGMC; high turn rate and low speed are claimed better.
        mono = is_monotone(means, decreasing=better_high)
        lo, hi = vals[0], vals[-1]
        d = paired_difference(m[lo], m[hi])  # low setting minus high setting
        verdict = directional_verdict(d, positive=better_high)
        holds = "yes" if mono and verdict == "yes" else ("partly" if verdict != "no" or mono
                                                         else "no")
        what = "a higher turn rate is better" if better_high else "a lower speed is better"
        claims.append(Claim(
            f"D4-{'ab'[fig_no - 15]}", what, f"Fig. {fig_no}",
            "means " + ", ".join(f"{x:g}: {v:.4g}" for x, v in zip(vals, means, strict=True))
            + f"; {lo:g} minus {hi:g}: {d.fmt('.3g')}", holds,
            f"mean J_mGMC monotone in {label} in the claimed direction and the paired "
            f"difference of the extremes significant (partly: one of the two)",
            "" if holds == "yes" else "the effect is small against the scenario spread",
            power=paired_power(d)))
        write_curves_csv(out / f"series_{key}.csv", t_s, curves)
    table = Table("Mean J_mGMC by aircraft dynamics (mean ± std [95 % CI] over scenarios)",
                  ("setting", "mean J_mGMC"), tuple(rows))
    return ExperimentReport(
        name=name, title="turn-rate limit and speed", paper_ref="Sec. 5.2, Figs. 15-16",
        command=ctx.command(name), out_dir=out,
        setup=_setup(seeds, duration, "GA-NMPC, 3 UAVs; omega_max varied at v = 20 m/s, v "
                                      "varied at omega_max = 0.2 rad/s; the command grid "
                                      "step stays 0.1 rad/s (Table 2), so 0.1 rad/s leaves "
                                      "3 levels and 0.3 rad/s gives 7."),
        tables=[table], claims=claims, figures=figs,
        csvs=[csv_path, out / "series_turn_rate.csv", out / "series_speed.csv"],
        wall_time_s=time.perf_counter() - t0)


# -- D5 -------------------------------------------------------------------------------
def with_without(ctx: Context) -> ExperimentReport:
    """D5: J_mGMC and the weak links with and without UAVs (Fig. 17)."""
    from sitl_sim.harness.experiments.plotting import pyplot, save, time_series_panel

    name = "with-without"
    t0 = time.perf_counter()
    out = ctx.exp_dir(name)
    seeds, duration = dynamic_sizes(ctx)
    specs = [MissionSpec(s, duration) for s in seeds]
    res = ctx.cached_map(fly_mission, specs, desc=name)
    t_s = res[0].t_s
    sample = res[0]
    csv_path = write_runs_csv(out / "runs.csv", [("ga_3_uavs", o) for o in res])
    series_path = write_curves_csv(out / "series.csv", t_s, {
        "mgmc_with_uavs": stack(res, "mgmc_with"), "mgmc_ground_only": stack(res, "mgmc_ground"),
        "weak_with_uavs": stack(res, "weak_with"), "weak_ground_only": stack(res, "weak_ground")})

    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(12, 7), sharex=True)
    for col, (title, rs) in enumerate(((f"(a) sample scenario, seed {sample.spec.seed}",
                                        [sample]),
                                       (f"(b) mean over {len(res)} scenarios", res))):
        time_series_panel(axes[0, col], t_s, {"with UAVs": stack(rs, "mgmc_with"),
                                              "without UAVs": stack(rs, "mgmc_ground")},
                          ylabel="J_mGMC", title=title)
        time_series_panel(axes[1, col], t_s, {"with UAVs": stack(rs, "weak_with"),
                                              "without UAVs": stack(rs, "weak_ground")},
                          ylabel="weak links (W > W_d)", step=len(rs) == 1)
    fig.suptitle("Fig. 17 form: GA-NMPC, 3 UAVs", fontsize=9)
    fig_path = save(fig, out / "fig17_with_without.png")

    w_with = np.array([o.mean_weak for o in res])
    w_without = np.array([o.mean_weak_ground for o in res])
    m_with = np.array([o.mean_mgmc for o in res])
    m_without = np.array([o.mean_mgmc_ground for o in res])
    red = paired_difference(w_without, w_with)
    frac = float(red.mean / w_without.mean()) if w_without.mean() > 0 else float("nan")
    table = Table("Mission means (mean ± std [95 % CI] over scenarios; the sample is the "
                  "first scenario)",
                  ("figure", "with UAVs", "without UAVs", "sample: with / without",
                   "paper (sample)"),
                  (("weak links", summarize(w_with).fmt(".3g"), summarize(w_without).fmt(".3g"),
                    f"{sample.mean_weak:.2f} / {sample.mean_weak_ground:.2f}",
                    f"{PAPER_WEAK_LINKS[0]:g} / {PAPER_WEAK_LINKS[1]:g}"),
                   ("J_mGMC", summarize(m_with).fmt(".4g"), summarize(m_without).fmt(".4g"),
                    f"{sample.mean_mgmc:.4g} / {sample.mean_mgmc_ground:.4g}", "–")))
    ok = red.above_zero() and frac >= 0.5
    claims = [Claim(
        "D5", "UAVs cut the mean number of weak connections substantially: 1.6 with vs 4.4 "
              "without", "Sec. 5.2, Fig. 17 (one sample scenario; 64 % fewer)",
        f"{w_with.mean():.2f} with vs {w_without.mean():.2f} without over {len(res)} "
        f"scenarios ({100 * frac:.0f} % fewer; reduction {red.fmt('.3g')}); sample "
        f"{sample.mean_weak:.2f} vs {sample.mean_weak_ground:.2f}",
        "yes" if ok else ("partly" if red.mean > 0 else "no"),
        "the paired reduction's CI is above 0 and at least half of the without-UAV count "
        "(partly: fewer weak links, not by half or not significantly)",
        f"the paper's counts are {PAPER_WEAK_LINKS[0]:g} and {PAPER_WEAK_LINKS[1]:g}; ours "
        f"are {w_with.mean() / PAPER_WEAK_LINKS[0]:.2f} and "
        f"{w_without.mean() / PAPER_WEAK_LINKS[1]:.2f} times those (another city and W_d "
        "= 20 as printed)", power=paired_power(red))]
    return ExperimentReport(
        name=name, title="with and without UAVs", paper_ref="Sec. 5.2, Fig. 17",
        command=ctx.command(name), out_dir=out,
        setup=_setup(seeds, duration, "GA-NMPC, 3 UAVs; a weak link is a tree edge above W_d "
                                      "= 20 (beta / 2); 'without' is the ground nodes' own "
                                      "tree at the same instants."),
        tables=[table], claims=claims, figures=[fig_path], csvs=[csv_path, series_path],
        wall_time_s=time.perf_counter() - t0)
