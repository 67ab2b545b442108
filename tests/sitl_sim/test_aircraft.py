"""Aircraft dynamics against analytic solutions (steady circle, first-order lag) and scipy."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import solve_ivp

from protocol.errors import ProtocolError
from protocol.params import FleetParams
from protocol.telemetry import heading_rate_from_body_rates
from sitl_sim.autopilot.aircraft import (
    AircraftCommand,
    AircraftParams,
    AircraftState,
    attitude,
    ground_velocity_enu_m_s,
    step,
)

P = AircraftParams()  # Table 2: v = 20 m/s, tau = 1/3 s, omega_max = 0.2 rad/s
G = 9.80665


def fly(state, command, duration_s, params=P, dt=0.02):
    n = int(round(duration_s / dt))
    states = [state]
    for _ in range(n):
        state = step(state, command, dt, params)
        states.append(state)
    return states


@pytest.mark.parametrize("u", [0.2, -0.2, 0.1, -0.05])
@pytest.mark.parametrize("dt", [0.02, 0.5])
def test_steady_turn_is_the_analytic_circle(u, dt):
    v = P.airspeed_m_s
    psi0 = 0.7
    start = AircraftState(10.0, -20.0, 100.0, psi0, turn_rate_rad_s=u)
    period = 2 * math.pi / abs(u)
    # Centre: one radius v/|u| to the left of the heading for u > 0, right for u < 0.
    radius = v / abs(u)
    cx = 10.0 - (v / u) * math.sin(psi0)
    cy = -20.0 + (v / u) * math.cos(psi0)
    states = fly(start, AircraftCommand(u), period, dt=period / round(period / dt))
    end = states[-1]
    assert math.hypot(end.x_m - 10.0, end.y_m + 20.0) < 0.5  # the acceptance bound
    assert math.hypot(end.x_m - 10.0, end.y_m + 20.0) < 1e-6  # what it really achieves
    for s in states:
        assert math.hypot(s.x_m - cx, s.y_m - cy) == pytest.approx(radius, abs=1e-6)
        assert s.turn_rate_rad_s == u and s.z_m == 100.0


def test_lag_is_first_order_with_tau():
    s = AircraftState(0.0, 0.0, 100.0, 0.0, turn_rate_rad_s=-0.1)
    u = 0.15
    states = fly(s, AircraftCommand(u), 2.0, dt=0.02)
    for k, st_k in enumerate(states):
        t = 0.02 * k
        assert st_k.turn_rate_rad_s == pytest.approx(u + (-0.1 - u) * math.exp(-t / P.tau_s),
                                                     abs=1e-14)
    # After one time constant the rate has covered 1 - 1/e = 63.2 % of the step.
    at_tau = step(s, AircraftCommand(u), P.tau_s, P).turn_rate_rad_s
    assert (at_tau + 0.1) / (u + 0.1) == pytest.approx(1 - math.exp(-1), abs=1e-12)
    # Heading is the integral of the rate: psi(t) = u t + (omega0 - u) tau (1 - e^(-t/tau)).
    t = 2.0
    assert states[-1].heading_rad == pytest.approx(
        u * t + (-0.1 - u) * P.tau_s * (1 - math.exp(-t / P.tau_s)), abs=1e-12)


def _reference(state, commands, dt, params):
    """solve_ivp of Eq. 18 with wind, piecewise-constant commands (clipped)."""
    w = params.wind_enu_m_s
    y = np.array([state.x_m, state.y_m, state.heading_rad, state.turn_rate_rad_s])
    for u in commands:
        u = float(np.clip(u, -params.max_turn_rate_rad_s, params.max_turn_rate_rad_s))

        def f(t, x, u=u):
            return [params.airspeed_m_s * math.cos(x[2]) + w[0],
                    params.airspeed_m_s * math.sin(x[2]) + w[1], x[3], (u - x[3]) / params.tau_s]

        y = solve_ivp(f, (0, dt), y, rtol=1e-12, atol=1e-12, method="DOP853").y[:, -1]
    return y


@settings(max_examples=20, deadline=None)
@given(st.lists(st.floats(-0.4, 0.4), min_size=1, max_size=12), st.sampled_from([0.02, 0.5]),
       st.floats(-5, 5), st.floats(-5, 5))
def test_matches_scipy_for_command_sequences(commands, dt, we, wn):
    params = AircraftParams(wind_enu_m_s=(we, wn))
    s = AircraftState(0.0, 0.0, 80.0, 1.0, turn_rate_rad_s=0.05)
    for u in commands:
        s = step(s, AircraftCommand(u), dt, params)
    x, y, psi, omega = _reference(AircraftState(0.0, 0.0, 80.0, 1.0, 0.05), commands, dt,
                                  params)
    assert (s.x_m, s.y_m) == pytest.approx((x, y), abs=1e-6)
    assert math.remainder(s.heading_rad - psi, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    assert s.turn_rate_rad_s == pytest.approx(omega, abs=1e-9)


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-10.0, 10.0), min_size=1, max_size=40), st.floats(-0.2, 0.2))
def test_turn_rate_never_exceeds_the_limit(commands, omega0):
    s = AircraftState(0.0, 0.0, 100.0, 0.0, turn_rate_rad_s=omega0)
    for u in commands:
        s = step(s, AircraftCommand(u), 0.1, P)
        assert abs(s.turn_rate_rad_s) <= P.max_turn_rate_rad_s + 1e-15
        assert abs(s.applied_turn_rate_rad_s) <= P.max_turn_rate_rad_s


def test_wind_drifts_the_track_by_w_t():
    still = AircraftState(0.0, 0.0, 100.0, 0.3, turn_rate_rad_s=0.0)
    windy = AircraftParams(wind_enu_m_s=(3.0, -4.0))
    cmds = [0.2] * 50 + [-0.1] * 50 + [0.0] * 50
    a = b = still
    for u in cmds:
        a = step(a, AircraftCommand(u), 0.1, P)
        b = step(b, AircraftCommand(u), 0.1, windy)
    t = 0.1 * len(cmds)
    assert (b.x_m - a.x_m, b.y_m - a.y_m) == pytest.approx((3.0 * t, -4.0 * t), abs=1e-9)
    assert b.heading_rad == a.heading_rad  # wind moves the track, not the heading
    ve, vn, _ = ground_velocity_enu_m_s(b, windy)
    assert (ve, vn) == pytest.approx((20 * math.cos(b.heading_rad) + 3.0,
                                      20 * math.sin(b.heading_rad) - 4.0))


def test_altitude_hold_matches_scipy_and_respects_the_climb_limit():
    params = AircraftParams(altitude_tau_s=2.0, max_climb_rate_m_s=5.0)
    s = AircraftState(0.0, 0.0, 50.0, 0.0)
    target = 120.0
    states = fly(s, AircraftCommand(0.0, target_alt_m=target), 40.0, params, dt=0.1)

    def f(t, z):
        return [float(np.clip((target - z[0]) / 2.0, -5.0, 5.0))]

    ref = solve_ivp(f, (0, 40.0), [50.0], t_eval=np.arange(0, 40.01, 0.1), rtol=1e-11,
                    atol=1e-11, max_step=0.01)
    assert [st_k.z_m for st_k in states] == pytest.approx(list(ref.y[0]), abs=1e-6)
    assert max(st_k.climb_rate_m_s for st_k in states) == pytest.approx(5.0)
    assert states[-1].z_m == pytest.approx(target, abs=1e-3)
    # Holding the current altitude without a target keeps it exactly.
    assert step(s, AircraftCommand(0.1), 1.0, params).z_m == 50.0


def test_motor_off_glides_wings_level_and_lands():
    s = AircraftState(0.0, 0.0, 10.0, 0.0, turn_rate_rad_s=0.2)
    states = fly(s, AircraftCommand(0.2, motor_on=False), 6.0, dt=0.1)
    assert states[1].climb_rate_m_s == -P.glide_sink_rate_m_s
    assert states[10].turn_rate_rad_s < 0.2 * math.exp(-0.9 / P.tau_s)  # rolling level
    landed = states[-1]
    assert landed.on_ground and landed.z_m == 0.0 and landed.turn_rate_rad_s == 0.0
    assert step(landed, AircraftCommand(0.2), 5.0, P) == landed  # stays put
    assert ground_velocity_enu_m_s(landed, P) == (0.0, 0.0, 0.0)


@given(st.floats(-0.2, 0.2), st.floats(-0.2, 0.2), st.floats(-3.0, 3.0))
def test_attitude_is_a_coordinated_turn_whose_rates_decode_back(omega, u, climb):
    s = AircraftState(0.0, 0.0, 100.0, 0.4, turn_rate_rad_s=omega,
                      applied_turn_rate_rad_s=u, climb_rate_m_s=climb)
    a = attitude(s, P)
    assert a.roll_rad == pytest.approx(math.atan(-P.airspeed_m_s * omega / G), abs=1e-15)
    assert a.pitch_rad == pytest.approx(math.asin(climb / P.airspeed_m_s), abs=1e-15)
    assert a.yaw_rad == pytest.approx(math.pi / 2 - 0.4)
    psi_dot = heading_rate_from_body_rates(a.roll_rad, a.pitch_rad, a.pitch_rate_rad_s,
                                           a.yaw_rate_rad_s)
    assert psi_dot == pytest.approx(-omega, abs=1e-12)


def test_left_turn_banks_left():
    a = attitude(AircraftState(0, 0, 100, 0, turn_rate_rad_s=0.2), P)
    assert math.degrees(a.roll_rad) == pytest.approx(-22.19, abs=0.01)
    assert a.yaw_rate_rad_s < 0  # counter-clockwise = negative FRD yaw rate


def test_params_from_fleet_and_validation():
    p = AircraftParams.from_fleet(FleetParams(speed_m_s=25.0, max_turn_rate_rad_s=0.25),
                                  (1.0, 2.0))
    assert (p.airspeed_m_s, p.max_turn_rate_rad_s, p.wind_enu_m_s) == (25.0, 0.25, (1.0, 2.0))
    assert p.loiter_radius_m == pytest.approx(100.0)
    for kwargs, field in [({"airspeed_m_s": 0.0}, "airspeed_m_s"), ({"tau_s": -1.0}, "tau_s"),
                          ({"wind_enu_m_s": (1.0,)}, "wind_enu_m_s"),
                          ({"max_turn_rate_rad_s": float("nan")}, "max_turn_rate_rad_s")]:
        with pytest.raises(ProtocolError) as err:
            AircraftParams(**kwargs)
        assert err.value.path == field
    s = AircraftState(0, 0, 100, 0)
    assert step(s, AircraftCommand(0.1), 0.0, P) is s
    with pytest.raises(ProtocolError, match="dt_s"):
        step(s, AircraftCommand(0.1), -0.1, P)
    with pytest.raises(ProtocolError, match="turn_rate"):
        step(s, AircraftCommand(float("nan")), 0.1, P)
