"""`relay-sim run --live --mcap`: a real-time mission as real processes, watched and recorded.

ONE 10 s mission of the default scenario through the real CLI, with a `websockets`
client on the live server the whole time (a free port over loopback) and the scene
written to an MCAP file. The file holds a message per recorded period on every
per-period topic and no tracks (they stay in the companions' processes); the client
receives the metrics of every period from the first it saw, at the control rate by the
mission clock; and the companions still command every period on time (the existing
jitter bound of test_mission_run), the scene being served by the harness.
"""

import json
import socket

import numpy as np
import pytest

from tests.processes import free_port
from tests.scene_reader import read_mcap, watch
from tests.system import RELAY_SIM, tail

pytestmark = pytest.mark.system

MISSION_S = 10.0
PERIOD_S = 0.5


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    out = tmp_path_factory.mktemp("run-scene")
    port = free_port(socket.SOCK_STREAM)
    cap, code, stderr = watch([RELAY_SIM, "run", "--duration", str(MISSION_S), "--live",
                               "--live-port", str(port), "--mcap", str(out / "scene.mcap"),
                               "--out", str(out), "--no-plots"], port,
                              until_s=MISSION_S + 120.0)
    assert code == 0, tail(stderr)
    return {"capture": cap, "scene": read_mcap(out / "scene.mcap"),
            "summary": json.loads((out / "summary.json").read_text()), "stderr": stderr}


def test_the_file_holds_every_recorded_period(mission):
    scene, s = mission["scene"], mission["summary"]
    periods = s["periods"]
    assert periods == MISSION_S / PERIOD_S
    for topic in ("/uavs", "/uavs/plans", "/ground/truth", "/ground/fixes", "/network/tree",
                  "/metrics", "/tf", "/map/uav/1", "/map/ground/g1"):
        assert scene.count(topic) == periods, topic
    assert "/ground/tracks" not in scene.messages
    assert len(scene.latest("/city/buildings").entities) == 30
    stamps = np.array([t for t, _ in scene.messages["/metrics"]]) * 1e-9
    assert stamps[0] == pytest.approx(s["epoch0_unix_s"], abs=1e-6)
    assert np.allclose(np.diff(stamps), PERIOD_S)
    # The file starts with the mission: the city is logged at its first period.
    assert scene.messages["/city/buildings"][0][0] == scene.messages["/metrics"][0][0]
    # The recorder saw the companions' plans: every UAV's from early on.
    assert [e.id for e in scene.latest("/uavs/plans").entities] == ["plan/1", "plan/2", "plan/3"]
    assert scene.metadata["relay-mission"]["mode"] == "run"


def test_a_live_client_gets_every_period(mission):
    cap = mission["capture"]
    metrics = [m["t_s"] for _, m in cap.messages["/metrics"]]
    assert len(metrics) >= MISSION_S / PERIOD_S / 2, metrics
    assert np.allclose(np.diff(metrics), PERIOD_S) and metrics[-1] == MISSION_S - PERIOD_S
    assert len(cap.messages["/uavs"]) >= len(metrics)
    assert len(cap.latest("/city/buildings").entities) == 30


def test_the_companions_keep_their_period(mission):
    s = mission["summary"]
    assert all(code == 0 for code in s["exit_codes"].values())
    assert s["command_jitter_p99_s"] <= 0.050
    for u in s["uavs"]:
        assert u["max_command_gap_s"] <= 0.75, u
