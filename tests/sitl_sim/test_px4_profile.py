"""The PX4 fixed-wing profile of the stand-in, in process, over the wire format."""

import math
import struct

import numpy as np
import pytest

from protocol.fence_items import fence_items
from protocol.mavlink_commands import (
    body_rate_command,
    mavlink2,
    param_request_list,
    param_set,
)
from protocol.px4_offboard import (
    OFFBOARD_CUSTOM_MODE,
    PX4_MODES,
    attitude_setpoint,
    main_sub_mode,
    px4_mode_name,
    rates_setpoint,
)
from sitl_sim.autopilot import AircraftParams, Px4Mode
from sitl_sim.autopilot import offboard_flight as of
from tests.sitl_sim.test_autopilot import ORIGIN, Harness
from tests.sitl_sim.test_sitl_fence import upload

M = mavlink2
G = 9.80665


def px4(**config):
    return Harness(profile="px4", **config)


def offboard_request():
    return M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                      OFFBOARD_CUSTOM_MODE)


def level(thrust=2.0 / 7.0, roll=0.0, pitch=0.07):
    return attitude_setpoint(roll, pitch, 0.0, thrust, target_system=1)


def stream(h, until_s, make, every_s=0.04):
    """Setpoints at 25 Hz (``make`` called each time) until ``until_s``; the time of the
    last one. ``every_s`` is a multiple of the 20 ms physics step."""
    last = None
    while h.ap.now_s < until_s - 1e-9:
        h.send(make())
        last = h.ap.now_s
        h.advance(h.ap.now_s + every_s)
    return last


def engage(h, make=level):
    h.advance(1.0)
    h.send(make())
    (ack,) = h.send(offboard_request())
    assert ack.command == M.MAV_CMD_DO_SET_MODE and ack.result == M.MAV_RESULT_ACCEPTED
    assert h.ap.mode == Px4Mode.OFFBOARD


def test_px4_custom_modes_pack_main_and_sub_mode():
    assert OFFBOARD_CUSTOM_MODE == 6 << 16 == 393216
    assert main_sub_mode(PX4_MODES["AUTO_LOITER"]) == (4, 3)
    assert main_sub_mode(PX4_MODES["AUTO_RTL"]) == (4, 5)
    assert px4_mode_name(393216) == "OFFBOARD" and px4_mode_name(7) == "MODE_7"


def test_heartbeat_says_px4_fixed_wing_in_hold():
    h = px4()
    h.advance(1.0)
    hb = h.of_type("HEARTBEAT")[-1]
    assert (hb.type, hb.autopilot) == (M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_PX4)
    assert hb.custom_mode == PX4_MODES["AUTO_LOITER"]
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.base_mode & M.MAV_MODE_FLAG_AUTO_ENABLED
    assert h.of_type("WIND") == []  # no ardupilotmega WIND from PX4


def test_offboard_needs_the_setpoint_stream_first():
    h = px4()
    h.advance(1.0)
    (ack,) = h.send(offboard_request())
    assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED and h.ap.mode == Px4Mode.AUTO_LOITER
    for name in ("POSCTL", "ALTCTL", "MANUAL", "STABILIZED", "AUTO_MISSION"):  # need RC / mission
        (ack,) = h.send(M.MAVLink_set_mode_message(1, 1, PX4_MODES[name]))
        assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED, name
    engage(h)


@pytest.mark.parametrize("omega", [0.1, -0.15])
def test_attitude_and_thrust_turn_at_g_tan_phi_over_v(omega):
    h = px4()
    phi = math.atan(-20.0 * omega / G)  # NED roll of a coordinated turn (a left turn rolls left)
    engage(h)
    stream(h, 25.0, lambda: level(thrust=0.3, roll=phi, pitch=0.075))
    f = h.ap.flight
    assert f.roll_rad == pytest.approx(phi, abs=1e-4)
    assert f.course_rate_rad_s == pytest.approx(-G * math.tan(phi) / f.airspeed_m_s, rel=1e-3)
    assert h.tel.turn_rate_rad_s == pytest.approx(f.course_rate_rad_s, rel=1e-2)


def test_zero_thrust_sinks_and_slows():
    h = px4()
    engage(h)
    stream(h, 21.0, lambda: level(thrust=0.0))
    f = h.ap.flight
    assert f.airspeed_m_s < 14.0 and h.ap.state.z_m < 100.0 - 20.0
    assert h.tel.climb_m_s < -1.0 and h.of_type("VFR_HUD")[-1].airspeed < 14.0


@pytest.mark.parametrize("release", ["main", "1.16"])
def test_the_naive_body_rate_command_does_not_fly(release):
    """type_mask 192, rates (0, 0, -omega), no thrust: after PR #27627 PX4 takes no setpoint
    at all, so OFFBOARD is refused; v1.16 takes it with thrust 0 and glides down."""
    h = px4(release=release)
    h.advance(1.0)
    h.send(body_rate_command(0.1, target_system=1))
    (ack,) = h.send(offboard_request())
    if release == "main":
        assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED
        assert h.ap.counters.turn_commands == 0 and h.ap.counters.ignored == 1
        return
    assert ack.result == M.MAV_RESULT_ACCEPTED
    z0 = h.ap.state.z_m
    stream(h, 21.0, lambda: body_rate_command(0.1, target_system=1))
    lost = z0 - h.ap.state.z_m
    print(f"\nPX4 1.16, naive command: {lost:.1f} m lost in 20 s, airspeed "
          f"{h.ap.flight.airspeed_m_s:.1f} m/s, turn {h.ap.flight.course_rate_rad_s:+.3f} rad/s")
    assert lost > 20.0 and h.ap.mode == Px4Mode.OFFBOARD


