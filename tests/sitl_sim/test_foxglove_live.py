"""`relay-sim fast --live`: a WebSocket client watches a paced mission; bad flags exit 2.

The live test starts `relay-sim fast --live --live-port P` as a user would (a free port,
real time: --live-pace 1) and connects a `websockets` client over loopback, speaking
Foxglove's ``foxglove.sdk.v1`` protocol: it subscribes to every advertised channel and
decodes what arrives. The rates are read off the messages' own stamps (the mission
clock), so a loaded machine cannot fail them; the wall clock only bounds the pace from
below (a paced mission never runs ahead of real time).
"""

import socket
import subprocess

import numpy as np
import pytest

from protocol.buildings import load_city
from protocol.scenario import load_scenario
from sitl_sim.harness.foxglove_sink import SceneSink, live_banner
from sitl_sim.scenarios import DEFAULT_SCENARIO
from tests.processes import free_port
from tests.scene_reader import watch
from tests.system import RELAY_SIM

# A real relay-sim and a WebSocket client (tests/conftest.py).
pytestmark = pytest.mark.system

MISSION_S = 6.0
PERIOD_S = 0.5


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    out = tmp_path_factory.mktemp("fast-live")
    port = free_port(socket.SOCK_STREAM)
    cap, code, stderr = watch([RELAY_SIM, "fast", "--duration", str(MISSION_S), "--live",
                               "--live-port", str(port), "--live-pace", "1", "--out", str(out),
                               "--no-plots", "--quiet"], port, until_s=MISSION_S + 60.0)
    assert code == 0, stderr
    return cap, stderr, port


def test_the_server_says_where_it_listens(live):
    _, stderr, port = live
    assert f"live view on ws://127.0.0.1:{port} (loopback only;" in stderr


def test_a_client_gets_scene_updates_every_period_and_metrics_at_the_control_rate(live):
    cap, _, _ = live
    assert cap.subprotocol == "foxglove.sdk.v1"
    metrics = [m["t_s"] for _, m in cap.messages["/metrics"]]
    # Every period from the first one the client saw to the end: the control rate.
    assert len(metrics) >= MISSION_S / PERIOD_S / 2
    assert np.allclose(np.diff(metrics), PERIOD_S), metrics
    assert metrics[-1] == MISSION_S - PERIOD_S
    for topic in ("/uavs", "/ground/truth", "/network/tree", "/map/uav/1"):
        stamps = np.array([t for t, _ in cap.messages[topic]]) * 1e-9
        assert len(stamps) >= len(metrics) - 1, topic
        assert np.all(np.diff(stamps) <= PERIOD_S + 1e-6), topic  # 2 Hz >= 1 Hz
    # Paced: the stream lasted about as long as the mission it carried, never less.
    arrivals = cap.arrivals["/metrics"]
    assert arrivals[-1] - arrivals[0] >= 0.9 * (metrics[-1] - metrics[0])
    (entity,) = cap.latest("/network/tree").entities
    assert entity.id == "tree" and entity.lines


def test_a_late_viewer_still_gets_the_city(live):
    # The static scene was logged before the client subscribed; it is sent again on
    # subscription.
    cap, _, _ = live
    sc = load_scenario(DEFAULT_SCENARIO)
    assert len(cap.latest("/city/buildings").entities) == len(sc.buildings) == 30
    assert {e.id for e in cap.latest("/airspace").entities} == {"keep-in", "no-fly/0"}


def _one_line_error(args, tmp_path) -> str:
    proc = subprocess.run([RELAY_SIM, "fast", "--duration", "1", "--out", str(tmp_path / "o"),
                           "--no-plots", "--quiet", *args],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1, proc.stderr
    assert not (tmp_path / "o" / "summary.json").exists()  # refused before flying
    return proc.stderr


def test_bad_paths_and_ports_are_one_line_errors(tmp_path):
    err = _one_line_error(["--mcap", str(tmp_path)], tmp_path)
    assert "--mcap" in err and "is a directory" in err
    blocker = tmp_path / "file"
    blocker.write_text("")
    err = _one_line_error(["--mcap", str(blocker / "scene.mcap")], tmp_path)
    assert "--mcap" in err and "cannot create" in err
    err = _one_line_error(["--live", "--live-port", "70000"], tmp_path)
    assert "--live-port" in err and "0..65535" in err
    err = _one_line_error(["--live", "--live-pace", "0"], tmp_path)
    assert "--live-pace" in err
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        err = _one_line_error(["--live", "--live-port", str(port)], tmp_path)
    assert "--live-port" in err and f"127.0.0.1:{port}" in err and "in use" in err
    err = _one_line_error(["--live", "--live-host", "no-such-host.invalid",
                              "--live-port", "0"], tmp_path)
    assert "--live-host" in err and "no-such-host.invalid" in err


def test_the_banner_says_who_can_reach_the_server():
    assert "loopback only" in live_banner("127.0.0.1", 8765)
    assert "loopback only" in live_banner("::1", 8765)
    assert "loopback only" in live_banner("localhost", 8765)
    assert "reachable from other machines" in live_banner("0.0.0.0", 8765)


def test_a_full_queue_drops_its_oldest_frame_in_real_time(tmp_path):
    # Bounded memory, and the harness never waits: with nobody taking frames, a queue of
    # two keeps the two newest and counts the rest as dropped.
    sc = load_scenario(DEFAULT_SCENARIO)
    sink = SceneSink(sc, load_city(sc), mcap_path=tmp_path / "s.mcap", queue_frames=2)
    for k in range(5):
        sink.submit(k)
    assert (sink.frames_submitted, sink.frames_dropped) == (5, 3)
    assert [sink._queue.get_nowait() for _ in range(2)] == [3, 4]
