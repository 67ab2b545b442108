"""The power each verdict states: runs_to_settle, Power, paired_power and the Holds cell.

runs_to_settle is checked against a brute-force oracle (every n from 2 to the cap, with
scipy.stats.t), and its answer end to end: a sample of that size with the observed mean
and std has a CI (`summarize`) that excludes 0, one scenario fewer does not. The Holds
cell's text is checked for each verdict, with and without the "would settle it" clause.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats as sps

from sitl_sim.harness.experiments.common import (
    DYNAMIC_DURATION_S,
    DYNAMIC_SCENARIOS,
    REDUCED_DURATION_S,
    directional_verdict,
    dynamic_sizes,
)
from sitl_sim.harness.experiments.report import Claim, holds_cell
from sitl_sim.harness.experiments.runner import Context, Settings
from sitl_sim.harness.experiments.stats import (
    SETTLE_CAP,
    Power,
    paired_power,
    runs_to_settle,
    summarize,
)


def oracle(mean: float, sd: float, confidence: float = 0.95, cap: int = SETTLE_CAP):
    """The first n in 2..cap whose t half-width is below |mean|, by trying every one."""
    ns = np.arange(2, cap + 1)
    half = sps.t.ppf(0.5 + 0.5 * confidence, ns - 1) * sd / np.sqrt(ns)
    hits = np.nonzero(half < abs(mean))[0]
    return int(ns[hits[0]]) if hits.size else None


ZERO_MEAN = np.tile([2.0, -2.0, 1.0, -1.0, 0.5, -0.5], 5)  # 30 values, mean exactly 0


def sample(mean: float, sd: float, n: int) -> np.ndarray:
    """n values with exactly this mean and sample std (ddof = 1)."""
    z = np.random.default_rng(n).standard_normal(n)
    z = (z - z.mean()) / z.std(ddof=1)
    return mean + sd * z


# -- runs_to_settle ---------------------------------------------------------------------
@pytest.mark.parametrize("mean, sd", [
    (32.7, 46.6),  # issue 16's D1-a at 10 scenarios
    (-5.84, 32.5),  # and its X-search-1
    (1.0, 1.0), (-1.0, 1.0), (0.5, 3.0), (2.0, 0.1), (10.0, 1.0), (0.05, 4.0),
    (1.0, 0.0),  # no spread: the smallest interval already excludes the mean
    (0.0, 1.0), (0.0, 0.0),  # a mean of 0 is never settled
    (1e-6, 1.0),  # tiny against the spread: beyond the cap
    (0.0197, 1.0), (0.0196, 1.0),  # about 10,000: either side of the cap
])
def test_runs_to_settle_matches_brute_force(mean, sd):
    assert runs_to_settle(mean, sd) == oracle(mean, sd)


def test_runs_to_settle_edge_cases():
    assert runs_to_settle(1.0, 0.0) == 2
    assert runs_to_settle(0.0, 1.0) is None and runs_to_settle(0.0, 0.0) is None
    assert runs_to_settle(1e-6, 1.0) is None
    assert runs_to_settle(-3.0, 2.0) == runs_to_settle(3.0, 2.0)  # the sign does not matter
    # The cap bounds the search; a larger one finds what a smaller one cannot.
    k = runs_to_settle(0.05, 1.0)
    assert k is not None and runs_to_settle(0.05, 1.0, cap=k - 1) is None
    assert runs_to_settle(0.05, 1.0, cap=k) == k
    # A wider interval needs more runs.
    assert runs_to_settle(0.5, 1.0, 0.99) > runs_to_settle(0.5, 1.0, 0.95) > \
        runs_to_settle(0.5, 1.0, 0.90)
    assert runs_to_settle(0.5, 1.0, 0.90) == oracle(0.5, 1.0, 0.90)


@pytest.mark.parametrize("kwargs, field", [
    ({"mean": math.nan, "sd": 1.0}, "mean"), ({"mean": math.inf, "sd": 1.0}, "mean"),
    ({"mean": 1.0, "sd": -1.0}, "sd"), ({"mean": 1.0, "sd": math.nan}, "sd"),
    ({"mean": 1.0, "sd": 1.0, "cap": 1}, "cap"), ({"mean": 1.0, "sd": 1.0, "cap": 2.5}, "cap"),
    ({"mean": 1.0, "sd": 1.0, "confidence": 1.0}, "confidence"),
])
def test_runs_to_settle_rejects_bad_input(kwargs, field):
    with pytest.raises(ValueError, match=field):
        runs_to_settle(**kwargs)


@settings(max_examples=40, deadline=None)
@given(st.floats(-50.0, 50.0, allow_nan=False).filter(lambda m: abs(m) > 1e-3),
       st.floats(0.0, 100.0, allow_nan=False))
def test_runs_to_settle_matches_brute_force_anywhere(mean, sd):
    assert runs_to_settle(mean, sd, cap=2_000) == oracle(mean, sd, cap=2_000)


@pytest.mark.parametrize("mean, sd", [(32.7, 46.6), (-5.84, 32.5), (0.5, 3.0), (-1.0, 2.5)])
def test_the_settling_size_is_where_the_interval_leaves_zero(mean, sd):
    k = runs_to_settle(mean, sd)
    at, below = summarize(sample(mean, sd, k)), summarize(sample(mean, sd, k - 1))
    assert at.above_zero() or at.below_zero()
    assert not (below.above_zero() or below.below_zero())


# -- Power and paired_power --------------------------------------------------------------
def test_paired_power_of_one_difference():
    settled = summarize(sample(1.0, 1.0, 30))
    assert paired_power(settled) == Power(30, tested=True, excludes_zero=True)
    assert paired_power(summarize(sample(-1.0, 1.0, 30))).excludes_zero  # wrong way, settled
    open_ = summarize(sample(0.3, 2.0, 30))
    assert paired_power(open_) == Power(30, tested=True, settle_n=oracle(0.3, 2.0))
    assert paired_power(summarize(ZERO_MEAN)).never
    beyond = paired_power(summarize(sample(1e-5, 2.0, 30)))
    assert beyond.settle_n is None and not beyond.never and not beyond.excludes_zero
    one = paired_power(summarize([1.5]))
    assert one.tested and not one.has_ci and one.text() == "n = 1, no CI"


def test_paired_power_of_several_differences_needs_every_one():
    a = summarize(sample(1.0, 1.0, 30))  # settled
    b = summarize(sample(0.3, 2.0, 30))  # open
    c = summarize(sample(-0.2, 2.0, 30))  # open, wrong way, needs more
    assert paired_power(a, a).excludes_zero
    assert paired_power(a, b).settle_n == oracle(0.3, 2.0)
    assert paired_power(a, b, c).settle_n == max(oracle(0.3, 2.0), oracle(0.2, 2.0))
    assert paired_power(b, summarize(ZERO_MEAN)).never
    with pytest.raises(ValueError, match="diffs"):
        paired_power()
    with pytest.raises(ValueError, match="same runs"):
        paired_power(a, summarize(sample(1.0, 1.0, 10)))


def test_power_is_validated():
    for kwargs, field in (({"n": 0}, "n"), ({"n": 2.0}, "n"), ({"n": 3, "unit": ""}, "unit"),
                          ({"n": 3, "excludes_zero": True}, "tested"),
                          ({"n": 3, "settle_n": 9}, "tested"),
                          ({"n": 30, "tested": True, "settle_n": 30}, "settle_n"),
                          ({"n": 30, "tested": True, "settle_n": 20_000}, "settle_n"),
                          ({"n": 30, "tested": True, "excludes_zero": True, "settle_n": 40},
                           "settle_n")):
        with pytest.raises(ValueError, match=field):
            Power(**kwargs)


# -- the Holds cell ---------------------------------------------------------------------
def _claim(diff, positive: bool = True) -> Claim:
    return Claim("D-x", "c", "p", "o", directional_verdict(diff, positive=positive), "crit",
                 power=paired_power(diff))


def test_holds_cell_of_directional_claims():
    assert holds_cell(_claim(summarize(sample(1.0, 1.0, 30)))) == \
        "**yes** (n = 30, CI excludes 0)"
    assert holds_cell(_claim(summarize(sample(1.0, 1.0, 30)), positive=False)) == \
        "**no** (n = 30, CI excludes 0)"
    k = oracle(0.3, 2.0)
    assert 30 < k < 1_000
    assert holds_cell(_claim(summarize(sample(0.3, 2.0, 30)))) == \
        f"**partly** (n = 30, CI includes 0; about {k} scenarios would settle it)"
    # A wrong sign that is not significant is not settled either.
    assert holds_cell(_claim(summarize(sample(-0.3, 2.0, 30)))) == \
        f"**no** (n = 30, CI includes 0; about {k} scenarios would settle it)"
    assert holds_cell(_claim(summarize(ZERO_MEAN))) == \
        "**no** (n = 30, CI includes 0; cannot be settled: the mean difference is 0)"
    assert holds_cell(_claim(summarize(sample(1e-5, 2.0, 30)))) == \
        "**partly** (n = 30, CI includes 0; more than 10,000 scenarios would be needed to " \
        "settle it)"
    big = paired_power(summarize(sample(0.05, 2.0, 30)), unit="scenes", cap=100_000)
    assert big.text() == f"n = 30, CI includes 0; about {oracle(0.05, 2.0, cap=100_000):,} " \
                         "scenes would settle it"


def test_holds_cell_of_counts_and_timings():
    assert holds_cell(Claim("S2-a", "c", "p", "o", "yes", "crit", power=Power(30, "scenes"))) \
        == "**yes** (n = 30 scenes)"
    assert holds_cell(Claim("S1-a", "c", "p", "o", "vacuous", "crit", power=Power(1, "scenes"))) \
        == "**vacuous** (n = 1 scene)"
    assert Power(1, "cities").text() == "n = 1 city" and Power(3, "cities").text() == \
        "n = 3 cities"
    assert Power(1_500, "iterations").text() == "n = 1,500 iterations"


def test_a_directional_yes_needs_its_interval_to_exclude_zero():
    open_ = paired_power(summarize(sample(0.3, 2.0, 30)))
    with pytest.raises(ValueError, match="cannot be 'yes'"):
        Claim("D-x", "c", "p", "o", "yes", "crit", power=open_)
    with pytest.raises(ValueError, match="power"):
        Claim("D-x", "c", "p", "o", "yes", "crit", power="n = 30")
    with pytest.raises(TypeError):
        Claim("D-x", "c", "p", "o", "yes", "crit")  # every claim states its power


# -- the sizes --------------------------------------------------------------------------
def test_missions_default_to_thirty_scenarios(tmp_path):
    assert DYNAMIC_SCENARIOS == 30
    assert dynamic_sizes(Context(Settings(out_dir=tmp_path, seed=5))) == \
        (list(range(5, 35)), DYNAMIC_DURATION_S)
    assert dynamic_sizes(Context(Settings(out_dir=tmp_path, runs=4))) == \
        ([0, 1, 2, 3], DYNAMIC_DURATION_S)
    assert dynamic_sizes(Context(Settings(out_dir=tmp_path, reduced=True))) == \
        ([0, 1], REDUCED_DURATION_S)
