"""Where pruning the fixed-fixed obstruction queries pays: the NMPC iteration time with
and without it, over 5..200 ground vehicles and 0, 30 and 3,000 buildings.

Theory of operation. `companion.nmpc_cost.PlanningProblem` measures l_b (Eq. 6) of
every link among the fixed nodes at every horizon point, unless it prunes: it then
asks only for each node's links to its nearest neighbours, and settles the rest by
the cycle property (`PlanningProblem._prune_fixed`). Pruning costs a spanning tree
and a bottleneck matrix per horizon point and saves obstruction queries, so it pays
only where queries are dear: many fixed nodes, many buildings. Whether it runs by
default is decided in `PlanningProblem` by one expression on the number of fixed
nodes, the number of buildings and the constant ``companion.nmpc_cost._PRUNE_MIN_WORK``.

This benchmark times one whole iteration (`bench_planner.iteration_ms`: the
production `companion.planning.build_problem`, then `GaPlanner.plan`) on the frozen
scenes of beyond-scale (`experiments.timing.frozen_scene`: one planning UAV, the
first k ground vehicles of a generated city) in three modes, set through the module
constant for the duration of each call:

- ``never``: no pruning (the constant set out of reach);
- ``always``: pruning from 3 fixed nodes on (the constant 0);
- ``default``: as the code decides;
- ``old``: derived, the rule before (prune from `OLD_MIN_FIXED` = 24 fixed nodes on, in
  any city): ``never`` below 24, ``always`` from 24 on, from the same measurements.

The modes alternate within every repeat, in a rotating order, so they share the
machine's load; in round r every mode, and every vehicle count, gets the same random
draws (previous command and heading, which set the candidate tree's size); each cell
is the median over the rounds (``repeats``, up to five times as many where a round is
short) per city, then the mean over the cities. The costs (hence the plans)
are identical in every mode (tests/companion/test_nmpc_cost).
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Iterator, Sequence

import numpy as np

__all__ = ["SETTINGS", "COUNTS", "MODES", "prune_from", "pruning_table", "markdown"]

log = logging.getLogger(__name__)

# label: (buildings, city side m); 0 buildings: the 30-building city's streets and
# vehicles with its buildings taken away (an obstruction model of an empty city).
SETTINGS: dict[str, tuple[int, float]] = {
    "0 buildings": (0, 1000.0),
    "30 buildings, 1 km": (30, 1000.0),
    "300 buildings, 1 km": (300, 1000.0),
    "3,000 buildings, 2 km": (3000, 2000.0),
}
COUNTS = (5, 10, 15, 20, 25, 30, 40, 50, 60, 75, 100, 125, 150, 175, 200)
_NEVER = 10**9
_ALWAYS = 0
MODES = ("never", "always", "default")
# The rule before this benchmark: prune from 24 fixed nodes on, whatever the city.
# Its time is the "never" time below 24 fixed nodes and the "always" time from 24 on.
OLD_MIN_FIXED = 24


@contextlib.contextmanager
def prune_from(work: float) -> Iterator[None]:
    """``companion.nmpc_cost._PRUNE_MIN_WORK`` set to ``work`` inside the block."""
    import companion.nmpc_cost as nmpc_cost

    old = nmpc_cost._PRUNE_MIN_WORK
    nmpc_cost._PRUNE_MIN_WORK = work
    try:
        yield
    finally:
        nmpc_cost._PRUNE_MIN_WORK = old


def pruning_table(counts: Sequence[int] = COUNTS, settings: Sequence[str] = tuple(SETTINGS),
                  seeds: Sequence[int] = (0, 1, 2), repeats: int = 7, progress=None
                  ) -> dict[str, dict[int, dict[str, float]]]:
    """{setting: {k: {mode: mean over cities of the median ms per iteration}}}, the modes
    of `MODES` and the derived ``old``."""
    import dataclasses

    import numba

    import companion.nmpc_cost as nmpc_cost
    from sitl_sim.citygen import CityParams, generate_city
    from sitl_sim.harness.bench_planner import iteration_ms
    from sitl_sim.harness.experiments.timing import frozen_scene

    if repeats < 1:
        raise ValueError(f"repeats: must be >= 1, got {repeats!r}")
    numba.set_num_threads(1)
    threshold = {"never": _NEVER, "always": _ALWAYS, "default": nmpc_cost._PRUNE_MIN_WORK}
    out: dict[str, dict[int, dict[str, float]]] = {}
    for label in settings:
        n_b, size = SETTINGS[label]
        cells: dict[int, dict[str, list[float]]] = {k: {m: [] for m in MODES} for k in counts}
        for s in seeds:
            sc = generate_city(CityParams(size_m=size, n_buildings=n_b or 30,
                                          n_ground=max(counts), n_uavs=1),
                               np.random.default_rng(s), seed=s).scenario
            if n_b == 0:
                sc = dataclasses.replace(sc, buildings=())
            for k in counts:
                scene = frozen_scene(sc, k, True, s)
                times: dict[str, list[float]] = {m: [] for m in MODES}
                rounds = repeats
                rep = 0
                while rep <= rounds:  # round 0 warms up, untimed
                    t0 = time.perf_counter()
                    for j in range(len(MODES)):
                        m = MODES[(rep + j) % len(MODES)]
                        with prune_from(threshold[m]):
                            ms = iteration_ms(scene, "ga", np.random.default_rng([s, rep]))
                        if rep:
                            times[m].append(ms)
                    if rep == 1:  # short rounds: more of them, up to ~2 s a point
                        rounds = max(repeats, min(5 * repeats,
                                                  int(2.0 / (time.perf_counter() - t0))))
                    rep += 1
                for m in MODES:
                    cells[k][m].append(float(np.median(times[m])))
                if progress is not None:
                    progress(label, s, k)
        out[label] = {k: {m: float(np.mean(v)) for m, v in cells[k].items()} for k in counts}
        for k in counts:  # one planning UAV: k fixed nodes
            out[label][k]["old"] = out[label][k]["never" if k < OLD_MIN_FIXED else "always"]
        log.info("pruning: %s done", label)
    return out


def markdown(table: dict[str, dict[int, dict[str, float]]]) -> str:
    """One markdown table per setting: ms per iteration in each mode, and the ratio of
    the default to the old rule."""
    parts = []
    for label, rows in table.items():
        parts += [f"{label}: ms per iteration", "",
                  "| ground vehicles | never | always | old (from 24) | default | default / old |",
                  "|---|---|---|---|---|---|"]
        for k in sorted(rows):
            r = rows[k]
            parts.append(f"| {k} | {r['never']:.3g} | {r['always']:.3g} | {r['old']:.3g} | "
                         f"{r['default']:.3g} | {r['default'] / r['old']:.2f} |")
        parts.append("")
    return "\n".join(parts).rstrip("\n")
