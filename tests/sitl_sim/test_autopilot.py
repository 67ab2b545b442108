"""The pure autopilot state machine with a fake clock: modes, commands, failsafes, params.

Every message goes over the wire format (packed by a pymavlink MAVLink object, parsed
back), so the tests see what a real client sees.
"""

import math
import random

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol.errors import ProtocolError
from protocol.mavlink_commands import (
    PlaneMode,
    arm_disarm,
    bank_command,
    body_rate_command,
    command_long,
    companion_heartbeat,
    do_set_mode,
    mavlink2,
    param_request_list,
    param_request_read,
    param_set,
    request_message,
    set_message_interval,
    set_mode,
)
from protocol.scenario import Origin
from protocol.telemetry import AircraftTelemetry
from sitl_sim.autopilot import AutopilotConfig, make_autopilot
from sitl_sim.autopilot.parameters import float32

M = mavlink2
ORIGIN = Origin(52.0, 4.36, 0.0)
START = (0.0, -100.0, 100.0)
HEADING = 1.2
GCS = (250, 191)


class Harness:
    """An autopilot, a client-side MAVLink packer/parser and the decoded telemetry."""

    def __init__(self, n_links=1, **config):
        kwargs = dict(system_id=1, origin=ORIGIN, start_enu_m=START, start_heading_rad=HEADING,
                      n_links=n_links)
        kwargs.update(config)
        self.config = AutopilotConfig(**kwargs)
        self.ap = make_autopilot(self.config)
        self._ap_side = M.MAVLink(None, srcSystem=1, srcComponent=1)
        self._client_parser = M.MAVLink(None)
        self._senders = {}
        self.tel = AircraftTelemetry(origin=ORIGIN, system_id=1)
        self.log: list[tuple[float, int | None, object]] = []  # (t, link, parsed message)
        self._collect(self.ap.startup())

    def _collect(self, outgoing):
        parsed = []
        for o in outgoing:
            msg = self._client_parser.parse_char(o.msg.pack(self._ap_side))
            assert msg is not None and msg.get_type() != "BAD_DATA"
            self.log.append((self.ap.now_s, o.link, msg))
            self.tel = self.tel.apply(msg, self.ap.now_s)
            parsed.append(msg)
        return parsed

    def wire(self, msg, src=GCS):
        sender = self._senders.setdefault(src, M.MAVLink(None, srcSystem=src[0],
                                                         srcComponent=src[1]))
        return M.MAVLink(None).parse_char(msg.pack(sender))

    def send(self, msg, link=0, src=GCS):
        """Deliver ``msg`` (packed and parsed) and return the parsed replies, without the
        HEARTBEAT / STATUSTEXT announcements (those are in ``log``)."""
        out = self._collect(self.ap.handle(self.wire(msg, src), link))
        return [m for m in out if m.get_type() not in ("HEARTBEAT", "STATUSTEXT")]

    def advance(self, t_s):
        """Advance step by step, so that ``log`` stamps each message with its time."""
        out = []
        while self.ap.now_s + self.ap.dt_s <= t_s + 1e-9:
            out += self._collect(self.ap.advance(self.ap.now_s + self.ap.dt_s))
        return out

    def run(self, until_s, every_s, *messages):
        """Advance to ``until_s``, sending ``messages`` every ``every_s`` seconds."""
        t = self.ap.now_s
        while t < until_s - 1e-9:
            for m in messages:
                self.send(m() if callable(m) else m)
            t = min(until_s, t + every_s)
            self.advance(t)

    def count(self, kind, t0_s, t1_s, link="any"):
        """How many ``kind`` were sent at t0_s <= t < t1_s."""
        return sum(1 for t, lk, m in self.log if m.get_type() == kind and t0_s <= t < t1_s
                   and (link == "any" or lk == link))

    def of_type(self, kind, since_s=-1.0, link="any"):
        return [m for t, lk, m in self.log
                if m.get_type() == kind and t > since_s and (link == "any" or lk == link)]


def bank(omega, v=20.0):
    return bank_command(omega, v, target_system=1)


def guided(h, t=1.0):
    h.advance(t)
    (ack,) = h.send(set_mode("GUIDED", target_system=1))
    assert ack.command == M.MAVLINK_MSG_ID_SET_MODE and ack.result == M.MAV_RESULT_ACCEPTED
    assert h.ap.mode == PlaneMode.GUIDED


def heading_rate(h, since_s):
    atts = h.of_type("ATTITUDE", since_s)
    t = np.array([a.time_boot_ms for a in atts]) / 1000.0
    psi = np.unwrap([math.pi / 2 - a.yaw for a in atts])  # ENU heading
    return np.polyfit(t, psi, 1)[0]


