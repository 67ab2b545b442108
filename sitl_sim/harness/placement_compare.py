"""Placement methods against each other and against an independent dense search.

Theory of operation. `random_scene` draws a static scene with buildings that make
several local optima, in one of two families:

- ``"square"``: four ground nodes at the corners of a 500 m square and two buildings
  (20-100 m footprints, 40-150 m tall) near its centre, where one relay would sit;
- ``"cluster"``: three to seven ground nodes in a square of 400-800 m and two to five
  tall buildings (40-200 m) scattered around the open-space optimum of one relay.

Either way a relay must clear the buildings to the left, the right or above, and
each way round is a basin of its own.

`dense_optimum` is the oracle for one UAV, independent of the searches: J_z on a
5 m grid over the whole search box at 29 altitudes (30 to 300 m, every 10 m above
50 m), then scipy's Nelder-Mead from the 30 best local minima of the grid; the best
of all.

`compare` runs, per scene and UAV count: ``multistart`` (the default of
`companion.placement.static`), then ``pso-paper`` (Eq. 17 as printed) with the same wall
time (a single swarm, stopped by the clock), and, for one UAV, the dense search.
``python -m sitl_sim.harness.placement_compare`` prints the table and the summary
that tests/companion/test_placement_global.py asserts on.
"""

from __future__ import annotations

import argparse
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion.comms.obstruction import Obstruction
from companion.placement.multistart import MultistartParams
from companion.placement.pso import PsoParams
from companion.placement.static import PlacementObjective, initial_beta, place_relays
from protocol.buildings import City
from protocol.params import RadioParams

__all__ = ["FAMILIES", "Scene", "random_scene", "dense_optimum", "Case", "compare", "main"]

log = logging.getLogger(__name__)

FAMILIES = ("square", "cluster")
GROUND_Z_M = 1.5
MARGIN_M = 100.0
TOP_M = 300.0
# 30, 35, 40 m, then every 10 m to 300 m: a relay above a roof needs its altitude finely
_DENSE_Z_M = (30.0, 35.0, 40.0, *(float(z) for z in range(50, 301, 10)))


@dataclass(frozen=True, eq=False)
class Scene:
    family: str
    seed: int
    ground_m: np.ndarray  # (m, 3)
    boxes_m: np.ndarray  # (b, 6)
    lower_m: np.ndarray  # (3,) the search box
    upper_m: np.ndarray
    radio: RadioParams
    desired_weight: float = 1.0

    def obstruction(self) -> Obstruction:
        return Obstruction(City(boxes_m=self.boxes_m))


def _box(centre, size, height) -> list[float]:
    return [centre[0] - size[0] / 2, centre[1] - size[1] / 2, 0.0,
            centre[0] + size[0] / 2, centre[1] + size[1] / 2, float(height)]


def _clear_of(ground: np.ndarray, box: list[float], gap_m: float = 5.0) -> bool:
    inside = ((ground[:, 0] > box[0] - gap_m) & (ground[:, 0] < box[3] + gap_m)
              & (ground[:, 1] > box[1] - gap_m) & (ground[:, 1] < box[4] + gap_m))
    return not inside.any()


def random_scene(family: str, seed: int, radio: RadioParams | None = None) -> Scene:
    """A scene of ``family`` (FAMILIES) drawn from ``seed``."""
    if family not in FAMILIES:
        raise ValueError(f"family: expected one of {list(FAMILIES)}, got {family!r}")
    radio = radio or RadioParams()
    rng = np.random.default_rng([seed, FAMILIES.index(family)])
    if family == "square":
        side = 500.0
        ground = np.array([[0, 0, GROUND_Z_M], [side, 0, GROUND_Z_M], [0, side, GROUND_Z_M],
                           [side, side, GROUND_Z_M]])
        centre, spread, n_b, heights = np.array([side / 2] * 2), 50.0, 2, (40.0, 150.0)
        sizes = (20.0, 100.0)
    else:
        side = float(rng.uniform(400.0, 800.0))
        m = int(rng.integers(3, 8))
        ground = np.c_[rng.uniform(0.0, side, (m, 2)), np.full(m, GROUND_Z_M)]
        free = PlacementObjective(ground, 1, radio, None, 1.0, "gmc", 0)
        xs = np.linspace(-MARGIN_M, side + MARGIN_M, 60)
        grid = np.stack(np.meshgrid(xs, xs, [radio.min_uav_altitude_m], indexing="ij"),
                        -1).reshape(-1, 3)
        centre, spread = grid[int(np.argmin(free(grid)))][:2], 60.0
        n_b, heights, sizes = int(rng.integers(2, 6)), (40.0, 200.0), (20.0, 90.0)
    boxes: list[list[float]] = []
    for _ in range(1000):
        if len(boxes) == n_b:
            break
        b = _box(centre + rng.normal(0.0, spread, 2), rng.uniform(*sizes, 2),
                 rng.uniform(*heights))
        if _clear_of(ground, b):
            boxes.append(b)
    xy = np.concatenate([ground[:, :2], np.array(boxes)[:, [0, 1]], np.array(boxes)[:, [3, 4]]])
    lower = np.r_[xy.min(axis=0) - MARGIN_M, radio.min_uav_altitude_m]
    upper = np.r_[xy.max(axis=0) + MARGIN_M, TOP_M]
    return Scene(family, seed, ground, np.array(boxes), lower, upper, radio)