def test_main_leaves_offboard_when_the_thrust_goes():
    h = px4()
    engage(h)
    t_last = stream(h, 5.0, level)
    stream(h, 8.0, lambda: body_rate_command(0.1, target_system=1))  # ignored: no signal
    assert h.ap.mode == Px4Mode.AUTO_RTL  # COM_OBL_RC_ACT 0 needs RC: NAV_RCL_ACT 2, Return
    t_left = next(t for t, _, m in h.log if m.get_type() == "HEARTBEAT" and t > 5.0
                  and m.custom_mode == PX4_MODES["AUTO_RTL"])
    assert t_left == pytest.approx(t_last + 1.0 + 0.02, abs=1e-6)


@pytest.mark.parametrize("act, mode", [(0, "AUTO_RTL"), (3, "AUTO_RTL"), (5, "AUTO_LOITER")])
def test_offboard_is_lost_com_of_loss_t_after_the_setpoints_stop(act, mode):
    h = px4()
    h.send(param_set("COM_OBL_RC_ACT", struct.unpack("<f", struct.pack("<i", act))[0],
                     target_system=1, param_type=M.MAV_PARAM_TYPE_INT32))
    assert h.ap.params["COM_OBL_RC_ACT"] == act
    engage(h)
    t_last = stream(h, 4.0, level)
    h.advance(t_last + 1.0)  # COM_OF_LOSS_T = 1 s: still OFFBOARD
    assert h.ap.mode == Px4Mode.OFFBOARD
    h.advance(t_last + 1.02)
    assert h.ap.mode.name == mode
    h.advance(t_last + 1.04)
    assert h.ap.flight is None  # TECS flies again
    assert "offboard lost" in h.of_type("STATUSTEXT")[-1].text


def test_position_setpoint_loiter():
    h = px4()
    h.advance(1.0)
    loiter = M.MAVLink_set_position_target_local_ned_message(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, 12288, 400.0, 300.0, -120.0, 0, 0, 0, 0, 0, 0, 0, 0)
    h.send(loiter)
    (ack,) = h.send(offboard_request())
    assert ack.result == M.MAV_RESULT_ACCEPTED
    stream(h, 200.0, lambda: loiter, every_s=0.2)
    centre = (h.ap.home_enu_m[0] + 300.0, h.ap.home_enu_m[1] + 400.0)  # NED x north, y east
    d = math.hypot(h.ap.state.x_m - centre[0], h.ap.state.y_m - centre[1])
    assert d == pytest.approx(h.ap.params["NAV_LOITER_RAD"], abs=1.0)
    assert h.ap.state.z_m == pytest.approx(120.0, abs=0.5)


def test_rates_with_thrust_are_flown_through_the_euler_kinematics():
    h = px4()
    engage(h, make=lambda: rates_setpoint(0.1, 0.0, 0.0, 0.3, target_system=1))
    h.advance(h.ap.now_s + 0.02)
    phi0 = h.ap.flight.roll_rad  # the loiter's bank when OFFBOARD began
    t0 = h.ap.now_s
    stream(h, t0 + 2.0, lambda: rates_setpoint(0.1, 0.0, 0.0, 0.3, target_system=1),
           every_s=0.02)
    assert h.ap.flight.roll_rad - phi0 == pytest.approx(0.2, abs=0.01)  # 0.1 rad/s for 2 s


def test_px4_parameters_and_their_bytewise_integers():
    h = px4()
    values = {v.param_id: v for v in h.send(param_request_list(target_system=1))}
    assert values["COM_OF_LOSS_T"].param_value == 1.0
    act = values["COM_OBL_RC_ACT"]
    assert act.param_type == M.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", act.param_value))[0] == 0
    gf = values["GF_ACTION"]
    assert struct.unpack("<i", struct.pack("<f", gf.param_value))[0] == 2
    sysid = values["MAV_SYS_ID"]
    assert struct.unpack("<i", struct.pack("<f", sysid.param_value))[0] == 1
    assert "GUIDED_TIMEOUT" not in values and "FS_GCS_ENABL" not in values


def test_px4_geofence_holds_on_a_breach():
    from protocol.airspace import Airspace

    h = px4(start_heading_rad=0.0)
    keep_in = ((-150.0, -250.0), (150.0, -250.0), (150.0, 50.0), (-150.0, 50.0))
    upload(h, fence_items(Airspace(keep_in_m=keep_in), ORIGIN))
    engage(h)
    stream(h, 20.0, level)  # straight east out of it
    assert h.ap.mode == Px4Mode.AUTO_LOITER  # GF_ACTION 2: Hold
    assert "Geofence violation" in [m.text for m in h.of_type("STATUSTEXT")]
    st = next(m for m in h.of_type("FENCE_STATUS") if m.breach_status)
    assert st.breach_type == M.FENCE_BREACH_BOUNDARY


def test_offboard_flight_model_trim_and_conversions():
    p = of.FlightParams()
    s = of.FlightState(0, 0, 100, 20.0, 0.0, 0.5, 0.0, p.alpha_trim_rad)
    s1 = of.step(s, of.AttitudeDemand(0.0, p.alpha_trim_rad, p.thrust_trim), 10.0, p)
    assert (s1.airspeed_m_s, s1.z_m, s1.course_rad) == pytest.approx((20.0, 100.0, 0.5),
                                                                     abs=1e-6)
    full = of.step(s, of.AttitudeDemand(0.0, 0.3, 1.0), 30.0, p)
    assert full.z_m > 100.0 + 50.0  # full thrust climbs
    k = of.to_kinematic(s1)
    back = of.from_kinematic(k, AircraftParams(), p)
    assert back.pitch_rad == pytest.approx(p.alpha_trim_rad) and back.gamma_rad == 0.0
    assert np.isclose(back.course_rad, 0.5)