# -- start-up and telemetry ------------------------------------------------------------
def test_starts_airborne_armed_in_loiter_where_the_scenario_says():
    h = Harness()
    (hb,) = h.of_type("HEARTBEAT")
    assert (hb.type, hb.autopilot) == (M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_ARDUPILOTMEGA)
    assert hb.custom_mode == PlaneMode.LOITER and hb.system_status == M.MAV_STATE_ACTIVE
    for flag in (M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, M.MAV_MODE_FLAG_SAFETY_ARMED,
                 M.MAV_MODE_FLAG_GUIDED_ENABLED):
        assert hb.base_mode & flag
    assert "relay-sitl" in h.of_type("STATUSTEXT")[0].text
    h.advance(0.02)
    assert h.tel.pos_enu_m == pytest.approx(
        (START[0] + 20 * 0.02 * math.cos(HEADING), START[1] + 20 * 0.02 * math.sin(HEADING),
         START[2]), abs=0.02)
    assert h.tel.heading_rad == pytest.approx(HEADING, abs=1e-3)
    assert h.tel.alt_rel_home_m == pytest.approx(100.0, abs=1e-3)
    (ess,) = h.of_type("EXTENDED_SYS_STATE")
    assert (ess.vtol_state, ess.landed_state) == (M.MAV_VTOL_STATE_FW, M.MAV_LANDED_STATE_IN_AIR)
    (gps,) = h.of_type("GPS_RAW_INT")
    assert gps.fix_type == M.GPS_FIX_TYPE_3D_FIX and gps.satellites_visible > 0
    (home,) = h.of_type("HOME_POSITION")
    (gpi,) = h.of_type("GLOBAL_POSITION_INT")
    # Home is on the ground below the start (z = 0; 1 mm of earth curvature at 100 m).
    assert home.altitude == pytest.approx(ORIGIN.alt_m * 1000, abs=2)
    assert gpi.relative_alt == pytest.approx(gpi.alt - home.altitude, abs=1)


def test_initial_loiter_circle_passes_through_the_start():
    h = Harness()
    radius = h.ap.aircraft.loiter_radius_m
    assert radius == pytest.approx(100.0)
    cx, cy = h.ap.orbit_centre_enu_m
    assert math.hypot(START[0] - cx, START[1] - cy) == pytest.approx(radius)
    h.advance(120.0)
    s = h.ap.state
    assert math.hypot(s.x_m - cx, s.y_m - cy) == pytest.approx(radius, abs=0.01)
    assert h.tel.turn_rate_rad_s == pytest.approx(-0.2, abs=1e-6)  # clockwise


def test_stream_rates_are_exact_in_simulated_time():
    h = Harness()
    h.advance(12.0)
    counts = {k: h.count(k, 2.0, 12.0) for k in (
        "GLOBAL_POSITION_INT", "ATTITUDE", "GPS_RAW_INT", "VFR_HUD", "SYS_STATUS",
        "HOME_POSITION", "EXTENDED_SYS_STATE", "HEARTBEAT")}
    assert counts == {"GLOBAL_POSITION_INT": 100, "ATTITUDE": 100, "GPS_RAW_INT": 20,
                      "VFR_HUD": 20, "SYS_STATUS": 10, "HOME_POSITION": 10,
                      "EXTENDED_SYS_STATE": 10, "HEARTBEAT": 10}
    gpi = h.of_type("GLOBAL_POSITION_INT")
    assert [g.time_boot_ms for g in gpi[:3]] == [20, 100, 200]  # follows simulated time


def test_set_message_interval_is_per_link():
    h = Harness(n_links=2)
    h.advance(1.0)
    (ack,) = h.send(set_message_interval(33, 2.0, target_system=1), link=0)
    assert ack.result == M.MAV_RESULT_ACCEPTED and ack.command == 511
    h.advance(12.0)
    # The first message at the next step, then on the new grid from the time of the set.
    times = [t for t, lk, m in h.log if lk == 0 and m.get_type() == "GLOBAL_POSITION_INT"]
    assert [t for t in times if t > 1.0][:4] == pytest.approx([1.02, 1.5, 2.0, 2.5])
    assert h.count("GLOBAL_POSITION_INT", 2.0, 12.0, link=0) == 20
    assert h.count("GLOBAL_POSITION_INT", 2.0, 12.0, link=1) == 100
    h.send(set_message_interval(33, 0.0, target_system=1), link=0)  # stop
    h.advance(14.0)
    assert h.count("GLOBAL_POSITION_INT", 12.01, 14.01, link=0) == 0
    h.send(set_message_interval(33, None, target_system=1), link=0)  # default again
    h.advance(16.0)
    assert h.count("GLOBAL_POSITION_INT", 15.0, 16.0, link=0) == 10
    ack, interval = h.send(command_long(M.MAV_CMD_GET_MESSAGE_INTERVAL, (33.0,),
                                        target_system=1))
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert (interval.message_id, interval.interval_us) == (33, 100000)
    (ack,) = h.send(set_message_interval(M.MAVLINK_MSG_ID_BATTERY_STATUS, 1.0,
                                         target_system=1))
    assert ack.result == M.MAV_RESULT_FAILED  # not a message this stand-in streams


