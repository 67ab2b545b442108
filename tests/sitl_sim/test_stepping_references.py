"""The stand-in's per-step fast paths against their textbook references, bit for bit.

The physics and checks run at every physics step, so they hoist constants, cache what
the parameters decide and skip work whose answer is known. Each reference below is the
plain formulation (the code before those cuts); the fast path must give the very same
floats, booleans and messages, not merely close ones.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.airspace import Airspace, inside_point
from protocol.fence_items import fence_items
from protocol.mavlink_commands import mavlink2, param_set
from protocol.telemetry import wrap_pi
from sitl_sim.autopilot import offboard_flight as of
from sitl_sim.autopilot import streams
from sitl_sim.autopilot.aircraft import (
    AircraftCommand,
    AircraftParams,
    AircraftState,
    step,
)
from sitl_sim.autopilot.fence import CIRCLE, POLYGON
from tests.sitl_sim.test_autopilot import ORIGIN, Harness
from tests.sitl_sim.test_sitl_fence import upload

M = mavlink2
G = 9.80665
_GL_NODES, _GL_WEIGHTS = (tuple(float(v) for v in a) for a in np.polynomial.legendre.leggauss(5))


# -- aircraft.step ------------------------------------------------------------------------
def _reference_step(state, command, dt_s, params):
    """Eq. 18 with the lag, every node's heading evaluated afresh."""
    if state.on_ground or dt_s == 0.0:
        return state
    w_max = params.max_turn_rate_rad_s
    u = command.turn_rate_rad_s if command.motor_on else 0.0
    u = min(w_max, max(-w_max, u))
    tau, v = params.tau_s, params.airspeed_m_s
    omega0, psi0 = state.turn_rate_rad_s, state.heading_rad

    def heading_at(d, s):
        return psi0 + u * s - d * tau * math.expm1(-s / tau)

    omega1 = u + (omega0 - u) * math.exp(-dt_s / tau)
    psi1 = heading_at(omega0 - u, dt_s)
    d = omega0 - u
    if d == 0.0:
        half = 0.5 * u * dt_s
        length = dt_s if half == 0.0 else dt_s * math.sin(half) / half
        ax, ay = v * length * math.cos(psi0 + half), v * length * math.sin(psi0 + half)
    else:
        n = max(1, math.ceil(dt_s / 0.1))
        h = dt_s / n
        sx = sy = 0.0
        for k in range(n):
            mid = (k + 0.5) * h
            for node, weight in zip(_GL_NODES, _GL_WEIGHTS, strict=True):
                psi = heading_at(d, mid + 0.5 * h * node)
                sx += weight * math.cos(psi)
                sy += weight * math.sin(psi)
        ax, ay = 0.5 * h * v * sx, 0.5 * h * v * sy
    x1 = state.x_m + ax + params.wind_enu_m_s[0] * dt_s
    y1 = state.y_m + ay + params.wind_enu_m_s[1] * dt_s
    if command.motor_on:
        z_t = state.z_m if command.target_alt_m is None else float(command.target_alt_m)
        z, dt, tau_z, c_max = state.z_m, dt_s, params.altitude_tau_s, params.max_climb_rate_m_s
        e = z_t - z
        band = c_max * tau_z
        if abs(e) > band and dt <= (abs(e) - band) / c_max:
            z1, climb = z + math.copysign(c_max * dt, e), math.copysign(c_max, e)
        else:
            if abs(e) > band:
                dt -= (abs(e) - band) / c_max
                e = math.copysign(band, e)
            e_end = e * math.exp(-dt / tau_z)
            z1, climb = z_t - e_end, e_end / tau_z
    else:
        climb = -params.glide_sink_rate_m_s
        z1 = state.z_m + climb * dt_s
    if z1 <= 0.0:
        return AircraftState(x1, y1, 0.0, wrap_pi(psi1), 0.0, 0.0, 0.0, on_ground=True)
    return AircraftState(x1, y1, z1, wrap_pi(psi1), omega1, u, climb)


finite = st.floats(-1e3, 1e3, allow_nan=False)


@settings(max_examples=300, deadline=None)
@given(psi=st.floats(-math.pi, math.pi),
       omega=st.one_of(st.floats(-0.3, 0.3), st.sampled_from([0.0, 0.2, -0.2])),
       u=st.one_of(st.floats(-0.5, 0.5), st.sampled_from([0.0, 0.2, -0.2])),
       z=st.floats(0.5, 300.0), target=st.one_of(st.none(), st.floats(1.0, 400.0)),
       motor_on=st.booleans(), dt=st.sampled_from([0.02, 0.01, 0.05, 0.1, 0.25, 1.0 / 3]),
       tau=st.floats(0.05, 2.0), wind_e=st.floats(-10, 10), wind_n=st.floats(-10, 10),
       x=finite, y=finite, n=st.integers(1, 4))
