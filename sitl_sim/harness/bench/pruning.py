"""Where pruning the fixed-fixed obstruction queries pays: the NMPC iteration time with
and without it, over 5..200 ground vehicles and 0, 30 and 3,000 buildings.

Theory of operation. `companion.control.nmpc_cost.PlanningProblem` measures l_b (Eq. 6) of
every link among the fixed nodes at every horizon point, unless it prunes: it then
asks only for each node's links to its nearest neighbours, and settles the rest by
the cycle property (`PlanningProblem._prune_fixed`). Pruning costs a spanning tree
and a bottleneck matrix per horizon point and saves obstruction queries, so it pays
only where queries are dear: many fixed nodes, many buildings. Whether it runs by
default is decided in `PlanningProblem` by one expression on the number of fixed
nodes, the number of buildings and the constant ``companion.control.nmpc_cost._PRUNE_MIN_WORK``.

This benchmark times one whole iteration (`bench_planner.iteration_ms`: the
production `companion.control.planning.build_problem`, then `GaPlanner.plan`) on the frozen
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

Measured (`relay-sim bench pruning --repeats 9`, one core, 1-min load average about
1-2 on the 2-core machine; ms per iteration; "new" is the rule in the code now,
prune when n_fixed * sqrt(buildings) >= 1200, "old" the rule before, prune from 24
fixed nodes in any city):

             | 0 buildings                 | 30 buildings, 1 km
    vehicles | never always   old   new    | never always   old   new
           5 |  3.44    4.1  3.44  3.46    |   3.7   4.42   3.7  3.72
          10 |  3.63   4.55  3.63  3.67    |  4.84   6.37  4.84  4.91
          15 |  3.92   5.14  3.92  3.92    |  4.93    7.1  4.93   5.2
          20 |  4.39   6.04  4.39  4.39    |  6.62    8.5  6.62  6.59
          25 |  4.92   6.99  6.99  4.95    |  7.44   9.76  9.76  7.43
          30 |  5.56   8.04  8.04  5.57    |  8.62   11.8  11.8  9.05
          40 |  7.04   10.5  10.5  7.05    |  11.5   15.4  15.4  11.4
          50 |  8.89   13.3  13.3  8.92    |  13.7   17.9  17.9  13.8
          60 |    11   16.5  16.5    11    |  19.1   25.1  25.1  19.2
          75 |  16.5   24.2  24.2  16.8    |    28   36.2  36.2  29.4
         100 |  29.1   41.3  41.3    29    |  48.9   58.2  58.2    48
         125 |  45.2   62.7  62.7  45.9    |  71.4   85.9  85.9  74.7
         150 |    68   92.5  92.5  71.6    |   108    114   114   102
         175 |  88.5    119   119  87.8    |   147    146   146   149
         200 |   112    152   152   112    |   199    205   205   188

             | 300 buildings, 1 km         | 3,000 buildings, 2 km
    vehicles | never always   old   new    | never always   old   new
           5 |  3.91   4.57  3.91  3.92    |  5.18   5.78  5.18  5.15
          10 |  4.96   5.88  4.96  4.99    |  7.31   8.28  7.31  7.36
          15 |     6   7.08     6  5.96    |  9.89   10.6  9.89  9.84
          20 |  7.37   8.69  7.37  7.36    |  12.5   12.8  12.5  12.5
          25 |   8.8   10.3  10.3  8.71    |  16.1   16.1  16.1  15.8
          30 |  10.6   12.1  12.1  10.6    |  20.2   19.1  19.1    19
          40 |  13.9   15.5  15.5  13.8    |    28     25    25    25
          50 |    18   19.4  19.4    18    |    38   32.2  32.2    32
          60 |  23.8   25.2  25.2  23.8    |  50.2   40.7  40.7  40.4
          75 |  33.8   34.7  34.7  34.5    |  72.2   55.2  55.2  55.7
         100 |    57   56.2  56.2  56.2    |   117   85.6  85.6  85.4
         125 |  85.8   81.1  81.1  78.7    |   165    113   113   113
         150 |   115    107   107   106    |   233    154   154   153
         175 |   151    139   139   139    |   331    216   216   204
         200 |   216    182   182   182    |   429    266   266   272

Pruning never pays without buildings or with 30 ("always" is the slower column in
every row but one, where the two are within 1 %); with 300 buildings it pays from
about 75 vehicles, with 3,000 from about 25. The new rule is "never" below those
counts and "always" above, so its time is the smaller of the two within noise:
against the old rule 23-33 % less without buildings and 8-26 % less with 30 from 25
vehicles on, the same elsewhere (the largest ratio, 1.05 at 15 vehicles with 30
buildings, is where both rules run the same code: noise). It grows with the number
of vehicles in every setting (no step down anywhere), and the jump of T1's Fig. 18
between 20 and 25 vehicles (pruning switching on in a 30-building city) is gone.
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
    """``companion.control.nmpc_cost._PRUNE_MIN_WORK`` set to ``work`` inside the block."""
    import companion.control.nmpc_cost as nmpc_cost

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

    import companion.control.nmpc_cost as nmpc_cost
    from sitl_sim.citygen import CityParams, generate_city
    from sitl_sim.harness.bench.planner import iteration_ms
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