def test_request_data_stream_sets_groups_on_its_link():
    h = Harness(n_links=2)
    h.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_ALL, 4, 1), link=1)
    h.advance(10.0)
    for kind in ("GLOBAL_POSITION_INT", "ATTITUDE", "SYS_STATUS", "VFR_HUD"):
        assert h.count(kind, 0.0, 10.0, link=1) == 40
    assert h.count("HEARTBEAT", 0.0, 10.0, link=1) == 10
    assert h.count("ATTITUDE", 0.0, 10.0, link=0) == 100
    h.send(M.MAVLink_request_data_stream_message(1, 1, M.MAV_DATA_STREAM_EXTRA1, 0, 0), link=1)
    h.advance(12.0)
    assert h.of_type("ATTITUDE", 10.0, link=1) == []


# -- GUIDED turn commands --------------------------------------------------------------
@pytest.mark.parametrize("omega", [0.1, -0.15])
def test_guided_obeys_bank_commands(omega):
    h = Harness()
    guided(h)
    h.run(8.0, 0.2, companion_heartbeat(), lambda: bank(omega))
    assert h.ap.counters.turn_commands == 35
    assert heading_rate(h, since_s=6.0) == pytest.approx(omega, abs=1e-6)
    assert h.tel.turn_rate_rad_s == pytest.approx(omega, abs=1e-6)
    assert h.tel.roll_rad == pytest.approx(math.atan(-20.0 * omega / 9.80665), abs=1e-6)


@pytest.mark.parametrize("thrust", [None, 0.6])
def test_a_body_rate_mask_is_a_wings_level_command_for_arduplane(thrust):
    """192 (or 128 with thrust): ArduPlane forces roll, pitch and yaw of the identity
    quaternion, so the yaw rate is never a turn (GCS_MAVLink_Plane.cpp)."""
    h = Harness()
    guided(h)
    h.run(6.0, 0.2, lambda: bank(0.15))
    assert heading_rate(h, since_s=5.0) == pytest.approx(0.15, abs=1e-4)
    h.run(12.0, 0.2, lambda: body_rate_command(0.15, target_system=1, thrust=thrust))
    assert h.ap.counters.turn_commands == 55
    assert heading_rate(h, since_s=10.0) == pytest.approx(0.0, abs=1e-6)
    assert h.ap.turn_command.turn_rate_rad_s == 0.0


def test_turn_commands_are_limited_and_lagged():
    h = Harness()
    guided(h)
    h.send(bank(0.0))
    h.advance(3.0)
    w0 = h.ap.state.turn_rate_rad_s
    assert w0 == pytest.approx(0.0, abs=1e-3)
    w_max = h.ap.aircraft.max_turn_rate_rad_s  # g tan(ROLL_LIMIT_DEG) / v
    assert w_max == pytest.approx(0.2, abs=1e-6)
    h.send(bank(0.5))  # above omega_max = 0.2
    t0 = h.ap.now_s
    h.advance(t0 + 1.0 / 3.0 + 1e-9)
    expected = w_max + (w0 - w_max) * math.exp(-(h.ap.now_s - t0) / h.ap.aircraft.tau_s)
    assert h.ap.state.turn_rate_rad_s == pytest.approx(expected, abs=1e-9)
    h.run(t0 + 5.0, 0.5, bank(0.5))
    assert h.ap.state.turn_rate_rad_s == pytest.approx(w_max, abs=1e-6)


def test_turn_commands_outside_guided_are_ignored():
    h = Harness()
    h.advance(5.0)
    for _ in range(3):
        h.send(bank(0.1))
    assert h.ap.counters.ignored == 3 and h.ap.counters.turn_commands == 0
    h.advance(10.0)
    assert h.ap.state.turn_rate_rad_s == pytest.approx(-0.2, abs=1e-3)  # still loitering


def test_bad_turn_command_is_counted_and_the_previous_one_kept():
    h = Harness()
    guided(h)
    h.send(bank(0.1))
    bad = M.MAVLink_set_attitude_target_message(0, 1, 1, 198, [float("nan")] * 4, 0, 0, 0, 0)
    h.send(bad)
    assert h.ap.counters.bad_messages == 1
    assert h.ap.turn_command.turn_rate_rad_s == pytest.approx(0.1, abs=1e-6)


