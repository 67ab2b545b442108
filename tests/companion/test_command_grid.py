"""Command grid, Eqs. 19-20, 28-29, 33: values, snapping, feasibility, enumeration."""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.control.command_grid import CommandGrid
from protocol.params import FleetParams

GRID = CommandGrid.from_fleet(FleetParams())


def brute_feasible(seq, prev, max_level):
    last = prev
    for lv in seq:
        if abs(lv) > max_level or abs(lv - last) > 1:
            return False
        last = lv
    return True


def test_table2_grid_values():
    assert GRID.max_level == 2
    assert np.allclose(GRID.values_rad_s, [-0.2, -0.1, 0.0, 0.1, 0.2])
    assert GRID.to_rad_s(np.array([-2, 1])).tolist() == pytest.approx([-0.2, 0.1])


def test_grid_stops_at_last_multiple_inside_the_bound():
    g = CommandGrid(step_rad_s=0.1, max_rad_s=0.25)
    assert g.max_level == 2
    assert CommandGrid(step_rad_s=0.1, max_rad_s=0.3).max_level == 3


def test_snap_rounds_and_clips():
    assert GRID.snap(0.04) == 0
    assert GRID.snap(0.06) == 1
    assert GRID.snap(-0.149) == -1
    assert GRID.snap(0.9) == 2 and GRID.snap(-5.0) == -2
    assert GRID.snap(np.array([0.11, -0.31])).tolist() == [1, -2]
    with pytest.raises(ValueError, match="command_rad_s"):
        GRID.snap(float("nan"))


def test_level_of_accepts_grid_values_and_names_bad_ones():
    assert GRID.level_of(0.1) == 1
    assert GRID.level_of(-0.2) == -2
    assert GRID.level_of(0.1 + 1e-12) == 1
    with pytest.raises(ValueError, match="previous_command_rad_s: 0.15 rad/s is not on"):
        GRID.level_of(0.15, "previous_command_rad_s")
    with pytest.raises(ValueError, match="exceeds omega_max"):
        GRID.level_of(0.3)
    with pytest.raises(ValueError, match="must be finite"):
        GRID.level_of(float("inf"))


def test_successors_hold_or_move_one_step_within_limits():
    assert GRID.successors(0).tolist() == [-1, 0, 1]
    assert GRID.successors(2).tolist() == [1, 2]
    assert GRID.successors(-2).tolist() == [-2, -1]


def test_violations_name_each_constraint():
    seqs = np.array([[1, 2, 2], [1, 2, 3], [0, 2, 1], [2, 1, 0], [-1, -1, -3]])
    out_of_range, too_fast = GRID.violations(seqs, previous_level=1)
    assert out_of_range.tolist() == [False, True, False, False, True]
    assert too_fast.tolist() == [False, False, True, False, True]
    assert GRID.feasible(seqs, 1).tolist() == [True, False, False, True, False]
    # The first step is bound to the previous command too (Eq. 29).
    assert GRID.feasible(np.array([[2, 2, 2]]), previous_level=0).tolist() == [False]


@pytest.mark.parametrize("prev", [-2, -1, 0, 1, 2])
@pytest.mark.parametrize("n", [1, 2, 3, 5])
def test_all_sequences_equal_brute_force(prev, n):
    got = GRID.all_sequences(prev, n)
    want = [s for s in itertools.product(range(-2, 3), repeat=n) if brute_feasible(s, prev, 2)]
    assert [tuple(r) for r in got] == want  # same set, lexicographic order
    assert len(got) <= 3**n


def test_all_sequences_unclipped_is_three_to_the_n():
    wide = CommandGrid(step_rad_s=0.1, max_rad_s=1.0)
    assert len(wide.all_sequences(0, 5)) == 243


@settings(max_examples=50, deadline=None)
@given(prev=st.integers(-2, 2), n=st.integers(1, 8), seed=st.integers(0, 2**32 - 1))
def test_random_walks_are_feasible(prev, n, seed):
    seqs = GRID.random_walk(prev, n, np.random.default_rng(seed), size=20)
    assert seqs.shape == (20, n)
    assert GRID.feasible(seqs, prev).all()


def test_random_walk_repeats_for_a_seed_and_covers_moves():
    a = GRID.random_walk(0, 5, np.random.default_rng(5), size=200)
    b = GRID.random_walk(0, 5, np.random.default_rng(5), size=200)
    assert np.array_equal(a, b)
    assert set(np.unique(a[:, 0]).tolist()) == {-1, 0, 1}


def test_bad_parameters_rejected():
    with pytest.raises(ValueError, match="step_rad_s"):
        CommandGrid(step_rad_s=0.0)
    with pytest.raises(ValueError, match="max_rad_s"):
        CommandGrid(max_rad_s=-0.2)
    with pytest.raises(ValueError, match="must not exceed max_rad_s"):
        CommandGrid(step_rad_s=0.3, max_rad_s=0.2)
    with pytest.raises(ValueError, match="previous_level"):
        GRID.all_sequences(3, 2)
    with pytest.raises(ValueError, match="previous_level"):
        GRID.random_walk(0.5, 2, np.random.default_rng(0))
    with pytest.raises(ValueError, match="n_steps"):
        GRID.all_sequences(0, 0)
