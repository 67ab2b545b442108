"""A real `relay-sitl` process over loopback UDP, driven by a pymavlink client.

The process is started as a user would (.venv/bin/relay-sitl); each test gets its own,
on ephemeral ports, so tests run in parallel with anything else on the machine.
"""

import json
import math
import os
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

os.environ["MAVLINK20"] = "1"  # before pymavlink's mavutil picks its dialect
from pymavlink import mavutil  # noqa: E402

from protocol.mavlink_commands import (  # noqa: E402
    bank_command,
    command_long,
    companion_heartbeat,
    mavlink2,
    param_request_list,
    param_request_read,
    param_set,
    set_mode,
)

mavutil.set_dialect("ardupilotmega")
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
    def __init__(self, tmp_path: Path, extra_args=()) -> None:
        scenario = tmp_path / "scenario.json"
        scenario.write_text(json.dumps(SCENARIO))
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


def test_guided_bank_commands_turn_at_the_commanded_rate_then_loiter(sitl):
    c = sitl.client
    assert c.recv("HEARTBEAT", 3.0) is not None
    c.send(set_mode("GUIDED", target_system=1))
    ack = c.recv("COMMAND_ACK", 2.0)
    assert ack is not None and ack.result == M.MAV_RESULT_ACCEPTED
    omega = 0.1
    yaw: list[tuple[float, float]] = []
    hdg: list[tuple[float, float]] = []
    t_end = time.monotonic() + 6.0
    next_cmd = next_hb = 0.0
    while time.monotonic() < t_end:
        now = time.monotonic()
        if now >= next_hb:
            c.send(companion_heartbeat())
            next_hb = now + 1.0
        if now >= next_cmd:  # 10 Hz bank commands
            c.send(bank_command(omega, 20.0, target_system=1))
            last_cmd = time.monotonic()
            next_cmd = now + 0.1
        m = c.conn.recv_match(type=["ATTITUDE", "GLOBAL_POSITION_INT"], blocking=True,
                              timeout=0.02)
        if m is not None and m.get_type() == "ATTITUDE":
            yaw.append((m.time_boot_ms / 1000.0, m.yaw))
        elif m is not None:
            hdg.append((m.time_boot_ms / 1000.0, math.radians(m.hdg / 100.0)))
    # Steady state: the last 3 s (the lag tau = 1/3 s has long settled).
    for series in (yaw, hdg):
        t = np.array([s[0] for s in series])
        keep = t > t[-1] - 3.0
        compass = np.unwrap(np.array([s[1] for s in series])[keep])
        rate_enu = -np.polyfit(t[keep], compass, 1)[0]  # compass is clockwise
        assert rate_enu == pytest.approx(omega, rel=0.05)
        assert rate_enu == pytest.approx(omega, rel=1e-3)  # what it really does
    # Stop the stream: LOITER within GUIDED_TIMEOUT + 0.5 s of the last command.
    texts = []
    loiter = None
    while loiter is None and time.monotonic() - last_cmd < 5.0:
        m = c.conn.recv_match(type=["HEARTBEAT", "STATUSTEXT"], blocking=True, timeout=0.02)
        if m is not None and m.get_type() == "STATUSTEXT":
            texts.append(m.text)
        elif m is not None and m.custom_mode == 12:
            loiter = m
    waited = time.monotonic() - last_cmd
    assert loiter is not None
    assert 3.0 - 0.1 <= waited <= 3.0 + 0.5
    assert any("GUIDED timeout" in t for t in texts)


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
    assert names["GUIDED_TIMEOUT"] == 3.0 and "FS_ACTION" in names and "AIRSPEED_CRUISE" in names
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