# -- the GUIDED timeout: no event, back to the guided loiter ----------------------------
def test_guided_timeout_stays_in_guided_and_loiters_about_the_entry_point():
    h = Harness()
    guided(h, t=1.0)
    entry = (h.ap.state.x_m, h.ap.state.y_m)
    h.run(20.0, 0.2, lambda: bank(0.1))  # a long left turn, far from the entry point
    t_last = h.ap.now_s - 0.2
    h.advance(t_last + 3.0)  # exactly GUIDED_TIMEOUT = 3 s after the command: still fresh
    assert h.ap.turn_command is not None
    h.advance(t_last + 3.0 + 0.02)  # the next physics step: the command has lapsed
    assert h.ap.turn_command is None and h.ap.mode == PlaneMode.GUIDED
    assert h.ap.orbit_centre_enu_m == entry  # the guided point, not where it is now
    assert h.of_type("STATUSTEXT", 1.5) == []  # ArduPlane says nothing
    h.advance(200.0)
    assert h.ap.mode == PlaneMode.GUIDED and h.tel.mode_number == 15
    d = math.hypot(h.ap.state.x_m - entry[0], h.ap.state.y_m - entry[1])
    assert d == pytest.approx(h.ap.aircraft.loiter_radius_m, abs=0.5)


def test_guided_without_any_command_loiters_about_the_entry_point():
    h = Harness()
    guided(h, t=2.0)
    entry = (h.ap.state.x_m, h.ap.state.y_m)
    h.advance(120.0)
    assert h.ap.mode == PlaneMode.GUIDED and h.ap.orbit_centre_enu_m == entry
    d = math.hypot(h.ap.state.x_m - entry[0], h.ap.state.y_m - entry[1])
    assert d == pytest.approx(h.ap.aircraft.loiter_radius_m, abs=0.5)


def test_custom_guided_timeout_is_applied_live():
    h = Harness()
    (reply,) = h.send(param_set("GUIDED_TIMEOUT", 1.5, target_system=1))
    assert reply.param_value == 1.5
    guided(h, t=1.0)
    h.send(bank(0.1))
    h.advance(2.5)
    assert h.ap.turn_command is not None
    h.advance(2.52)
    assert h.ap.turn_command is None and h.ap.mode == PlaneMode.GUIDED


def test_release_4_5_has_no_guided_timeout_and_lapses_after_3_s():
    h = Harness(release="4.5")
    names = {v.param_id for v in h.send(param_request_list(target_system=1))}
    assert "GUIDED_TIMEOUT" not in names and "SYSID_MYGCS" in names
    assert "MAV_GCS_SYSID" not in names
    assert h.send(param_set("GUIDED_TIMEOUT", 1.5, target_system=1)) == []  # unanswered
    guided(h, t=1.0)
    h.send(bank(0.1))
    h.advance(4.0)
    assert h.ap.turn_command is not None
    h.advance(4.02)
    assert h.ap.turn_command is None and h.ap.mode == PlaneMode.GUIDED


# -- the GCS failsafe: only the ground station's heartbeats, only when enabled ---------
GCS_ID = (255, 190)


def enable_gcs_failsafe(h, action):
    for name, value in (("FS_GCS_ENABL", 1), ("FS_LONG_ACTN", action)):
        (reply,) = h.send(param_set(name, value, target_system=1,
                                    param_type=M.MAV_PARAM_TYPE_INT8))
        assert reply.param_value == value


def gcs_heartbeat():
    return M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3)


def test_gcs_failsafe_is_off_by_default_and_never_for_a_companion():
    h = Harness()
    assert h.ap.params["FS_GCS_ENABL"] == 0 and h.ap.params["FS_LONG_TIMEOUT"] == 5.0
    guided(h)
    h.send(gcs_heartbeat(), src=GCS_ID)
    h.run(30.0, 0.5, lambda: bank(0.05))  # the GCS is gone, FS_GCS_ENABL is 0
    assert h.ap.mode == PlaneMode.GUIDED and h.of_type("STATUSTEXT", 1.0) == []


@pytest.mark.parametrize("action, mode", [(0, PlaneMode.GUIDED), (1, PlaneMode.RTL)])
def test_gcs_failsafe_fires_for_a_gcs_seen_then_lost(action, mode):
    h = Harness()
    enable_gcs_failsafe(h, action)
    guided(h, t=1.0)
    for t in np.arange(1.5, 14.51, 0.5):
        h.send(bank(0.05))
        if t <= 10.0:  # the GCS heard until t = 9.5
            h.send(gcs_heartbeat(), src=GCS_ID)
        h.send(companion_heartbeat(), src=(1, 191))
        h.advance(t)
    assert h.ap.mode == PlaneMode.GUIDED and h.of_type("STATUSTEXT", 1.0) == []
    h.advance(14.52)  # FS_LONG_TIMEOUT = 5 s after the last GCS heartbeat, plus one step
    assert h.ap.mode == mode
    assert "GCS Failsafe On" in h.of_type("STATUSTEXT", 14.0)[0].text
    if mode == PlaneMode.RTL:
        assert h.ap.orbit_centre_enu_m == h.ap.home_enu_m[:2]
    h.send(gcs_heartbeat(), src=GCS_ID)
    h.advance(15.0)
    assert any("Cleared" in m.text for m in h.of_type("STATUSTEXT", 14.5))
    assert h.ap.mode == mode  # ArduPlane does not switch back


