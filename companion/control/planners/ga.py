"""The paper's discrete genetic algorithm for the NMPC command sequence, Eqs. 32-42.

Theory of operation (Sec. 4.2.5, Table 2 defaults from PlannerParams).

- Chromosome: a sequence of N grid levels (Eq. 32). The initial population of M
  chromosomes starts from the command executed in the previous step, u_{-1}; every
  gene is the previous gene plus a * du, a drawn uniformly from {-1, 0, +1}
  (Eq. 33), clipped to the grid (Eq. 28), so generation 1 is feasible.
- Fitness f = 1 / (J_d + J_e)^b (Eq. 34), J_e = A for a chromosome that breaks
  Eq. 28 or 29 (Eq. 35; `PlanningProblem.penalised_cost`). b is
  PlannerParams.fitness_exponent, 1 by default: the paper leaves it open, and b = 1
  makes the selection odds the plain ratio of costs.
- Selection (Eqs. 38-41): fc_j = 100 * sum_{i<=j} f_i / F_s is the cumulative
  percentage fitness; each of M draws mu ~ U(0, 100) picks the first j with
  fc_j - mu >= 0. f_i / F_s is computed as (J_min / J_i)^b / sum_j (J_min / J_j)^b,
  equal to Eq. 38-40 but free of overflow; chromosomes with J = 0 (infinite
  fitness) share the wheel equally.
- Crossover: M children; each takes two different breeding-population slots x != y
  at random and a cut c uniform in {1..N-1}: genes 1..c from Gm_x, c+1..N from Gm_y.
  With N = 1 there is no cut and the child copies Gm_x.
- Mutation (Eq. 42): each gene, left to right, mutates with probability
  PlannerParams.mutation_prob (0.5), or final_mutation_prob (0.17) in the last
  final_generations (3) generations, to the (already mutated) previous gene plus
  a * du, a uniform in {-1, 0, +1}; gene 0's previous gene is u_{-1}. This can break
  Eqs. 28-29; the penalty removes such chromosomes.
- Elitism (PlannerParams.elitism, default on; not in the paper): the best
  chromosome so far replaces the last child of every new generation.
- Stopping: N_g generations in all, the initial one counted (M * N_g evaluations),
  or the wall-time budget. The result is the best chromosome ever evaluated.

All randomness comes from the one np.random.Generator passed in, in a fixed order,
so one seed gives one result, bit for bit.

`roulette`, `crossover` and `mutate` are the operators as numpy functions. The
planner draws the same random numbers in the same order (`_generation_draws`; up to
32 generations' in one compiled call, `_search_draws`) and hands them to `_generation`,
one compiled call that builds the wheel (`_wheel_kernel`, numpy's arithmetic in numpy's
order, its pairwise sum included), breeds the generation (`_breed`: selection,
crossover and mutation), puts the elite in and looks up the children's penalised costs
(`PlanningProblem.penalty_tables`): on 15 x 5 arrays, numpy's per-call overhead would
be most of a generation's cost. The tests check that it breeds exactly the children
of the three operators, and that its wheel and costs are those of `wheel` and
`PlanningProblem.penalised_cost`, bit for bit.
"""

from __future__ import annotations

import logging
import math

import numpy as np
from numba import njit

from companion.control.command_grid import MOVES
from companion.control.cost_tables import _leaf_index_kernel
from companion.control.nmpc_cost import PlanningProblem
from companion.control.planners.base import (
    Budget,
    Planner,
    PlanResult,
    make_result,
    require_rng,
)
from protocol.params import PlannerParams

__all__ = ["GaPlanner", "selection_percentages", "wheel", "roulette", "crossover", "mutate"]

log = logging.getLogger(__name__)

# Generations whose draws `GaPlanner.search` makes in one compiled call: the paper's 15
# generations take one call, and an anytime search (a generation count only its
# deadline ends) still starts at once and holds little memory.
_DRAW_BLOCK = 32


def selection_percentages(penalised_cost: np.ndarray, b: float) -> np.ndarray:
    """f_i / F_s * 100 of Eqs. 34 and 38-40, from J_d + J_e (all >= 0)."""
    j = np.asarray(penalised_cost, dtype=np.float64)
    if j.ndim != 1 or j.size == 0 or not np.all(np.isfinite(j) & (j >= 0)):
        raise ValueError("penalised_cost: expected a non-empty 1-D array of finite costs >= 0")
    zero = j == 0.0
    if zero.any():
        share = zero / zero.sum()
    else:
        r = (j.min() / j) ** b
        share = r / r.sum()
    return 100.0 * share


