"""The paper-faithful GA evaluation: each chromosome scored on its own, as the tree table."""

import numpy as np
import pytest

from companion.control.planners.ga import GaPlanner
from companion.control.planning import PlanInputs, build_problem
from sitl_sim.harness.bench.faithful_ga import (
    IndividualProblem,
    faithful_iteration_ms,
    faithful_problem,
)
from sitl_sim.harness.bench.planner import make_scene


def _both(setting: str, prev_rad_s: float = 0.1):
    sc = make_scene(setting, 3)
    own = sc.own_state.copy()
    own[2], own[3] = 0.7, prev_rad_s
    table = build_problem(PlanInputs(own_state_enu=own, previous_command_rad_s=prev_rad_s,
                          altitude_m=sc.altitude_m, ground_enu_m=sc.ground_pos_m,
                          peer_tracks=sc.other_tracks, desired_weight=sc.desired_weight,
                          radio=sc.radio, fleet=sc.fleet, planner=sc.planner,
                          obstruction=sc.obstruction))
    return sc, table, faithful_problem(sc, own, prev_rad_s)


@pytest.mark.parametrize("setting", ["paper", "paper_no_buildings"])
def test_each_feasible_sequence_costs_what_the_tree_table_says(setting):
    _, table, faithful = _both(setting)
    assert faithful.beta == table.beta
    seqs = table.sequences  # every feasible sequence
    np.testing.assert_allclose(faithful.cost(seqs), table.cost(seqs), rtol=1e-12, atol=0)
    np.testing.assert_allclose(faithful.penalised_cost(seqs), table.penalised_cost(seqs),
                               rtol=1e-12, atol=0)
    for seq in seqs[::50]:
        np.testing.assert_allclose(faithful.trajectory(seq), table.trajectory(seq),
                                   rtol=0, atol=1e-9)


def test_an_infeasible_sequence_is_flown_as_it_is_and_penalised():
    _, table, faithful = _both("paper")
    bad = np.array([[1, 3, 3, 3, 3]])  # a jump of two grid steps breaks Eq. 29
    assert not table.feasible(bad)[0]
    own = faithful.cost(bad)[0]
    assert np.isfinite(own) and own != table.worst_cost
    assert faithful.penalised_cost(bad)[0] == own + faithful.planner.constraint_penalty


class CountingObstruction:
    def __init__(self, inner):
        self.inner, self.segments, self.calls = inner, 0, 0

    def lengths_m(self, a, b):
        self.calls += 1
        self.segments += len(a)
        return self.inner.lengths_m(a, b)


def test_nothing_is_shared_every_network_is_measured_whole():
    sc, table, _ = _both("paper")
    counter = CountingObstruction(sc.obstruction)
    faithful = IndividualProblem(table.own_state, 0.1, table.fixed_pos_m, table.is_uav[1:],
                                 sc.desired_weight, altitude_m=sc.altitude_m, radio=sc.radio,
                                 fleet=sc.fleet, planner=sc.planner, obstruction=counter)
    before = counter.segments
    pop = table.sequences[:15]
    faithful.penalised_cost(pop)
    n = table.fixed_pos_m.shape[1] + 1
    per_network = n * (n - 1) // 2
    assert counter.segments - before == len(pop) * (table.n_steps + 1) * per_network
    faithful.penalised_cost(pop)  # the same chromosomes again: measured again
    assert counter.segments - before == 2 * len(pop) * (table.n_steps + 1) * per_network


def test_the_production_ga_runs_on_it_and_scores_every_individual():
    sc, table, faithful = _both("paper")
    result = GaPlanner().plan(faithful, np.random.default_rng(5))
    p = sc.planner
    assert faithful.evaluations == result.evaluations == p.population * p.generations
    assert table.feasible(np.round(result.commands_rad_s / sc.fleet.turn_rate_step_rad_s)
                          .astype(np.int64))[0]
    assert result.cost == pytest.approx(float(table.cost(np.round(
        result.commands_rad_s / sc.fleet.turn_rate_step_rad_s).astype(np.int64))[0]),
        rel=1e-12)
    assert faithful_iteration_ms(sc, np.random.default_rng(1)) > 0
