"""PlannerParams.min_beta: a floor on the planner's beta (ours; 0 is the paper)."""

import numpy as np
import pytest

from companion.control.nmpc_cost import PlanningProblem
from protocol.errors import ProtocolError
from protocol.params import FleetParams, PlannerParams, RadioParams

N = 3
STEPS = (0.5, 4.5, 5.0)


def problem(min_beta: int) -> PlanningProblem:
    # Two ground nodes 100 m apart and the UAV overhead: every link far below W_d = 20,
    # so the current network has beta = 0.
    ground = np.array([[-50.0, 0.0, 1.5], [50.0, 0.0, 1.5]])
    fixed = np.repeat(ground[None], N + 1, axis=0)
    return PlanningProblem(
        np.array([0.0, -100.0, 0.0, 0.0]), 0.0, fixed, np.array([False, False]), 20.0,
        altitude_m=100.0, radio=RadioParams(), fleet=FleetParams(),
        planner=PlannerParams(horizon_steps_s=STEPS, min_beta=min_beta))


def test_paper_beta_zero_makes_the_cost_flat_in_position():
    p = problem(0)
    assert p.current_beta == 0 and p.beta == 0
    # J_mGMC is 0 everywhere: only the control term of Eq. 31 separates the sequences,
    # and holding u = 0 is the cheapest.
    best = p.sequences[int(np.argmin(p.leaf_costs))]
    assert np.all(p.grid.to_rad_s(best) == 0.0)


def test_min_beta_keeps_the_worst_link_in_the_cost():
    p = problem(2)
    assert p.current_beta == 0 and p.beta == 2
    terms = p.terms(p.sequences[0])
    assert np.all(terms.mgmc > 0)  # the worst tree link, counted both ways
    assert np.ptp(p.leaf_costs) > np.ptp(problem(0).leaf_costs)


def test_min_beta_is_validated():
    with pytest.raises(ProtocolError, match="min_beta"):
        PlannerParams(min_beta=-1)
