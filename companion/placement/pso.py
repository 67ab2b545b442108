"""Particle swarm optimisation in a box, Sec. 4.1 and Eq. 17.

Theory of operation. K particles move through a D-dimensional box lo <= X <= hi. Each
remembers the best position it has visited, X_ib, and the swarm shares the best of
those, X_gb. One iteration updates every particle and dimension d (Eq. 17):

    v_{i,d} = r1 * omega * v_{i-1,d} + eps * r2 * (X_ib,d - X_c,d) + eps * r3 * (X_gb,d - X_c,d)
    X_{i,d} = X_{i-1,d} + v_{i,d}

with r1, r2, r3 drawn from U(0, 1) afresh for every particle, dimension and iteration.
As printed, r1 multiplies the inertia term, which is unusual: the common form keeps
the inertia deterministic, omega * v. `PsoParams.r1_on_inertia` selects between them;
the default follows the paper (True). With r1 the mean inertia is omega / 2, so the
default omega is 1.4 (mean 0.7, near Clerc's 0.7298 for the common form) with
eps = 1.5. On the 3-UAV, 12-vehicle, 30-building default scenario this setting and
the common form with Clerc's constants (omega = 0.7298, eps = 1.49618) give best
placements of the same quality and the same spread over seeds, so the default keeps
Eq. 17 as printed.

Topology. As printed, X_gb is the best of the whole swarm (``topology="global"``).
``topology="ring"`` (lbest; Kennedy and Mendes 2002) replaces it, for particle i, by
the best personal best among particles i - 1, i, i + 1 (indices modulo K): good
positions spread along the ring one neighbour per iteration, so the swarm keeps
several basins alive for longer instead of collapsing onto the first good one.
`companion.placement.multistart` uses it with the common form.

Bounds and velocities.
- |v_d| <= velocity_clamp * (hi_d - lo_d), applied after Eq. 17, so that one step
  never crosses more than the box.
- ``boundary="clip"`` (default): a coordinate that leaves the box is put back on the
  wall it crossed and its velocity component is set to 0 (an absorbing wall). Optima
  on a bound are common here: the minimum altitude is the lower z bound, and the
  D^alpha path loss makes the lowest permitted UAV the best one.
- ``boundary="reflect"``: the coordinate is mirrored back into the box
  (x -> 2 hi - x or 2 lo - x) and its velocity component reversed. The clamp keeps
  the overshoot below one box width, so one mirror suffices.
Either way every evaluated particle lies inside the box, bounds included.

Initialisation: positions uniform in the box, velocities uniform in
[-v_max, v_max]; optional ``initial`` rows replace the first particles (for example
the given placement, which then bounds the result from above). The initial swarm is
evaluated first; each iteration evaluates all K particles in one objective call.
Personal and global bests change only on a strict improvement, so ties keep the
first position found. The result holds the best position ever evaluated.

Stopping: after ``iterations`` iterations ("iterations"); when the global best has
not improved by more than ``stall_tolerance`` (relative) for ``stall_iterations``
iterations ("stall"); or when the wall-time budget on the clock passed in runs out
("deadline"; the initial swarm is always evaluated first).

All randomness comes from the one np.random.Generator passed in, in a fixed order,
so one seed gives one result, bit for bit.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from protocol.fields import check

__all__ = [
    "BOUNDARY_MODES",
    "TOPOLOGIES",
    "STOP_REASONS",
    "PsoParams",
    "PsoResult",
    "velocity_update",
    "neighbourhood_best",
    "clamp_velocity",
    "apply_bounds",
    "pso_minimize",
]

log = logging.getLogger(__name__)

BOUNDARY_MODES = ("clip", "reflect")
TOPOLOGIES = ("global", "ring")
STOP_REASONS = ("iterations", "stall", "deadline")

BatchObjective = Callable[[np.ndarray], np.ndarray]
Clock = Callable[[], float]
Progress = Callable[[int, float], None]


@dataclass(frozen=True)
class PsoParams:
    """Swarm settings. The paper gives none of the values; each default is ours."""

    particles: int = 100  # K, particles per iteration (ours)
    iterations: int = 300  # the convergence criterion of Sec. 4.1 (ours)
    inertia: float = 1.4  # omega of Eq. 17 (ours; mean r1 * omega = 0.7)
    correction: float = 1.5  # eps of Eq. 17, the correction factor (ours)
    velocity_clamp: float = 0.2  # |v_d| <= this * (hi_d - lo_d) (ours)
    r1_on_inertia: bool = True  # Eq. 17 as printed; False: omega * v (the common form)
    boundary: str = "clip"  # "clip" (absorbing wall) or "reflect" (ours)
    topology: str = "global"  # X_gb of the whole swarm (Eq. 17), or "ring" (lbest, ours)
    stall_iterations: int | None = None  # stop after this many iterations without progress
    stall_tolerance: float = 0.0  # relative improvement of X_gb's value that counts

    def __post_init__(self) -> None:
        for name in ("particles", "iterations"):
            value = getattr(self, name)
            check(isinstance(value, int | np.integer) and not isinstance(value, bool), name,
                  value, "must be an integer")
        check(self.particles >= 2, "particles", self.particles, "must be >= 2")
        check(self.iterations >= 1, "iterations", self.iterations, "must be >= 1")
        check(math.isfinite(self.inertia) and self.inertia >= 0, "inertia", self.inertia,
              "must be a finite number >= 0")
        check(math.isfinite(self.correction) and self.correction > 0, "correction",
              self.correction, "must be a finite number > 0")
        check(math.isfinite(self.velocity_clamp) and 0 < self.velocity_clamp <= 1,
              "velocity_clamp", self.velocity_clamp, "must be in (0, 1]: a fraction of the box")
        check(isinstance(self.r1_on_inertia, bool), "r1_on_inertia", self.r1_on_inertia,
              "must be true or false")
        check(self.boundary in BOUNDARY_MODES, "boundary", self.boundary,
              f"must be one of {list(BOUNDARY_MODES)}")
        check(self.topology in TOPOLOGIES, "topology", self.topology,
              f"must be one of {list(TOPOLOGIES)}")
        if self.stall_iterations is not None:
            check(isinstance(self.stall_iterations, int | np.integer)
                  and not isinstance(self.stall_iterations, bool) and self.stall_iterations >= 1,
                  "stall_iterations", self.stall_iterations, "must be None or an integer >= 1")
        check(math.isfinite(self.stall_tolerance) and self.stall_tolerance >= 0,
              "stall_tolerance", self.stall_tolerance, "must be a finite number >= 0")


@dataclass(frozen=True, eq=False)
class PsoResult:
    """The best position a swarm evaluated, and how it got there."""

    best_position: np.ndarray  # (D,) X_gb at the end
    best_value: float  # objective at best_position
    history: np.ndarray  # (iterations + 1,) best value after the initial swarm, each iteration
    evaluations: int  # positions evaluated, K * (iterations + 1)
    iterations: int  # iterations run (the initial swarm not counted)
    wall_time_s: float  # on the clock passed in
    stop_reason: str  # one of STOP_REASONS

    def __post_init__(self) -> None:
        if self.stop_reason not in STOP_REASONS:
            raise ValueError(f"stop_reason: must be one of {list(STOP_REASONS)}, got "
                             f"{self.stop_reason!r}")


def velocity_update(
    v: np.ndarray,
    x: np.ndarray,
    x_ib: np.ndarray,
    x_gb: np.ndarray,
    r1: np.ndarray,
    r2: np.ndarray,
    r3: np.ndarray,
    params: PsoParams,
) -> np.ndarray:
    """Eq. 17 for (K, D) arrays; ``x_gb`` (D,) broadcasts over the particles, or (K, D)
    gives each particle its own neighbourhood best (``topology="ring"``)."""
    inertia = params.inertia * v
    if params.r1_on_inertia:
        inertia = r1 * inertia  # Eq. 17 as printed: r1 * omega * v_{i-1,d}
    # Eq. 17: + eps r2 (X_ib - X_c) + eps r3 (X_gb - X_c)
    return inertia + params.correction * (r2 * (x_ib - x) + r3 * (x_gb - x))


def neighbourhood_best(x_ib: np.ndarray, f_ib: np.ndarray) -> np.ndarray:
    """(K, D): for each particle i the best of the personal bests of i - 1, i, i + 1
    (modulo K); ties go to the lower offset, so i itself wins over i + 1."""
    k = len(f_ib)
    offsets = np.array([-1, 0, 1])
    cand = np.stack([np.roll(f_ib, 1), f_ib, np.roll(f_ib, -1)])  # f of i-1, i, i+1
    pick = offsets[np.argmin(cand, axis=0)]
    return x_ib[(np.arange(k) + pick) % k]


def clamp_velocity(v: np.ndarray, v_max: np.ndarray) -> np.ndarray:
    """|v_d| <= v_max_d, componentwise."""
    return np.minimum(np.maximum(v, -v_max), v_max)  # np.clip, without its overhead


def apply_bounds(
    x: np.ndarray, v: np.ndarray, lower: np.ndarray, upper: np.ndarray, mode: str
) -> tuple[np.ndarray, np.ndarray]:
    """Positions and velocities after the boundary rule ``mode`` (see module docstring)."""
    below = x < lower
    above = x > upper
    out = below | above
    if mode == "clip":
        x = np.where(below, lower, np.where(above, upper, x))
        v = np.where(out, 0.0, v)
    elif mode == "reflect":
        x = np.where(below, 2.0 * lower - x, np.where(above, 2.0 * upper - x, x))
        v = np.where(out, -v, v)
    else:
        raise ValueError(f"mode: must be one of {list(BOUNDARY_MODES)}, got {mode!r}")
    # Rounding (or an overshoot beyond one box width) must never leave the box.
    return np.minimum(np.maximum(x, lower), upper), v


def _bounds(lower: object, upper: object) -> tuple[np.ndarray, np.ndarray]:
    lo = np.array(lower, dtype=np.float64)
    hi = np.array(upper, dtype=np.float64)
    if lo.ndim != 1 or lo.size == 0 or lo.shape != hi.shape:
        raise ValueError(f"lower, upper: expected two 1-D arrays of one length D >= 1, got "
                         f"shapes {lo.shape} and {hi.shape}")
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError("lower, upper: every bound must be finite")
    bad = np.nonzero(hi < lo)[0]
    if len(bad):
        d = int(bad[0])
        raise ValueError(f"upper: upper[{d}] = {hi[d]:g} is below lower[{d}] = {lo[d]:g}")
    return lo, hi


def _evaluate(objective: BatchObjective, x: np.ndarray) -> np.ndarray:
    f = np.asarray(objective(x), dtype=np.float64)
    if f.shape != (len(x),):
        raise ValueError(f"objective: must return one value per particle, shape ({len(x)},); "
                         f"got {f.shape}")
    if not np.all(np.isfinite(f)):
        k = int(np.nonzero(~np.isfinite(f))[0][0])
        raise ValueError(f"objective: non-finite value {f[k]!r} at particle {k}")
    return f


def _initial_swarm(
    initial: object, lo: np.ndarray, hi: np.ndarray, params: PsoParams,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    k, d = params.particles, len(lo)
    v_max = params.velocity_clamp * (hi - lo)
    x = lo + (hi - lo) * rng.random((k, d))
    v = v_max * (2.0 * rng.random((k, d)) - 1.0)
    if initial is not None:
        x0 = np.array(initial, dtype=np.float64)
        if x0.ndim == 1:
            x0 = x0[None]
        if x0.ndim != 2 or x0.shape[1] != d or len(x0) > k:
            raise ValueError(f"initial: expected at most {k} rows of {d} coordinates, got "
                             f"shape {x0.shape}")
        outside = np.nonzero(~np.all(np.isfinite(x0) & (x0 >= lo) & (x0 <= hi), axis=1))[0]
        if len(outside):
            raise ValueError(f"initial: row {int(outside[0])} lies outside the bounds")
        x[: len(x0)] = x0
    return x, v


def pso_minimize(
    objective: BatchObjective,
    lower: np.ndarray,
    upper: np.ndarray,
    params: PsoParams,
    rng: np.random.Generator,
    *,
    initial: np.ndarray | None = None,
    budget_s: float | None = None,
    clock: Clock = time.perf_counter,
    callback: Progress | None = None,
) -> PsoResult:
    """Minimise ``objective`` over the box [lower, upper] with the swarm of Eq. 17.

    ``objective`` maps (K, D) positions to (K,) finite values, K = params.particles.
    ``initial`` (P, D), P <= K, inside the box, seeds the first particles.
    ``callback(iteration, best_value)`` is called after every iteration.
    """
    if not isinstance(params, PsoParams):
        raise ValueError(f"params: expected a PsoParams, got {params!r}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a np.random.Generator, got {rng!r}")
    if budget_s is not None and not (math.isfinite(budget_s) and budget_s >= 0):
        raise ValueError(f"budget_s: must be None or a finite number >= 0, got {budget_s!r}")
    lo, hi = _bounds(lower, upper)
    start_s = float(clock())
    v_max = params.velocity_clamp * (hi - lo)
    x, v = _initial_swarm(initial, lo, hi, params, rng)

    f = _evaluate(objective, x)
    x_ib, f_ib = x.copy(), f.copy()
    g = int(np.argmin(f_ib))
    x_gb, f_gb = x_ib[g].copy(), float(f_ib[g])
    history = [f_gb]
    evaluations = len(x)
    stop_reason = "iterations"
    since_progress = 0
    iteration = 0
    while iteration < params.iterations:
        if budget_s is not None and float(clock()) - start_s >= budget_s:
            stop_reason = "deadline"
            break
        r1, r2, r3 = rng.random((3,) + x.shape)
        guide = x_gb if params.topology == "global" else neighbourhood_best(x_ib, f_ib)
        v = clamp_velocity(velocity_update(v, x, x_ib, guide, r1, r2, r3, params), v_max)
        x, v = apply_bounds(x + v, v, lo, hi, params.boundary)  # X_i = X_{i-1} + v_i
        f = _evaluate(objective, x)
        evaluations += len(x)
        iteration += 1

        better = f < f_ib
        x_ib[better] = x[better]
        f_ib[better] = f[better]
        g = int(np.argmin(f_ib))
        previous = f_gb
        if f_ib[g] < f_gb:
            x_gb, f_gb = x_ib[g].copy(), float(f_ib[g])
        history.append(f_gb)
        if callback is not None:
            callback(iteration, f_gb)

        if previous - f_gb > params.stall_tolerance * abs(previous):
            since_progress = 0
        else:
            since_progress += 1
        if params.stall_iterations is not None and since_progress >= params.stall_iterations:
            stop_reason = "stall"
            break

    wall_s = float(clock()) - start_s
    log.debug("pso: best %.6g after %d iterations, %d evaluations, %.3f s (%s)", f_gb,
              iteration, evaluations, wall_s, stop_reason)
    return PsoResult(
        best_position=x_gb,
        best_value=f_gb,
        history=np.array(history),
        evaluations=evaluations,
        iterations=iteration,
        wall_time_s=wall_s,
        stop_reason=stop_reason,
    )
