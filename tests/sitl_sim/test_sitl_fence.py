"""The stand-in's geofence and the rest of its ArduPlane-side additions, in process.

Every message goes over the wire format (tests.sitl_sim.test_autopilot.Harness).
"""

import pytest

from protocol.airspace import Airspace
from protocol.fence_items import EXCLUSION, INCLUSION, FenceItem, fence_items, mission_item
from protocol.geodesy import enu_from_geodetic
from protocol.mavlink_commands import (
    PlaneMode,
    bank_command,
    command_long,
    mavlink2,
    param_set,
    set_mode,
)
from tests.sitl_sim.test_autopilot import ORIGIN, Harness, guided

M = mavlink2
FENCE = M.MAV_MISSION_TYPE_FENCE
KEEP_IN = ((-300.0, -300.0), (300.0, -300.0), (300.0, 300.0), (-300.0, 300.0))
NO_FLY = ((100.0, 100.0), (200.0, 100.0), (200.0, 200.0), (100.0, 200.0))


def items(airspace=None):
    return fence_items(airspace or Airspace(keep_in_m=KEEP_IN, no_fly_m=(NO_FLY,)), ORIGIN)


def upload(h, fence, src=(250, 191)):
    """Run the upload handshake; the final MISSION_ACK."""
    (req,) = h.send(M.MAVLink_mission_count_message(1, 1, len(fence), FENCE), src=src)
    for seq, item in enumerate(fence):
        assert req.get_type() == "MISSION_REQUEST_INT" and req.seq == seq
        assert req.mission_type == FENCE and (req.target_system, req.target_component) == src
        (req,) = h.send(mission_item(item, seq, target_system=1, target_component=1), src=src)
    assert req.get_type() == "MISSION_ACK"
    return req


def download(h):
    (count,) = h.send(M.MAVLink_mission_request_list_message(1, 1, FENCE))
    got = []
    for seq in range(count.count):
        (it,) = h.send(M.MAVLink_mission_request_int_message(1, 1, seq, FENCE))
        assert it.seq == seq and it.mission_type == FENCE
        got.append(FenceItem(it.command, int(it.param1), it.x, it.y))
    return tuple(got)


def set_params(h, **values):
    for name, value in values.items():
        (reply,) = h.send(param_set(name, value, target_system=1))
        assert reply.param_value == pytest.approx(value), name


def test_fence_upload_and_download_round_trip():
    h = Harness()
    fence = items()
    assert [i.command for i in fence] == [INCLUSION] * 4 + [EXCLUSION] * 4
    assert upload(h, fence).type == M.MAV_MISSION_ACCEPTED
    assert download(h) == fence
    assert len(h.ap.fence.transfer.polygons) == 2
    # A count of 0 clears it, MISSION_CLEAR_ALL too.
    assert upload(h, ()).type == M.MAV_MISSION_ACCEPTED and download(h) == ()
    upload(h, fence)
    (ack,) = h.send(M.MAVLink_mission_clear_all_message(1, 1, FENCE))
    assert ack.type == M.MAV_MISSION_ACCEPTED and download(h) == ()


def test_fence_upload_refuses_what_arduplane_refuses():
    h = Harness()
    fence = items()
    (req,) = h.send(M.MAVLink_mission_count_message(1, 1, len(fence), FENCE))
    assert req.seq == 0
    # Someone else's count is denied, and so are downloads, while the upload runs.
    (ack,) = h.send(M.MAVLink_mission_count_message(1, 1, 3, FENCE), src=(9, 9))
    assert ack.type == M.MAV_MISSION_DENIED
    (ack,) = h.send(M.MAVLink_mission_request_list_message(1, 1, FENCE))
    assert ack.type == M.MAV_MISSION_DENIED
    # Out of sequence: INVALID_SEQUENCE, the upload goes on.
    (ack,) = h.send(mission_item(fence[1], 1, target_system=1, target_component=1))
    assert ack.type == M.MAV_MISSION_INVALID_SEQUENCE
    (req,) = h.send(mission_item(fence[0], 0, target_system=1, target_component=1))
    assert req.get_type() == "MISSION_REQUEST_INT" and req.seq == 1
    # Not a polygon vertex: the upload ends with UNSUPPORTED and the old fence stays.
    bad = M.MAVLink_mission_item_int_message(1, 1, 1, 0, M.MAV_CMD_NAV_WAYPOINT, 0, 0, 0, 0, 0,
                                             0, 1, 1, 0, FENCE)
    (ack,) = h.send(bad)
    assert ack.type == M.MAV_MISSION_UNSUPPORTED and download(h) == ()
    # A polygon of two vertices is no fence: ERROR.
    two = tuple(FenceItem(INCLUSION, 2, i.lat_e7, i.lon_e7) for i in fence[:2])
    assert upload(h, two).type == M.MAV_MISSION_ERROR and download(h) == ()
    assert any("Fence upload refused" in m.text for m in h.of_type("STATUSTEXT"))


