"""Global search in a box: restarted ring-topology swarms, then a local polish.

Why not Eq. 17 alone. The paper's swarm (`companion.placement.pso` with its defaults: r1 on the
inertia, one global best) collapses within a few dozen iterations onto the first
good basin it meets; the rest of its budget refines that one point. Placement over a
city has many basins: a relay grazing one corner of a building or another, going
over or around it, serving one cluster of ground nodes or another. On random scenes
with buildings around the open-space optimum (tests/companion/test_placement_global.py)
one paper swarm ends several per cent above the best placement on a sizeable share
of scenes, and more time does not help it: it has stopped exploring. Measured on 30
scenes each (`python -m sitl_sim.harness.placement_compare --scenes 15`), one paper
swarm given the wall time of this search ends above it by 1.87 %, 0.76 % and 3.14 %
on average for 2, 3 and 4 UAVs (more than 1 % above on 9, 8 and 7 scenes, up to
19.9 %), and never below it by more than 0.005 %; for one UAV this search is within
1 % of a dense search on 60 of 60 scenes (``--scenes 30 --uavs 1``), one paper swarm
on 58 (up to 2.1 % above).

What this does instead (the three remedies of the PSO literature for premature
convergence, each cheap on the batched objective):

1. the common PSO form, v = omega v + eps r2 (X_ib - X) + eps r3 (X_lb - X), with
   Clerc and Kennedy's constriction constants (omega = 0.7298, eps = 1.49618);
2. the ring topology (`PsoParams.topology="ring"`): X_lb is the best of each
   particle's two ring neighbours and itself, so a good position spreads one
   neighbour per iteration and several basins stay in play;
3. restarts: each swarm stops once its best has not improved by ``stall_tolerance``
   (relative) for ``stall_iterations`` iterations, and a fresh swarm, drawn
   uniformly in the box, takes its place, until the evaluation budget is spent.

Then a polish: a (1 + lambda) evolution strategy (Rechenberg's step control: the
step grows by ``polish_grow`` after a success and shrinks by ``polish_shrink`` after
a failure) from each of the ``polish_starts`` best swarm results, batched as one
objective call per generation, until every step is below ``polish_min_step`` of the
box. The optima here lie on kinks (a line of sight just clearing a building edge),
where the swarms' last digits are slow; the strategy's isotropic steps follow such a
ridge where axis-aligned moves all fail.

A grid over (x, y, z) with a polish would do for one UAV, but not for four (twelve
dimensions); the restarts work for any number and use the same batched kernel.

Stopping: the evaluation budget ("evaluations"), or the wall-time budget on the
clock passed in ("deadline"; the first swarm's initial particles are always
evaluated, and the polish always runs). All randomness comes from the one
np.random.Generator passed in, in a fixed order: one seed gives one result.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, replace

import numpy as np

from companion.placement.pso import BatchObjective, Clock, PsoParams, pso_minimize
from protocol.fields import check

__all__ = ["STOP_REASONS", "MultistartParams", "MultistartResult", "es_polish",
           "multistart_minimize", "with_budget"]

log = logging.getLogger(__name__)

STOP_REASONS = ("evaluations", "deadline")


def _integer(name: str, value: object, least: int) -> None:
    check(isinstance(value, int | np.integer) and not isinstance(value, bool)
          and value >= least, name, value, f"must be an integer >= {least}")


@dataclass(frozen=True)
class MultistartParams:
    """Restarted ring swarms and the polish. Every default is ours (module docstring)."""

    evaluations: int = 100_000  # objective evaluations in all, swarms and polish
    particles: int = 60  # K per swarm
    inertia: float = 0.7298  # omega, Clerc and Kennedy (2002)
    correction: float = 1.49618  # eps, Clerc and Kennedy (2002)
    velocity_clamp: float = 0.2  # |v_d| <= this * (hi_d - lo_d), as PsoParams
    stall_iterations: int = 30  # a swarm without progress this long is restarted
    stall_tolerance: float = 1e-5  # relative improvement that counts as progress
    min_swarm_iterations: int = 20  # a last swarm gets at least this many, or none
    polish_starts: int = 4  # best swarm results polished
    polish_lambda: int = 24  # offspring per polish generation and start
    polish_step: float = 5e-4  # first ES step, a fraction of each box side
    polish_min_step: float = 1e-6  # polish stops below this fraction of the box
    polish_grow: float = 1.1  # step factor after a success
    polish_shrink: float = 0.9  # step factor after a failure
    polish_evaluations: int = 20_000  # at most this much of the budget for the polish

    def __post_init__(self) -> None:
        for name, least in (("evaluations", 1), ("particles", 2), ("stall_iterations", 1),
                            ("min_swarm_iterations", 1), ("polish_starts", 0),
                            ("polish_lambda", 1), ("polish_evaluations", 0)):
            _integer(name, getattr(self, name), least)
        for name in ("inertia", "stall_tolerance"):
            value = getattr(self, name)
            check(math.isfinite(value) and value >= 0, name, value, "must be a finite number "
                                                                    ">= 0")
        check(math.isfinite(self.correction) and self.correction > 0, "correction",
              self.correction, "must be a finite number > 0")
        for name in ("velocity_clamp", "polish_step", "polish_min_step"):
            value = getattr(self, name)
            check(math.isfinite(value) and 0 < value <= 1, name, value,
                  "must be in (0, 1]: a fraction of the box")
        check(math.isfinite(self.polish_grow) and self.polish_grow >= 1, "polish_grow",
              self.polish_grow, "must be a finite number >= 1")
        check(math.isfinite(self.polish_shrink) and 0 < self.polish_shrink < 1,
              "polish_shrink", self.polish_shrink, "must be in (0, 1)")
        check(self.polish_evaluations < self.evaluations, "polish_evaluations",
              self.polish_evaluations, "must be below evaluations")

    def swarm_params(self, iterations: int) -> PsoParams:
        """One swarm: the common form (no r1), ring topology, stall stop."""
        return PsoParams(particles=self.particles, iterations=max(1, int(iterations)),
                         inertia=self.inertia, correction=self.correction,
                         velocity_clamp=self.velocity_clamp, r1_on_inertia=False,
                         topology="ring", stall_iterations=self.stall_iterations,
                         stall_tolerance=self.stall_tolerance)


@dataclass(frozen=True, eq=False)
class MultistartResult:
    """The best position found, and how: swarms run, evaluations, time."""

    best_position: np.ndarray  # (D,)
    best_value: float
    swarm_values: np.ndarray  # (S,) each swarm's best, in order
    polish_gain: float  # best swarm value minus best_value (>= 0)
    evaluations: int  # objective evaluations in all
    swarms: int
    wall_time_s: float  # on the clock passed in
    stop_reason: str  # one of STOP_REASONS

    @property
    def history(self) -> np.ndarray:
        """The best value after each swarm, then after the polish."""
        return np.minimum.accumulate(np.r_[self.swarm_values, self.best_value])


def es_polish(
    objective: BatchObjective,
    starts: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    rng: np.random.Generator,
    *,
    step: float = 5e-4,
    min_step: float = 1e-6,
    offspring: int = 24,
    grow: float = 1.1,
    shrink: float = 0.9,
    max_evaluations: int | None = None,
) -> tuple[np.ndarray, np.ndarray, int]:
    """(positions (S, D), values (S,), evaluations): a (1 + lambda) ES from each start.

    Steps are per start and dimension, ``step`` times the box side at first; offspring
    x + sigma * N(0, I), clipped into the box. A start stops when its largest step is
    below ``min_step`` times the box; ``max_evaluations`` caps the whole polish.
    """
    lo, hi = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
    x = np.array(starts, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != len(lo):
        raise ValueError(f"starts: expected shape (S, {len(lo)}), got {x.shape}")
    width = np.maximum(hi - lo, 0.0)
    f = np.asarray(objective(x), dtype=np.float64)
    evaluations = len(x)
    sigma = np.tile(step * width, (len(x), 1))
    active = (sigma.max(axis=1) >= min_step * width.max()) if len(x) else np.zeros(0, bool)
    while active.any():
        idx = np.nonzero(active)[0]
        if max_evaluations is not None and evaluations + len(idx) * offspring > max_evaluations:
            break
        z = rng.standard_normal((len(idx), offspring, x.shape[1]))
        cand = np.clip(x[idx, None, :] + z * sigma[idx, None, :], lo, hi)
        fc = np.asarray(objective(cand.reshape(-1, x.shape[1])), dtype=np.float64)
        fc = fc.reshape(len(idx), offspring)
        evaluations += fc.size
        j = np.argmin(fc, axis=1)
        fb = fc[np.arange(len(idx)), j]
        better = fb < f[idx]
        win = idx[better]
        x[win] = cand[better, j[better]]
        f[win] = fb[better]
        sigma[win] *= grow
        sigma[idx[~better]] *= shrink
        active[idx] = sigma[idx].max(axis=1) >= min_step * width.max()
    return x, f, evaluations


def multistart_minimize(
    objective: BatchObjective,
    lower: np.ndarray,
    upper: np.ndarray,
    params: MultistartParams,
    rng: np.random.Generator,
    *,
    initial: np.ndarray | None = None,
    budget_s: float | None = None,
    clock: Clock = time.perf_counter,
    callback=None,
) -> MultistartResult:
    """Minimise ``objective`` ((K, D) -> (K,)) over the box [lower, upper].

    ``initial`` (P, D) seeds the first swarm's particles (as `pso_minimize`).
    ``callback(evaluations, best_value)`` is called after every swarm and the polish.
    """
    if not isinstance(params, MultistartParams):
        raise ValueError(f"params: expected a MultistartParams, got {params!r}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a np.random.Generator, got {rng!r}")
    if budget_s is not None and not (math.isfinite(budget_s) and budget_s >= 0):
        raise ValueError(f"budget_s: must be None or a finite number >= 0, got {budget_s!r}")
    start_s = float(clock())
    lo = np.asarray(lower, dtype=np.float64)
    hi = np.asarray(upper, dtype=np.float64)
    k = params.particles
    swarm_budget = params.evaluations - params.polish_evaluations
    evaluations = 0
    results: list[tuple[float, np.ndarray]] = []
    stop = "evaluations"
    while True:
        iterations = (swarm_budget - evaluations) // k - 1
        if results and iterations < params.min_swarm_iterations:
            break
        remaining = None if budget_s is None else budget_s - (float(clock()) - start_s)
        if results and remaining is not None and remaining <= 0:
            stop = "deadline"
            break
        res = pso_minimize(objective, lo, hi, params.swarm_params(iterations), rng,
                           initial=initial if not results else None,
                           budget_s=None if remaining is None else max(remaining, 0.0),
                           clock=clock)
        evaluations += res.evaluations
        results.append((res.best_value, res.best_position))
        if callback is not None:
            callback(evaluations, min(v for v, _ in results))
        if res.stop_reason == "deadline":
            stop = "deadline"
            break
    swarm_values = np.array([v for v, _ in results])
    order = np.argsort(swarm_values, kind="stable")[:max(params.polish_starts, 1)]
    best_swarm = float(swarm_values[order[0]])
    x_best, f_best = results[order[0]][1], best_swarm
    if params.polish_starts:
        starts = np.array([results[i][1] for i in order[:params.polish_starts]])
        cap = params.evaluations - evaluations
        x, f, used = es_polish(objective, starts, lo, hi, rng, step=params.polish_step,
                               min_step=params.polish_min_step,
                               offspring=params.polish_lambda, grow=params.polish_grow,
                               shrink=params.polish_shrink, max_evaluations=max(cap, len(starts)))
        evaluations += used
        i = int(np.argmin(f))
        if f[i] < f_best:
            x_best, f_best = x[i].copy(), float(f[i])
    if callback is not None:
        callback(evaluations, f_best)
    wall_s = float(clock()) - start_s
    log.debug("multistart: best %.6g after %d swarms, %d evaluations, %.3f s (%s)", f_best,
              len(results), evaluations, wall_s, stop)
    return MultistartResult(best_position=np.array(x_best), best_value=f_best,
                            swarm_values=swarm_values, polish_gain=best_swarm - f_best,
                            evaluations=evaluations, swarms=len(results),
                            wall_time_s=wall_s, stop_reason=stop)


def with_budget(params: MultistartParams, evaluations: int) -> MultistartParams:
    """``params`` with another evaluation budget, the polish share scaled with it."""
    share = params.polish_evaluations / params.evaluations
    return replace(params, evaluations=int(evaluations),
                   polish_evaluations=int(share * evaluations))
