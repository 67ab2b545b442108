"""The companion's PX4 offboard setpoints: the bank of a turn rate, and the TECS-like
energy hold flying relay-sitl's PX4 profile through 60 s of changing turn commands."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.autopilot.px4_offboard import EnergyHoldParams, OffboardController
from protocol.mavlink_commands import STANDARD_GRAVITY_M_S2, euler_from_quaternion, mavlink2
from protocol.params import SitlParams
from protocol.px4_offboard import OFFBOARD_CUSTOM_MODE, decode_attitude_target
from protocol.scenario import Origin
from protocol.telemetry import AircraftTelemetry
from sitl_sim.autopilot import AutopilotConfig, make_autopilot

M = mavlink2
ORIGIN = Origin(52.0, 4.36, 0.0)


def _wire(msg, mav):
    return M.MAVLink(None).parse_char(msg.pack(mav))


def fly(style="attitude", seed=0, duration_s=60.0, thrust_trim=None, wind=(0.0, 0.0)):
    """60 s in OFFBOARD on the stand-in, u drawn every 0.5 s from [-0.2, 0.2] rad/s,
    setpoints at 20 Hz from 10 Hz telemetry; the worst height and airspeed errors."""
    from protocol.mavlink_commands import set_message_interval

    rng = np.random.default_rng(seed)
    ap = make_autopilot(AutopilotConfig(1, ORIGIN, (0.0, 0.0, 100.0), 0.0, profile="px4",
                                        sitl=SitlParams(wind_enu_m_s=wind)))
    co, apm = M.MAVLink(None, 1, 191), M.MAVLink(None, 1, 1)
    for mid in (33, 30, 74):  # GLOBAL_POSITION_INT, ATTITUDE, VFR_HUD at 10 Hz
        ap.handle(_wire(set_message_interval(mid, 10.0, target_system=1), co))
    tel = AircraftTelemetry(ORIGIN, 1)
    ctl = OffboardController(100.0, 20.0, thrust_trim or ap.params["FW_THR_TRIM"])
    t, u, requested = 0.0, 0.0, False
    heights, speeds, modes = [], [], set()
    while t < duration_s + 2.0:
        for o in ap.advance(t):
            tel = tel.apply(_wire(o.msg, apm), t)
        if tel.pos_enu_m is not None and tel.airspeed_m_s is not None:
            if abs(t / 0.5 - round(t / 0.5)) < 1e-6:
                u = float(rng.uniform(-0.2, 0.2))
            d = ctl.demand(u, height_m=tel.pos_enu_m[2], climb_m_s=tel.vel_enu_m_s[2],
                           airspeed_m_s=tel.airspeed_m_s, pitch_rad=tel.pitch_rad, now_s=t)
            if style == "attitude":
                msg = ctl.attitude_message(d, 0.0, target_system=1, target_component=1,
                                           time_boot_ms=0)
            else:
                msg = ctl.rates_message(d, roll_rad=tel.roll_rad, pitch_rad=tel.pitch_rad,
                                        airspeed_m_s=tel.airspeed_m_s, target_system=1,
                                        target_component=1, time_boot_ms=0)
            ap.handle(_wire(msg, co))
            if not requested:
                ap.handle(_wire(M.MAVLink_set_mode_message(1, 1, OFFBOARD_CUSTOM_MODE), co))
                requested = True
        if t > 2.0:
            modes.add(ap.mode.name)
            heights.append(ap.state.z_m)
            speeds.append(ap.flight.airspeed_m_s if ap.flight is not None else math.nan)
        t = round(t + 0.05, 6)
    return modes, np.abs(np.array(heights) - 100.0).max(), np.abs(np.array(speeds) - 20.0).max()


@pytest.mark.parametrize("style, seed", [("attitude", 0), ("attitude", 1), ("body_rate", 0)])
def test_the_energy_hold_keeps_height_and_airspeed_over_60_s(style, seed):
    modes, dh, dv = fly(style, seed)
    assert modes == {"OFFBOARD"}
    assert dh <= 10.0 and dv <= 3.0, (dh, dv)
    assert dh <= 2.0 and dv <= 1.0, (dh, dv)  # what it does (measured 0.9-1.3 m, 0.35-0.46)


@pytest.mark.parametrize("kw", [{"thrust_trim": 0.6}, {"wind": (8.0, 0.0)}],
                         ids=["wrong-trim", "wind-8"])
def test_the_integrators_absorb_a_wrong_trim_and_wind(kw):
    modes, dh, dv = fly(**kw)
    assert modes == {"OFFBOARD"} and dh <= 10.0 and dv <= 3.0, (dh, dv)


@given(st.floats(-0.3, 0.3), st.floats(12.0, 30.0))
def test_the_bank_is_the_coordinated_turn_in_frd(u, v):
    ctl = OffboardController(100.0, v)
    d = ctl.demand(u, height_m=100.0, climb_m_s=0.0, airspeed_m_s=v, pitch_rad=0.02, now_s=0.0)
    want = math.atan(-v * u / STANDARD_GRAVITY_M_S2)  # ENU omega > 0 (left): roll < 0
    lim = EnergyHoldParams().roll_limit_rad
    assert d.roll_rad == pytest.approx(min(lim, max(-lim, want)), abs=1e-12)
    msg = _wire(ctl.attitude_message(d, 1.0, target_system=1, target_component=1,
                                     time_boot_ms=0), M.MAVLink(None, 1, 191))
    assert msg.type_mask == 7 and 0.0 <= msg.thrust <= 1.0
    sp = decode_attitude_target(msg)
    assert sp.kind == "attitude" and sp.thrust == pytest.approx(d.thrust, abs=1e-6)
    roll, pitch, yaw = euler_from_quaternion(tuple(msg.q))
    assert (roll, pitch, yaw) == pytest.approx((d.roll_rad, d.pitch_rad, 1.0), abs=1e-5)


def test_engaging_is_bumpless_and_level_flight_at_trim_needs_trim_thrust():
    ctl = OffboardController(100.0, 20.0, thrust_trim=0.3)
    d = ctl.demand(0.0, height_m=100.0, climb_m_s=0.0, airspeed_m_s=20.0, pitch_rad=0.05,
                   now_s=0.0)
    assert d.pitch_rad == pytest.approx(0.05) and d.thrust == pytest.approx(0.3)
    # Too low and too slow: more thrust, and the nose still goes up for the height.
    d = ctl.demand(0.0, height_m=90.0, climb_m_s=0.0, airspeed_m_s=20.0, pitch_rad=0.05,
                   now_s=0.05)
    assert d.thrust > 0.3 and d.pitch_rad > 0.05
    ctl.reset()
    d = ctl.demand(0.0, height_m=100.0, climb_m_s=0.0, airspeed_m_s=20.0, pitch_rad=-0.1,
                   now_s=1.0)
    assert d.pitch_rad == pytest.approx(-0.1)
    with pytest.raises(ValueError, match="thrust_trim"):
        ctl.set_thrust_trim(0.0)
    with pytest.raises(ValueError, match="k_h_1_s"):
        EnergyHoldParams(k_h_1_s=-1.0)
