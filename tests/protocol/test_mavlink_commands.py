"""MAVLink command helpers: turn-command encoders/decoder, ArduPlane's mask rule, modes."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from protocol.errors import MessageError, ProtocolError
from protocol.mavlink_commands import (
    BANK_TYPE_MASK,
    BODY_RATE_TYPE_MASK,
    FORCE_ARM_DISARM_MAGIC,
    STANDARD_GRAVITY_M_S2,
    PlaneMode,
    arm_disarm,
    bank_angle_rad,
    bank_command,
    body_rate_command,
    companion_heartbeat,
    decode_turn_command,
    decode_turn_fields,
    do_set_mode,
    euler_from_quaternion,
    mavlink2,
    mode_name,
    mode_number,
    param_request_list,
    param_request_read,
    param_set,
    quaternion_from_euler,
    request_message,
    set_message_interval,
    set_mode,
    turn_rate_from_bank_rad_s,
)

G = 9.80665


def wire(msg, src_system=250, src_component=191):
    """Pack ``msg`` as MAVLink 2 bytes and parse it back, as a receiver would."""
    sender = mavlink2.MAVLink(None, srcSystem=src_system, srcComponent=src_component)
    parser = mavlink2.MAVLink(None)
    out = parser.parse_char(msg.pack(sender))
    assert out is not None and out.get_type() == msg.get_type()
    return out


def arduplane_forced(type_mask: int) -> dict[str, bool]:
    """Transcription of ArduPlane's SET_ATTITUDE_TARGET handler (GCS_Mavlink.cpp)."""
    inverted = type_mask ^ 0xFF
    attitude_mask = inverted & 0b10000111
    return {
        "roll": bool(attitude_mask & 0b10000001) or attitude_mask == 0b10000000,
        "pitch": bool(attitude_mask & 0b10000010) or attitude_mask == 0b10000000,
        "yaw": bool(attitude_mask & 0b10000100) or attitude_mask == 0b10000000,
        "throttle": bool(inverted & 0b01000000),
    }


# -- type masks ------------------------------------------------------------------------
def test_bank_mask_is_198_and_arduplane_forces_roll_only():
    assert BANK_TYPE_MASK == 198 == 0b11000110
    assert (BANK_TYPE_MASK ^ 0xFF) & 0b10000111 == 0b00000001
    assert arduplane_forced(BANK_TYPE_MASK) == {
        "roll": True, "pitch": False, "yaw": False, "throttle": False}


def test_body_rate_mask_ignores_attitude_and_throttle_but_no_rate():
    assert BODY_RATE_TYPE_MASK == 192
    m = mavlink2
    assert BODY_RATE_TYPE_MASK & m.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
    assert BODY_RATE_TYPE_MASK & m.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
    for bit in (m.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE,
                m.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE,
                m.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE):
        assert not BODY_RATE_TYPE_MASK & bit
    # ... which ArduPlane would read as "force roll, pitch and yaw": never send it there.
    assert arduplane_forced(BODY_RATE_TYPE_MASK) == {
        "roll": True, "pitch": True, "yaw": True, "throttle": False}


@pytest.mark.parametrize("mask", range(256))
def test_decoder_follows_arduplane_for_every_mask(mask):
    # Body rates never count: ArduPlane takes the quaternion's roll whenever its rule
    # forces the roll (the PX4 body-rate mask 192 included), and nothing otherwise.
    cmd = decode_turn_fields(mask, quaternion_from_euler(-0.2, 0.0, 0.0), 0.05, 20.0)
    if arduplane_forced(mask)["roll"]:
        assert cmd is not None and cmd.style == "bank"
        assert cmd.turn_rate_rad_s == pytest.approx(G * math.tan(0.2) / 20.0)
    else:
        assert cmd is None


# -- coordinated-turn formula ----------------------------------------------------------
def test_bank_angle_of_table_2_extremes_by_hand():
    # v = 20 m/s, omega_max = 0.2 rad/s: tan(phi) = 20 * 0.2 / 9.80665 = 0.407886,
    # phi = 0.387287 rad = 22.190 deg.
    phi = math.atan(20 * 0.2 / 9.80665)
    assert math.tan(phi) == pytest.approx(0.407886, abs=1e-6)
    assert math.degrees(phi) == pytest.approx(22.190, abs=1e-3)
    # Left (CCW, omega > 0) is a negative MAVLink roll; right is positive.
    assert bank_angle_rad(0.2, 20.0) == pytest.approx(-phi, abs=1e-15)
    assert bank_angle_rad(-0.2, 20.0) == pytest.approx(phi, abs=1e-15)
    assert bank_angle_rad(0.0, 20.0) == 0.0
    assert STANDARD_GRAVITY_M_S2 == G


