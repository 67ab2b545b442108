"""Where pruning the fixed-fixed obstruction queries pays: the NMPC iteration time with
and without it, over 5..200 ground vehicles and 0, 30 and 3,000 buildings.

Theory of operation. `companion.nmpc_cost.PlanningProblem` measures l_b (Eq. 6) of
every link among the fixed nodes at every horizon point, unless it prunes: it then
asks only for each node's links to its nearest neighbours, and settles the rest by
the cycle property (`PlanningProblem._prune_fixed`). Pruning costs a spanning tree
and a bottleneck matrix per horizon point and saves obstruction queries, so it pays
only where queries are dear: many fixed nodes, many buildings. Whether it runs by
default is decided by ``companion.nmpc_cost._PRUNE_MIN_FIXED`` (prune from that many
fixed nodes on).

This benchmark times one whole iteration (`bench_planner.iteration_ms`: the
production `companion.planning.build_problem`, then `GaPlanner.plan`) on the frozen
scenes of beyond-scale (`experiments.timing.frozen_scene`: one planning UAV, the
first k ground vehicles of a generated city) in three modes, set through the module
constant for the duration of each call:

- ``never``: no pruning;
- ``always``: pruning from 3 fixed nodes on;
- ``default``: the threshold as the code has it now.

The modes alternate within every repeat, so they share the machine's load; each
cell is the median over ``repeats`` per city, then the mean over the cities. The
costs (hence the plans) are identical in every mode (tests/companion/test_nmpc_cost).
"""

from __future__ import annotations

import contextlib
import logging
from collections.abc import Iterator, Sequence

import numpy as np

__all__ = ["SETTINGS", "COUNTS", "MODES", "prune_from", "pruning_table", "markdown"]

log = logging.getLogger(__name__)

# label: (buildings, city side m); 0 buildings: the 30-building city's streets and
# vehicles with its buildings taken away (an obstruction model of an empty city).
SETTINGS: dict[str, tuple[int, float]] = {
    "0 buildings": (0, 1000.0),
    "30 buildings, 1 km": (30, 1000.0),
    "3,000 buildings, 2 km": (3000, 2000.0),
}
COUNTS = (5, 10, 15, 20, 25, 30, 40, 50, 75, 100, 150, 200)
_NEVER = 10**9
_ALWAYS = 3
MODES = ("never", "always", "default")


@contextlib.contextmanager
def prune_from(n_fixed: int) -> Iterator[None]:
    """``companion.nmpc_cost._PRUNE_MIN_FIXED`` set to ``n_fixed`` inside the block."""
    import companion.nmpc_cost as nmpc_cost

    old = nmpc_cost._PRUNE_MIN_FIXED
    nmpc_cost._PRUNE_MIN_FIXED = n_fixed
    try:
        yield
    finally:
        nmpc_cost._PRUNE_MIN_FIXED = old


def pruning_table(counts: Sequence[int] = COUNTS, settings: Sequence[str] = tuple(SETTINGS),
                  seeds: Sequence[int] = (0, 1, 2), repeats: int = 7, progress=None
                  ) -> dict[str, dict[int, dict[str, float]]]:
    """{setting: {k: {mode: mean over cities of the median ms per iteration}}}."""
    import dataclasses

    import numba

    import companion.nmpc_cost as nmpc_cost
    from sitl_sim.citygen import CityParams, generate_city
    from sitl_sim.harness.bench_planner import iteration_ms
    from sitl_sim.harness.experiments.timing import frozen_scene

    if repeats < 1:
        raise ValueError(f"repeats: must be >= 1, got {repeats!r}")
    numba.set_num_threads(1)
    threshold = {"never": _NEVER, "always": _ALWAYS, "default": nmpc_cost._PRUNE_MIN_FIXED}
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
                rng = np.random.default_rng(s)
                times: dict[str, list[float]] = {m: [] for m in MODES}
                for rep in range(repeats + 1):  # the first round warms up, untimed
                    for m in MODES:
                        with prune_from(threshold[m]):
                            ms = iteration_ms(scene, "ga", rng)
                        if rep:
                            times[m].append(ms)
                for m in MODES:
                    cells[k][m].append(float(np.median(times[m])))
                if progress is not None:
                    progress(label, s, k)
        out[label] = {k: {m: float(np.mean(v)) for m, v in cells[k].items()} for k in counts}
        log.info("pruning: %s done", label)
    return out


def markdown(table: dict[str, dict[int, dict[str, float]]]) -> str:
    """One markdown table: ms per iteration, never / always / default, by setting."""
    labels = list(table)
    counts = sorted({k for t in table.values() for k in t})
    head = ["ground vehicles"] + [f"{lab}: {m}" for lab in labels for m in MODES]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for k in counts:
        cells = [str(k)] + [f"{table[lab][k][m]:.3g}" for lab in labels for m in MODES]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)
