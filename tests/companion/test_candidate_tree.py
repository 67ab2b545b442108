"""The candidate tree in one compiled call (companion/control/candidate_tree.py) against its oracle,
the depth-by-depth build with the public `advance`, `advance_path` and
`Constraints.check_edges`: every level, parent, state and safety figure bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from companion.control.candidate_tree import build_tree, reference_tree, tree_bound
from companion.control.command_grid import CommandGrid
from companion.control.nmpc_cost import horizon_offsets_s
from companion.control.planning import PlanInputs, build_problem
from protocol.params import FleetParams, PlannerParams

from .test_safety import _scene


def _trees(inputs, constrained: bool):
    prob = build_problem(PlanInputs(**inputs))
    grid = CommandGrid.from_fleet(prob.fleet)
    kw = dict(max_level=grid.max_level, step_rad_s=grid.step_rad_s, steps_s=prob.steps_s,
              times_s=prob.times_s, fleet=prob.fleet, wind_enu_m_s=prob.wind_enu_m_s,
              constraints=prob.constraints if constrained else None)
    return (build_tree(prob.own_state, prob.previous_level, **kw),
            reference_tree(prob.own_state, prob.previous_level, **kw))


def _same(a: list[np.ndarray], b: list[np.ndarray]) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert x.dtype == y.dtype and x.shape == y.shape
        assert np.array_equal(x, y)  # bit for bit (no NaN here)


@pytest.mark.parametrize("wind", [(0.0, 0.0), (6.0, -3.0)])
@pytest.mark.parametrize("constrained", [True, False])
def test_the_compiled_tree_is_the_depth_by_depth_one(wind, constrained):
    rng = np.random.default_rng(11)
    for _ in range(8):
        inputs = _scene(rng, n_peers=int(rng.integers(0, 3)), wind=wind)
        got, want = _trees(inputs, constrained)
        for field in ("level", "parent", "state", "area_m", "violation_m_s", "slack_m"):
            _same(getattr(got, field), getattr(want, field))


def test_a_narrow_grid_and_other_horizons():
    rng = np.random.default_rng(3)
    for max_turn, steps in (((0.1,), (0.5, 2.0, 4.0)), ((0.3,), (0.5, 5.0, 5.0, 5.0, 5.0)),
                            ((0.2,), (0.5, 1.0))):
        inputs = _scene(rng)
        inputs["fleet"] = FleetParams(max_turn_rate_rad_s=max_turn[0])
        inputs["planner"] = PlannerParams(min_beta=2, horizon_steps_s=steps)
        inputs["ground_enu_m"] = np.repeat(inputs["ground_enu_m"][:1], len(steps) + 1, axis=0)
        inputs["previous_command_rad_s"] = 0.0
        got, want = _trees(inputs, True)
        for field in ("level", "parent", "state", "area_m", "violation_m_s", "slack_m"):
            _same(getattr(got, field), getattr(want, field))
        grid = CommandGrid.from_fleet(inputs["fleet"])
        assert sum(len(lv) for lv in got.level) <= tree_bound(grid.max_level, len(steps))
        assert len(horizon_offsets_s(inputs["planner"])) == len(got.level)
