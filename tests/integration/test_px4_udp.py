"""relay-sitl --profile px4 over real UDP: a naive "body rates, THROTTLE_IGNORE" command
does not fly, as the PX4 release followed decides: `main` (after PR #27627) refuses
OFFBOARD for it; `1.16` takes it with thrust 0 and the aircraft glides down. Simulated
time runs 10 times faster (--speedup 10), so 20 s of flight take 2 s."""

import time

import pytest

from protocol.mavlink_commands import mavlink2
from protocol.px4_offboard import OFFBOARD_CUSTOM_MODE, PX4_MODES, rates_setpoint
from tests.integration.test_sitl_udp import Sitl

M = mavlink2
pytestmark = pytest.mark.system
SPEEDUP = 10.0


def naive(client):
    # FRD body rates, THROTTLE_IGNORE: type_mask 192, the thrust field unused
    client.send(rates_setpoint(0.0, 0.0, -0.1, None, target_system=1))


@pytest.mark.parametrize("release", ["main", "1.16"])
def test_the_naive_body_rate_command_does_not_fly(tmp_path, release):
    sitl = Sitl(tmp_path, ("--profile", "px4", "--release", release, "--speedup",
                           str(SPEEDUP)))
    try:
        c = sitl.client
        hb = c.recv("HEARTBEAT", 10.0)
        assert hb is not None and hb.autopilot == M.MAV_AUTOPILOT_PX4
        assert hb.custom_mode == PX4_MODES["AUTO_LOITER"]
        for _ in range(10):  # setpoints first, as PX4 wants
            naive(c)
            time.sleep(0.005)
        c.drain()
        c.send(M.MAVLink_set_mode_message(1, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
                                          OFFBOARD_CUSTOM_MODE))
        ack = c.recv("COMMAND_ACK", 3.0, lambda m: m.command == M.MAV_CMD_DO_SET_MODE)
        assert ack is not None
        if release == "main":
            assert ack.result == M.MAV_RESULT_TEMPORARILY_REJECTED
            assert c.recv("HEARTBEAT", 2.0).custom_mode == PX4_MODES["AUTO_LOITER"]
            return
        assert ack.result == M.MAV_RESULT_ACCEPTED
        start = c.recv("GLOBAL_POSITION_INT", 2.0)
        t0_ms, lowest = start.time_boot_ms, start.relative_alt
        offboard = True
        while True:  # 20 Hz in simulated time
            naive(c)
            m = c.conn.recv_match(type=["GLOBAL_POSITION_INT", "HEARTBEAT"], blocking=True,
                                  timeout=0.005)
            if m is None or m.get_srcSystem() != 1:
                continue
            if m.get_type() == "HEARTBEAT":
                offboard = offboard and m.custom_mode == OFFBOARD_CUSTOM_MODE
            else:
                lowest = min(lowest, m.relative_alt)
                if m.time_boot_ms - t0_ms >= 20_000:
                    break
        lost_m = (start.relative_alt - lowest) / 1e3
        print(f"\nPX4 {release}, naive command over UDP: {lost_m:.1f} m lost in 20 s, "
              f"still in OFFBOARD: {offboard}")
        assert offboard and lost_m > 20.0
    finally:
        sitl.close()
