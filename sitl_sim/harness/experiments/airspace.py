"""Past the paper: what safety costs (beyond-airspace).

Theory of operation. The same missions are flown twice, with the planners keeping the
scene's airspace as hard constraints (`companion.control.safety`) and without (the paper's
problem), and both are scored against that airspace from the true positions at 10 Hz
(`sitl_sim.harness.airspace_monitor`). The scenes (`missions.SCENES`), with the shipped
defaults (min_beta 2; keep-in 250 m beyond the city, one no-fly zone, 50 m / 15 m):

- ``grid``: the dynamic setting of Sec. 5.2, 3 UAVs from the city's edge;
- ``crowded``: 5 UAVs in one layer, started circling the centre 117 m apart;
- ``head-on``: 2 UAVs 600 m apart flying at each other along one street;
- ``delft``: the shipped Delft district (its traffic and planners vary with the seed);
- ``wind``: the grid in a steady 8 m/s wind from the west, which the companions
  estimate from their telemetry.

Per scene it reports the closed-loop mGMC and weak links with and without the
constraints (paired over the same seeds: the cost of safety), the smallest separation
over all missions, the separation losses and the time outside the area, and the
planners' conflicts (plans for which no sequence was safe). Each scene flies
`common.DYNAMIC_SCENARIOS` = 30 seeds, as the dynamic experiments do; the claims count
every mission of every scene.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from sitl_sim.harness.experiments.common import dynamic_sizes, write_runs_csv
from sitl_sim.harness.experiments.missions import MissionOutcome, MissionSpec, fly_mission
from sitl_sim.harness.experiments.report import Claim, ExperimentReport, Table, write_csv
from sitl_sim.harness.experiments.runner import Context
from sitl_sim.harness.experiments.stats import Power, paired_difference, summarize

__all__ = ["AIRSPACE_SCENES", "WIND_ENU_M_S", "airspace_specs", "beyond_airspace"]

log = logging.getLogger(__name__)

AIRSPACE_SCENES = ("grid", "crowded", "head-on", "delft", "wind")
WIND_ENU_M_S = (8.0, 0.0)  # from the west, 40 % of the airspeed (the 8 m/s)
CROWDED_UAVS = 5


def airspace_specs(scene: str, seeds: list[int], duration_s: float, airspace: bool
                   ) -> list[MissionSpec]:
    """The missions of one scene of beyond-airspace."""
    base = dict(min_beta=2, airspace=airspace)
    if scene == "wind":
        return [MissionSpec(s, duration_s, wind_enu_m_s=WIND_ENU_M_S, **base) for s in seeds]
    n = CROWDED_UAVS if scene == "crowded" else 3
    return [MissionSpec(s, duration_s, n_uavs=n, scene=scene, **base) for s in seeds]


def _safety(outcomes: list[MissionOutcome]) -> dict[str, float]:
    a = [o.airspace for o in outcomes]
    seps = [x["min_separation_m"] for x in a if x["min_separation_m"] is not None]
    return {
        "min_sep_m": min(seps) if seps else float("inf"),
        "losses": sum(x["separation_losses"] for x in a),
        "outside_s": sum(x["outside_keep_in_s"] for x in a),
        "no_fly_s": sum(x["inside_no_fly_s"] for x in a),
        "band_s": sum(x["outside_band_s"] for x in a),
        "conflicts": sum(x["plan_conflicts"] for x in a),
        "plans": sum(o.counters.get("plans_made", 0) for o in outcomes),
    }


def _figure(res: dict, out):
    """Per scene: mean J_mGMC with and without the constraints (95 % CI), and the
    smallest true separation of every mission against the 50 m requirement."""
    from sitl_sim.harness.experiments.plotting import errorbar_panel, pyplot, save

    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    x = list(range(len(AIRSPACE_SCENES)))
    series = {lab: [summarize(np.array([o.mean_mgmc for o in res[f"{s}, {lab}"]]))
                    for s in AIRSPACE_SCENES] for lab in ("constrained", "unconstrained")}
    errorbar_panel(ax1, x, series, xlabel="", ylabel="mission-mean J_mGMC",
                   title="the cost of safety (95 % CI)", lines=False)
    ax1.set_xticks(x, AIRSPACE_SCENES)
    for k, lab in enumerate(("constrained", "unconstrained")):
        for i, s in enumerate(AIRSPACE_SCENES):
            seps = [o.airspace["min_separation_m"] for o in res[f"{s}, {lab}"]]
            seps = [v for v in seps if v is not None]
            ax2.plot(np.full(len(seps), i + (k - 0.5) * 0.2), seps, "o", ms=4,
                     color=f"C{k}", label=lab if i == 0 else None)
    ax2.axhline(50.0, color="tab:red", ls="--", lw=1.0, label="required 50 m")
    ax2.set_xticks(x, AIRSPACE_SCENES)
    ax2.set_yscale("log")
    ax2.set_ylabel("smallest true separation of a mission (m)")
    ax2.set_title("separation, every mission", fontsize=10)
    ax2.grid(True, lw=0.3, alpha=0.5)
    ax2.legend(fontsize=7)
    return save(fig, out / "airspace.png")


def beyond_airspace(ctx: Context) -> ExperimentReport:
    """The cost of safety: the same missions with and without the airspace constraints."""
    name = "beyond-airspace"
    t0 = time.perf_counter()
    out = ctx.exp_dir(name)
    seeds, duration = dynamic_sizes(ctx)
    specs = {}
    for scene in AIRSPACE_SCENES:
        for on in (True, False):
            specs[f"{scene}, {'constrained' if on else 'unconstrained'}"] = \
                airspace_specs(scene, seeds, duration, on)
    res = ctx.cached_groups(fly_mission, specs, desc=name)
    csv_path = write_runs_csv(out / "runs.csv", [(label, o) for label, v in res.items()
                                                 for o in v])
    safety_rows = []
    for label, v in res.items():
        for o in v:
            a = o.airspace
            safety_rows.append((o.spec.seed, label, a["min_separation_m"],
                                a["separation_losses"], a["outside_keep_in_s"],
                                a["inside_no_fly_s"], a["outside_band_s"], a["plan_conflicts"],
                                a["plans_substituted"]))
    safety_csv = write_csv(out / "safety.csv",
                           ("seed", "setting", "min_separation_m", "separation_losses",
                            "outside_keep_in_s", "inside_no_fly_s", "outside_band_s",
                            "plan_conflicts", "plans_substituted"), safety_rows)

    rows, cost_rows = [], []
    on_all, off_all = [], []
    for scene in AIRSPACE_SCENES:
        on, off = res[f"{scene}, constrained"], res[f"{scene}, unconstrained"]
        on_all += on
        off_all += off
        for label, v in ((f"{scene}, constrained", on), (f"{scene}, unconstrained", off)):
            s = _safety(v)
            rows.append((label, f"{s['min_sep_m']:.1f}", str(s["losses"]),
                         f"{s['outside_s']:.1f}", f"{s['no_fly_s']:.1f}",
                         f"{s['conflicts']} / {s['plans']}"))
        m_on = np.array([o.mean_mgmc for o in on])
        m_off = np.array([o.mean_mgmc for o in off])
        w_on = np.array([o.mean_weak for o in on])
        w_off = np.array([o.mean_weak for o in off])
        dm, dw = paired_difference(m_on, m_off), paired_difference(w_on, w_off)
        rel = f"{100 * dm.mean / m_off.mean():+.1f} %" if m_off.mean() > 0 else "– (no weak link)"
        cost_rows.append((scene, summarize(m_on).fmt(".4g"), summarize(m_off).fmt(".4g"),
                          dm.fmt(".3g"), rel, summarize(w_on).fmt(".3g"),
                          summarize(w_off).fmt(".3g"), dw.fmt(".3g")))
    safety_table = Table(
        f"Safety from the true positions at 10 Hz, over {len(seeds)} missions of "
        f"{duration:g} s per scene (separation 50 m / 15 m; time in seconds, summed)",
        ("scene, planner", "smallest separation (m)", "separation losses (samples)",
         "outside keep-in (s)", "in no-fly zones (s)", "conflicts / plans"), tuple(rows))
    cost_table = Table(
        "The cost of safety: closed-loop mean J_mGMC and weak links, constrained against "
        "unconstrained (mean ± std [95 % CI] over the scenarios; paired differences)",
        ("scene", "J_mGMC constrained", "J_mGMC unconstrained", "difference (paired)",
         "relative", "weak links constrained", "weak links unconstrained",
         "difference (paired)"), tuple(cost_rows))

    fig_path = _figure(res, out)
    s_on, s_off = _safety(on_all), _safety(off_all)
    held = s_on["losses"] == 0 and s_on["outside_s"] == 0 and s_on["no_fly_s"] == 0
    claims = [
        Claim("X-air-1", "(beyond the paper) with the constraints no mission loses separation, "
              "leaves the keep-in or enters a no-fly zone", "–",
              f"{len(on_all)} missions: {s_on['losses']} separation-loss samples, "
              f"{s_on['outside_s']:.1f} s outside the keep-in, {s_on['no_fly_s']:.1f} s in "
              f"no-fly zones; smallest separation {s_on['min_sep_m']:.1f} m",
              "yes" if held else "no", "all three are zero in every mission", "",
              power=Power(len(on_all), "missions")),
        Claim("X-air-2", "(beyond the paper) without them, the same missions break the "
              "airspace", "–",
              f"{len(off_all)} missions: {s_off['losses']} separation-loss samples, "
              f"{s_off['outside_s']:.1f} s outside the keep-in, {s_off['no_fly_s']:.1f} s in "
              f"no-fly zones; smallest separation {s_off['min_sep_m']:.1f} m",
              "yes" if (s_off["losses"] or s_off["outside_s"] or s_off["no_fly_s"]) else "no",
              "at least one of the three is non-zero over the missions", "",
              power=Power(len(off_all), "missions")),
    ]
    return ExperimentReport(
        name=name, title="the cost of safety: separation, keep-in and no-fly zones",
        paper_ref="beyond the paper", command=ctx.command(name), out_dir=out,
        setup=[f"{len(seeds)} seeds per scene, {duration:g} s, GA-NMPC (Table 2) with "
               "min_beta 2; scenes: grid (3 UAVs from the edge), crowded (5 UAVs in one "
               "layer circling the centre), head-on (2 UAVs 600 m apart on one street), "
               "delft (the shipped district), wind (the grid in 8 m/s from the west).",
               "Airspace: keep-in 250 m beyond the city (Delft: its own), one no-fly "
               "zone, separation 50 m horizontally or 15 m vertically; planned "
               "separation 70 m, 85 m for the give-way UAV (companion.control.safety). Scored "
               "from the true positions at 10 Hz in both settings."],
        tables=[safety_table, cost_table], claims=claims, figures=[fig_path],
        csvs=[csv_path, safety_csv],
        wall_time_s=time.perf_counter() - t0)
