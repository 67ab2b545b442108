"""`relay-ground` as a real process over a real Zenoh session on localhost.

The test process opens a subscriber session listening on a free TCP port with multicast
scouting off; `relay-ground` connects to it, publishes, and is stopped with a signal.
"""

import collections
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from protocol import keys
from protocol.geodesy import enu_from_geodetic
from protocol.links.zenoh_config import zenoh_config
from protocol.messages import GroundFix, TruthSample, decode_as
from protocol.scenario import load_scenario
from sitl_sim.scenarios import DEFAULT_SCENARIO

pytestmark = pytest.mark.system

REPO = Path(__file__).resolve().parents[2]


def free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Listener:
    """A Zenoh session listening on localhost; the callback only queues samples."""

    def __init__(self, port: int, fleet: str) -> None:
        self.session = zenoh.open(zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]))
        self.samples: collections.deque = collections.deque()
        self.arrived = threading.Event()
        self.sub = self.session.declare_subscriber(f"{keys.PREFIX}/{fleet}/**", self._on)

    def _on(self, sample) -> None:
        self.samples.append((time.monotonic(), str(sample.key_expr), sample.payload.to_bytes()))
        self.arrived.set()

    def close(self) -> None:
        self.sub.undeclare()
        self.session.close()


@pytest.fixture
def listener():
    port = free_tcp_port()
    lis = Listener(port, "itest")
    lis.port = port
    yield lis
    lis.close()


def start_ground(*extra: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen(
        [sys.executable, "-m", "sitl_sim.ground.cli", *extra],
        cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )


def stop_ground(proc: subprocess.Popen, sig: int) -> tuple[int, float, str]:
    t0 = time.monotonic()
    proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=10.0)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
        pytest.fail(f"relay-ground ignored signal {sig}:\n{err}")
    return proc.returncode, time.monotonic() - t0, err


def count_window(samples, t_from: float, t_to: float):
    gps, truth = collections.Counter(), collections.Counter()
    for t, key, _ in samples:
        if t_from <= t < t_to:
            (gps if key.endswith("/gps") else truth)[key] += 1
    return gps, truth


@pytest.mark.parametrize("rate_hz, truth_hz", [(2.0, None), (4.0, 8.0)])
def test_fixes_and_truth_arrive_at_the_rate(listener, rate_hz, truth_hz):
    scenario = load_scenario(DEFAULT_SCENARIO)
    ids = [g.id for g in scenario.ground]
    args = ["--scenario", str(DEFAULT_SCENARIO), "--fleet", "itest", "--seed", "3",
            "--zenoh-connect", f"tcp/127.0.0.1:{listener.port}", "--rate-hz", str(rate_hz),
            "--noise-m", "2.5"]
    if truth_hz:
        args += ["--truth-rate-hz", str(truth_hz)]
    proc = start_ground(*args)
    try:
        assert listener.arrived.wait(20.0), "nothing arrived"
        t0 = time.monotonic() + 0.5  # let the link settle
        window_s = 5.0
        time.sleep(0.5 + window_s + 0.3)
    finally:
        rc, took, err = stop_ground(proc, signal.SIGINT)
    assert rc == 0, err
    assert took < 2.0, took
    samples = list(listener.samples)
    gps, truth = count_window(samples, t0, t0 + window_s)
    expected_gps = rate_hz * window_s
    expected_truth = (truth_hz or rate_hz) * window_s
    assert set(gps) == {keys.ground_gps("itest", i) for i in ids}
    assert set(truth) == {keys.truth_ground("itest", i) for i in ids}
    for key, n in gps.items():
        assert abs(n - expected_gps) <= 2, (key, n)
    for key, n in truth.items():
        assert abs(n - expected_truth) <= 2, (key, n)

    # Payloads decode; seq rises by one per message; stamps are UNIX time on the grid.
    by_key = collections.defaultdict(list)
    for _, key, payload in samples:
        _, kind, vid = keys.parse_key(key)
        msg = decode_as(GroundFix if kind == "gps" else TruthSample, payload)
        assert msg.id == vid
        by_key[key].append(msg)
    now = time.time()
    for key, msgs in by_key.items():
        seqs = [m.seq for m in msgs]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs))), key
        stamps = [m.stamp_s for m in msgs]
        assert all(b > a for a, b in zip(stamps, stamps[1:], strict=False))
        assert now - 30.0 < stamps[-1] <= now
        period = 1.0 / (rate_hz if key.endswith("/gps") else (truth_hz or rate_hz))
        gaps = [b - a for a, b in zip(stamps, stamps[1:], strict=False)]
        assert max(abs(g - period) for g in gaps) < 1e-6, key

    # Fixes scatter round the truth with the configured sigma (2.5 m per axis).
    truth_at = {(m.id, round(m.stamp_s, 6)): m.position_m
                for k, ms in by_key.items() if "/truth/" in k for m in ms}
    err = []
    for k, ms in by_key.items():
        if k.endswith("/gps"):
            for m in ms:
                ref = truth_at.get((m.id, round(m.stamp_s, 6)))
                if ref is not None:
                    e, n, _ = enu_from_geodetic(m.lat_deg, m.lon_deg, m.alt_m, scenario.origin)
                    err.append((float(e) - ref[0], float(n) - ref[1]))
                assert m.accuracy_m == 2.5
    assert len(err) > 100
    rms = math.sqrt(sum(x * x + y * y for x, y in err) / (2 * len(err)))
    assert 2.5 * 0.8 < rms < 2.5 * 1.2