def wheel(penalised_cost: np.ndarray, b: float) -> np.ndarray:
    """fc of Eq. 40: the cumulative percentage fitness, closed at 100 %."""
    fc = np.cumsum(selection_percentages(penalised_cost, b))  # Eq. 40
    fc[-1] = 100.0  # the wheel closes at 100 % (guards rounding)
    return fc


def _roulette_draws(m: int, rng: np.random.Generator) -> np.ndarray:
    return rng.uniform(0.0, 100.0, size=m)  # mu ~ U(0, 100)


def _crossover_draws(m: int, n: int, rng: np.random.Generator
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Parent slots x != y and cuts c in {1..N-1} (c = N, a copy of x, when N = 1)."""
    x = rng.integers(0, m, size=m)
    y = (x + rng.integers(1, m, size=m)) % m  # a different slot
    c = rng.integers(1, n, size=m) if n >= 2 else np.full(m, n, dtype=np.int64)
    return x, y, c


def _mutation_draws(m: int, n: int, prob: float, rng: np.random.Generator
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Which genes mutate, and their moves a in {-1, 0, +1} (Eq. 42)."""
    hit = rng.random(size=(m, n)) < prob
    a = MOVES[rng.integers(0, 3, size=(m, n))]
    return hit, a


@njit(cache=True, nogil=True)
def _generation_draws(rng, m, n, prob):
    """The three operators' draws of one generation in one compiled call:
    `_roulette_draws`, `_crossover_draws` then `_mutation_draws`, on the same generator in
    the same order. numba's Generator methods run numpy's algorithms on the generator's
    own bit stream, so the values and the state left behind are numpy's, bit for bit
    (tests/companion/test_planners.py); this saves six numpy calls per generation."""
    mu = rng.uniform(0.0, 100.0, m)
    x = rng.integers(0, m, m)
    y = (x + rng.integers(1, m, m)) % m
    if n >= 2:
        c = rng.integers(1, n, m)
    else:
        c = np.full(m, n, dtype=np.int64)
    hit = rng.random((m, n)) < prob
    a = rng.integers(0, 3, (m, n)) - 1  # MOVES[k] = k - 1
    return mu, x, y, c, hit, a


@njit(cache=True, nogil=True)
def _search_draws(rng, m, n, probs):
    """`_generation_draws` of len(probs) consecutive generations in turn, the i-th with
    mutation probability probs[i], stacked on a first axis: the same draws in the same
    order, in one call (each call's unboxing of the Generator alone costs about as much
    as a generation's draws)."""
    g_n = probs.shape[0]
    mu = np.empty((g_n, m))
    x = np.empty((g_n, m), dtype=np.int64)
    y = np.empty((g_n, m), dtype=np.int64)
    c = np.empty((g_n, m), dtype=np.int64)
    hit = np.empty((g_n, m, n), dtype=np.bool_)
    a = np.empty((g_n, m, n), dtype=np.int64)
    for g in range(g_n):
        mu[g], x[g], y[g], c[g], hit[g], a[g] = _generation_draws(rng, m, n, probs[g])
    return mu, x, y, c, hit, a


def roulette(penalised_cost: np.ndarray, b: float, rng: np.random.Generator) -> np.ndarray:
    """Indices of the breeding population, Eqs. 38-41 (one draw per chromosome)."""
    fc = wheel(penalised_cost, b)
    mu = _roulette_draws(len(fc), rng)
    # Eq. 41: the first j with fc_j - mu >= 0.
    return np.searchsorted(fc, mu, side="left")


def crossover(breeding: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Single-point crossover of random pairs of the breeding population."""
    m, n = breeding.shape
    x, y, c = _crossover_draws(m, n, rng)
    head = np.arange(n)[None, :] < c[:, None]
    return np.where(head, breeding[x], breeding[y])


def mutate(
    children: np.ndarray, previous_level: int, prob: float, rng: np.random.Generator
) -> np.ndarray:
    """Eq. 42 gene by gene: u_k <- u_{k-1} + a du with probability ``prob``."""
    out = children.copy()
    m, n = out.shape
    hit, a = _mutation_draws(m, n, prob, rng)
    before = np.full(m, int(previous_level), dtype=np.int64)
    for k in range(n):
        out[:, k] = np.where(hit[:, k], before + a[:, k], out[:, k])
        before = out[:, k]
    return out


@njit(cache=True, nogil=True)
def _breed(pop, fc, mu, x, y, c, hit, a, previous_level):
    """The next generation from the draws: `mutate` (`crossover` (pop[`roulette`]))."""
    m, n = pop.shape
    pick = np.empty(m, dtype=np.int64)
    for i in range(m):  # Eq. 41: the first j with fc_j - mu_i >= 0 (fc closes at 100 > mu)
        j = 0
        while j < m - 1 and fc[j] < mu[i]:
            j += 1
        pick[i] = j
    children = np.empty((m, n), dtype=np.int64)
    for i in range(m):
        head = pop[pick[x[i]]]
        tail = pop[pick[y[i]]]
        before = previous_level  # u_{-1}
        for k in range(n):
            gene = head[k] if k < c[i] else tail[k]  # single-point crossover at c
            if hit[i, k]:
                gene = before + a[i, k]  # Eq. 42, from the mutated previous gene
            children[i, k] = gene
            before = gene
    return children


@njit(cache=True, nogil=True)
def _pairwise_block(a, lo, n):
    """numpy's pairwise sum of a[lo:lo + n] for n <= 128: eight partial sums."""
    if n < 8:
        res = 0.0
        for i in range(lo, lo + n):
            res += a[i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - n % 8:
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@njit(cache=True, nogil=True)
def _pairwise_sum(a, lo, n):
    """sum(a[lo:lo + n]) as numpy's add.reduce computes it (pairwise summation: blocks
    of up to 128 summed by `_pairwise_block`, longer runs split in two at a multiple of
    8 and the halves added), so the result is numpy's. The recursion runs on an
    explicit stack (numba's cache cannot hold a recursive function)."""
    if n <= 128:
        return _pairwise_block(a, lo, n)
    los = np.empty(64, dtype=np.int64)
    ns = np.empty(64, dtype=np.int64)
    phase = np.zeros(64, dtype=np.int64)
    vals = np.empty(64)
    top, nv = 0, 0
    los[0], ns[0] = lo, n
    while top >= 0:
        start, size = los[top], ns[top]
        if size <= 128:
            vals[nv] = _pairwise_block(a, start, size)
            nv += 1
            top -= 1
            continue
        half = size // 2
        half -= half % 8
        if phase[top] == 0:  # the left half first
            phase[top] = 1
            top += 1
            los[top], ns[top], phase[top] = start, half, 0
        elif phase[top] == 1:  # then the right half
            phase[top] = 2
            top += 1
            los[top], ns[top], phase[top] = start + half, size - half, 0
        else:  # left + right
            nv -= 1
            vals[nv - 1] = vals[nv - 1] + vals[nv]
            top -= 1
    return vals[0]


@njit(cache=True, nogil=True)
def _power(q, b):
    """q ** b as numpy's ``array ** b`` takes it: the exponents it special-cases
    (1, 2, 0.5) by the operation it uses for them, the others by pow."""
    if b == 1.0:
        return q
    if b == 2.0:
        return q * q
    if b == 0.5:
        return math.sqrt(q)
    return q**b


@njit(cache=True, nogil=True)
def _wheel_kernel(j, b):
    """`wheel` of the penalised costs j (all finite, >= 0)."""
    m = j.shape[0]
    share = np.empty(m)
    n_zero = 0
    j_min = j[0]
    for i in range(m):
        if j[i] == 0.0:
            n_zero += 1
        if j[i] < j_min:
            j_min = j[i]
    if n_zero > 0:
        for i in range(m):
            share[i] = (1.0 if j[i] == 0.0 else 0.0) / n_zero
    else:
        for i in range(m):
            share[i] = _power(j_min / j[i], b)
        total = _pairwise_sum(share, 0, m)
        for i in range(m):
            share[i] = share[i] / total
    fc = np.empty(m)
    acc = 0.0
    for i in range(m):  # Eq. 40, as np.cumsum adds
        acc = 100.0 * share[i] if i == 0 else acc + 100.0 * share[i]
        fc[i] = acc
    fc[m - 1] = 100.0  # the wheel closes at 100 % (guards rounding)
    return fc


@njit(cache=True, nogil=True)
def _children(pop, cost, b, mu, x, y, c, hit, a, previous_level, elite, use_elite):
    """The next generation from the draws: the wheel of ``cost``, `_breed`, the elite."""
    children = _breed(pop, _wheel_kernel(cost, b), mu, x, y, c, hit, a, previous_level)
    if use_elite:
        m, n = children.shape
        for k in range(n):
            children[m - 1, k] = elite[k]
    return children


@njit(cache=True, nogil=True)
def _generation(pop, cost, b, mu, x, y, c, hit, a, previous_level, elite, use_elite,
                move_weights, leaf_of_code, penalised_leaf, infeasible_cost):
    """`_children`, their penalised costs (`PlanningProblem.penalised_cost`'s lookup)
    and the index of the best (np.argmin's: the first minimum)."""
    children = _children(pop, cost, b, mu, x, y, c, hit, a, previous_level, elite,
                         use_elite)
    leaf = _leaf_index_kernel(children, previous_level, move_weights, leaf_of_code)
    m = children.shape[0]
    out = np.empty(m)
    best = 0
    for i in range(m):
        out[i] = penalised_leaf[leaf[i]] if leaf[i] >= 0 else infeasible_cost
        if out[i] < out[best]:
            best = i
    return children, out, best


class GaPlanner(Planner):
    """The discrete GA of Sec. 4.2.5; ``params`` None uses the problem's PlannerParams."""

    name = "ga"

    def __init__(self, params: PlannerParams | None = None) -> None:
        if params is not None and not isinstance(params, PlannerParams):
            raise ValueError(f"params: expected PlannerParams or None, got {params!r}")
        self.params = params

    def search(self, problem: PlanningProblem, rng: np.random.Generator | None,
               budget: Budget) -> PlanResult:
        rng = require_rng(self.name, rng)
        p = self.params or problem.planner
        m, n_g, b = p.population, p.generations, p.fitness_exponent
        prev = problem.previous_level

        # A candidate tree's lookup tables go into the compiled generation; any other
        # problem (e.g. the faithful GA's, which scores every individual) is asked.
        tables = problem.penalty_tables() if hasattr(problem, "penalty_tables") else None
        pop = problem.grid.random_walk(prev, problem.n_steps, rng, size=m)  # Eqs. 32-33
        cost = problem.penalised_cost(pop)
        evaluations = m
        i = int(np.argmin(cost))
        best, best_cost = pop[i].copy(), float(cost[i])
        stop = "generations"
        drawn, drawn_from = None, 1
        for g in range(1, n_g):
            if drawn is None or g - drawn_from == len(drawn[0]):
                # roulette (Eqs. 34, 38-41), crossover and mutate (Eq. 42): the draws of
                # the next _DRAW_BLOCK generations, in their order, in one call, before
                # the deadline is asked: a search cut within a block has made as many
                # draws as one that runs it to its end.
                drawn_from = g
                probs = np.array([p.final_mutation_prob if h >= n_g - p.final_generations
                                  else p.mutation_prob
                                  for h in range(g, min(n_g, g + _DRAW_BLOCK))])
                drawn = _search_draws(rng, m, problem.n_steps, probs)
            if budget.expired():
                stop = "deadline"
                break
            mu, x, y, c, hit, a = (d[g - drawn_from] for d in drawn)
            if tables is not None:
                pop, cost, i = _generation(pop, cost, float(b), mu, x, y, c, hit, a, prev,
                                           best, bool(p.elitism), *tables)
            else:
                pop = _children(pop, np.ascontiguousarray(cost, dtype=np.float64), float(b),
                                mu, x, y, c, hit, a, prev, best, bool(p.elitism))
                cost = problem.penalised_cost(pop)
                i = int(np.argmin(cost))
            evaluations += m
            if cost[i] < best_cost:
                best, best_cost = pop[i].copy(), float(cost[i])
        return make_result(self.name, problem, best, evaluations, budget, stop)
