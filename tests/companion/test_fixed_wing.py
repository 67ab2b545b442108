"""Eq. 18 fixed-wing model: analytic circle and lag, RK4 and scipy oracles, bad input."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from companion.control.fixed_wing import (
    advance,
    propagate,
    reference_propagate,
    substep_counts,
    wrap_heading_rad,
)
from protocol.params import FleetParams

FLEET = FleetParams()


def test_steady_circle_matches_analytic_radius_and_closes_after_one_turn():
    omega = FLEET.max_turn_rate_rad_s
    radius = FLEET.speed_m_s / omega  # 100 m
    period = 2 * math.pi / omega
    psi0 = 0.7
    start = np.array([10.0, -20.0, psi0, omega])  # already turning: steady state
    steps = np.full(40, period / 40)
    traj = propagate(start, np.full(40, omega), steps, FLEET)
    # Centre of the circle: 90 degrees left of the heading for omega > 0.
    centre = start[:2] + radius * np.array([-math.sin(psi0), math.cos(psi0)])
    dist = np.hypot(*(traj[:, :2] - centre).T)
    assert np.max(np.abs(dist - radius)) < 0.5
    assert np.hypot(*(traj[-1, :2] - start[:2])) < 0.5
    assert traj[-1, 2] == pytest.approx(psi0 + 2 * math.pi, abs=1e-12)
    # In fact far better than the 0.5 m acceptance bound.
    assert np.max(np.abs(dist - radius)) < 1e-6


def test_clockwise_circle_for_negative_command():
    omega = -0.1
    start = np.array([0.0, 0.0, 0.0, omega])
    period = 2 * math.pi / abs(omega)
    traj = propagate(start, [omega] * 8, np.full(8, period / 8), FLEET)
    centre = np.array([0.0, -FLEET.speed_m_s / abs(omega)])
    assert np.allclose(np.hypot(*(traj[:, :2] - centre).T), 200.0, atol=1e-6)
    assert np.all(traj[1:4, 1] < 0)  # turning right from east goes south


def test_lag_is_first_order_with_tau():
    u = 0.2
    times = np.array([0.1, 1 / 3, 0.5, 1.0, 2.0, 5.0])
    steps = np.diff(np.concatenate([[0.0], times]))
    traj = propagate(np.zeros(4), np.full(len(steps), u), steps, FLEET)
    expected = u * (1 - np.exp(-times / FLEET.tau_s))
    assert np.allclose(traj[1:, 3], expected, rtol=0, atol=1e-15)
    # One time constant: 1 - 1/e of the step.
    assert traj[2, 3] / u == pytest.approx(1 - math.exp(-1), abs=1e-14)
    # Heading is the integral of omega: u t - u tau (1 - e^{-t/tau}).
    psi = u * times - u * FLEET.tau_s * (1 - np.exp(-times / FLEET.tau_s))
    assert np.allclose(traj[1:, 2], psi, atol=1e-14)


def test_straight_flight_at_zero_command():
    traj = propagate(np.array([1.0, 2.0, math.pi / 2, 0.0]), [0.0, 0.0], [0.5, 4.5], FLEET)
    assert np.allclose(traj[:, 0], 1.0, atol=1e-12)
    assert np.allclose(traj[:, 1], [2.0, 12.0, 102.0], atol=1e-12)


def test_kernel_matches_full_rk4_reference():
    rng = np.random.default_rng(4)
    steps = np.array([0.5, 4.5, 5.0, 5.0, 5.0])
    for _ in range(20):
        start = np.array([*rng.uniform(-500, 500, 2), rng.uniform(-4, 4),
                          rng.uniform(-0.2, 0.2)])
        u = rng.choice([-0.2, -0.1, 0.0, 0.1, 0.2], size=5)
        fast = propagate(start, u, steps, FLEET)
        ref = reference_propagate(start, u, steps, FLEET)
        assert np.allclose(fast, ref, rtol=0, atol=2e-5)


def test_kernel_matches_scipy_tight_integration():
    start = np.array([0.0, 0.0, 0.3, -0.2])
    u = np.array([0.2, 0.1, -0.1, 0.0])
    steps = np.array([0.5, 3.7, 2.2, 1.3])
    traj = propagate(start, u, steps, FLEET)
    state = start.copy()
    for k, (dt, uk) in enumerate(zip(steps, u, strict=True)):
        sol = solve_ivp(
            lambda t, x, uk=uk: [FLEET.speed_m_s * math.cos(x[2]),
                                 FLEET.speed_m_s * math.sin(x[2]), x[3],
                                 (uk - x[3]) / FLEET.tau_s],
            (0.0, dt), state, method="DOP853", rtol=1e-12, atol=1e-12)
        state = sol.y[:, -1]
        assert np.allclose(traj[k + 1], state, rtol=0, atol=1e-5)


def test_batched_propagation_equals_one_by_one():
    rng = np.random.default_rng(7)
    starts = np.column_stack([rng.uniform(-50, 50, (6, 2)), rng.uniform(-3, 3, 6),
                              rng.uniform(-0.2, 0.2, 6)])
    u = rng.choice([-0.2, 0.0, 0.2], size=(6, 3))
    steps = np.array([0.5, 2.0, 1.5])
    batch = propagate(starts, u, steps, FLEET)
    assert batch.shape == (6, 4, 4)
    for k in range(6):
        assert np.array_equal(batch[k], propagate(starts[k], u[k], steps, FLEET))
    # One start state, many sequences.
    many = propagate(starts[0], u, steps, FLEET)
    assert np.array_equal(many[2], propagate(starts[0], u[2], steps, FLEET))


def test_advance_equals_one_step_of_propagate():
    start = np.array([3.0, 4.0, 1.0, 0.05])
    one = advance(start, 0.1, 4.5, FLEET)
    assert np.array_equal(one, propagate(start, [0.1], [4.5], FLEET)[1])
    many = advance(np.tile(start, (3, 1)), np.array([-0.1, 0.0, 0.1]), 4.5, FLEET)
    assert many.shape == (3, 4) and np.array_equal(many[2], one)


def test_substeps_never_exceed_the_configured_length():
    counts = substep_counts(np.array([0.5, 4.5, 5.0, 0.05, 0.1000001]), 0.1)
    assert counts.tolist() == [5, 45, 50, 1, 2]
    finer = propagate(np.array([0, 0, 0, 0.0]), [0.2], [5.0], FleetParams(substep_s=0.01))
    coarse = propagate(np.array([0, 0, 0, 0.0]), [0.2], [5.0], FLEET)
    assert np.allclose(finer, coarse, atol=1e-6)


@settings(max_examples=60, deadline=None)
@given(
    psi=st.floats(-10, 10),
    omega=st.floats(-0.2, 0.2),
    u=st.sampled_from([-0.2, -0.1, 0.0, 0.1, 0.2]),
    dt=st.floats(0.05, 8.0),
)
def test_invariants_speed_and_turn_rate_bounds(psi, omega, u, dt):
    start = np.array([0.0, 0.0, psi, omega])
    traj = propagate(start, [u, u], [dt, dt], FLEET)
    # The chord never exceeds the arc flown at constant speed.
    chords = np.hypot(*np.diff(traj[:, :2], axis=0).T)
    assert np.all(chords <= FLEET.speed_m_s * dt + 1e-9)
    # omega moves monotonically from omega_0 towards u and never overshoots.
    lo, hi = min(omega, u), max(omega, u)
    assert np.all((traj[:, 3] >= lo - 1e-15) & (traj[:, 3] <= hi + 1e-15))


def test_wrap_heading():
    assert wrap_heading_rad(3 * math.pi) == pytest.approx(-math.pi)
    assert wrap_heading_rad(-0.5) == pytest.approx(-0.5)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"state": np.zeros(3)}, "state: expected shape"),
        ({"state": np.array([0, np.nan, 0, 0])}, "state: every component"),
        ({"steps_s": []}, "steps_s: expected a non-empty"),
        ({"steps_s": [0.5, -1.0]}, "steps_s: every step"),
        ({"commands_rad_s": [0.1]}, "commands_rad_s: expected shape"),
        ({"commands_rad_s": [0.1, np.inf]}, "commands_rad_s: every command"),
        ({"state": np.zeros((3, 4)), "commands_rad_s": np.zeros((2, 2))}, "does not match"),
    ],
)
def test_bad_input_is_named(kwargs, match):
    args = {"state": np.zeros(4), "commands_rad_s": [0.1, 0.0], "steps_s": [0.5, 1.0]}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        propagate(args["state"], args["commands_rad_s"], args["steps_s"], FLEET)


def test_bad_fleet_params_rejected():
    with pytest.raises(ValueError, match="speed_m_s"):
        FleetParams(speed_m_s=-1.0)
    with pytest.raises(ValueError, match="max_turn_rate_rad_s"):
        FleetParams(max_turn_rate_rad_s=0.0)
    with pytest.raises(ValueError, match="dt_s"):
        advance(np.zeros(4), 0.1, 0.0, FLEET)


def test_rotated_trigonometry_matches_the_library_at_every_sub_step():
    """`_advance_kernel` rotates cos/sin by each sub-step's heading increment;
    `_advance_one` calls the library's cos and sin: the paths agree to far below a mm."""
    from companion.control.fixed_wing import _advance_kernel, _advance_one

    rng = np.random.default_rng(11)
    k = 60
    state = np.column_stack([rng.uniform(-900, 900, (k, 2)), rng.uniform(-20, 20, k),
                             rng.uniform(-0.2, 0.2, k)])
    u = rng.choice([-0.2, -0.1, 0.0, 0.1, 0.2], size=k)
    out_fast, path_fast = np.empty((k, 4)), np.empty((k, 50, 2))
    out_lib, path_lib = np.empty((k, 4)), np.empty((k, 50, 2))
    _advance_kernel(state, u, 5.0, 50, 20.0, 1 / 3, 3.0, -1.0, out_fast, path_fast)
    for i in range(k):
        _advance_one(state, u, 5.0, 50, 20.0, 1 / 3, 3.0, -1.0, out_lib, path_lib, i)
    assert np.abs(path_fast - path_lib).max() < 1e-9
    assert np.abs(out_fast - out_lib).max() < 1e-9


