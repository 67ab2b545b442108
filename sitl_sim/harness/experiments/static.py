"""Static placement experiments: the sample scene (S1, Fig. 9) and Monte Carlo (S2, Fig. 10).

Theory of operation (Sec. 5.1). The ground nodes stand still; n relay UAVs are placed
by particle swarm optimisation (Eq. 17, `companion.placement.static.place_relays`) minimising
one metric at a time: J_GMC (Eq. 9), J_WCC (Eq. 11) or J_mGMC (Eq. 16). Each placement
is then scored in all three metrics, which is what the paper compares: each metric's
own optimisation should give the lowest value of that metric.

beta (Eq. 14) comes from the initial network, the ground nodes alone, and is held fixed
while optimising (PAPER-NOTES). The paper's requirement is beta = 6 (three bidirectional
weak links):

- S1 takes W_d = 20 as printed and draws scenes from the seeded generator (12 ground
  vehicles, 30 buildings, 1 km grid) with seeds S, S + 1, ...: the sample scene is the
  first whose ground-only tree has beta = 6 and whose three optimised placements tie in
  no metric (the three values of each metric not all equal), so that each of S1-a..c
  can fail. A three-way tie means that one link bounds every placement (a ground-ground
  link no relay can shorten): the claim on that metric cannot fail there. At most
  `SAMPLE_CANDIDATES` beta = 6 scenes are tried; if each has a tie, the first is taken
  and a tied claim is reported as "vacuous". If none of `SAMPLE_SEARCH` seeds gives
  beta = 6, seed S is taken with W_d adjusted as S2 does (the report says which
  happened);
- S2 adjusts W_d per scene (Sec. 5.1.2): the midpoint between the third and fourth
  largest ground-only tree edges, so exactly three edges exceed it (`desired_weight_for`).

PSO is a stochastic search; each (scene, n, metric) is the best of ``restarts``
independent swarms (by the metric being minimised), so the comparison is between the
metrics and not between lucky and unlucky swarms. The swarm searches the box spanned by
the ground vehicles and buildings plus 100 m, from Eq. 7's minimum altitude (30 m) to
300 m (`sitl_sim.harness.place.search_box_m`).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import time
from dataclasses import dataclass

import numpy as np

from sitl_sim.harness.experiments.report import Claim, ExperimentReport, Table, write_csv
from sitl_sim.harness.experiments.runner import Context
from sitl_sim.harness.experiments.stats import Power, fmt_number, paired_difference, summarize

__all__ = [
    "METRIC_LABELS",
    "SAMPLE_SEARCH",
    "PlaceTask",
    "PlaceOutcome",
    "desired_weight_for",
    "run_place",
    "static_sample",
    "static_mc",
]

log = logging.getLogger(__name__)

METRICS = ("gmc", "wcc", "mgmc")
METRIC_LABELS = {"gmc": "GMC", "wcc": "WCC", "mgmc": "mGMC"}
SAMPLE_SEARCH = 200  # seeds tried for a scene with beta = 6 at W_d = 20
SAMPLE_CANDIDATES = 10  # beta = 6 scenes optimised in turn, looking for one without a tie
_TIE_REL = 1e-9  # values this close (relative) tie
TARGET_BETA = 6  # Sec. 5.1.1: three bidirectional weak links
PAPER_W_D = 20.0  # Sec. 5.1.1
# Fig. 9 as the text of Sec. 5.1.1 gives it (None: not given).
PAPER_FIG9 = {
    "none": (281.4, 39.01, 167.2),
    "gmc": (154.12, 20.13, None),
    "wcc": (186.04, 16.3, None),
    "mgmc": (163.1, 16.3, 82.4),
}


@functools.lru_cache(maxsize=64)
def _scene(seed: int):
    """(scenario, city, obstruction, ground (m, 3)) of the static scene of ``seed``."""
    from companion.comms.obstruction import Obstruction
    from protocol.buildings import load_city
    from sitl_sim.citygen import CityParams, generate_city

    sc = generate_city(CityParams(n_uavs=0), np.random.default_rng(seed), seed=seed).scenario
    city = load_city(sc)
    ground = np.array([g.position_m for g in sc.ground], dtype=np.float64)
    return sc, city, Obstruction(city), ground


def _ground_network(seed: int, desired_weight: float):
    from companion.comms.network import evaluate_network

    sc, _, obstruction, ground = _scene(seed)
    return evaluate_network(ground, np.zeros(len(ground), dtype=np.bool_), sc.radio,
                            obstruction, desired_weight)


def desired_weight_for(tree_weights: np.ndarray, beta: int = TARGET_BETA) -> float:
    """W_d with exactly beta / 2 tree edges above it: midway between edges beta/2 and beta/2+1.

    ``tree_weights`` are the ground-only tree's edges; Eq. 14 counts each edge twice.
    """
    w = np.sort(np.asarray(tree_weights, dtype=np.float64))[::-1]
    if beta % 2 or beta < 2:
        raise ValueError(f"beta: must be an even integer >= 2 (Eq. 14), got {beta!r}")
    k = beta // 2
    if len(w) <= k:
        raise ValueError(f"tree_weights: a tree of {len(w)} edges cannot have beta = {beta}")
    if not w[k - 1] > w[k]:
        raise ValueError(f"tree_weights: edges {k} and {k + 1} tie at {w[k]:g}; no W_d gives "
                         f"beta = {beta}")
    return 0.5 * float(w[k - 1] + w[k])


@dataclass(frozen=True)
class PlaceTask:
    """One PSO placement: scene, UAV count, metric and swarm."""

    scene_seed: int
    n_uavs: int
    metric: str
    restart: int
    desired_weight: float
    beta: int
    particles: int
    iterations: int


@dataclass(frozen=True, eq=False)
class PlaceOutcome:
    task: PlaceTask
    uav_m: np.ndarray  # (n, 3) placed UAVs
    value: float  # the minimised J_z
    gmc: float
    wcc: float
    mgmc: float  # at the fixed beta
    tree_edges: np.ndarray  # (n + m - 1, 2), nodes [UAVs..., ground...]
    tree_weights: np.ndarray
    wall_s: float


def run_place(task: PlaceTask) -> PlaceOutcome:
    """Run one swarm (seeded by scene, n, metric and restart); module-level for the pool."""
    from companion.placement.pso import PsoParams
    from companion.placement.static import place_relays
    from sitl_sim.harness.place import search_box_m

    sc, city, obstruction, ground = _scene(task.scene_seed)
    lower, upper = search_box_m(dataclasses.replace(sc, uavs=()), city, 100.0, 300.0)
    rng = np.random.default_rng(np.random.SeedSequence(
        [task.scene_seed, task.n_uavs, METRICS.index(task.metric), task.restart]))
    t0 = time.perf_counter()
    r = place_relays(ground, task.n_uavs, lower, upper, sc.radio, obstruction,
                     task.desired_weight, task.metric,
                     PsoParams(particles=task.particles, iterations=task.iterations), rng,
                     beta=task.beta)
    net = r.network
    return PlaceOutcome(task, r.uav_positions_m, float(r.value), net.gmc, net.wcc, net.mgmc,
                        net.tree_edges, net.tree_weights, time.perf_counter() - t0)


def _swarm(ctx: Context) -> tuple[int, int, int]:
    """(particles, iterations, restarts): PsoParams' defaults, or a small CI swarm."""
    return (30, 30, 1) if ctx.settings.reduced else (100, 300, 3)


