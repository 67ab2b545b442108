"""Telemetry decoding: heading conventions, ENU position, turn rate, modes, bad values."""

import math

import pymap3d
import pytest
from hypothesis import given
from hypothesis import strategies as st

from protocol.errors import MessageError
from protocol.mavlink_commands import PlaneMode, mavlink2
from protocol.scenario import Origin
from protocol.telemetry import (
    AircraftTelemetry,
    compass_cdeg_from_enu_heading,
    enu_heading_from_compass_cdeg,
    enu_heading_from_ned_yaw,
    heading_rate_from_body_rates,
    ned_yaw_from_enu_heading,
    wrap_pi,
)

M = mavlink2
ORIGIN = Origin(52.0, 4.36, 0.0)


def wire(msg, src_system=1, src_component=1):
    sender = M.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
    return M.MAVLink(None).parse_char(msg.pack(sender))


def fresh(system_id=1):
    return AircraftTelemetry(origin=ORIGIN, system_id=system_id)


def gpi(lat, lon, alt_m, vx=0, vy=0, vz=0, hdg=65535, rel_mm=0, t_ms=1000):
    return wire(M.MAVLink_global_position_int_message(
        t_ms, int(round(lat * 1e7)), int(round(lon * 1e7)), int(round(alt_m * 1000)), rel_mm,
        vx, vy, vz, hdg))


def att(roll=0.0, pitch=0.0, yaw=0.0, p=0.0, q=0.0, r=0.0, t_ms=1000):
    return wire(M.MAVLink_attitude_message(t_ms, roll, pitch, yaw, p, q, r))


# -- heading conventions ---------------------------------------------------------------
@pytest.mark.parametrize("enu, ned_yaw, cdeg", [
    (0.0, math.pi / 2, 9000),  # east
    (math.pi / 2, 0.0, 0),  # north
    (math.pi, -math.pi / 2, 27000),  # west
    (-math.pi / 2, math.pi, 18000),  # south
    (math.pi / 4, math.pi / 4, 4500),  # north-east
    (-3 * math.pi / 4, -3 * math.pi / 4 + 2 * math.pi, 22500),  # south-west
])
def test_cardinal_headings(enu, ned_yaw, cdeg):
    assert math.remainder(ned_yaw_from_enu_heading(enu) - ned_yaw, 2 * math.pi) == \
        pytest.approx(0.0, abs=1e-12)
    assert compass_cdeg_from_enu_heading(enu) == cdeg
    assert math.remainder(enu_heading_from_compass_cdeg(cdeg) - enu, 2 * math.pi) == \
        pytest.approx(0.0, abs=1e-12)


@given(st.floats(-50.0, 50.0))
def test_heading_conversions_are_inverse_and_wrapped(psi):
    yaw = ned_yaw_from_enu_heading(psi)
    assert -math.pi < yaw <= math.pi
    back = enu_heading_from_ned_yaw(yaw)
    assert -math.pi < back <= math.pi
    assert math.remainder(back - psi, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)
    assert 0 <= compass_cdeg_from_enu_heading(psi) < 36000