def test_heading_increments_beyond_the_rotation_bound_use_the_library():
    """A turn rate far off the grid (3 rad/s: over 0.2 rad per 0.1 s sub-step) is
    integrated by `_advance_one`, bit for bit, in a batch whose grid rows are not."""
    from companion.control.fixed_wing import ROTATION_MAX_RAD, _advance_kernel, _advance_one

    state = np.array([[0.0, 0.0, 0.3, 0.1], [10.0, -5.0, 1.0, 3.0]])
    u = np.array([0.2, -0.2])
    assert 0.2 * 0.1 + 3.2 * (1 / 3) * (1 - math.exp(-0.3)) > ROTATION_MAX_RAD
    out, path = np.empty((2, 4)), np.empty((2, 20, 2))
    _advance_kernel(state, u, 2.0, 20, 20.0, 1 / 3, 0.0, 0.0, out, path)
    lib_out, lib_path = np.empty((2, 4)), np.empty((2, 20, 2))
    for i in range(2):
        _advance_one(state, u, 2.0, 20, 20.0, 1 / 3, 0.0, 0.0, lib_out, lib_path, i)
    assert np.array_equal(out[1], lib_out[1]) and np.array_equal(path[1], lib_path[1])
    assert not np.array_equal(path[0], lib_path[0])  # the grid row is rotated
    assert np.abs(path[0] - lib_path[0]).max() < 1e-9
    sol = solve_ivp(lambda t, x: [FLEET.speed_m_s * math.cos(x[2]),
                                  FLEET.speed_m_s * math.sin(x[2]), x[3],
                                  (u[1] - x[3]) / FLEET.tau_s],
                    (0.0, 2.0), state[1], method="DOP853", rtol=1e-12, atol=1e-12)
    assert np.allclose(out[1], sol.y[:, -1], rtol=0, atol=1e-3)
