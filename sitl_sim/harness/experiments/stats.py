"""Summary statistics of per-run figures: mean, standard deviation and 95 % intervals.

Theory of operation. Every experiment repeats a measurement over R independent runs
(scenes or scenarios, run i seeded with S + i) and reports, for each figure x_1..x_R,

    mean      x_bar = (1/R) sum x_i
    std       s = sqrt( sum (x_i - x_bar)^2 / (R - 1) )           (sample, ddof = 1)
    95 % CI   x_bar -/+ t_{0.975, R-1} * s / sqrt(R)               (Student t)

The t interval assumes roughly normal run means; with R = 10 or 30 runs of a mean over
a whole mission that is a fair reading, and it is what the claim tables state. A
comparison of two settings on the same runs (the same scenario under two planners)
uses the paired differences d_i = a_i - b_i, whose interval removes the spread between
scenarios: a claim "A is lower than B" is then read from the CI of d lying below 0.
With one run the std and the interval are undefined (NaN) and are printed as such.

Power. Every verdict states the n it rests on (`Power`). A directional claim about a
paired difference d (mean d_bar, std s over n runs) is settled when its 95 % CI
excludes 0, i.e. when the half-width t_{0.975, n-1} * s / sqrt(n) < |d_bar|. Where it
does not yet, `runs_to_settle` gives the smallest n' at which it would with the same
d_bar and s: the half-width falls strictly with n' (both t_{0.975, n'-1} and
1 / sqrt(n') do), so n' is found exactly by bisection on the integers. At n' a new
experiment whose true mean and std were d_bar and s would exclude 0 about half the
time: it is the size at which the effect seen becomes distinguishable from none, a
planning figure, not a guarantee. No n' exists when d_bar = 0.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

__all__ = [
    "Summary",
    "summarize",
    "paired_difference",
    "t_interval",
    "fraction_lowest",
    "is_monotone",
    "fmt_number",
    "SETTLE_CAP",
    "runs_to_settle",
    "Power",
    "paired_power",
]


def _values(values: object, name: str) -> np.ndarray:
    x = np.asarray(values, dtype=np.float64)
    if x.ndim != 1 or x.size == 0:
        raise ValueError(f"{name}: expected a non-empty 1-D sequence of numbers, got shape "
                         f"{x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name}: every value must be finite (no NaN or inf)")
    return x


def _confidence(confidence: float) -> float:
    c = float(confidence)
    if not (math.isfinite(c) and 0.0 < c < 1.0):
        raise ValueError(f"confidence: must be in (0, 1), got {confidence!r}")
    return c


def t_interval(values: object, confidence: float = 0.95) -> tuple[float, float]:
    """Student-t interval of the mean of ``values``; (NaN, NaN) for a single value."""
    from scipy import stats

    x = _values(values, "values")
    c = _confidence(confidence)
    n = x.size
    mean = float(x.mean())
    if n < 2:
        return math.nan, math.nan
    half = float(stats.t.ppf(0.5 + 0.5 * c, n - 1)) * float(x.std(ddof=1)) / math.sqrt(n)
    return mean - half, mean + half


@dataclass(frozen=True)
class Summary:
    """Mean, sample std and CI of n values."""

    n: int
    mean: float
    std: float  # ddof = 1; NaN when n < 2
    ci_low: float  # NaN when n < 2
    ci_high: float
    confidence: float = 0.95

    @property
    def half_width(self) -> float:
        return 0.5 * (self.ci_high - self.ci_low)

    def fmt(self, spec: str = ".3g", *, ci: bool = True) -> str:
        """``mean ± std [lo, hi]`` (the CI part only with ``ci``)."""
        text = f"{fmt_number(self.mean, spec)} ± {fmt_number(self.std, spec)}"
        if ci:
            text += f" [{fmt_number(self.ci_low, spec)}, {fmt_number(self.ci_high, spec)}]"
        return text

    def below_zero(self) -> bool:
        """The whole interval lies below 0 (a significant decrease)."""
        return math.isfinite(self.ci_high) and self.ci_high < 0.0

    def above_zero(self) -> bool:
        return math.isfinite(self.ci_low) and self.ci_low > 0.0


def summarize(values: object, confidence: float = 0.95) -> Summary:
    """`Summary` of ``values`` (a non-empty 1-D sequence of finite numbers)."""
    x = _values(values, "values")
    c = _confidence(confidence)
    lo, hi = t_interval(x, c)
    std = float(x.std(ddof=1)) if x.size > 1 else math.nan
    return Summary(int(x.size), float(x.mean()), std, lo, hi, c)


def paired_difference(a: object, b: object, confidence: float = 0.95) -> Summary:
    """`Summary` of a_i - b_i over paired runs (same length)."""
    xa = _values(a, "a")
    xb = _values(b, "b")
    if xa.shape != xb.shape:
        raise ValueError(f"b: expected {xa.size} values paired with a, got {xb.size}")
    return summarize(xa - xb, confidence)


def fraction_lowest(curves: Mapping[str, object], label: str) -> float:
    """Fraction of time steps at which ``curves[label]`` is strictly below every other curve.

    Every curve is a 1-D series of the same length (one value per time step).
    """
    if label not in curves:
        raise ValueError(f"label: {label!r} is not one of {sorted(curves)}")
    arrays = {k: _values(v, f"curves[{k!r}]") for k, v in curves.items()}
    mine = arrays[label]
    others = [v for k, v in arrays.items() if k != label]
    for k, v in arrays.items():
        if v.shape != mine.shape:
            raise ValueError(f"curves[{k!r}]: expected {mine.size} time steps, got {v.size}")
    if not others:
        return 1.0
    best_other = np.min(np.stack(others), axis=0)
    return float(np.mean(mine < best_other))


def is_monotone(values: object, *, decreasing: bool) -> bool:
    """Strictly decreasing (or increasing) sequence."""
    x = _values(values, "values")
    d = np.diff(x)
    return bool(np.all(d < 0) if decreasing else np.all(d > 0))


def fmt_number(x: float, spec: str = ".3g") -> str:
    """``format(x, spec)``, with "n/a" for NaN and inf."""
    if x is None or not math.isfinite(float(x)):
        return "n/a"
    return format(float(x), spec)


SETTLE_CAP = 10_000  # runs_to_settle searches n' in 2..SETTLE_CAP


def _half_width(n: int, sd: float, confidence: float) -> float:
    from scipy import stats

    return float(stats.t.ppf(0.5 + 0.5 * confidence, n - 1)) * sd / math.sqrt(n)


def runs_to_settle(mean: float, sd: float, confidence: float = 0.95, cap: int = SETTLE_CAP
                   ) -> int | None:
    """Smallest n in 2..cap with t_{(1+c)/2, n-1} * sd / sqrt(n) < |mean| (module doc);
    None when no n up to ``cap`` gives it (always when mean == 0)."""
    m, s = float(mean), float(sd)
    if not math.isfinite(m):
        raise ValueError(f"mean: must be finite, got {mean!r}")
    if not (math.isfinite(s) and s >= 0.0):
        raise ValueError(f"sd: must be finite and >= 0, got {sd!r}")
    c = _confidence(confidence)
    if isinstance(cap, bool) or not isinstance(cap, int) or cap < 2:
        raise ValueError(f"cap: must be an integer >= 2, got {cap!r}")
    target = abs(m)
    if target == 0.0 or not _half_width(cap, s, c) < target:
        return None
    lo, hi = 1, cap  # invariant: half-width(lo) >= target (lo = 1: no interval), hi settles
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if _half_width(mid, s, c) < target:
            hi = mid
        else:
            lo = mid
    return hi


@dataclass(frozen=True)
class Power:
    """How much data a verdict rests on: the n of its Holds cell (module doc).

    ``tested``: a directional claim read from the CI of paired differences; then
    ``excludes_zero`` says whether that CI (every one, for several) excludes 0, and an
    inconclusive one carries ``settle_n`` (the runs that would settle it; None: more than
    ``cap``, or none at all when ``never``, a mean difference of exactly 0). A claim that
    is not such a test (a count, a timing, a fraction of time) has n alone.
    """

    n: int
    unit: str = "scenarios"  # what n counts, plural
    tested: bool = False
    excludes_zero: bool = False
    settle_n: int | None = None
    never: bool = False
    cap: int = SETTLE_CAP

    def __post_init__(self) -> None:
        if isinstance(self.n, bool) or not isinstance(self.n, int) or self.n < 1:
            raise ValueError(f"n: must be an integer >= 1, got {self.n!r}")
        if not self.unit:
            raise ValueError("unit: must name what n counts")
        if not self.tested and (self.excludes_zero or self.settle_n is not None or self.never):
            raise ValueError("tested: a CI verdict, a settling n or never needs a tested claim")
        if self.settle_n is not None and (self.excludes_zero or self.never
                                          or not self.n < self.settle_n <= self.cap):
            raise ValueError(f"settle_n: must be in {self.n + 1}..{self.cap} for an "
                             f"inconclusive claim, got {self.settle_n!r}")

    @property
    def has_ci(self) -> bool:
        return self.n >= 2

    def text(self) -> str:
        """e.g. "n = 30, CI includes 0; about 85 scenarios would settle it"."""
        if not self.tested:
            return f"n = {self.n:,} {self.unit if self.n != 1 else _singular(self.unit)}"
        if not self.has_ci:
            return f"n = {self.n:,}, no CI"
        if self.excludes_zero:
            return f"n = {self.n:,}, CI excludes 0"
        if self.never:
            settle = "cannot be settled: the mean difference is 0"
        elif self.settle_n is None:
            settle = f"more than {self.cap:,} {self.unit} would be needed to settle it"
        else:
            settle = f"about {self.settle_n:,} {self.unit} would settle it"
        return f"n = {self.n:,}, CI includes 0; {settle}"


def _singular(unit: str) -> str:
    """"scenes" -> "scene", "cities" -> "city" (the units are regular plurals)."""
    if unit.endswith("ies"):
        return unit[:-3] + "y"
    return unit[:-1] if unit.endswith("s") else unit


def paired_power(*diffs: Summary, unit: str = "scenarios", cap: int = SETTLE_CAP) -> Power:
    """`Power` of a directional claim read from the CIs of one or more paired differences
    over the same n runs: settled when every CI excludes 0, else settled by the largest
    `runs_to_settle` of those that do not (None if any needs more than ``cap``; never if
    any has a mean of exactly 0)."""
    if not diffs:
        raise ValueError("diffs: a directional claim needs at least one paired difference")
    n = diffs[0].n
    if any(d.n != n for d in diffs):
        raise ValueError(f"diffs: every difference must be over the same runs, got n = "
                         f"{[d.n for d in diffs]}")
    if n < 2:
        return Power(n, unit, tested=True, cap=cap)
    open_ = [d for d in diffs if not (d.above_zero() or d.below_zero())]
    if not open_:
        return Power(n, unit, tested=True, excludes_zero=True, cap=cap)
    if any(d.mean == 0.0 for d in open_):
        return Power(n, unit, tested=True, never=True, cap=cap)
    needed = [runs_to_settle(d.mean, d.std, d.confidence, cap) for d in open_]
    # The CI includes 0 at n, so n' > n; n + 1 guards the last bit of rounding between
    # the Summary's interval and this search.
    k = None if any(x is None for x in needed) else max(n + 1, *needed)
    return Power(n, unit, tested=True, settle_n=k if k is not None and k <= cap else None,
                 cap=cap)