def test_step_is_the_reference_step_to_the_bit(psi, omega, u, z, target, motor_on, dt, tau,
                                               wind_e, wind_n, x, y, n):
    params = AircraftParams(tau_s=tau, wind_enu_m_s=(wind_e, wind_n))
    fast = ref = AircraftState(x, y, z, psi, omega)
    command = AircraftCommand(u, target, motor_on)
    for _ in range(n):  # a few steps: the steady turn (omega = u) comes up too
        fast, ref = step(fast, command, dt, params), _reference_step(ref, command, dt, params)
        assert fast == ref


@pytest.mark.parametrize("omega", [0.2, -0.2, 0.0, 0.05])
def test_a_steady_turn_takes_the_closed_form_as_the_reference_does(omega):
    s = r = AircraftState(0.0, 0.0, 100.0, 0.3, omega)
    cmd = AircraftCommand(omega)  # omega0 == u: the sinc branch (u = 0: straight)
    for _ in range(500):
        s, r = step(s, cmd, 0.02, AircraftParams()), _reference_step(r, cmd, 0.02,
                                                                      AircraftParams())
        assert s == r and s.turn_rate_rad_s == omega


# -- offboard_flight.step --------------------------------------------------------------------
def _reference_substep(s, demand, h, p):
    """One explicit Euler substep of the point-mass model, as the module docstring writes it."""
    v = max(s.airspeed_m_s, 1.0)
    phi, theta, gamma, beta = s.roll_rad, s.pitch_rad, s.gamma_rad, s.sideslip_rad
    if isinstance(demand, of.AttitudeDemand):
        phi_cmd = min(max(demand.roll_rad, -p.roll_limit_rad), p.roll_limit_rad)
        theta_cmd = min(max(demand.pitch_rad, p.pitch_min_rad), p.pitch_max_rad)
        phi_dot = (phi_cmd - phi) / p.roll_tau_s
        theta_dot = (theta_cmd - theta) / p.pitch_tau_s
        thrust, yaw_dot, coordinated = demand.thrust, None, True
    else:
        pr = 0.0 if math.isnan(demand.roll_rate_rad_s) else demand.roll_rate_rad_s
        qr = 0.0 if math.isnan(demand.pitch_rate_rad_s) else demand.pitch_rate_rad_s
        rr = 0.0 if math.isnan(demand.yaw_rate_rad_s) else demand.yaw_rate_rad_s
        phi_dot = pr + (qr * math.sin(phi) + rr * math.cos(phi)) * math.tan(theta)
        theta_dot = qr * math.cos(phi) - rr * math.sin(phi)
        yaw_dot = (qr * math.sin(phi) + rr * math.cos(phi)) / math.cos(theta)
        thrust, coordinated = demand.thrust, False
    a = min(max(theta - gamma, -p.alpha_max_rad), p.alpha_max_rad)
    lift = G * (a / p.alpha_trim_rad) * (v / p.trim_airspeed_m_s) ** 2
    drag = p.trim_drag_m_s2 * (0.5 * (v / p.trim_airspeed_m_s) ** 2
                               + 0.5 * (lift / G) ** 2 * (p.trim_airspeed_m_s / v) ** 2
                               + p.sideslip_drag * beta * beta)
    v_dot = p.thrust_accel_m_s2 * min(max(thrust, 0.0), 1.0) - drag - G * math.sin(gamma)
    gamma_dot = (lift * math.cos(phi) - G * math.cos(gamma)) / v
    side = 0.0 if coordinated else p.side_force_m_s2 * beta
    chi_dot_ned = (lift * math.sin(phi) + side) / (v * max(math.cos(gamma), 0.1))
    beta_next = 0.0 if coordinated else wrap_pi(beta + (yaw_dot - chi_dot_ned) * h)
    vh = v * math.cos(gamma)
    x = s.x_m + (vh * math.cos(s.course_rad) + p.wind_enu_m_s[0]) * h
    y = s.y_m + (vh * math.sin(s.course_rad) + p.wind_enu_m_s[1]) * h
    z = s.z_m + v * math.sin(gamma) * h
    psi_dot = chi_dot_ned if coordinated else yaw_dot
    rates = (phi_dot - psi_dot * math.sin(theta),
             theta_dot * math.cos(phi) + psi_dot * math.sin(phi) * math.cos(theta),
             -theta_dot * math.sin(phi) + psi_dot * math.cos(phi) * math.cos(theta))
    if z <= 0.0:
        return s._replace(x_m=x, y_m=y, z_m=0.0, airspeed_m_s=0.0, gamma_rad=0.0,
                          rates=(0.0, 0.0, 0.0), course_rate_rad_s=0.0, on_ground=True)
    return of.FlightState(
        x, y, z, max(v + v_dot * h, 1.0),
        max(min(gamma + gamma_dot * h, math.pi / 2 - 0.01), -math.pi / 2 + 0.01),
        wrap_pi(s.course_rad - chi_dot_ned * h), wrap_pi(phi + phi_dot * h),
        max(min(theta + theta_dot * h, math.pi / 2 - 0.01), -math.pi / 2 + 0.01),
        beta_next, rates, -chi_dot_ned)


