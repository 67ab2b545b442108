"""A real `relay-sitl` process over loopback UDP, driven by a pymavlink client.

The process is started as a user would (.venv/bin/relay-sitl); each test gets its own,
on ephemeral ports, so tests run in parallel with anything else on the machine.
"""

import json
import math
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from protocol.links.mavlink import open_mavutil
from protocol.mavlink_commands import (
    bank_command,
    command_long,
    companion_heartbeat,
    mavlink2,
    param_request_list,
    param_request_read,
    param_set,
    set_mode,
)

mavutil = open_mavutil()
M = mavlink2
pytestmark = pytest.mark.system

RELAY_SITL = Path(sys.executable).with_name("relay-sitl")
SCENARIO = {
    "version": 1,
    "origin": {"lat_deg": 52.0, "lon_deg": 4.36, "alt_m": 0.0},
    "buildings": [{"box": [0, 0, 0, 10, 10, 20]}],
    "ground": [{"id": "g1", "position_m": [-50, 0, 1.5]}],
    "uavs": [{"id": 1, "position_m": [0, -100, 100], "heading_rad": 1.57}],
}


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Client:
    """A pymavlink connection (system 250, component 191)."""

    def __init__(self, url: str) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=250, source_component=191)

    @property
    def port(self) -> int:
        return self.conn.port.getsockname()[1]

    def send(self, msg) -> None:
        self.conn.mav.send(msg)

    def recv(self, kind, timeout_s=2.0, cond=lambda m: True):
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            m = self.conn.recv_match(type=kind, blocking=True, timeout=0.05)
            if m is not None and m.get_srcSystem() == 1 and cond(m):
                return m
        return None

    def drain(self) -> None:
        while self.conn.recv_match(blocking=False) is not None:
            pass

    def close(self) -> None:
        self.conn.close()


class Sitl:
    def __init__(self, tmp_path: Path, extra_args=(), scenario_json: dict | None = None) -> None:
        scenario = tmp_path / "scenario.json"
        scenario.write_text(json.dumps(SCENARIO if scenario_json is None else scenario_json))
        self.client = Client("udpin:127.0.0.1:0")
        self.gcs_port = free_udp_port()
        self.tlog = tmp_path / "uav1.tlog"
        self.started = time.monotonic()
        self.proc = subprocess.Popen(
            [str(RELAY_SITL), "--scenario", str(scenario), "--uav-id", "1",
             "--link", f"udpout:127.0.0.1:{self.client.port}",
             "--link", f"udpin:127.0.0.1:{self.gcs_port}", "--tlog", str(self.tlog),
             *extra_args],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)

    def stop(self, sig=signal.SIGINT, timeout_s=5.0) -> tuple[int, float]:
        t0 = time.monotonic()
        self.proc.send_signal(sig)
        rc = self.proc.wait(timeout_s)
        return rc, time.monotonic() - t0

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
        self.proc.stdout.close()
        self.proc.stderr.close()
        self.client.close()


@pytest.fixture
def sitl(tmp_path):
    s = Sitl(tmp_path)
    yield s
    s.close()


def test_heartbeat_and_position_arrive_within_2_s(sitl):
    hb = sitl.client.recv("HEARTBEAT", 2.0)
    gpi = sitl.client.recv("GLOBAL_POSITION_INT", 2.0)
    assert time.monotonic() - sitl.started < 2.0
    assert hb is not None and gpi is not None
    assert (hb.type, hb.autopilot, hb.custom_mode) == (M.MAV_TYPE_FIXED_WING,
                                                       M.MAV_AUTOPILOT_ARDUPILOTMEGA, 12)
    assert hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert gpi.relative_alt == pytest.approx(100_000, abs=500)
    assert hb.get_srcComponent() == 1 and hb.get_msgbuf()[0] == 0xFD  # a MAVLink 2 frame
    assert sitl.proc.poll() is None


def tlog_arrivals_sim_s(tlog: Path, msg_id: int) -> np.ndarray:
    """Simulated times at which relay-sitl received messages ``msg_id``: its tlog stamps
    are wall time at start + simulated time, and the first record is the banner at 0."""
    from sitl_sim.harness.tlog import read_tlog

    records = read_tlog(tlog)
    t0 = records[0].stamp_s
    return np.array([r.stamp_s - t0 for r in records if r.msg_id == msg_id])