def test_gcs_failsafe_ignores_other_systems_and_the_vehicles_own_id():
    h = Harness()
    enable_gcs_failsafe(h, 1)
    h.advance(1.0)
    h.send(gcs_heartbeat(), src=GCS_ID)  # the last one, at t = 1
    guided(h, t=1.0)
    for t in np.arange(1.5, 6.5, 0.5):
        h.send(bank(0.05))
        h.send(gcs_heartbeat(), src=(250, 190))  # another ground station's id
        h.send(companion_heartbeat(), src=(1, 191))  # the companion: the vehicle's own id
        h.advance(t)
    assert h.ap.mode == PlaneMode.GUIDED
    h.advance(6.02)
    assert h.ap.mode == PlaneMode.RTL  # 5 s after the GCS's own last heartbeat


def test_gcs_failsafe_counts_boot_as_seen_as_arduplane_does():
    """system.cpp seeds the GCS timer at boot: enabling the failsafe with no GCS ever
    heard fires it FS_LONG_TIMEOUT after boot."""
    h = Harness()
    guided(h, t=1.0)
    h.run(8.0, 0.5, lambda: bank(0.05))
    enable_gcs_failsafe(h, 1)
    h.advance(8.02)
    assert h.ap.mode == PlaneMode.RTL


def test_rtl_flies_home_and_circles_it():
    h = Harness()
    guided(h)
    h.run(31.0, 0.5, companion_heartbeat(), lambda: bank(0.0))  # 600 m straight out
    hx, hy, _ = h.ap.home_enu_m
    assert math.hypot(h.ap.state.x_m - hx, h.ap.state.y_m - hy) > 500
    (ack,) = h.send(command_long(M.MAV_CMD_NAV_RETURN_TO_LAUNCH, target_system=1))
    assert ack.result == M.MAV_RESULT_ACCEPTED and h.ap.mode == PlaneMode.RTL
    h.advance(200.0)
    d = [math.hypot(h.ap.state.x_m - hx, h.ap.state.y_m - hy)]
    for t in np.arange(200.5, 232.0, 0.5):
        h.advance(t)
        d.append(math.hypot(h.ap.state.x_m - hx, h.ap.state.y_m - hy))
    assert d == pytest.approx([100.0] * len(d), abs=0.1)


def test_altitude_change_in_guided():
    h = Harness()
    guided(h)
    h.send(M.MAVLink_set_position_target_global_int_message(
        0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0b0000111111111000, 0, 0, 150.0,
        0, 0, 0, 0, 0, 0, 0, 0))
    assert h.ap.target_alt_m == pytest.approx(150.0, abs=0.01)
    h.run(30.0, 0.5, companion_heartbeat(), lambda: bank(0.0))
    # ENU z = 150 is held; 600 m out, earth curvature lifts it 3 cm above home + 150 m.
    assert h.tel.alt_rel_home_m == pytest.approx(150.0, abs=0.05)
    assert h.ap.state.z_m == pytest.approx(h.ap.target_alt_m, abs=1e-3)
    assert max(v.climb for v in h.of_type("VFR_HUD")) == pytest.approx(5.0, abs=1e-6)
    h.send(M.MAVLink_set_position_target_global_int_message(
        0, 1, 1, M.MAV_FRAME_LOCAL_NED, 0, 0, 0, 10.0, 0, 0, 0, 0, 0, 0, 0, 0))
    assert h.ap.counters.bad_messages == 1 and h.ap.target_alt_m == pytest.approx(150.0, abs=0.01)


# -- modes and arming ------------------------------------------------------------------
def test_mode_commands():
    h = Harness()
    (ack,) = h.send(do_set_mode("GUIDED", target_system=1))
    assert (ack.command, ack.result) == (176, M.MAV_RESULT_ACCEPTED) and h.ap.mode == 15
    assert (ack.target_system, ack.target_component) == GCS
    for mode in ("QHOVER", "CIRCLE", "TAKEOFF"):
        (ack,) = h.send(do_set_mode(mode, target_system=1))
        assert ack.result == M.MAV_RESULT_FAILED and h.ap.mode == PlaneMode.GUIDED
    (ack,) = h.send(command_long(176, (0.0, 12.0), target_system=1))  # no custom-mode flag
    assert ack.result == M.MAV_RESULT_DENIED
    (ack,) = h.send(command_long(176, (1.0, 9.0), target_system=1))  # no mode 9
    assert ack.result == M.MAV_RESULT_FAILED
    (ack,) = h.send(command_long(M.MAV_CMD_NAV_LOITER_UNLIM, target_system=1))
    assert ack.result == M.MAV_RESULT_ACCEPTED and h.ap.mode == PlaneMode.LOITER
    h.send(set_mode("FBWA", target_system=1))
    h.advance(5.0)
    assert h.ap.mode == PlaneMode.FBWA and abs(h.ap.state.turn_rate_rad_s) < 1e-3  # wings level