def _reference_flight_step(state, demand, dt_s, params):
    if state.on_ground or dt_s == 0.0:
        return state
    n = max(1, math.ceil(dt_s / 0.005 - 1e-9))
    s = state
    for _ in range(n):
        s = _reference_substep(s, demand, dt_s / n, params)
        if s.on_ground:
            break
    return s


rate = st.one_of(st.floats(-2.0, 2.0), st.just(math.nan))
demands = st.one_of(
    st.builds(of.AttitudeDemand, st.floats(-1.5, 1.5), st.floats(-1.0, 1.0),
              st.floats(-0.2, 1.2)),
    st.builds(of.RateDemand, rate, rate, rate, st.floats(0.0, 1.0)))


@settings(max_examples=300, deadline=None)
@given(demand=demands, z=st.floats(0.05, 200.0), v=st.floats(0.5, 40.0),
       gamma=st.floats(-1.2, 1.2), chi=st.floats(-math.pi, math.pi),
       phi=st.floats(-1.0, 1.0), theta=st.floats(-1.0, 1.0), beta=st.floats(-0.3, 0.3),
       dt=st.sampled_from([0.02, 0.005, 0.013, 0.1]), wind=st.floats(-8, 8),
       steps=st.integers(1, 5))
def test_flight_step_is_the_reference_substeps_to_the_bit(demand, z, v, gamma, chi, phi,
                                                          theta, beta, dt, wind, steps):
    params = of.FlightParams(wind_enu_m_s=(wind, -wind))
    fast = ref = of.FlightState(1.0, 2.0, z, v, gamma, chi, phi, theta, beta)
    for _ in range(steps):
        fast = of.step(fast, demand, dt, params)
        ref = _reference_flight_step(ref, demand, dt, params)
        assert repr(fast) == repr(ref)  # repr: NaN-safe, and every float to the bit


def test_a_dive_lands_as_the_reference_lands():
    s = r = of.FlightState(0.0, 0.0, 3.0, 20.0, -0.5, 0.2, 0.3, -0.4)
    demand, p = of.AttitudeDemand(0.3, -0.5, 0.0), of.FlightParams()
    for _ in range(20):
        s, r = of.step(s, demand, 0.02, p), _reference_flight_step(r, demand, 0.02, p)
        assert s == r
    assert s.on_ground and s.z_m == 0.0


# -- Geofence.polygon_breached --------------------------------------------------------------
SQUARE = ((-300.0, -300.0), (300.0, -300.0), (300.0, 300.0), (-300.0, 300.0))
NO_FLY = ((100.0, 100.0), (200.0, 100.0), (200.0, 200.0), (100.0, 200.0))
CONCAVE = ((0.0, 0.0), (400.0, 0.0), (400.0, 400.0), (200.0, 100.0), (0.0, 400.0))


def _reference_breached(rings, x, y, union):
    if any(inside_point(r, x, y) for inc, r in rings if not inc):
        return True
    incl = [inside_point(r, x, y) for inc, r in rings if inc]
    return bool(incl) and not (any(incl) if union else all(incl))


@pytest.mark.parametrize("union", [False, True])
@pytest.mark.parametrize("airspaces", [
    [Airspace(keep_in_m=SQUARE, no_fly_m=(NO_FLY,))],
    [Airspace(keep_in_m=CONCAVE)],
    [Airspace(keep_in_m=SQUARE, no_fly_m=(NO_FLY,)), Airspace(keep_in_m=CONCAVE)],
    [Airspace(no_fly_m=(NO_FLY, CONCAVE))],
])
def test_the_kept_answer_is_the_fresh_answer_along_any_path(airspaces, union):
    h = Harness()
    upload(h, tuple(item for a in airspaces for item in fence_items(a, ORIGIN)))
    f = h.ap.fence
    rings = f._rings()  # the stored polygons in ENU, as the fence tests them
    rng = np.random.default_rng(7)
    # Random walks of 0.4 m steps (20 m/s at 50 Hz), of tiny ones about the edges and of
    # long jumps, then the vertices and points on and just off the edges.
    points = []
    for scale, n in ((0.4, 4000), (1e-4, 2000), (30.0, 2000)):
        p = rng.uniform(-450, 450, 2)
        for _ in range(n):
            p = p + rng.normal(0.0, scale, 2)
            points.append((float(p[0]), float(p[1])))
    for _, ring in rings:
        for (ax, ay), (bx, by) in zip(ring, ring[1:] + ring[:1], strict=True):
            mx, my = 0.5 * (ax + bx), 0.5 * (ay + by)
            points += [(ax, ay), (mx, my), (ax + 1e-12, ay), (mx, my - 1e-9), (mx + 5e-4, my)]
    kept = 0
    for x, y in points:
        before = f._answer
        assert f.polygon_breached((x, y, 100.0), union) == \
            _reference_breached(rings, x, y, union), (x, y)
        kept += f._answer is before
    assert kept > len(points) // 2  # the shortcut does run