def _best(outcomes: list[PlaceOutcome]) -> dict[tuple[int, int, str], PlaceOutcome]:
    """The best restart of every (scene, n, metric), by the minimised metric."""
    best: dict[tuple[int, int, str], PlaceOutcome] = {}
    for o in outcomes:
        t = o.task
        key = (t.scene_seed, t.n_uavs, t.metric)
        if key not in best or o.value < best[key].value:
            best[key] = o
    return best


# -- S1 -------------------------------------------------------------------------------
def _sample_candidates(seed: int) -> tuple[list[int], float, str]:
    """(candidate scene seeds in order, W_d, how they were chosen) for the sample scene."""
    found = [s for s in range(seed, seed + SAMPLE_SEARCH)
             if _ground_network(s, PAPER_W_D).beta == TARGET_BETA][:SAMPLE_CANDIDATES]
    if found:
        return found, PAPER_W_D, f"W_d = {PAPER_W_D:g} as printed"
    net = _ground_network(seed, PAPER_W_D)
    w_d = desired_weight_for(net.tree_weights)
    return [seed], w_d, (f"no seed in {seed}..{seed + SAMPLE_SEARCH - 1} gives beta = 6 at "
                         f"W_d = 20; seed {seed} with W_d adjusted to {w_d:.4g}")