def test_a_client_without_heartbeat_is_obeyed_then_the_plane_loiters_at_its_guided_point(
        tmp_path):
    """Issue 12's acceptance: bank commands from a pymavlink client that never sends a
    heartbeat are obeyed in GUIDED (turn rate within 5 %); when they stop the aircraft
    stays in GUIDED (custom_mode 15) and, from GUIDED_TIMEOUT after the last command,
    heads for and circles the point where GUIDED was entered, not where it is."""
    speedup = 8.0
    s = Sitl(tmp_path, extra_args=("--speedup", str(speedup)))
    try:
        c = s.client
        assert c.recv("HEARTBEAT", 3.0) is not None
        c.drain()
        c.send(set_mode("GUIDED", target_system=1))
        ack = c.recv("COMMAND_ACK", 2.0)
        assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
        entry = c.recv("GLOBAL_POSITION_INT", 2.0)  # within 0.1 s of entering GUIDED
        track: list[tuple[float, float, float]] = []  # (sim t, lat, lon)
        yaw: list[tuple[float, float]] = []
        modes: list[int] = []
        omega = 0.1

        def pump(until_wall_s, command=None, period_s=0.1 / speedup):
            next_cmd = 0.0
            while time.monotonic() < until_wall_s:
                now = time.monotonic()
                if command is not None and now >= next_cmd:
                    c.send(command)
                    next_cmd = now + period_s
                m = c.conn.recv_match(type=["ATTITUDE", "GLOBAL_POSITION_INT", "HEARTBEAT"],
                                      blocking=True, timeout=0.01)
                if m is None or m.get_srcSystem() != 1:
                    continue
                if m.get_type() == "ATTITUDE":
                    yaw.append((m.time_boot_ms / 1000.0, m.yaw))
                elif m.get_type() == "HEARTBEAT":
                    modes.append(m.custom_mode)
                else:
                    track.append((m.time_boot_ms / 1000.0, m.lat * 1e-7, m.lon * 1e-7))

        t = time.monotonic()
        pump(t + 15.0 / speedup, bank_command(0.0, 20.0, target_system=1))  # straight out
        pump(t + 23.0 / speedup, bank_command(omega, 20.0, target_system=1))  # a left turn
        pump(t + 110.0 / speedup)  # and nothing more
        rc, _ = s.stop()
        assert rc == 0
    finally:
        s.close()
    from protocol.geodesy import enu_from_geodetic
    from protocol.scenario import Origin

    origin = Origin(52.0, 4.36, 0.0)
    tt = np.array([p[0] for p in track])
    xy = np.array([enu_from_geodetic(p[1], p[2], 0.0, origin)[:2] for p in track])
    e0 = np.array(enu_from_geodetic(entry.lat * 1e-7, entry.lon * 1e-7, 0.0, origin)[:2])
    # The turn: the compass rate over the last 3 s of commands.
    last_cmd = tlog_arrivals_sim_s(s.tlog, 82)[-1]
    ty = np.array([y[0] for y in yaw])
    keep = (ty > last_cmd - 3.0) & (ty <= last_cmd)
    rate = -np.polyfit(ty[keep], np.unwrap(np.array([y[1] for y in yaw])[keep]), 1)[0]
    print(f"\nturn rate {rate:.5f} rad/s for {omega} commanded; last command at "
          f"t={last_cmd:.2f} s (simulated)")
    assert rate == pytest.approx(omega, rel=0.05)
    assert set(modes) == {15}  # GUIDED throughout, also after the commands stopped
    lapse = xy[np.searchsorted(tt, last_cmd)]
    assert np.hypot(*(lapse - e0)) > 250.0  # far from the guided point
    # From GUIDED_TIMEOUT (3 s) after the last command, it turns for the guided point: the
    # bearing error to it shrinks over the next 0.5 s.
    def bearing_error(t_s):
        i = np.searchsorted(tt, t_s)
        course = np.arctan2(*(xy[i + 1] - xy[i - 1])[::-1])
        to_entry = np.arctan2(*(e0 - xy[i])[::-1])
        return abs(math.remainder(to_entry - course, 2 * math.pi))
    t_lapse = last_cmd + 3.0
    assert bearing_error(t_lapse + 0.5) < bearing_error(t_lapse) - 0.02
    # And in the end it circles the guided point, at the loiter radius v / omega_max.
    late = tt > tt[-1] - 32.0  # the last lap
    d_entry = np.hypot(*(xy[late] - e0).T)
    d_lapse = np.hypot(*(xy[late] - lapse).T)
    print(f"last lap: {d_entry.min():.1f}..{d_entry.max():.1f} m from the guided point, "
          f"{d_lapse.min():.1f}..{d_lapse.max():.1f} m from where the commands lapsed")
    assert np.all(np.abs(d_entry - 100.0) < 10.0)
    assert d_lapse.max() - d_lapse.min() > 100.0  # not circling the lapse position