def test_a_new_fence_drops_the_kept_answer():
    h = Harness()
    f = h.ap.fence
    upload(h, fence_items(Airspace(keep_in_m=SQUARE, no_fly_m=(NO_FLY,)), ORIGIN))
    assert f.polygon_breached((150.0, 150.0, 100.0))  # in the no-fly zone
    assert f._answer is not None
    upload(h, fence_items(Airspace(keep_in_m=SQUARE), ORIGIN))  # the zone is gone
    assert not f.polygon_breached((150.0, 150.0, 100.0))


# -- the parameter caches ----------------------------------------------------------------------
def test_the_table_version_counts_accepted_sets_only():
    h = Harness()
    v0 = h.ap.params.version
    assert not h.ap.params.set("FENCE_ENABLE", 7).accepted  # out of range
    assert h.ap.params.set("NO_SUCH_PARAM", 1) is None
    assert h.ap.params.version == v0
    assert h.ap.params.set("FENCE_ENABLE", 1).accepted
    assert h.ap.params.version == v0 + 1


def test_fence_limits_follow_every_parameter_change_at_once():
    h = Harness()
    h.advance(0.1)
    before = h.ap._fence_limits()
    assert h.ap._fence_limits() is before  # cached while nothing changes
    h.send(param_set("FENCE_ENABLE", 1, target_system=1))
    h.send(param_set("FENCE_TYPE", CIRCLE | POLYGON, target_system=1))
    lim = h.ap._fence_limits()
    assert lim.polygons and lim.alt_max_m is None and lim.radius_m is not None
    h.advance(2.0)
    assert not h.ap.fence.breaches  # some 40 m from home, inside FENCE_RADIUS
    assert h.ap.params.set("FENCE_RADIUS", 30.0).accepted  # directly, not by PARAM_SET
    assert h.ap._fence_limits().radius_m == 30.0
    h.advance(2.02)  # the very next step checks the 30 m circle
    assert h.ap.fence.breaches == CIRCLE and h.ap.fence.breach_time_s == pytest.approx(2.02)


def test_px4_flight_params_follow_a_parameter_change():
    h = Harness(profile="px4")
    p0 = h.ap.flight_params()
    assert h.ap.flight_params() is p0
    h.send(param_set("FW_R_TC", 0.7, target_system=1))
    assert h.ap.flight_params().roll_tau_s == pytest.approx(0.7)
    h.send(param_set("SIM_WIND_SPD", 5.0, target_system=1))  # the wind, through the aircraft
    assert math.hypot(*h.ap.flight_params().wind_enu_m_s) == pytest.approx(5.0)


# -- StreamSchedule.due ------------------------------------------------------------------------
def _reference_due(intervals, next_s, now_s):
    out = []
    for mid, interval in intervals.items():
        if interval is None or now_s + 1e-9 < next_s[mid]:
            continue
        out.append(mid)
        nxt = next_s[mid] + interval
        next_s[mid] = nxt if nxt + 1e-9 > now_s else now_s + interval
    return out


def test_due_is_the_reference_schedule_under_interval_changes():
    rng = np.random.default_rng(3)
    sched = streams.StreamSchedule(0.0)
    intervals = {mid: 1.0 / hz for mid, hz in streams.DEFAULT_RATES_HZ.items()}
    next_s = dict.fromkeys(intervals, 0.0)
    mids = list(intervals)
    for k in range(1, 20000):
        now = k / 50.0 + (0.5 if k > 15000 else 0.0)  # and one stall
        if rng.random() < 0.01:
            mid = mids[rng.integers(len(mids))]
            interval = None if rng.random() < 0.3 else float(rng.choice([0.01, 0.1, 0.3, 2.0]))
            sched.set_interval(mid, interval, now)
            intervals[mid], next_s[mid] = interval, now
        assert sched.due(now) == _reference_due(intervals, next_s, now)