def _ties(x: float, y: float) -> bool:
    return abs(x - y) <= _TIE_REL * max(1.0, abs(x), abs(y))


def _tied_metrics(values: dict[str, tuple[float, float, float]]) -> list[str]:
    """The metrics whose three optimised placements all score the same (a three-way tie)."""
    out = []
    for idx, m in enumerate(METRICS):
        col = [values[k][idx] for k in METRICS]
        if all(_ties(col[0], v) for v in col[1:]):
            out.append(m)
    return out


def _rings(geom) -> list[np.ndarray]:
    """Exterior rings of a shapely Polygon or MultiPolygon footprint."""
    if geom.is_empty:
        return []
    if geom.geom_type == "Polygon":
        return [np.asarray(geom.exterior.coords)]
    return [r for g in getattr(geom, "geoms", ()) for r in _rings(g)]


def _draw_panel(ax, city, pos_m: np.ndarray, n_uavs: int, edges: np.ndarray,
                weights: np.ndarray, title: str) -> None:
    for geom in city.footprints():
        for ring in _rings(geom):
            ax.fill(ring[:, 0], ring[:, 1], color="0.8", edgecolor="0.5", lw=0.5, zorder=1)
    worst = int(np.argmax(weights)) if len(weights) else -1
    for k, (i, j) in enumerate(edges):
        ax.plot(pos_m[[i, j], 0], pos_m[[i, j], 1], color="tab:green" if k == worst else
                "tab:red", lw=2.4 if k == worst else 1.0, zorder=2)
    g = pos_m[n_uavs:]
    ax.plot(g[:, 0], g[:, 1], "o", color="gold", mec="k", ms=6, zorder=3)
    for k, p in enumerate(g):
        ax.annotate(str(k + 1), p[:2], fontsize=7, xytext=(3, 3), textcoords="offset points",
                    zorder=4)
    if n_uavs:
        u = pos_m[:n_uavs]
        ax.plot(u[:, 0], u[:, 1], "^", color="tab:blue", mec="k", ms=9, zorder=3)
        for k, p in enumerate(u):
            ax.annotate(f"U{k + 1} ({p[2]:.0f} m)", p[:2], fontsize=7, xytext=(4, -9),
                        textcoords="offset points", color="tab:blue", zorder=4)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title, fontsize=9)
    ax.tick_params(labelsize=7)


