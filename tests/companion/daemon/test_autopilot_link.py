"""The MAVLink link shell over real loopback UDP: receive, send, heartbeat, bad frames."""

from __future__ import annotations

import socket
import time

import pytest

from companion.daemon.autopilot_link import (
    AutopilotLink,
    AutopilotLinkError,
    MemoryTransport,
    check_mavlink_url,
    open_mavutil,
)
from protocol.mavlink_commands import mavlink2, set_mode

M = mavlink2


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def receive_for(link: AutopilotLink, seconds: float = 2.0, want: int = 1) -> list:
    out: list = []
    end = time.monotonic() + seconds
    while time.monotonic() < end and len(out) < want:
        link.wait(0.05)
        out += link.receive()
    return out


@pytest.fixture
def pair():
    """The companion's link (udpin) and an autopilot-side pymavlink connection (udpout)."""
    port = free_udp_port()
    link = AutopilotLink.open(f"udpin:127.0.0.1:{port}", source_system=1, source_component=191)
    mavutil = open_mavutil()
    autopilot = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}", source_system=1,
                                           source_component=1)
    yield link, autopilot, port
    link.close()
    autopilot.close()


def autopilot_heartbeat(conn) -> None:
    conn.mav.heartbeat_send(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                            M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 12, M.MAV_STATE_ACTIVE)


def test_receive_send_and_heartbeat_round_trip(pair):
    link, autopilot, _ = pair
    assert link.receive() == []  # nothing yet, and it does not block
    autopilot_heartbeat(autopilot)
    got = receive_for(link)
    assert [m.get_type() for m in got] == ["HEARTBEAT"]
    assert (got[0].get_srcSystem(), got[0].custom_mode) == (1, 12)
    # The autopilot's address is now known: our messages reach it, as MAVLink 2.
    assert link.send(set_mode(15, target_system=1))
    assert link.heartbeat(100.0) and not link.heartbeat(100.5) and link.heartbeat(101.0)
    msgs = []
    end = time.monotonic() + 2.0
    while time.monotonic() < end and len(msgs) < 3:
        m = autopilot.recv_match(blocking=True, timeout=0.1)
        if m is not None:
            msgs.append(m)
    kinds = [m.get_type() for m in msgs]
    assert kinds == ["SET_MODE", "HEARTBEAT", "HEARTBEAT"]
    hb = msgs[1]
    assert hb.type == M.MAV_TYPE_ONBOARD_CONTROLLER and hb.autopilot == M.MAV_AUTOPILOT_INVALID
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 191)
    assert msgs[0].get_msgbuf()[0] == 0xFD  # MAVLink 2 framing
    c = link.counters
    assert (c.received, c.sent, c.heartbeats) == (1, 3, 2)


def test_heartbeat_keeps_a_1_hz_grid_after_a_stall():
    link = AutopilotLink(MemoryTransport(), heartbeat_period_s=1.0)
    sent = [t for t in (0.0, 0.4, 1.0, 1.2, 5.7, 5.8, 6.0, 6.99, 7.0)
            if link.heartbeat(t)]
    assert sent == [0.0, 1.0, 5.7, 6.0, 7.0]  # no burst after the stall, back on the grid


def test_garbage_is_counted_and_dropped(pair):
    link, autopilot, port = pair
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as raw:
        raw.sendto(b"\xfd\x09garbage that is not a frame" * 3, ("127.0.0.1", port))
    # The parser may take the next frame's bytes for the rest of a bogus one; it
    # resynchronises on the frames after it.
    for _ in range(3):
        autopilot_heartbeat(autopilot)
    got = receive_for(link, want=2)
    assert got and {m.get_type() for m in got} == {"HEARTBEAT"}
    assert link.counters.bad_frames >= 1


@pytest.mark.parametrize("url", ["udpin:127.0.0.1:14540", "udpout:localhost:14550",
                                 "tcp:127.0.0.1:5760", "tcpin:0.0.0.0:5760",
                                 "/dev/ttyACM0", "/dev/ttyAMA0,921600"])
def test_good_urls(url):
    assert check_mavlink_url(url) == url


@pytest.mark.parametrize("url, what", [
    ("", "expected a URL"),
    ("udpin:127.0.0.1", "HOST:PORT"),
    ("udpin:127.0.0.1:port", "not a number"),
    ("udpout:127.0.0.1:0", "out of range"),
    ("udpin:127.0.0.1:70000", "out of range"),
    ("udp:no-such-host.invalid:14550", "cannot resolve"),
    ("/dev/ttyS0,fast", "baud"),
    ("serial0", "unsupported URL"),
])
def test_bad_urls_name_the_flag(url, what):
    with pytest.raises(AutopilotLinkError) as info:
        check_mavlink_url(url)
    assert info.value.path == "--mavlink" and what in info.value.message


def test_a_port_in_use_is_a_clear_error():
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(AutopilotLinkError, match="cannot open"):
            AutopilotLink.open(f"tcpin:127.0.0.1:{port}", source_system=1,
                               source_component=191)