@given(st.floats(-2.0, 2.0), st.floats(1.0, 80.0))
def test_bank_angle_and_turn_rate_are_inverse(omega, v):
    assert turn_rate_from_bank_rad_s(bank_angle_rad(omega, v), v) == pytest.approx(
        omega, rel=1e-12, abs=1e-14)


@pytest.mark.parametrize("call, field", [
    (lambda: bank_angle_rad(float("nan"), 20.0), "turn_rate_rad_s"),
    (lambda: bank_angle_rad(0.1, 0.0), "airspeed_m_s"),
    (lambda: bank_angle_rad(0.1, -3.0), "airspeed_m_s"),
    (lambda: turn_rate_from_bank_rad_s(math.pi / 2, 20.0), "roll_rad"),
    (lambda: bank_command(0.1, float("inf"), target_system=1), "airspeed_m_s"),
    (lambda: bank_command(0.1, 20.0, target_system=256), "target_system"),
    (lambda: body_rate_command(0.1, target_system=1, thrust=1.5), "thrust"),
])
def test_bad_parameters_name_the_field(call, field):
    with pytest.raises(ProtocolError) as err:
        call()
    assert err.value.path == field and isinstance(err.value, ValueError)


# -- encoders and decoder over the wire ------------------------------------------------
@settings(max_examples=200, deadline=None)
@given(st.floats(-1.0, 1.0), st.floats(5.0, 60.0))
def test_bank_command_round_trips_through_the_wire(omega, v):
    msg = wire(bank_command(omega, v, target_system=3, target_component=1, time_boot_ms=1234))
    assert (msg.target_system, msg.target_component, msg.time_boot_ms) == (3, 1, 1234)
    assert msg.type_mask == 198
    roll, pitch, yaw = euler_from_quaternion(msg.q)
    assert pitch == pytest.approx(0.0, abs=1e-7) and yaw == pytest.approx(0.0, abs=1e-7)
    assert roll == pytest.approx(bank_angle_rad(omega, v), abs=1e-7)  # float32 quaternion
    cmd = decode_turn_command(msg, v)
    assert cmd.style == "bank"
    assert cmd.turn_rate_rad_s == pytest.approx(omega, abs=1e-6)


@settings(max_examples=200, deadline=None)
@given(st.floats(-1.0, 1.0))
def test_the_naive_body_rate_command_is_wings_level_to_arduplane(omega):
    msg = wire(body_rate_command(omega, target_system=2))
    assert msg.type_mask == 192
    assert msg.body_yaw_rate == pytest.approx(-omega, abs=1e-7)  # FRD: clockwise positive
    assert (msg.body_roll_rate, msg.body_pitch_rate) == (0.0, 0.0)
    cmd = decode_turn_command(msg, airspeed_m_s=20.0)
    # roll, pitch and yaw forced from the identity quaternion: no turn, whatever omega
    assert cmd.style == "bank" and cmd.turn_rate_rad_s == 0.0


def test_body_rate_with_thrust_clears_the_throttle_ignore_bit():
    msg = wire(body_rate_command(0.1, target_system=1, thrust=0.6))
    assert msg.type_mask == 128 and msg.thrust == pytest.approx(0.6)
    assert decode_turn_command(msg, 20.0).turn_rate_rad_s == 0.0  # ArduPlane: wings level


def test_right_turn_is_positive_roll_and_negative_enu_rate():
    msg = bank_command(-0.1, 20.0, target_system=1)
    assert euler_from_quaternion(msg.q)[0] > 0  # right wing down
    assert decode_turn_command(msg, 20.0).turn_rate_rad_s == pytest.approx(-0.1)


@pytest.mark.parametrize("q, where", [
    ([float("nan"), 0, 0, 0], "SET_ATTITUDE_TARGET.q"),
    ([0.5, 0.0, 0.0, 0.0], "SET_ATTITUDE_TARGET.q"),  # not unit norm
    (quaternion_from_euler(2.0, 0.0, 0.0), "SET_ATTITUDE_TARGET.q"),  # beyond 90 deg bank
])
def test_decoder_rejects_bad_quaternions(q, where):
    with pytest.raises(MessageError) as err:
        decode_turn_fields(198, q, 0.0, 20.0)
    assert err.value.path == where


def test_decoder_ignores_the_yaw_rate_and_rejects_a_bad_mask():
    cmd = decode_turn_fields(192, [1, 0, 0, 0], float("inf"), 20.0)  # rates never read
    assert cmd is not None and cmd.turn_rate_rad_s == 0.0
    with pytest.raises(MessageError, match="type_mask"):
        decode_turn_fields(300, [1, 0, 0, 0], 0.0, 20.0)


