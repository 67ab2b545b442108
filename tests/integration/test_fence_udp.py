"""The geofence over real UDP: the companion's fence upload (`companion.autopilot.fence_upload`)
against a real relay-sitl process, read back by a second client, then a breach and
relay-sitl's action (FENCE_ACTION 1: RTL, "Fence Breached", SYS_STATUS and FENCE_STATUS);
and WIND, streamed as ArduPlane streams it."""

import math
import time

import pytest

from companion.autopilot.fence_upload import FenceParam, FenceUpload
from protocol.airspace import Airspace
from protocol.fence_items import FENCE, fence_items, item_from_mission_item
from protocol.mavlink_commands import mavlink2, param_request_read
from protocol.scenario import Origin
from tests.integration.test_sitl_udp import SCENARIO, Client, Sitl

M = mavlink2
pytestmark = [pytest.mark.system, pytest.mark.timeout(180)]
ORIGIN = Origin(SCENARIO["origin"]["lat_deg"], SCENARIO["origin"]["lon_deg"],
                SCENARIO["origin"]["alt_m"])
# The UAV starts at (0, -100, 100) and loiters on a 100 m circle next to it.
AROUND = Airspace(keep_in_m=((-600.0, -700.0), (600.0, -700.0), (600.0, 500.0),
                             (-600.0, 500.0)),
                  altitude_band_m=(40.0, 200.0),
                  no_fly_m=(((400.0, 300.0), (550.0, 300.0), (500.0, 450.0)),))
ELSEWHERE = Airspace(keep_in_m=((2000.0, 2000.0), (2600.0, 2000.0), (2600.0, 2600.0)))
PARAMS = (FenceParam("FENCE_ALT_MIN", 40.0), FenceParam("FENCE_ALT_MAX", 200.0),
          FenceParam("FENCE_TYPE", 13, M.MAV_PARAM_TYPE_INT8),
          FenceParam("FENCE_ENABLE", 1, M.MAV_PARAM_TYPE_INT8))


def drive(client: Client, machine: FenceUpload, timeout_s: float = 20.0) -> float:
    """Run ``machine`` over ``client`` until it is confirmed; the time it took."""
    t0 = time.monotonic()
    for msg in machine.start(0.0):
        client.send(msg)
    while not machine.confirmed:
        now = time.monotonic() - t0
        assert now < timeout_s, (machine.state, machine.events)
        m = client.conn.recv_match(blocking=True, timeout=0.02)
        out = machine.on_message(m, now) if m is not None else []
        for msg in out + machine.poll(now):
            client.send(msg)
    return time.monotonic() - t0


def download(client: Client):
    """The fence items relay-sitl holds, read by ``client`` (MISSION_REQUEST_LIST ...)."""
    client.drain()
    client.send(M.MAVLink_mission_request_list_message(1, 1, FENCE))
    count = client.recv("MISSION_COUNT", 3.0, lambda m: m.mission_type == FENCE)
    assert count is not None
    items = []
    for seq in range(count.count):
        client.send(M.MAVLink_mission_request_int_message(1, 1, seq, FENCE))
        item = client.recv("MISSION_ITEM_INT", 3.0, lambda m, s=seq: m.seq == s)
        assert item is not None, seq
        items.append(item_from_mission_item(item))
    client.send(M.MAVLink_mission_ack_message(1, 1, M.MAV_MISSION_ACCEPTED, FENCE))
    return tuple(items)