def test_parameters_list_read_and_set(sitl):
    c = sitl.client
    assert c.recv("HEARTBEAT", 3.0) is not None
    c.drain()
    c.send(param_request_list(target_system=1))
    values = {}
    count = None
    while count is None or len(values) < count:
        m = c.recv("PARAM_VALUE", 2.0)
        assert m is not None, f"got {len(values)} of {count} parameters"
        values[m.param_index] = (m.param_id, m.param_value)
        count = m.param_count
    names = {name: value for name, value in values.values()}
    # ArduPlane's names and defaults (ArduPlane/Parameters.cpp).
    assert names["GUIDED_TIMEOUT"] == 3.0 and names["AIRSPEED_CRUISE"] == 20.0
    assert names["FS_GCS_ENABL"] == 0.0 and names["FS_LONG_TIMEOUT"] == 5.0
    assert names["FS_LONG_ACTN"] == 0.0 and names["MAV_GCS_SYSID"] == 255.0
    c.send(param_request_read("GUIDED_TIMEOUT", target_system=1))
    m = c.recv("PARAM_VALUE", 2.0, cond=lambda m: m.param_id == "GUIDED_TIMEOUT")
    assert m.param_value == 3.0 and m.param_count == count
    index = m.param_index
    c.send(param_set("GUIDED_TIMEOUT", 2.7, target_system=1))
    m = c.recv("PARAM_VALUE", 2.0, cond=lambda m: m.param_id == "GUIDED_TIMEOUT")
    assert m.param_value == np.float32(2.7) and m.param_index == index
    c.send(param_request_read(index, target_system=1))
    m = c.recv("PARAM_VALUE", 2.0, cond=lambda m: m.param_id == "GUIDED_TIMEOUT")
    assert m.param_value == np.float32(2.7)
    c.send(param_set("NO_SUCH_PARAM", 1.0, target_system=1))
    assert c.recv("PARAM_VALUE", 0.5, cond=lambda m: m.param_id == "NO_SUCH_PARAM") is None


def test_unknown_command_gets_unsupported_ack(sitl):
    c = sitl.client
    assert c.recv("HEARTBEAT", 3.0) is not None
    c.send(command_long(31000, (1.0, 2.0), target_system=1))
    ack = c.recv("COMMAND_ACK", 2.0, cond=lambda m: m.command == 31000)
    assert ack is not None and ack.result == M.MAV_RESULT_UNSUPPORTED
    assert (ack.target_system, ack.target_component) == (250, 191)


def test_random_bytes_do_not_stop_it_flying_or_answering(sitl):
    c = sitl.client
    assert c.recv("HEARTBEAT", 3.0) is not None
    rng = random.Random(1234)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        for _ in range(300):
            data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 400)))
            if rng.random() < 0.3:
                data = b"\xfd" + data  # looks like the start of a MAVLink 2 frame
            raw.sendto(data, ("127.0.0.1", sitl.gcs_port))
    gcs = Client(f"udpout:127.0.0.1:{sitl.gcs_port}")
    try:
        gcs.send(companion_heartbeat())
        gcs.send(command_long(31000, target_system=1))
        ack = gcs.recv("COMMAND_ACK", 3.0, cond=lambda m: m.command == 31000)
        assert ack is not None and ack.result == M.MAV_RESULT_UNSUPPORTED
    finally:
        gcs.close()
    c.drain()
    first = c.recv("GLOBAL_POSITION_INT", 2.0)
    time.sleep(0.5)
    c.drain()
    second = c.recv("GLOBAL_POSITION_INT", 2.0)
    assert second.time_boot_ms > first.time_boot_ms  # the clock runs
    assert (second.lat, second.lon) != (first.lat, first.lon)  # and it flies
    status = c.recv("SYS_STATUS", 2.0)
    assert status.errors_comm > 0  # the garbage was counted
    assert sitl.proc.poll() is None


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_exits_cleanly_within_2_s(sitl, sig):
    assert sitl.client.recv("HEARTBEAT", 3.0) is not None
    rc, took = sitl.stop(sig)
    assert rc == 0 and took < 2.0