def test_decoder_ignores_quaternion_when_no_roll_is_forced():
    # Mask 199 forces nothing in ArduPlane; a garbage quaternion is then irrelevant.
    assert decode_turn_fields(199, [float("nan")] * 4, 0.0, 20.0) is None


# -- quaternions -----------------------------------------------------------------------
angles = st.floats(-3.0, 3.0)


@given(angles, st.floats(-1.5, 1.5), angles)
def test_quaternion_matches_scipy_zyx(roll, pitch, yaw):
    ours = quaternion_from_euler(roll, pitch, yaw)
    x, y, z, w = Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat()
    sign = 1.0 if w * ours[0] + x * ours[1] + y * ours[2] + z * ours[3] >= 0 else -1.0
    assert ours == pytest.approx((sign * w, sign * x, sign * y, sign * z), abs=1e-12)
    r2, p2, y2 = euler_from_quaternion(ours)
    assert (r2, p2) == pytest.approx((roll, pitch), abs=1e-9)
    assert math.remainder(y2 - yaw, 2 * math.pi) == pytest.approx(0.0, abs=1e-9)


# -- modes -----------------------------------------------------------------------------
def test_mode_numbers_match_arduplane_and_pymavlink():
    from pymavlink import mavutil

    assert {m.value: m.name for m in PlaneMode} == mavutil.mode_mapping_apm
    assert (PlaneMode.MANUAL, PlaneMode.AUTO, PlaneMode.RTL, PlaneMode.LOITER,
            PlaneMode.GUIDED) == (0, 10, 11, 12, 15)


def test_mode_name_and_number_round_trip():
    for mode in PlaneMode:
        assert mode_number(mode_name(mode.value)) == mode
    assert mode_number("guided") == 15 and mode_number(" Loiter ") == 12
    assert mode_number(11) is PlaneMode.RTL and mode_name(10) == "AUTO"
    for bad in ("HOVER", 9, 99, None):
        with pytest.raises(ProtocolError) as err:
            mode_number(bad)
        assert err.value.path == "mode"


# -- builders --------------------------------------------------------------------------
def test_set_mode_and_do_set_mode():
    m = wire(set_mode("GUIDED", target_system=4))
    assert (m.target_system, m.base_mode, m.custom_mode) == (
        4, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 15)
    c = wire(do_set_mode(PlaneMode.RTL, target_system=4))
    assert c.command == mavlink2.MAV_CMD_DO_SET_MODE == 176
    assert (c.param1, c.param2) == (mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 11.0)
    assert (c.target_system, c.target_component) == (4, 1)


def test_arm_disarm_and_force():
    a = wire(arm_disarm(True, target_system=1))
    assert a.command == 400 and (a.param1, a.param2) == (1.0, 0.0)
    d = wire(arm_disarm(False, target_system=1, force=True))
    assert (d.param1, d.param2) == (0.0, FORCE_ARM_DISARM_MAGIC) == (0.0, 21196.0)


def test_request_message_and_set_message_interval():
    r = wire(request_message(mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION, target_system=1))
    assert r.command == 512 and r.param1 == 148.0
    assert wire(set_message_interval(33, 10.0, target_system=1)).param2 == 100000.0
    assert wire(set_message_interval(33, 0.0, target_system=1)).param2 == -1.0
    assert wire(set_message_interval(33, None, target_system=1)).param2 == 0.0
    s = wire(set_message_interval(30, 4.0, target_system=1))
    assert (s.command, s.param1, s.param2) == (511, 30.0, 250000.0)
    with pytest.raises(ProtocolError, match="rate_hz"):
        set_message_interval(33, -1.0, target_system=1)


def test_companion_heartbeat_is_an_onboard_controller_without_autopilot():
    h = wire(companion_heartbeat())
    assert h.type == mavlink2.MAV_TYPE_ONBOARD_CONTROLLER == 18
    assert h.autopilot == mavlink2.MAV_AUTOPILOT_INVALID
    assert h.system_status == mavlink2.MAV_STATE_ACTIVE and h.mavlink_version == 3


def test_param_builders():
    s = wire(param_set("GUIDED_TIMEOUT", 2.5, target_system=1))
    assert (s.param_id, s.param_value, s.param_type) == ("GUIDED_TIMEOUT", 2.5, 9)
    assert wire(param_request_read("FS_ACTION", target_system=1)).param_index == -1
    by_index = wire(param_request_read(3, target_system=1))
    assert (by_index.param_index, by_index.param_id) == (3, "")
    assert wire(param_request_list(target_system=1)).target_system == 1
    for bad in ("", "X" * 17, "NOT-ASCII-\u00e9"):
        with pytest.raises(ProtocolError, match="param_id"):
            param_set(bad, 1.0, target_system=1)