def _objective(scene: Scene, n_uavs: int, metric: str, obstruction: Obstruction
               ) -> PlacementObjective:
    beta = initial_beta(np.zeros((0, 3)), scene.ground_m, scene.radio, obstruction,
                        scene.desired_weight)
    return PlacementObjective(scene.ground_m, n_uavs, scene.radio, obstruction,
                              scene.desired_weight, metric, beta)


def dense_optimum(scene: Scene, metric: str = "gmc", *, spacing_m: float = 5.0,
                  starts: int = 30) -> tuple[np.ndarray, float]:
    """(position (3,), J_z) of one UAV: a dense grid, then Nelder-Mead from the best
    ``starts`` of its local minima (grid points no worse than their 26 neighbours), so
    that every basin the grid sees gets a start, not only the deepest one."""
    from scipy.optimize import minimize

    obj = _objective(scene, 1, metric, scene.obstruction())
    lo, hi = scene.lower_m, scene.upper_m
    xs = np.arange(lo[0], hi[0] + 1e-9, spacing_m)
    ys = np.arange(lo[1], hi[1] + 1e-9, spacing_m)
    zs = np.array([z for z in _DENSE_Z_M if lo[2] <= z <= hi[2]])
    g = np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), -1).reshape(-1, 3)
    v = np.concatenate([obj(g[i:i + 50_000]) for i in range(0, len(g), 50_000)])
    grid = v.reshape(len(xs), len(ys), len(zs))
    padded = np.pad(grid, 1, constant_values=np.inf)
    local = np.ones(grid.shape, dtype=bool)
    for dx in (-1, 0, 1):
        for dy in (-1, 0, 1):
            for dz in (-1, 0, 1):
                if dx or dy or dz:
                    local &= grid <= padded[1 + dx:1 + dx + len(xs), 1 + dy:1 + dy + len(ys),
                                            1 + dz:1 + dz + len(zs)]
    cand = np.nonzero(local.ravel())[0]
    cand = cand[np.argsort(v[cand])][:starts]
    best = int(np.argmin(v))
    x_best, f_best = g[best], float(v[best])

    def f(q: np.ndarray) -> float:
        return float(obj(np.clip(q, lo, hi)[None])[0])

    for p in g[cand]:
        simplex = np.vstack([p, p + np.diag([3.0, 3.0, 3.0])])
        r = minimize(f, p, method="Nelder-Mead",
                     options={"xatol": 0.01, "fatol": 1e-10, "maxiter": 2000,
                              "initial_simplex": simplex})
        q = np.clip(r.x, lo, hi)
        fq = f(q)
        if fq < f_best:
            x_best, f_best = q, fq
    return x_best, f_best


@dataclass(frozen=True)
class Case:
    """One scene and UAV count: each method's J_z, time and evaluations."""

    family: str
    seed: int
    n_uavs: int
    multistart: float
    multistart_s: float
    multistart_evaluations: int
    paper: float  # one pso-paper swarm with multistart's wall time
    paper_evaluations: int
    paper_default: float  # one pso-paper swarm with its defaults (100 x 300)
    dense: float | None  # the dense search (one UAV only)

    @property
    def gap_to_dense(self) -> float:
        """multistart / dense - 1 (one UAV)."""
        return float("nan") if self.dense is None else self.multistart / self.dense - 1.0

    @property
    def paper_excess(self) -> float:
        """paper / multistart - 1: how much higher the paper's swarm ends, same time."""
        return self.paper / self.multistart - 1.0