def test_disarm_in_flight_is_refused_unless_forced_then_it_glides_down():
    h = Harness()
    (ack,) = h.send(arm_disarm(True, target_system=1))
    assert ack.result == M.MAV_RESULT_ACCEPTED  # already armed
    (ack,) = h.send(arm_disarm(False, target_system=1))
    assert ack.result == M.MAV_RESULT_FAILED and h.ap.armed
    assert "Disarm refused" in h.of_type("STATUSTEXT")[-1].text
    (ack,) = h.send(command_long(400, (2.0,), target_system=1))
    assert ack.result == M.MAV_RESULT_UNSUPPORTED
    (ack,) = h.send(arm_disarm(False, target_system=1, force=True))
    assert ack.result == M.MAV_RESULT_ACCEPTED and not h.ap.armed
    assert not h.of_type("HEARTBEAT")[-1].base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    h.advance(49.0)
    assert not h.ap.state.on_ground and h.tel.climb_m_s == pytest.approx(-2.0)
    h.advance(51.0)  # 100 m at 2 m/s
    assert h.ap.state.on_ground
    assert h.of_type("EXTENDED_SYS_STATE")[-1].landed_state == M.MAV_LANDED_STATE_ON_GROUND
    assert h.of_type("HEARTBEAT")[-1].system_status == M.MAV_STATE_STANDBY


# -- requests --------------------------------------------------------------------------
def test_unknown_commands_get_unsupported_acks():
    h = Harness()
    (ack,) = h.send(command_long(31000, (1.0,), target_system=1))
    assert (ack.command, ack.result) == (31000, M.MAV_RESULT_UNSUPPORTED)
    assert (ack.target_system, ack.target_component) == GCS
    cmd_int = M.MAVLink_command_int_message(1, 1, 0, 31001, 0, 0, 0, 0, 0, 0, 0, 0, 0)
    (ack,) = h.send(cmd_int)
    assert (ack.command, ack.result) == (31001, M.MAV_RESULT_UNSUPPORTED)
    cmd_int = M.MAVLink_command_int_message(1, 1, 0, M.MAV_CMD_DO_SET_MODE, 0, 0, 1, 11, 0,
                                            0, 0, 0, 0)
    (ack,) = h.send(cmd_int)
    assert ack.result == M.MAV_RESULT_ACCEPTED and h.ap.mode == PlaneMode.RTL
    (ack,) = h.send(command_long(M.MAV_CMD_SET_MESSAGE_INTERVAL, (float("nan"), 1.0),
                                 target_system=1))
    assert ack.result == M.MAV_RESULT_DENIED


def test_autopilot_version_and_home_position_on_request():
    h = Harness()
    ack, ver = h.send(request_message(M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, target_system=1))
    assert ack.result == M.MAV_RESULT_ACCEPTED and ver.get_type() == "AUTOPILOT_VERSION"
    assert ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    assert ver.flight_sw_version >> 16 == (4 << 8) | 5 and ver.uid == 1
    ack, ver2 = h.send(command_long(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, (1.0,),
                                    target_system=1))
    assert ver2.get_type() == "AUTOPILOT_VERSION"
    ack, home = h.send(command_long(M.MAV_CMD_GET_HOME_POSITION, target_system=1))
    lat, lon, alt = h.ap.home_geodetic
    assert (home.latitude, home.longitude) == (round(lat * 1e7), round(lon * 1e7))
    ack, home2 = h.send(request_message(M.MAVLINK_MSG_ID_HOME_POSITION, target_system=1))
    assert home2.get_type() == "HOME_POSITION"
    (ack,) = h.send(request_message(9999, target_system=1))
    assert ack.result == M.MAV_RESULT_FAILED


def test_empty_mission_for_every_mission_type():
    h = Harness()
    for mission_type in (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_FENCE,
                         M.MAV_MISSION_TYPE_RALLY):
        (count,) = h.send(M.MAVLink_mission_request_list_message(1, 1, mission_type))
        assert (count.count, count.mission_type) == (0, mission_type)
        assert (count.target_system, count.target_component) == GCS
    (ack,) = h.send(M.MAVLink_mission_count_message(1, 1, 3, 0))
    assert ack.type == M.MAV_MISSION_UNSUPPORTED
    (ack,) = h.send(M.MAVLink_mission_count_message(1, 1, 0, 0))
    assert ack.type == M.MAV_MISSION_ACCEPTED
    (ack,) = h.send(M.MAVLink_mission_clear_all_message(1, 1, 0))
    assert ack.type == M.MAV_MISSION_ACCEPTED