def test_a_silent_upload_is_re_requested_then_cancelled():
    h = Harness()
    h.advance(1.0)
    h.send(M.MAVLink_mission_count_message(1, 1, 4, FENCE))
    h.advance(5.0)
    resent = [m for m in h.of_type("MISSION_REQUEST_INT", 1.0)]
    assert len(resent) >= 3 and {m.seq for m in resent} == {0}  # once a second
    h.advance(9.1)
    (ack,) = h.of_type("MISSION_ACK", 8.0)
    assert ack.type == M.MAV_MISSION_OPERATION_CANCELLED
    assert any("Fence upload timeout" in m.text for m in h.of_type("STATUSTEXT", 8.0))


def fence_status(h, since_s=-1.0):
    return h.of_type("FENCE_STATUS", since_s)


def sys_status_fence(h):
    s = h.of_type("SYS_STATUS")[-1]
    bit = M.MAV_SYS_STATUS_GEOFENCE
    return bool(s.onboard_control_sensors_present & bit), \
        bool(s.onboard_control_sensors_enabled & bit), bool(s.onboard_control_sensors_health & bit)


def fly_out_in_guided(h, until_s):
    """GUIDED, straight east from the start (x=0, y=-100) out of the keep-in at x=300."""
    guided(h, t=1.0)
    h.run(until_s, 0.5, lambda: bank_command(0.0, 20.0, target_system=1))


def test_a_polygon_breach_reports_and_returns_home():
    h = Harness(start_heading_rad=0.0)
    upload(h, items())
    set_params(h, FENCE_ENABLE=1)
    h.advance(1.0)
    assert sys_status_fence(h) == (True, True, True)  # present, enabled, healthy
    assert fence_status(h, 0.5)[-1].breach_status == 0
    fly_out_in_guided(h, 20.0)  # reaches x = 300 at t ~ 16
    t_breach = next(t for t, _, m in h.log if m.get_type() == "STATUSTEXT"
                    and m.text == "Fence Breached")
    xs = [(t, enu_from_geodetic(m.lat * 1e-7, m.lon * 1e-7, 0.0, ORIGIN)[0])
          for t, _, m in h.log if m.get_type() == "GLOBAL_POSITION_INT"]
    before = [x for t, x in xs if t < t_breach][-1]
    after = [x for t, x in xs if t >= t_breach][0]
    assert before < 300.0 <= after + 0.5  # caught as it crossed the edge
    assert h.ap.mode == PlaneMode.RTL and h.ap.orbit_centre_enu_m == h.ap.home_enu_m[:2]
    st = fence_status(h, t_breach - 0.01)[0]  # sent at once
    assert (st.breach_status, st.breach_type, st.breach_count) == (1, M.FENCE_BREACH_BOUNDARY, 1)
    assert st.breach_time == pytest.approx(t_breach * 1000, abs=1)
    h.advance(21.0)
    assert sys_status_fence(h) == (True, True, False)  # breached: health cleared
    # Back inside, healthy again; no second action.
    h.advance(80.0)
    assert sys_status_fence(h)[2] and fence_status(h)[-1].breach_status == 0
    assert [m.text for m in h.of_type("STATUSTEXT")].count("Fence Breached") == 1


def test_entering_a_no_fly_zone_is_a_breach():
    h = Harness(start_enu_m=(0.0, 150.0, 100.0), start_heading_rad=0.0)
    upload(h, items())
    set_params(h, FENCE_ENABLE=1)
    fly_out_in_guided(h, 8.0)  # x = 100 at t = 6
    assert h.ap.mode == PlaneMode.RTL
    assert h.ap.fence.breaches == 4  # AC_FENCE_TYPE_POLYGON