def test_tlog_reads_back_with_both_directions(sitl):
    c = sitl.client
    assert c.recv("HEARTBEAT", 3.0) is not None
    c.send(companion_heartbeat())
    c.send(command_long(31000, target_system=1))
    assert c.recv("COMMAND_ACK", 2.0) is not None
    time.sleep(0.3)
    rc, _ = sitl.stop()
    assert rc == 0
    log = mavutil.mavlink_connection(str(sitl.tlog))
    seen = set()
    stamps = []
    while (m := log.recv_match()) is not None:
        if m.get_type() != "BAD_DATA":
            seen.add((m.get_srcSystem(), m.get_type()))
            stamps.append(m._timestamp)
    assert {(1, "HEARTBEAT"), (1, "GLOBAL_POSITION_INT"), (1, "COMMAND_ACK")} <= seen
    assert {(250, "HEARTBEAT"), (250, "COMMAND_LONG")} <= seen
    assert stamps == sorted(stamps) and abs(stamps[0] - time.time()) < 60


def test_speedup_runs_simulated_time_faster(tmp_path):
    s = Sitl(tmp_path, extra_args=("--speedup", "5"))
    try:
        first = s.client.recv("GLOBAL_POSITION_INT", 3.0)
        t0 = time.monotonic()
        time.sleep(1.0)
        s.client.drain()
        later = s.client.recv("GLOBAL_POSITION_INT", 2.0)
        wall = time.monotonic() - t0
        assert (later.time_boot_ms - first.time_boot_ms) / 1000.0 == pytest.approx(
            5.0 * wall, rel=0.25)
    finally:
        s.close()


@pytest.mark.parametrize("args, needle", [
    (["--link", "bogus:1"], "--link"),
    (["--link", "udpout:127.0.0.1:notaport"], "--link"),
    (["--speedup", "abc"], "--speedup"),
    (["--uav-id", "7"], "no UAV with id 7"),
    (["--wind", "1"], "--wind"),
    (["--no-such-flag"], "unrecognized"),
])
def test_bad_input_is_one_error_line_and_exit_2(tmp_path, args, needle):
    scenario = tmp_path / "scenario.json"
    scenario.write_text(json.dumps(SCENARIO))
    base = ["--scenario", str(scenario), "--uav-id", "1"]
    if "--uav-id" in args:
        base = base[:2]
    proc = subprocess.run([str(RELAY_SITL), *base, *args], capture_output=True, text=True,
                          timeout=30)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], proc.stderr


def test_help_explains_itself():
    proc = subprocess.run([str(RELAY_SITL), "--help"], capture_output=True, text=True,
                          timeout=30)
    assert proc.returncode == 0
    for needle in ("--scenario", "--uav-id", "--link", "--speedup", "--tlog", "GUIDED",
                   "14540"):
        assert needle in proc.stdout


@pytest.mark.parametrize("url, ok", [
    ("udpin:0.0.0.0:14550", True), ("udpout:127.0.0.1:14540", True), ("udp:127.0.0.1:0", True),
    ("tcpin:127.0.0.1:5760", True), ("tcp:localhost:5760", True), ("mcast:", True),
    ("/dev/ttyUSB0,57600", True), ("/dev/ttyACM0", True),
    ("udpout:127.0.0.1:0", False), ("udpin:127.0.0.1", False), ("udpout::14550", False),
    ("tcp:127.0.0.1:70000", False), ("http://example.org", False), ("14550", False),
    ("/dev/ttyUSB0,fast", False),
])
def test_link_url_validation(url, ok):
    from sitl_sim.autopilot.cli import LinkError, check_link_url

    if ok:
        assert check_link_url(url) == url
    else:
        with pytest.raises(LinkError) as err:
            check_link_url(url)
        assert err.value.path == "--link" and url in str(err.value)