def static_sample(ctx: Context) -> ExperimentReport:
    """S1: the sample scene, 2 UAVs, each metric optimised by PSO (Fig. 9)."""
    from sitl_sim.harness.experiments.plotting import pyplot, save

    name = "static-sample"
    t0 = time.perf_counter()
    out = ctx.exp_dir(name)
    candidates, w_d, how = _sample_candidates(ctx.settings.seed)
    particles, iterations, restarts = _swarm(ctx)
    skipped: list[tuple[int, list[str]]] = []
    for seed in candidates:
        ground_net = _ground_network(seed, w_d)
        beta = ground_net.beta
        tasks = [PlaceTask(seed, 2, m, r, w_d, beta, particles, iterations)
                 for m in METRICS for r in range(restarts)]
        outcomes = ctx.cached_map(run_place, tasks, desc=f"{name} seed {seed}")
        best = _best(outcomes)
        tied = _tied_metrics({m: (best[(seed, 2, m)].gmc, best[(seed, 2, m)].wcc,
                                  best[(seed, 2, m)].mgmc) for m in METRICS})
        if not tied:
            break
        skipped.append((seed, tied))
    else:  # every candidate ties somewhere: the first one, its tied claims vacuous
        seed = candidates[0]
        ground_net = _ground_network(seed, w_d)
        beta = ground_net.beta
        outcomes = ctx.cached_map(run_place, [PlaceTask(seed, 2, m, r, w_d, beta, particles,
                                                        iterations)
                                              for m in METRICS for r in range(restarts)],
                                  desc=name)
        best = _best(outcomes)
    shown = "; ".join(f"seed {s}: a three-way tie in "
                      f"{', '.join('J_' + METRIC_LABELS[m] for m in t)}" for s, t in skipped)
    if len(skipped) == len(candidates):
        how += (f"; each of the {len(candidates)} scenes from seed {ctx.settings.seed} with "
                f"beta = 6 ties ({shown}), so seed {seed}, the first, is taken and a tied "
                "claim is vacuous")
    else:
        how += (f"; seed {seed} is the first seed from {ctx.settings.seed} whose ground-only "
                "tree has beta = 6 and whose three optimised placements tie in no metric"
                + (f" (skipped: {shown})" if skipped else ""))

    rows = [("none", -1, ground_net.gmc, ground_net.wcc, ground_net.mgmc, "", True)]
    for o in outcomes:
        chosen = best[(seed, 2, o.task.metric)] is o
        rows.append((o.task.metric, o.task.restart, o.gmc, o.wcc, o.mgmc,
                     " ".join(f"{c:.2f}" for c in o.uav_m.ravel()), chosen))
    csv_path = write_csv(out / "runs.csv", ("optimised", "restart", "J_GMC", "J_WCC",
                                            "J_mGMC", "uav_xyz_m", "best"), rows)

    sc, city, _, ground = _scene(seed)
    values = {"none": (ground_net.gmc, ground_net.wcc, ground_net.mgmc)}
    values |= {m: (best[(seed, 2, m)].gmc, best[(seed, 2, m)].wcc, best[(seed, 2, m)].mgmc)
               for m in METRICS}
    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(9, 9))
    panels = [("none", "(a) no UAVs", ground, 0, ground_net.tree_edges,
               ground_net.tree_weights)]
    for letter, m in zip("bcd", METRICS, strict=True):
        o = best[(seed, 2, m)]
        panels.append((m, f"({letter}) {METRIC_LABELS[m]}-optimised",
                       np.concatenate([o.uav_m, ground]), 2, o.tree_edges, o.tree_weights))
    for ax, (key, label, pos, n_u, edges, weights) in zip(axes.ravel(), panels, strict=True):
        g, wc, mg = values[key]
        _draw_panel(ax, city, pos, n_u, edges, weights,
                    f"{label}\nJ_GMC {g:.1f}, J_WCC {wc:.2f}, J_mGMC {mg:.1f}")
    fig.suptitle(f"Fig. 9 form: seed {seed}, 2 UAVs, 12 ground, 30 buildings, W_d = "
                 f"{w_d:.3g}, beta = {beta} (tree red, weakest link green)", fontsize=9)
    fig_path = save(fig, out / "fig9_sample.png")

    table_rows = []
    for key in ("none", *METRICS):
        g, wc, mg = values[key]
        p = PAPER_FIG9[key]
        label = "no UAVs" if key == "none" else f"{METRIC_LABELS[key]}-optimised"
        table_rows.append((label, f"{g:.2f}", f"{wc:.2f}", f"{mg:.2f}",
                           " / ".join("–" if v is None else f"{v:g}" for v in p)))
    table = Table("Fig. 9: each metric of each optimised placement (beta fixed at the "
                  "ground-only value)",
                  ("placement", "J_GMC", "J_WCC", f"J_mGMC (beta = {beta})",
                   "paper J_GMC / J_WCC / J_mGMC"), tuple(table_rows))

    claims = []
    tied = _tied_metrics({k: values[k] for k in METRICS})
    for idx, m in enumerate(METRICS):
        col = {k: v[idx] for k, v in values.items() if k != "none"}
        lowest = min(col.values())
        # A tie counts as lowest (Fig. 9 itself ties WCC- and mGMC-optimised at 16.3).
        wins = _ties(col[m], lowest) or col[m] < lowest
        winner = m if wins else min(col, key=col.get)
        others = ", ".join(f"{METRIC_LABELS[k]}-opt {v:.2f}" for k, v in col.items() if k != m)
        if m in tied:
            holds, note = "vacuous", ("a three-way tie: one link bounds every placement's "
                                      "value, so the claim cannot fail in this scene")
        elif winner != m:
            holds, note = "no", (f"{METRIC_LABELS[winner]}-optimised is lower: the swarm did "
                                 f"not reach the {METRIC_LABELS[m]} optimum (best of "
                                 f"{restarts} swarms)")
        else:
            holds = "yes"
            note = ("a two-way tie at the lowest value" if sum(_ties(v, lowest)
                                                               for v in col.values()) > 1
                    else "")
        claims.append(Claim(
            id=f"S1-{'abc'[idx]}",
            claim=f"{METRIC_LABELS[m]}-optimised gives the lowest J_{METRIC_LABELS[m]}",
            paper={"gmc": "154.12 vs 186.04 (WCC), 163.1 (mGMC)",
                   "wcc": "16.3 (WCC) = 16.3 (mGMC) < 20.13 (GMC)",
                   "mgmc": "82.4, the best of the three"}[m],
            ours=f"{col[m]:.2f} vs {others}",
            holds=holds,
            criterion=f"J_{METRIC_LABELS[m]} of the {METRIC_LABELS[m]}-optimised placement is "
                      "the lowest of the three (a two-way tie counts; a three-way tie is "
                      "vacuous)",
            note=note, power=Power(1, "scenes")))
    mg_wcc_ok = values["mgmc"][1] <= PAPER_W_D if w_d == PAPER_W_D else None
    if mg_wcc_ok is not None:
        claims.append(Claim(
            id="S1-d", claim="mGMC-optimised meets the requirement: worst link below W_d",
            paper="J_WCC 16.3 < W_d = 20", ours=f"J_WCC {values['mgmc'][1]:.2f} vs W_d "
                                                f"{w_d:g}",
            holds="yes" if mg_wcc_ok else "no",
            criterion="J_WCC of the mGMC-optimised placement <= W_d",
            note="" if mg_wcc_ok else "two UAVs cannot lift every link of this scene below "
                                      "W_d", power=Power(1, "scenes")))
    return ExperimentReport(
        name=name, title="static sample scene", paper_ref="Sec. 5.1.1, Fig. 9",
        command=ctx.command(name), out_dir=out,
        setup=[f"Scene: {how}.",
               f"Ground-only tree: J_GMC {ground_net.gmc:.2f}, J_WCC {ground_net.wcc:.2f}, "
               f"J_mGMC {ground_net.mgmc:.2f} at beta = {beta}.",
               f"PSO, pso-paper (Eq. 17 as printed, r1 on the inertia): {particles} particles, "
               f"{iterations} iterations, best of {restarts} swarms per metric.",
               "Our city is 1 km across with Table 1's radio, so its links are longer than "
               "the paper's sample scene's (the paper gives no layout); compare orderings, "
               "not magnitudes."],
        tables=[table], claims=claims, figures=[fig_path], csvs=[csv_path],
        wall_time_s=time.perf_counter() - t0)


