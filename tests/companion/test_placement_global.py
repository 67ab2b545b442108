"""The default placement search is global: against a dense search, and against Eq. 17.

Scenes (`sitl_sim.harness.placement_compare.random_scene`) have buildings around the
spot one relay would take in open space, so each way round a building is a basin.

- 1 UAV: multistart ends within 1 % of the independent dense search (5 m grid, 29
  altitudes, Nelder-Mead from the grid's 30 best local minima) on at least 95 % of the
  scenes;
- 2-4 UAVs: given the wall time multistart took, one pso-paper swarm (Eq. 17 as
  printed) never ends below multistart by more than 0.1 % (placements that are equally
  good up to their last digits: a relay grazing a wall a few centimetres apart), and
  ends above it on average.

The default run draws 4 scenes for one UAV and 2 for each of 2, 3, 4 UAVs; the slow
variant the other 56 and 24 (60 and 26 in all). ``python -m sitl_sim.harness.placement_compare``
prints the cases.
"""

import numpy as np
import pytest

from companion.placement.multistart import MultistartParams, es_polish, multistart_minimize
from companion.placement.pso import neighbourhood_best
from sitl_sim.harness.placement_compare import FAMILIES, compare, random_scene, summary

RESOLUTION = 1e-3  # near-equal placements differ in the last digits: "never worse" allows 0.1 %


def _one_uav(seeds):
    cases = compare(FAMILIES, seeds, [1])
    gaps = np.array([c.gap_to_dense for c in cases])
    print("\n".join(summary(cases)))
    assert np.mean(gaps <= 0.01) >= 0.95, sorted(gaps)[-3:]
    assert np.all(gaps >= -1e-3)  # the dense search is an honest oracle: never far above


def _several(seeds):
    cases = compare(FAMILIES, seeds, [2, 3, 4])
    print("\n".join(summary(cases)))
    for n in (2, 3, 4):
        excess = np.array([c.paper_excess for c in cases if c.n_uavs == n])
        assert np.all(excess >= -RESOLUTION), (n, excess.min())
        assert excess.mean() > 0, (n, excess)


@pytest.mark.timeout(1200)
def test_one_uav_is_within_1_percent_of_the_dense_optimum():
    _one_uav(range(2))


@pytest.mark.timeout(1200)
def test_two_to_four_uavs_never_lose_to_the_paper_swarm_at_equal_wall_time():
    _several(range(1))


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_one_uav_is_within_1_percent_of_the_dense_optimum_full():
    _one_uav(range(2, 30))


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_two_to_four_uavs_never_lose_to_the_paper_swarm_at_equal_wall_time_full():
    _several(range(1, 13))


# -- the parts ------------------------------------------------------------------------
def test_scenes_have_ground_clear_of_buildings_and_a_box_around_everything():
    for family in FAMILIES:
        for seed in range(5):
            s = random_scene(family, seed)
            assert len(s.boxes_m) >= 2
            for b in s.boxes_m:
                inside = ((s.ground_m[:, 0] > b[0]) & (s.ground_m[:, 0] < b[3])
                          & (s.ground_m[:, 1] > b[1]) & (s.ground_m[:, 1] < b[4]))
                assert not inside.any()
            assert np.all(s.ground_m[:, :2] > s.lower_m[:2])
            assert np.all(s.ground_m[:, :2] < s.upper_m[:2])
            assert s.lower_m[2] == s.radio.min_uav_altitude_m


def test_the_ring_guide_is_the_best_of_each_particle_and_its_two_neighbours():
    f = np.array([5.0, 1.0, 7.0, 3.0, 3.0, 9.0])
    x = np.arange(6.0)[:, None] * np.ones((1, 2))
    guide = neighbourhood_best(x, f)
    # particle 0 sees 5 (last), 0, 1 -> 1; particle 3 sees 2, 3, 4 -> 3 (tie: itself).
    np.testing.assert_array_equal(guide[:, 0], [1, 1, 1, 3, 3, 4])
    # min() keeps the first of equals: i - 1, then i, then i + 1, as the kernel does.
    brute = [min([(i - 1) % 6, i, (i + 1) % 6], key=lambda j: f[j]) for i in range(6)]
    assert [int(g) for g in guide[:, 0]] == brute


def rastrigin(x):
    return 10 * x.shape[1] + np.sum(x * x - 10 * np.cos(2 * np.pi * x), axis=1)


def test_multistart_finds_the_global_minimum_of_rastrigin():
    lo, hi = [-5.12] * 4, [5.12] * 4
    res = multistart_minimize(rastrigin, lo, hi, MultistartParams(evaluations=60_000,
                                                                  polish_evaluations=5_000),
                              np.random.default_rng(3))
    assert res.best_value < 1e-6 and np.all(np.abs(res.best_position) < 1e-3)
    assert res.swarms >= 2 and res.evaluations <= 60_000
    assert res.stop_reason == "evaluations" and res.polish_gain >= 0
    assert np.all(np.diff(res.history) <= 0)


def test_multistart_is_reproducible_and_respects_the_box_and_the_clock():
    seen = []

    def f(x):
        seen.append(np.array(x))
        return np.sum((x - 0.3) ** 2, axis=1)

    p = MultistartParams(evaluations=5_000, particles=10, polish_evaluations=500)
    a = multistart_minimize(f, [0, 0], [1, 2], p, np.random.default_rng(4))
    b = multistart_minimize(f, [0, 0], [1, 2], p, np.random.default_rng(4))
    np.testing.assert_array_equal(a.best_position, b.best_position)
    assert a.best_value == b.best_value and a.best_value < 1e-8
    pts = np.concatenate(seen)
    assert np.all((pts >= [0, 0]) & (pts <= [1, 2]))
    assert len(pts) == a.evaluations + b.evaluations
    ticks = iter(np.arange(0.0, 1000.0, 0.5))
    c = multistart_minimize(f, [0, 0], [1, 2], p, np.random.default_rng(4), budget_s=1.0,
                            clock=lambda: float(next(ticks)))
    assert c.stop_reason == "deadline" and c.swarms == 1


def test_the_polish_follows_a_narrow_diagonal_valley():
    # min of (x - y)^2 * 1e4 + (x + y - 1)^2: a valley along x = y that axis moves miss.
    def f(x):
        return 1e4 * (x[:, 0] - x[:, 1]) ** 2 + (x[:, 0] + x[:, 1] - 1.0) ** 2

    x, v, used = es_polish(f, np.array([[0.1, 0.1]]), [-1, -1], [1, 1],
                           np.random.default_rng(0), step=1e-2, min_step=1e-9)
    np.testing.assert_allclose(x[0], [0.5, 0.5], atol=1e-4)
    assert v[0] < 1e-7 and used > 1


def test_multistart_params_are_validated():
    from protocol.errors import ProtocolError

    for kwargs in ({"evaluations": 0}, {"particles": 1}, {"polish_shrink": 1.0},
                   {"polish_step": 0.0}, {"polish_evaluations": 200_000}):
        with pytest.raises(ProtocolError):
            MultistartParams(**kwargs)