def test_wrap_pi_range_edges():
    assert wrap_pi(math.pi) == math.pi and wrap_pi(-math.pi) == math.pi
    assert wrap_pi(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_pi(2 * math.pi) == 0.0


def test_counter_clockwise_turn_is_positive_and_clockwise_yaw_rate_negative():
    # Level right turn (yaw rate +0.1 rad/s clockwise) is omega = -0.1 in ENU.
    t = fresh().apply(att(yaw=0.3, r=0.1), 1.0)
    assert t.turn_rate_rad_s == pytest.approx(-0.1)
    assert t.heading_rad == pytest.approx(math.pi / 2 - 0.3)


@given(st.floats(-1.0, 1.0), st.floats(-1.2, 1.2), st.floats(-0.4, 0.4),
       st.floats(-1.0, 1.0))
def test_turn_rate_inverts_euler_kinematics(phi, psi_dot, theta, theta_dot):
    # Body rates of Euler rates (phi_dot = 0): q = theta_dot cos(phi) + psi_dot sin(phi)
    # cos(theta), r = -theta_dot sin(phi) + psi_dot cos(phi) cos(theta).
    q = theta_dot * math.cos(phi) + psi_dot * math.sin(phi) * math.cos(theta)
    r = -theta_dot * math.sin(phi) + psi_dot * math.cos(phi) * math.cos(theta)
    assert heading_rate_from_body_rates(phi, theta, q, r) == pytest.approx(psi_dot, abs=1e-12)


def test_coordinated_turn_decodes_to_heading_rate_not_yaw_gyro():
    psi_dot, phi = 0.2, 0.387  # ~22 deg of bank at 20 m/s
    t = fresh().apply(att(roll=phi, q=psi_dot * math.sin(phi), r=psi_dot * math.cos(phi)), 0.0)
    assert t.turn_rate_rad_s == pytest.approx(-psi_dot, abs=1e-7)
    with pytest.raises(MessageError, match="ATTITUDE.pitch"):
        fresh().apply(att(pitch=math.pi / 2, r=0.1), 0.0)


# -- position --------------------------------------------------------------------------
@given(st.floats(-2000, 2000), st.floats(-2000, 2000), st.floats(1, 500))
def test_global_position_becomes_enu_about_the_origin(e, n, u):
    lat, lon, alt = pymap3d.enu2geodetic(e, n, u, ORIGIN.lat_deg, ORIGIN.lon_deg, ORIGIN.alt_m)
    t = fresh().apply(gpi(lat, lon, alt, rel_mm=int(u * 1000)), 5.0)
    # degE7 and mm quantisation: 1.1 cm of latitude, 0.7 cm of longitude at 52 N.
    assert t.pos_enu_m == pytest.approx((e, n, u), abs=0.02)
    assert t.alt_msl_m == pytest.approx(alt, abs=1e-3)
    assert t.alt_rel_home_m == pytest.approx(u, abs=1e-3)
    assert t.position_stamp_s == 5.0 and t.position_time_boot_ms == 1000


def test_ned_velocity_becomes_enu():
    t = fresh().apply(gpi(52.0, 4.36, 100, vx=1000, vy=-300, vz=200), 0.0)
    assert t.vel_enu_m_s == pytest.approx((-3.0, 10.0, -2.0))
    assert t.ground_speed_m_s == pytest.approx(math.hypot(3, 10))
    assert t.course_rad == pytest.approx(math.atan2(10.0, -3.0))


def test_heading_from_hdg_only_until_attitude_arrives():
    t = fresh().apply(gpi(52.0, 4.36, 100, hdg=9000), 0.0)
    assert t.heading_rad == pytest.approx(0.0, abs=1e-12) and t.heading_source == \
        "GLOBAL_POSITION_INT"
    t = t.apply(att(yaw=0.0), 0.1)  # north
    assert t.heading_rad == pytest.approx(math.pi / 2) and t.heading_source == "ATTITUDE"
    t = t.apply(gpi(52.0, 4.36, 100, hdg=18000), 0.2)  # hdg no longer overrides
    assert t.heading_rad == pytest.approx(math.pi / 2)
    assert fresh().apply(gpi(52.0, 4.36, 100), 0.0).heading_rad is None  # 65535: unknown


@pytest.mark.parametrize("msg, where", [
    (lambda: gpi(91.0, 4.36, 100), "GLOBAL_POSITION_INT.lat"),
    (lambda: gpi(52.0, 181.0, 100), "GLOBAL_POSITION_INT.lon"),
    (lambda: gpi(52.0, 4.36, 100, hdg=36000), "GLOBAL_POSITION_INT.hdg"),
    (lambda: att(roll=float("nan")), "ATTITUDE.roll"),
    (lambda: att(r=float("inf")), "ATTITUDE.yawspeed"),
    (lambda: wire(M.MAVLink_vfr_hud_message(float("nan"), 20.0, 90, 50, 100.0, 0.0)),
     "VFR_HUD.airspeed"),
])
def test_bad_values_raise_and_leave_the_snapshot_valid(msg, where):
    good = fresh().apply(att(yaw=1.0), 0.0)
    with pytest.raises(MessageError) as err:
        good.apply(msg(), 1.0)
    assert err.value.path == where
    assert good.heading_rad == pytest.approx(math.pi / 2 - 1.0)  # unchanged, still usable


# -- heartbeat, other systems, VFR_HUD -------------------------------------------------
def test_heartbeat_gives_mode_armed_and_time():
    hb = wire(M.MAVLink_heartbeat_message(
        M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
        M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED, 15,
        M.MAV_STATE_ACTIVE, 3))
    t = fresh()
    assert t.heartbeat_age_s(3.0) == math.inf and not t.ready
    t = t.apply(hb, 2.5)
    assert (t.mode_number, t.mode_name, t.armed, t.guided) == (15, "GUIDED", True, True)
    assert t.last_heartbeat_s == 2.5 and t.heartbeat_age_s(3.0) == pytest.approx(0.5)
    assert t.vehicle_type == M.MAV_TYPE_FIXED_WING
    disarmed = wire(M.MAVLink_heartbeat_message(
        1, 3, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, int(PlaneMode.LOITER), 4, 3))
    t = t.apply(disarmed, 3.0)
    assert (t.mode_name, t.armed, t.guided) == ("LOITER", False, False)
    odd = wire(M.MAVLink_heartbeat_message(1, 3, 1, 77, 4, 3))
    assert t.apply(odd, 4.0).mode_name == "MODE_77"


def test_messages_of_other_systems_and_companion_heartbeats_are_ignored():
    t = fresh(system_id=1)
    other = wire(M.MAVLink_attitude_message(0, 0, 0, 1.0, 0, 0, 0), src_system=2)
    assert t.apply(other, 0.0) is t
    other_comp = wire(M.MAVLink_attitude_message(0, 0, 0, 1.0, 0, 0, 0), src_component=191)
    assert t.apply(other_comp, 0.0) is t
    companion = wire(M.MAVLink_heartbeat_message(
        M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3))
    assert t.apply(companion, 0.0).last_heartbeat_s is None
    unrelated = wire(M.MAVLink_sys_status_message(0, 0, 0, 0, 0, -1, -1, 0, 0, 0, 0, 0, 0,
                                                  0, 0, 0))
    assert t.apply(unrelated, 0.0) is t


def test_vfr_hud_and_apply_is_pure():
    t0 = fresh()
    t1 = t0.apply(wire(M.MAVLink_vfr_hud_message(20.5, 19.0, 90, 50, 100.0, -1.5)), 1.0)
    assert (t1.airspeed_m_s, t1.ground_speed_m_s, t1.climb_m_s) == (20.5, 19.0, -1.5)
    assert t0.airspeed_m_s is None  # the original snapshot is untouched


def test_ready_needs_heartbeat_position_and_heading():
    hb = wire(M.MAVLink_heartbeat_message(1, 3, 1, 12, 4, 3))
    t = fresh().apply(hb, 0.0).apply(gpi(52.0, 4.36, 100), 0.0)
    assert not t.ready
    assert t.apply(att(), 0.0).ready