# -- S2 -------------------------------------------------------------------------------
def static_mc(ctx: Context) -> ExperimentReport:
    """S2: Monte Carlo scenes, 1..N UAVs, each metric optimised (Fig. 10)."""
    from sitl_sim.harness.experiments.plotting import errorbar_panel, pyplot, save

    name = "static-mc"
    t0 = time.perf_counter()
    out = ctx.exp_dir(name)
    seeds = ctx.seeds(full=30, reduced=2)
    max_uavs = ctx.settings.max_uavs or (2 if ctx.settings.reduced else 4)
    counts = list(range(1, max_uavs + 1))
    particles, iterations, restarts = _swarm(ctx)
    scene_wd: dict[int, tuple[float, object]] = {}
    for s in seeds:
        w_d = desired_weight_for(_ground_network(s, PAPER_W_D).tree_weights)
        net = _ground_network(s, w_d)
        if net.beta != TARGET_BETA:
            raise RuntimeError(f"seed {s}: W_d {w_d:g} gives beta {net.beta}, not 6")
        scene_wd[s] = (w_d, net)
    tasks = [PlaceTask(s, n, m, r, scene_wd[s][0], TARGET_BETA, particles, iterations)
             for s in seeds for n in counts for m in METRICS for r in range(restarts)]
    best = _best(ctx.cached_map(run_place, tasks, desc=name))

    # J[z][m][n] = per-scene values of metric z for the m-optimised placement with n UAVs.
    J = {z: {m: {n: np.array([getattr(best[(s, n, m)], z) for s in seeds]) for n in counts}
             for m in METRICS} for z in METRICS}
    rows = []
    for s in seeds:
        w_d, gnet = scene_wd[s]
        for n in counts:
            for m in METRICS:
                o = best[(s, n, m)]
                rows.append((s, w_d, TARGET_BETA, n, m, o.task.restart, o.gmc, o.wcc, o.mgmc,
                             gnet.gmc, gnet.wcc, gnet.mgmc))
    csv_path = write_csv(out / "runs.csv", ("scene_seed", "desired_weight", "beta", "n_uavs",
                                            "optimised", "best_restart", "J_GMC", "J_WCC",
                                            "J_mGMC", "ground_J_GMC", "ground_J_WCC",
                                            "ground_J_mGMC"), rows)

    summ = {z: {m: [summarize(J[z][m][n]) for n in counts] for m in METRICS} for z in METRICS}
    plt = pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(12, 4))
    for ax, z, letter in zip(axes, METRICS, "abc", strict=True):
        errorbar_panel(ax, counts, {f"{METRIC_LABELS[m]}-optimised": summ[z][m]
                                    for m in METRICS},
                       xlabel="number of UAVs", ylabel=f"J_{METRIC_LABELS[z]}",
                       title=f"({letter}) J_{METRIC_LABELS[z]}")
    fig.suptitle(f"Fig. 10 form: mean over {len(seeds)} scenes, bars 95 % CI", fontsize=9)
    fig_path = save(fig, out / "fig10_monte_carlo.png")

    table_rows = []
    for n in counts:
        for m in METRICS:
            table_rows.append((str(n), f"{METRIC_LABELS[m]}-opt",
                               *(summ[z][m][n - 1].fmt(".4g", ci=False) for z in METRICS)))
    table = Table(f"Fig. 10: mean ± std over {len(seeds)} scenes (beta = 6, W_d per scene)",
                  ("UAVs", "optimised", "J_GMC", "J_WCC", "J_mGMC"), tuple(table_rows))

    claims = [_ordering_claim(J, z, counts, len(seeds)) for z in METRICS]
    claims.append(_closeness_claim(J, counts))
    claims.append(_diminishing_claim(summ, counts))
    return ExperimentReport(
        name=name, title="static Monte Carlo", paper_ref="Sec. 5.1.2, Fig. 10",
        command=ctx.command(name), out_dir=out,
        setup=[f"{len(seeds)} scenes (seeds {seeds[0]}..{seeds[-1]}), 12 ground vehicles, "
               f"30 buildings; 1..{max_uavs} UAVs.",
               "W_d per scene: midway between the 3rd and 4th largest ground-only tree "
               "edges, so beta = 6 (Sec. 5.1.2).",
               f"PSO, pso-paper (Eq. 17 as printed): {particles} particles, {iterations} "
               f"iterations, best of {restarts} swarms per (scene, UAV count, metric)."],
        tables=[table], claims=claims, figures=[fig_path], csvs=[csv_path],
        wall_time_s=time.perf_counter() - t0)