def test_the_altitude_band_and_the_guided_action():
    h = Harness()
    set_params(h, FENCE_ENABLE=1, FENCE_TYPE=1 | 8, FENCE_ALT_MAX=120.0, FENCE_ALT_MIN=50.0,
               FENCE_ACTION=6)
    guided(h, t=1.0)
    climb = M.MAVLink_set_position_target_global_int_message(
        0, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0b110111111000, 0, 0, 150.0, 0, 0, 0,
        0, 0, 0, 0, 0)
    h.send(climb)
    h.run(10.0, 0.5, lambda: bank_command(0.0, 20.0, target_system=1))
    assert h.ap.state.z_m < 121.0  # caught at the ceiling
    (text,) = [m.text for m in h.of_type("STATUSTEXT") if "Fence" in m.text]
    st = next(m for m in fence_status(h) if m.breach_status)
    assert st.breach_type == M.FENCE_BREACH_MAXALT and st.breach_count == 1
    # FENCE_ACTION 6: GUIDED to the return point (home) at the middle of the band.
    assert h.ap.mode == PlaneMode.GUIDED and h.ap.orbit_centre_enu_m == h.ap.home_enu_m[:2]
    assert h.ap.target_alt_m == pytest.approx(85.0)
    h.advance(40.0)
    assert h.ap.state.z_m == pytest.approx(85.0, abs=0.5) and fence_status(h)[-1].breach_status == 0


def test_report_only_and_a_disabled_fence_take_no_action():
    h = Harness(start_heading_rad=0.0)
    upload(h, items())
    set_params(h, FENCE_ENABLE=1, FENCE_ACTION=0)
    fly_out_in_guided(h, 20.0)
    assert h.ap.mode == PlaneMode.GUIDED  # reported, not acted on
    assert "Fence Breached" in [m.text for m in h.of_type("STATUSTEXT")]
    assert sys_status_fence(h) == (True, False, False)  # enabled bit off when report-only
    h2 = Harness(start_heading_rad=0.0)
    upload(h2, items())  # FENCE_ENABLE stays 0
    fly_out_in_guided(h2, 20.0)
    assert h2.ap.mode == PlaneMode.GUIDED and fence_status(h2) == []
    assert sys_status_fence(h2) == (True, False, True)


def test_wind_is_streamed_as_arduplane_sends_it():
    from protocol.params import SitlParams

    # Blowing towards the east at 5 m/s: it comes from the west, compass -90 in (-180, 180].
    h = Harness(sitl=SitlParams(wind_enu_m_s=(5.0, 0.0)))
    h.advance(3.0)
    w = h.of_type("WIND")[-1]
    assert (w.direction, w.speed, w.speed_z) == (pytest.approx(-90.0), pytest.approx(5.0), 0.0)
    h2 = Harness(sitl=SitlParams(wind_enu_m_s=(0.0, -3.0)))  # towards the south, from north
    h2.advance(2.0)
    assert h2.of_type("WIND")[-1].direction == pytest.approx(0.0, abs=1e-6)
    h2.send(param_set("SIM_WIND_DIR", 135.0, target_system=1))
    h2.advance(4.0)
    assert h2.of_type("WIND")[-1].direction == pytest.approx(135.0, abs=1e-4)


def reposition(lat, lon, alt, flags=1):
    return M.MAVLink_command_int_message(1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
                                         M.MAV_CMD_DO_REPOSITION, 0, 0, -1.0, float(flags), 0, 0,
                                         int(round(lat * 1e7)), int(round(lon * 1e7)), alt)


def test_do_reposition_moves_the_guided_point_here():
    from sitl_sim.autopilot.streams import geodetic

    h = Harness()
    h.advance(5.0)
    here = (h.ap.state.x_m + 10.0, h.ap.state.y_m)
    lat, lon, _ = geodetic((*here, 0.0), ORIGIN)
    (ack,) = h.send(reposition(lat, lon, 110.0, flags=0))
    assert ack.result == M.MAV_RESULT_FAILED  # not in GUIDED, no change-mode flag
    (ack,) = h.send(reposition(lat, lon, 110.0))
    assert ack.result == M.MAV_RESULT_ACCEPTED and h.ap.mode == PlaneMode.GUIDED
    assert h.ap.orbit_centre_enu_m == pytest.approx(here, abs=0.02)
    assert h.ap.target_alt_m == pytest.approx(110.0, abs=0.01)
    (ack,) = h.send(reposition(0.0, 0.0, 110.0))
    assert ack.result == M.MAV_RESULT_DENIED
    (ack,) = h.send(set_mode("GUIDED", target_system=1))  # already GUIDED: nothing moves
    assert ack.result == M.MAV_RESULT_ACCEPTED
    assert h.ap.orbit_centre_enu_m == pytest.approx(here, abs=0.02)
    (ack,) = h.send(command_long(M.MAV_CMD_DO_REPOSITION, (-1, 1, 0, 0, lat, lon, 110.0),
                                 target_system=1))
    assert ack.result == M.MAV_RESULT_UNSUPPORTED  # ArduPlane takes it as COMMAND_INT only