def test_timesync_is_answered():
    h = Harness()
    h.advance(2.5)
    (reply,) = h.send(M.MAVLink_timesync_message(0, 123456))
    assert (reply.tc1, reply.ts1) == (2_500_000_000, 123456)
    assert h.send(M.MAVLink_timesync_message(5, 1)) == []


# -- parameters ------------------------------------------------------------------------
def test_parameter_list_and_read():
    h = Harness()
    values = h.send(param_request_list(target_system=1))
    n = len(values)
    assert n == h.ap.params.count == 22
    assert sorted(v.param_index for v in values) == list(range(n))
    assert {v.param_count for v in values} == {n}
    got = {v.param_id: v.param_value for v in values}
    # ArduPlane's names and defaults (ArduPlane/Parameters.cpp, AC_Fence.cpp).
    assert got["GUIDED_TIMEOUT"] == 3.0 and got["FS_LONG_TIMEOUT"] == 5.0
    assert got["FS_GCS_ENABL"] == 0.0 and got["FS_LONG_ACTN"] == 0.0
    assert got["MAV_GCS_SYSID"] == 255.0
    assert got["FENCE_ENABLE"] == 0.0 and got["FENCE_ACTION"] == 1.0
    assert got["FENCE_TYPE"] == 4.0 and got["FENCE_ALT_MAX"] == 100.0
    assert got["FENCE_ALT_MIN"] == -10.0
    assert got["AIRSPEED_CRUISE"] == 20.0 and got["RLL2SRV_TCONST"] == float32(1 / 3)
    assert got["ROLL_LIMIT_DEG"] == float32(math.degrees(math.atan(20 * 0.2 / 9.80665)))
    assert got["SYSID_THISMAV"] == 1.0 and got["SIM_WIND_SPD"] == 0.0
    assert not {"FS_ACTION", "FS_GCS_TIMEOUT", "TURN_RATE_MAX"} & set(got)
    (by_name,) = h.send(param_request_read("FS_LONG_TIMEOUT", target_system=1))
    (by_index,) = h.send(param_request_read(by_name.param_index, target_system=1))
    assert by_index.param_id == "FS_LONG_TIMEOUT" and by_index.param_value == 5.0
    assert h.send(param_request_read("NO_SUCH_PARAM", target_system=1)) == []
    assert h.send(param_request_read(n, target_system=1)) == []


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.floats(1e-3, 3600.0))
def test_parameter_set_round_trips_as_float32(value):
    h = Harness()
    sent = h.wire(param_set("GUIDED_TIMEOUT", value, target_system=1))
    (reply,) = h._collect(h.ap.handle(sent, 0))
    assert reply.param_id == "GUIDED_TIMEOUT" and reply.param_value == sent.param_value
    assert reply.param_value == float32(value)
    (read,) = h.send(param_request_read("GUIDED_TIMEOUT", target_system=1))
    assert read.param_value == sent.param_value


def test_parameter_set_is_broadcast_and_applied_live():
    h = Harness(n_links=2)
    h.advance(1.0)
    replies = h.ap.handle(h.wire(param_set("AIRSPEED_CRUISE", 25.0, target_system=1)), 1)
    assert [o.link for o in replies] == [None]  # to every link
    h._collect(replies)
    # The bank limit stays: omega_max = g tan(ROLL_LIMIT_DEG) / v, radius v / omega_max.
    assert h.ap.aircraft.max_turn_rate_rad_s == pytest.approx(0.2 * 20 / 25, rel=1e-6)
    assert h.ap.aircraft.loiter_radius_m == pytest.approx(25.0 ** 2 / 20 / 0.2, rel=1e-6)
    h.advance(60.0)
    assert h.of_type("VFR_HUD")[-1].airspeed == 25.0
    assert h.tel.ground_speed_m_s == pytest.approx(25.0, abs=0.02)
    bank_deg = math.degrees(math.atan(25.0 * 0.1 / 9.80665))  # 0.1 rad/s at 25 m/s
    h.send(param_set("ROLL_LIMIT_DEG", bank_deg, target_system=1))
    h.advance(200.0)
    assert h.tel.turn_rate_rad_s == pytest.approx(-0.1, abs=1e-6)


def test_wind_parameters_blow_the_track():
    h = Harness()
    h.send(param_set("SIM_WIND_SPD", 5.0, target_system=1))
    h.send(param_set("SIM_WIND_DIR", 270.0, target_system=1))  # from the west
    assert h.ap.aircraft.wind_enu_m_s == pytest.approx((5.0, 0.0), abs=1e-6)
    (ack,) = h.send(do_set_mode("FBWA", target_system=1))
    h.advance(10.0)
    ve, vn, _ = h.tel.vel_enu_m_s
    psi = h.tel.heading_rad
    assert (ve, vn) == pytest.approx((20 * math.cos(psi) + 5.0, 20 * math.sin(psi)), abs=0.02)