def _ordering_claim(J: dict, z: str, counts: list[int], n_scenes: int) -> Claim:
    lab = METRIC_LABELS[z]
    holds_at, margins, wins, total = [], [], 0, 0
    for n in counts:
        own = J[z][z][n]
        others = [J[z][m][n] for m in METRICS if m != z]
        means = {m: float(J[z][m][n].mean()) for m in METRICS}
        if min(means, key=means.get) == z:
            holds_at.append(n)
        runner_up = min((m for m in METRICS if m != z), key=means.get)
        margins.append((n, paired_difference(J[z][runner_up][n], own), runner_up))
        best_other = np.min(np.stack(others), axis=0)
        wins += int(np.sum(own <= best_other))
        total += len(own)
    tight = min(margins, key=lambda t: t[1].mean)
    k = len(holds_at)
    return Claim(
        id=f"S2-{'abc'[METRICS.index(z)]}",
        claim=f"{lab}-optimised gives the lowest mean J_{lab} for every UAV count",
        paper=f"Fig. 10({'abc'[METRICS.index(z)]})",
        ours=(f"holds at {k}/{len(counts)} UAV counts; per scene {wins}/{total}; smallest "
              f"margin (n = {tight[0]}, {METRIC_LABELS[tight[2]]}-opt minus {lab}-opt): "
              f"{tight[1].fmt('.3g')}"),
        holds="yes" if k == len(counts) else ("partly" if k else "no"),
        criterion=f"mean over {n_scenes} scenes of J_{lab} is lowest for the {lab}-optimised "
                  "placement at each UAV count",
        note="" if k == len(counts) else
        "PSO is stochastic: where the margin's CI spans 0 the placements are equally good",
        power=Power(n_scenes, "scenes"))


