"""`relay-mavlink-bridge` against `relay-sitl` as the "rover": real processes, real UDP
MAVLink 2 with signing, a real Zenoh router (the test's).

One relay-sitl signs everything it sends and streams to three links; on each listens a
bridge: g7 with the right key, g8 with another key, g9 without a key (it accepts the
signed frames without checking them). relay-sitl's tlog holds every frame it sent, the
reference for what g7 and g9 publish.
"""

from __future__ import annotations

import math
import os
import secrets
import socket
import time

import pytest

from protocol import keys
from protocol.messages import GroundFix, decode_as
from sitl_sim.scenarios import DEFAULT_SCENARIO
from tests.hardening.support import zenoh_session
from tests.processes import Recorder, free_port, log_lines, mavutil, start, stop

pytestmark = pytest.mark.system

BRIDGE = "sitl_sim.ground.mavlink_bridge_cli"


def _key(path) -> str:
    path.write_text(secrets.token_hex(32))
    os.chmod(path, 0o600)
    return str(path)


def _positions(tlog) -> dict[tuple[int, int], int]:
    """(lat, lon) degE7 -> alt mm of every GLOBAL_POSITION_INT relay-sitl sent."""
    log = mavutil().mavlink_connection(str(tlog))
    out = {}
    while True:
        msg = log.recv_match(type="GLOBAL_POSITION_INT")
        if msg is None:
            break
        out[(msg.lat, msg.lon)] = msg.alt
    log.close()
    return out


def test_mavlink_bridge_forwards_relay_sitl(tmp_path):
    zport = free_port(socket.SOCK_STREAM)
    endpoint = f"tcp/127.0.0.1:{zport}"
    session = zenoh_session(endpoint)
    rec = Recorder()
    sub = session.declare_subscriber(keys.ground_gps_all("default"), rec)
    key, wrong = _key(tmp_path / "rover.key"), _key(tmp_path / "other.key")
    ports = [free_port(socket.SOCK_DGRAM) for _ in range(3)]
    procs = {}
    try:
        for gid, port, signing in (("g7", ports[0], key), ("g8", ports[1], wrong),
                                   ("g9", ports[2], None)):
            args = [BRIDGE, "--id", gid, "--mavlink", f"udpin:127.0.0.1:{port}",
                    "--zenoh-mode", "client", "--zenoh-connect", endpoint,
                    "--summary-s", "2", "--warn-interval-s", "1"]
            procs[gid] = start(args + (["--signing-key", signing] if signing else []),
                               tmp_path / f"{gid}.log")
        links = [a for p in ports for a in ("--link", f"udpout:127.0.0.1:{p}")]
        procs["sitl"] = start(["sitl_sim.autopilot.cli", "--scenario", str(DEFAULT_SCENARIO),
                               "--uav-id", "1", "--signing-key", key,
                               "--tlog", str(tmp_path / "sitl.tlog"), *links],
                              tmp_path / "sitl.log")
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            got = {k.split("/")[-2] for _, k, _, _ in rec.snapshot()}
            if len([1 for _, k, _, _ in rec.snapshot() if "/g7/" in k]) >= 12 and "g9" in got:
                break
            time.sleep(0.2)
    finally:
        for proc in procs.values():
            stop(proc)
        sub.undeclare()
        session.close()
    assert all(p.returncode == 0 for p in procs.values()), \
        {k: p.returncode for k, p in procs.items()}

    fixes = {gid: [decode_as(GroundFix, p) for _, k, _, p in rec.snapshot()
                   if k == keys.ground_gps("default", gid)] for gid in ("g7", "g8", "g9")}
    assert len(fixes["g7"]) >= 12 and fixes["g9"]
    assert fixes["g8"] == []  # signed with another key: every frame dropped
    g8_log = " ".join(line for _, _, line in log_lines(tmp_path / "g8.log"))
    assert "MAVLink frame dropped: bad_signature" in g8_log

    sent = _positions(tmp_path / "sitl.tlog")
    for gid in ("g7", "g9"):
        fs = fixes[gid]
        assert [f.seq for f in fs] == list(range(len(fs)))
        # At most --max-rate-hz (2): stamps (the host's: relay-sitl sends no SYSTEM_TIME)
        # at least 0.5 s apart, though GLOBAL_POSITION_INT comes at 10 Hz.
        assert all(b.stamp_s - a.stamp_s >= 0.499 for a, b in zip(fs, fs[1:], strict=False))
        for f in fs:
            lat, lon = round(f.lat_deg * 1e7), round(f.lon_deg * 1e7)
            assert (lat, lon) in sent  # exactly a position the vehicle reported
            # relay-sitl's GPS_RAW_INT: alt_ellipsoid = alt (no geoid), h_acc = 1000 mm.
            assert f.alt_m == pytest.approx(sent[(lat, lon)] * 1e-3)
        # --accuracy-m (3) until the first GPS_RAW_INT (2 Hz) is in, its h_acc after.
        accuracy = [f.accuracy_m for f in fs]
        n_default = accuracy.count(3.0)
        assert accuracy[:n_default] == [3.0] * n_default and n_default <= 1
        assert accuracy[n_default:] == pytest.approx([1.0 / math.sqrt(2.0)] *
                                                     (len(fs) - n_default))