def test_fence_upload_round_trip_then_the_breach_action(tmp_path, figures):
    sitl = Sitl(tmp_path)
    gcs = Client(f"udpout:127.0.0.1:{sitl.gcs_port}")
    try:
        c = sitl.client
        assert c.recv("HEARTBEAT", 10.0) is not None
        gcs.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0,
                                             3))
        assert gcs.recv("HEARTBEAT", 5.0) is not None
        items = fence_items(AROUND, ORIGIN)
        took = drive(c, FenceUpload(items, PARAMS, target_system=1))
        print(f"\nfence upload + read back + 4 parameters over UDP: {took:.3f} s")
        # A second client reads back what the first uploaded.
        assert download(gcs) == items and len(items) == 7
        for name, want in (("FENCE_ENABLE", 1.0), ("FENCE_TYPE", 13.0),
                           ("FENCE_ALT_MAX", 200.0), ("FENCE_ACTION", 1.0)):
            gcs.send(param_request_read(name, target_system=1))
            got = gcs.recv("PARAM_VALUE", 3.0, lambda m, n=name: m.param_id == n)
            assert got is not None and got.param_value == want, name
        # Inside: enabled, present, healthy, no breach.
        st = c.recv("SYS_STATUS", 3.0)
        bit = M.MAV_SYS_STATUS_GEOFENCE
        assert st.onboard_control_sensors_present & bit and \
            st.onboard_control_sensors_enabled & bit and st.onboard_control_sensors_health & bit
        fs = c.recv("FENCE_STATUS", 3.0)
        assert fs is not None and fs.breach_status == 0
        # A new keep-in far away: the aircraft is outside it at once -> RTL.
        c.drain()
        t0 = time.monotonic()
        drive(c, FenceUpload(fence_items(ELSEWHERE, ORIGIN), (), target_system=1))
        text = c.recv("STATUSTEXT", 5.0, lambda m: "Fence Breached" in m.text)
        assert text is not None
        hb = c.recv("HEARTBEAT", 5.0, lambda m: m.custom_mode == 11)  # RTL
        assert hb is not None
        rtl_s = time.monotonic() - t0
        print(f"breach -> RTL {rtl_s:.3f} s after the upload began")
        fs = c.recv("FENCE_STATUS", 3.0, lambda m: m.breach_status == 1)
        assert fs is not None and fs.breach_type == M.FENCE_BREACH_BOUNDARY and \
            fs.breach_count >= 1
        st = c.recv("SYS_STATUS", 3.0)
        assert st.onboard_control_sensors_present & bit and \
            st.onboard_control_sensors_enabled & bit and \
            not st.onboard_control_sensors_health & bit
        figures("fence_udp.items", len(items))
        figures("fence_udp.upload_s", took)
        figures("fence_udp.rtl_after_upload_began_s", rtl_s)
        figures("fence_udp.rtl_mode", hb.custom_mode)
        figures("fence_udp.breach_status", fs.breach_status)
        figures("fence_udp.breach_count", fs.breach_count)
    finally:
        gcs.close()
        sitl.close()


def test_wind_is_streamed_as_arduplane_sends_it(tmp_path):
    """WIND (ardupilotmega 168): direction the wind comes FROM, degrees, 0 = north
    (ArduPlane/GCS_MAVLink_Plane.cpp, send_wind: degrees(atan2f(-wind.y, -wind.x)) of
    the NED wind vector), speed the horizontal magnitude, speed_z the vertical."""
    scen = dict(SCENARIO, sitl={"wind_enu_m_s": [3.0, -4.0]})  # ENU: east 3, south 4
    sitl = Sitl(tmp_path, scenario_json=scen)
    try:
        m = sitl.client.recv("WIND", 10.0)
        assert m is not None
        # Blowing towards bearing 143 deg (south-east), it comes from 323 deg (north-west):
        # NED wind (north -4, east 3), atan2(-3, 4) = -36.87 deg, i.e. 323.13 deg.
        want = math.degrees(math.atan2(-3.0, 4.0)) % 360.0
        assert want == pytest.approx(323.13, abs=0.01)
        assert m.direction % 360.0 == pytest.approx(want, abs=0.05)
        assert m.speed == pytest.approx(5.0, abs=1e-3) and m.speed_z == 0.0
        assert all(sitl.client.recv("WIND", 3.0) is not None for _ in range(3))  # streamed
    finally:
        sitl.close()
