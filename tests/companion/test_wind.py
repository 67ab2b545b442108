"""Wind: the autopilot's WIND decoded, the wind-triangle estimate, the model's drift
against the SITL aircraft's, and stale peers flown on from their state."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from companion.control.fixed_wing import advance, propagate
from companion.control.wind import WindEstimator
from companion.core import circle_track
from protocol.mavlink_commands import mavlink2
from protocol.messages import UavState
from protocol.params import FleetParams
from protocol.scenario import Origin
from protocol.telemetry import AircraftTelemetry
from sitl_sim.autopilot.aircraft import AircraftCommand, AircraftParams, AircraftState, step

M = mavlink2
FLEET = FleetParams()


def wire(msg):
    sender = M.MAVLink(None, srcSystem=1, srcComponent=1)
    return M.MAVLink(None).parse_char(msg.pack(sender))


@pytest.mark.parametrize("direction_deg, want", [
    (0.0, (0.0, -10.0)),     # from the north: blows towards the south
    (90.0, (-10.0, 0.0)),    # from the east: towards the west
    (270.0, (10.0, 0.0)),    # from the west: towards the east
])
def test_wind_message_is_where_the_wind_comes_from(direction_deg, want):
    t = AircraftTelemetry(Origin(52.0, 4.36), 1).apply(
        wire(M.MAVLink_wind_message(direction_deg, 10.0, 0.0)), 5.0)
    assert t.wind_enu_m_s == pytest.approx(want, abs=1e-5) and t.wind_stamp_s == 5.0


def test_the_autopilots_wind_wins_while_fresh_then_the_triangle():
    est = WindEstimator()
    t = AircraftTelemetry(Origin(52.0, 4.36), 1)
    wind = (6.0, -2.0)
    for k in range(200):  # 20 s of 10 Hz telemetry, flying a circle
        psi = 0.2 * 0.1 * k
        t = replace(t, position_stamp_s=0.1 * k, airspeed_m_s=20.0, heading_rad=psi,
                    vel_enu_m_s=(20 * math.cos(psi) + wind[0], 20 * math.sin(psi) + wind[1], 0))
        est.observe(t)
    assert est.wind_enu_m_s(t, 20.0) == pytest.approx(wind, abs=1e-9)
    assert est.source == "triangle"
    t = replace(t, wind_enu_m_s=(1.0, 1.0), wind_stamp_s=19.0)
    assert est.wind_enu_m_s(t, 20.0) == (1.0, 1.0) and est.source == "autopilot"
    assert est.wind_enu_m_s(t, 30.0) == pytest.approx(wind) and est.source == "triangle"


def test_a_wild_sample_is_dropped():
    est = WindEstimator()
    t = replace(AircraftTelemetry(Origin(52.0, 4.36), 1), position_stamp_s=1.0,
                airspeed_m_s=0.0, heading_rad=0.0, vel_enu_m_s=(90.0, 0.0, 0.0))
    est.observe(t)
    assert est.wind_enu_m_s(t, 1.0) == (0.0, 0.0) and est.source == "none"


def test_the_planners_drift_is_the_sitl_aircrafts():
    wind = (8.0, -3.0)
    params = AircraftParams.from_fleet(FLEET, wind)
    state = AircraftState(0.0, 0.0, 100.0, 0.3, 0.0)
    s = np.array([0.0, 0.0, 0.3, 0.0])
    for u in (0.2, 0.2, -0.1, 0.0, 0.1):
        for _ in range(25):  # 50 Hz physics over 0.5 s
            state = step(state, AircraftCommand(u), 0.02, params)
        s = advance(s, u, 0.5, FLEET, wind)
        assert math.hypot(state.x_m - s[0], state.y_m - s[1]) < 1e-4  # quadrature error only
    still = propagate(np.array([0.0, 0.0, 0.3, 0.0]), np.full(5, 0.1), [4.0] * 5, FLEET)
    windy = propagate(np.array([0.0, 0.0, 0.3, 0.0]), np.full(5, 0.1), [4.0] * 5, FLEET, wind)
    np.testing.assert_allclose(windy[:, :2] - still[:, :2],
                               np.outer(np.arange(6) * 4.0, wind), atol=1e-9)


@pytest.mark.parametrize("omega", [0.0, 0.15, -0.2])
def test_a_stale_peer_flies_on_along_its_circle(omega):
    st = UavState(uav_id=2, position_m=(10.0, -5.0, 100.0), heading_rad=0.7,
                  turn_rate_rad_s=omega, speed_m_s=20.0, mode="GUIDED", seq=1, stamp_s=50.0)
    tr = circle_track(st, 50.0, 70.0)
    want = propagate(np.array([10.0, -5.0, 0.7, omega]), np.full(20, omega), [1.0] * 20,
                     FLEET)
    np.testing.assert_allclose(tr.positions_m[:, :2], want[:, :2], atol=1e-6)
    assert np.all(tr.positions_m[:, 2] == 100.0) and tr.times_s[-1] == 70.0