def compare(families: Sequence[str], seeds: Sequence[int], counts: Sequence[int], *,
            metric: str = "gmc", params: MultistartParams | None = None,
            dense: bool = True, progress=None) -> list[Case]:
    """Every (family, seed, n) case: multistart, pso-paper at its wall time, and (n = 1)
    the dense search. Seeds of the searches follow from the case."""
    params = params or MultistartParams()
    out = []
    for family in families:
        for seed in seeds:
            scene = random_scene(family, seed)
            obstruction = scene.obstruction()
            beta = initial_beta(np.zeros((0, 3)), scene.ground_m, scene.radio, obstruction,
                                scene.desired_weight)
            for n in counts:
                args = (scene.ground_m, n, scene.lower_m, scene.upper_m, scene.radio,
                        obstruction, scene.desired_weight, metric)
                case_seed = [seed, n, FAMILIES.index(family)]
                t0 = time.perf_counter()
                ms = place_relays(*args, params, np.random.default_rng(case_seed), beta=beta)
                wall = time.perf_counter() - t0
                paper = place_relays(*args, PsoParams(iterations=10**7),
                                     np.random.default_rng(case_seed), beta=beta,
                                     budget_s=wall)
                paper_default = place_relays(*args, PsoParams(),
                                             np.random.default_rng(case_seed), beta=beta)
                d = dense_optimum(scene, metric)[1] if dense and n == 1 else None
                out.append(Case(family, seed, n, ms.value, wall, ms.evaluations, paper.value,
                                paper.evaluations, paper_default.value, d))
                if progress is not None:
                    progress(out[-1])
    return out


def summary(cases: Sequence[Case]) -> list[str]:
    """Lines: success against the dense search (1 UAV) and the margins over pso-paper."""
    lines = []
    one = [c for c in cases if c.n_uavs == 1 and c.dense is not None]
    if one:
        ok = sum(c.gap_to_dense <= 0.01 for c in one)
        ok_paper = sum(c.paper_default / c.dense - 1 <= 0.01 for c in one)
        lines.append(f"1 UAV: multistart within 1 % of the dense optimum on {ok}/{len(one)} "
                     f"scenes (worst {100 * max(c.gap_to_dense for c in one):+.3f} %); "
                     f"pso-paper (100 x 300) on {ok_paper}/{len(one)} (worst "
                     f"{100 * max(c.paper_default / c.dense - 1 for c in one):+.2f} %)")
    for n in sorted({c.n_uavs for c in cases}):
        sub = [c for c in cases if c.n_uavs == n]
        ex = np.array([c.paper_excess for c in sub])
        lines.append(
            f"{n} UAV(s), {len(sub)} scenes: pso-paper at equal wall time ends "
            f"{100 * ex.mean():+.2f} % above multistart on average (median "
            f"{100 * np.median(ex):+.3f} %, max {100 * ex.max():+.2f} %); multistart worse "
            f"by more than 0.1 % on {int(np.sum(ex < -1e-3))}, by more than 0.01 % on "
            f"{int(np.sum(ex < -1e-4))}, its worst {100 * min(0.0, ex.min()):+.4f} %; "
            f"pso-paper above by > 1 % on {int(np.sum(ex > 0.01))}")
    return lines


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m sitl_sim.harness.placement_compare",
                                description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                allow_abbrev=False)
    p.add_argument("--scenes", type=int, default=10, help="seeds 0..N-1 per family (10)")
    p.add_argument("--uavs", default="1,2,3,4", help="UAV counts (1,2,3,4)")
    p.add_argument("--metric", default="gmc", choices=("gmc", "wcc", "mgmc"))
    args = p.parse_args(argv)
    counts = [int(v) for v in args.uavs.split(",")]
    print("| family | seed | UAVs | multistart J | s | evaluations | pso-paper, same time | "
          "pso-paper 100 x 300 | dense (1 UAV) |")
    print("|---|---|---|---|---|---|---|---|---|")

    def row(c: Case) -> None:
        d = "" if c.dense is None else f"{c.dense:.6g}"
        print(f"| {c.family} | {c.seed} | {c.n_uavs} | {c.multistart:.6g} | "
              f"{c.multistart_s:.2f} | {c.multistart_evaluations} | {c.paper:.6g} | "
              f"{c.paper_default:.6g} | {d} |", flush=True)

    cases = compare(FAMILIES, range(args.scenes), counts, metric=args.metric, progress=row)
    print()
    for line in summary(cases):
        print(line)
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
