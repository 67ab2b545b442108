"""The bus contract, checked on the in-memory bus and on real Zenoh sessions alike."""

from __future__ import annotations

import json
import socket
import threading
import time

import pytest

from protocol import keys
from protocol.links.bus import BusError, InMemoryNetwork, ZenohBus
from protocol.links.zenoh_config import zenoh_config

# Real Zenoh sessions (tests/conftest.py: real-clock tests run one at a time).
pytestmark = pytest.mark.system


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Recorder:
    """A handler that only records (as the daemon's only enqueue), thread-safe."""

    def __init__(self) -> None:
        self.items: list = []
        self._lock = threading.Lock()

    def __call__(self, key, value) -> None:
        with self._lock:
            self.items.append((key, value))

    def wait_for(self, n: int, timeout_s: float = 5.0) -> list:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            with self._lock:
                if len(self.items) >= n:
                    return list(self.items)
            time.sleep(0.01)
        with self._lock:
            return list(self.items)


@pytest.fixture(params=["memory", "zenoh"])
def pair(request):
    """Two buses that can hear each other, and a settle() for asynchronous delivery."""
    if request.param == "memory":
        net = InMemoryNetwork()
        a, b = net.bus(), net.bus()
        yield a, b, (lambda: None)
        a.close()
        b.close()
        return
    ep = f"tcp/127.0.0.1:{free_port()}"
    a = ZenohBus(zenoh_config(None, listen=[ep]))
    b = ZenohBus(zenoh_config(None, connect=[ep]))
    yield a, b, (lambda: time.sleep(0.3))
    b.close()
    a.close()


def test_publish_reaches_matching_subscribers_including_the_publisher(pair):
    a, b, settle = pair
    gps, plans, own = Recorder(), Recorder(), Recorder()
    a.subscribe(keys.ground_gps_all("f"), gps)
    a.subscribe("relay/v1/f/**", plans)
    b.subscribe(keys.uav_plan_all("f"), own)
    settle()
    b.publish(keys.ground_gps("f", "car-1"), b"fix")
    b.publish(keys.uav_plan("f", 2), b"plan")
    b.publish(keys.uav_plan("g", 2), b"other fleet")
    assert gps.wait_for(1) == [("relay/v1/f/ground/car-1/gps", b"fix")]
    assert sorted(plans.wait_for(2)) == [("relay/v1/f/ground/car-1/gps", b"fix"),
                                         ("relay/v1/f/uav/2/plan", b"plan")]
    assert own.wait_for(1) == [("relay/v1/f/uav/2/plan", b"plan")]  # local delivery
    time.sleep(0.1)
    assert len(gps.items) == 1 and len(own.items) == 1


def test_liveliness_history_put_and_delete(pair):
    a, b, settle = pair
    b.declare_token(keys.alive_uav("f", 2))
    settle()
    seen = Recorder()
    a.subscribe_liveliness(keys.alive_uav_all("f"), seen, history=True)
    assert seen.wait_for(1) == [("relay/v1/f/alive/uav/2", True)]  # already alive
    late = Recorder()
    a.subscribe_liveliness(keys.alive_uav_all("f"), late, history=False)
    settle()
    token = b.declare_token(keys.alive_uav("f", 3))
    assert seen.wait_for(2)[1] == ("relay/v1/f/alive/uav/3", True)
    token.undeclare()
    assert seen.wait_for(3)[2] == ("relay/v1/f/alive/uav/3", False)
    b.close()  # closing withdraws the remaining token
    assert seen.wait_for(4)[3] == ("relay/v1/f/alive/uav/2", False)
    assert ("relay/v1/f/alive/uav/2", True) not in late.wait_for(2)
    assert ("relay/v1/f/alive/uav/3", False) in late.items


def test_keys_are_checked(pair):
    a, _, _ = pair
    with pytest.raises(BusError):
        a.publish("relay/v1/f/uav/*/plan", b"x")  # a pattern, not a key
    with pytest.raises(BusError):
        a.declare_token("relay/v1/f/alive/uav/*")
    with pytest.raises(BusError):
        a.subscribe("relay//v1", Recorder())


def test_in_memory_bus_refuses_use_after_close():
    net = InMemoryNetwork()
    bus = net.bus()
    sub_rec = Recorder()
    sub = bus.subscribe("x/*", sub_rec)
    bus.publish("x/1", b"a")
    sub.undeclare()
    bus.publish("x/2", b"b")
    assert sub_rec.items == [("x/1", b"a")] and net.published[-1] == ("x/2", b"b")
    bus.close()
    with pytest.raises(BusError, match="after close"):
        bus.publish("x/1", b"a")


def test_zenoh_config_files_and_endpoints(tmp_path):
    with pytest.raises(BusError) as info:
        zenoh_config(tmp_path / "missing.json5")
    assert info.value.path == "--zenoh-config"
    bad = tmp_path / "bad.json5"
    bad.write_text("{ mode: ")
    with pytest.raises(BusError) as info:
        zenoh_config(bad)
    assert info.value.path == "--zenoh-config"
    good = tmp_path / "good.json5"
    good.write_text('{ mode: "peer", connect: { endpoints: ["tcp/10.1.1.1:7447"] } }')
    conf = zenoh_config(good, connect=["tcp/127.0.0.1:7447"], listen=["tcp/127.0.0.1:0"])
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(conf.get_json("listen/endpoints")) == ["tcp/127.0.0.1:0"]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("mode")) == "peer"
    plain = zenoh_config(good)  # the file alone keeps its endpoints and scouting
    assert json.loads(plain.get_json("connect/endpoints")) == ["tcp/10.1.1.1:7447"]
