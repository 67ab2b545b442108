"""`relay-sim router` carries traffic between two clients and stops cleanly on SIGINT."""

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from sitl_sim.harness.router import free_tcp_port, session_config, tcp_endpoint

RELAY_SIM = str(Path(sys.executable).with_name("relay-sim"))
pytestmark = pytest.mark.system


def test_router_relays_between_clients_and_exits_on_sigint():
    ep = tcp_endpoint(free_tcp_port())
    proc = subprocess.Popen([RELAY_SIM, "router", "--listen", ep], stderr=subprocess.PIPE,
                            text=True)
    try:
        line = proc.stderr.readline()
        assert "running" in line, line
        got: list[bytes] = []
        done = threading.Event()

        def on_sample(sample) -> None:
            got.append(bytes(sample.payload.to_bytes()))
            if len(got) >= 20:
                done.set()

        with zenoh.open(session_config("client", connect=[ep])) as sub_s, \
                zenoh.open(session_config("client", connect=[ep])) as pub_s:
            sub = sub_s.declare_subscriber("relay/v1/test/**", on_sample)
            time.sleep(0.5)  # let the subscription reach the router
            pub = pub_s.declare_publisher("relay/v1/test/x")
            deadline = time.monotonic() + 10
            i = 0
            while not done.is_set() and time.monotonic() < deadline:
                pub.put(json.dumps({"i": i}).encode())
                i += 1
                time.sleep(0.02)
            sub.undeclare()
        assert len(got) >= 20
        t0 = time.monotonic()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=5) == 0
        assert time.monotonic() - t0 < 2.0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_router_rejects_a_bad_endpoint():
    out = subprocess.run([RELAY_SIM, "router", "--listen", "tcp/nowhere"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "--listen" in out.stderr and "Traceback" not in out.stderr
