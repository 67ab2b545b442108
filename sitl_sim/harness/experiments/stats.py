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