def test_wind_from_the_config_is_exposed_as_parameters():
    from protocol.params import SitlParams

    h = Harness(sitl=SitlParams(wind_enu_m_s=(0.0, -3.0)))  # blowing south, from the north
    values = {v.param_id: v.param_value for v in h.send(param_request_list(target_system=1))}
    assert values["SIM_WIND_SPD"] == pytest.approx(3.0) and values["SIM_WIND_DIR"] == 0.0
    assert h.ap.aircraft.wind_enu_m_s == pytest.approx((0.0, -3.0), abs=1e-6)


@pytest.mark.parametrize("name, value, reason", [
    ("AIRSPEED_CRUISE", -5.0, "must be in"),
    ("FS_LONG_ACTN", 0.5, "integer"),
    ("FS_LONG_ACTN", 2.0, "one of"),
    ("SYSID_THISMAV", 7.0, "read-only"),
    ("SIM_WIND_DIR", 361.0, "must be in"),
])
def test_rejected_parameter_sets_answer_the_unchanged_value(name, value, reason):
    h = Harness()
    (before,) = h.send(param_request_read(name, target_system=1))
    (reply,) = h.send(param_set(name, value, target_system=1))
    assert reply.param_id == name and reply.param_value == before.param_value
    assert reason in h.of_type("STATUSTEXT")[-1].text


def test_unknown_parameter_set_is_not_answered_like_ardupilot():
    h = Harness()
    assert h.send(param_set("NO_SUCH_PARAM", 1.0, target_system=1)) == []
    assert h.ap.counters.ignored == 1


# -- robustness ------------------------------------------------------------------------
def test_messages_for_other_systems_are_not_answered():
    h = Harness()
    assert h.send(command_long(31000, target_system=7)) == []
    assert h.send(command_long(31000, target_system=1, target_component=5)) == []
    assert h.send(param_request_list(target_system=9)) == []
    assert h.ap.counters.not_for_us == 3
    (ack,) = h.send(command_long(31000, target_system=0))  # broadcast is for us
    assert ack.result == M.MAV_RESULT_UNSUPPORTED


def test_bad_crc_and_unknown_ids_are_counted():
    h = Harness()
    parser = M.MAVLink(None)
    parser.robust_parsing = True
    sender = M.MAVLink(None, srcSystem=250, srcComponent=191)
    buf = bytearray(command_long(31000, target_system=1).pack(sender))
    buf[14] ^= 0x55
    bad = parser.parse_char(bytes(buf))
    assert bad.get_type() == "BAD_DATA" and h.ap.handle(bad) == []
    unknown = bytearray(companion_heartbeat().pack(sender))
    unknown[7:10] = (60000).to_bytes(3, "little")
    assert h.ap.handle(parser.parse_char(bytes(unknown))) == []
    assert (h.ap.counters.bad_frames, h.ap.counters.unknown_messages) == (1, 1)
    h.advance(1.0)
    assert h.of_type("SYS_STATUS")[-1].errors_comm == 1


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.binary(min_size=1, max_size=300), min_size=1, max_size=20),
       st.integers(0, 2**32 - 1))
def test_random_bytes_never_break_it(chunks, seed):
    h = Harness()
    parser = M.MAVLink(None)
    parser.robust_parsing = True
    rng = random.Random(seed)
    sender = M.MAVLink(None, srcSystem=250, srcComponent=191)
    handled = 0
    for chunk in chunks:
        # Garbage, sometimes with a real frame spliced in.
        data = chunk + (command_long(31000, target_system=1).pack(sender)
                        if rng.random() < 0.3 else b"")
        for msg in parser.parse_buffer(data) or []:
            h._collect(h.ap.handle(msg))
            handled += 1
        h.advance(h.ap.now_s + 0.1)
    assert h.ap.counters.received == handled
    (ack,) = h.send(command_long(31000, target_system=1))  # still answering
    assert ack.result == M.MAV_RESULT_UNSUPPORTED
    assert not h.ap.state.on_ground  # still flying


def test_config_validation():
    for kwargs, field in [({"system_id": 0}, "system_id"), ({"n_links": 0}, "n_links"),
                          ({"start_enu_m": (0.0, 0.0, 0.0)}, "start_enu_m"),
                          ({"initial_mode": PlaneMode.QHOVER}, "initial_mode")]:
        base = dict(system_id=1, origin=ORIGIN, start_enu_m=START, start_heading_rad=0.0)
        base.update(kwargs)
        with pytest.raises(ProtocolError) as err:
            AutopilotConfig(**base)
        assert err.value.path == field
    h = Harness()
    with pytest.raises(ValueError, match="link"):
        h.ap.handle(h.wire(companion_heartbeat()), link=3)