def _closeness_claim(J: dict, counts: list[int]) -> Claim:
    def gap(m: str, n: int) -> float:
        ref = float(J["gmc"]["gmc"][n].mean())
        return (float(J["gmc"][m][n].mean()) - ref) / ref

    lo, hi = counts[0], counts[-1]
    below_wcc = all(gap("mgmc", n) < gap("wcc", n) for n in counts)
    closest_few = gap("mgmc", lo) <= gap("mgmc", hi)
    gaps = ", ".join(f"n={n}: mGMC {100 * gap('mgmc', n):+.1f} %, WCC "
                     f"{100 * gap('wcc', n):+.1f} %" for n in counts)
    holds = "yes" if below_wcc and closest_few else ("partly" if below_wcc else "no")
    return Claim(
        id="S2-d", claim="mGMC's J_GMC is close to GMC's, particularly when the UAVs are few; "
                         "WCC's gets worse much faster",
        paper="Fig. 10(a)", ours=f"mean J_GMC above the GMC-optimised: {gaps}",
        holds=holds,
        criterion=f"(i) mGMC's relative J_GMC gap is below WCC's at every UAV count and (ii) "
                  f"it is not larger at {lo} UAV(s) than at {hi} (partly: (i) only)",
        note="" if holds == "yes" else
        ("the gap does not shrink towards few UAVs: with beta fixed at 6 the mGMC-optimised "
         "placement ignores the links below the six worst" if below_wcc else
         "WCC-optimised placements are as good in J_GMC here"),
        power=Power(len(J["gmc"]["gmc"][lo]), "scenes"))


def _diminishing_claim(summ: dict, counts: list[int]) -> Claim:
    if len(counts) < 3:
        return Claim(id="S2-e", claim="each added UAV improves the metric less",
                     paper="Fig. 10 (all panels)", ours=f"only {len(counts)} UAV counts",
                     holds="n/a", criterion="needs at least 3 UAV counts",
                     note="run with --max-uavs 3 or more",
                     power=Power(summ["gmc"]["gmc"][0].n, "scenes"))
    ok_metrics, texts = [], []
    for z in METRICS:
        means = np.array([s.mean for s in summ[z][z]])
        gains = -np.diff(means)  # improvement from n to n + 1
        ok = bool(np.all(gains > 0) and np.all(np.diff(gains) < 0))
        if ok:
            ok_metrics.append(z)
        texts.append(f"J_{METRIC_LABELS[z]}: " + ", ".join(fmt_number(g, ".3g") for g in gains))
    k = len(ok_metrics)
    return Claim(
        id="S2-e", claim="each added UAV improves the metric less (diminishing returns)",
        paper="Fig. 10, Sec. 5.1.2",
        ours="gains per added UAV (own metric): " + "; ".join(texts),
        holds="yes" if k == 3 else ("partly" if k else "no"),
        criterion="for each metric's own optimisation, the mean gains of each added UAV are "
                  "positive and strictly shrinking",
        note="" if k == 3 else "a gain that grows means the swarm found a better "
                               "configuration only with more UAVs (or PSO noise)",
        power=Power(summ["gmc"]["gmc"][0].n, "scenes"))