def test_sigterm_and_zenoh_config_file(listener, tmp_path):
    conf = tmp_path / "zenoh.json5"
    conf.write_text(
        f"{{ mode: 'peer', connect: {{ endpoints: ['tcp/127.0.0.1:{listener.port}'] }},"
        " scouting: { multicast: { enabled: false } } }")
    proc = start_ground("--scenario", str(DEFAULT_SCENARIO), "--fleet", "itest",
                        "--zenoh-config", str(conf))
    try:
        assert listener.arrived.wait(20.0), "nothing arrived through the config file"
        time.sleep(1.0)
    finally:
        rc, took, err = stop_ground(proc, signal.SIGTERM)
    assert rc == 0 and took < 2.0, (rc, took, err)
    assert "publishing fleet 'itest'" in err and "stopped:" in err


def test_duration_ends_the_run_cleanly(listener):
    proc = start_ground("--scenario", str(DEFAULT_SCENARIO), "--fleet", "itest",
                        "--zenoh-connect", f"tcp/127.0.0.1:{listener.port}",
                        "--duration", "20", "--speedup", "20")
    try:
        _, err = proc.communicate(timeout=30.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "stopped: 492 fixes" in err  # 12 vehicles x 41 epochs (t = 0 ... 20 s at 2 Hz)


@pytest.mark.parametrize(
    "argv, needle",
    [
        (["--scenario", "/nonexistent/s.json"], "cannot read scenario file"),
        (["--scenario", str(DEFAULT_SCENARIO), "--rate-hz", "-1"], "--rate-hz"),
        (["--scenario", str(DEFAULT_SCENARIO), "--speedup", "0"], "--speedup"),
        (["--scenario", str(DEFAULT_SCENARIO), "--fleet", "a/b"], "--fleet"),
        (["--scenario", str(DEFAULT_SCENARIO), "--zenoh-config", "/nonexistent.json5"],
         "--zenoh-config"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(argv, needle):
    proc = start_ground(*argv)
    _, err = proc.communicate(timeout=30.0)
    assert proc.returncode == 2, err
    lines = [ln for ln in err.splitlines() if "relay-ground: error" in ln]
    assert len(lines) == 1 and needle in lines[0], err
    assert "Traceback" not in err
