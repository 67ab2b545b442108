"""relay-companion against relay-sitl: real processes, real UDP MAVLink, real Zenoh.

The test's own Zenoh session listens on a free localhost TCP port (the companion
connects to it) and plays the ground: it publishes GroundFixes of three vehicles at
2 Hz. relay-sitl flies UAV 1 with two links: one to the companion, one to a watcher
port of the test (to see its mode), and a tlog of every packet it received (to count
the companion's SET_ATTITUDE_TARGET frames). After ~12 s of steady operation the
companion is stopped with SIGINT: it must exit 0 within 2 s and withdraw its token.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

from protocol import keys
from protocol.geodesy import geodetic_from_enu
from protocol.links.zenoh_config import zenoh_config
from protocol.mavlink_commands import PlaneMode
from protocol.messages import GroundFix, Plan, UavState, decode_as, encode
from protocol.scenario import load_scenario
from tests.processes import Recorder, free_port, mavutil, start, stop

pytestmark = [pytest.mark.system, pytest.mark.timeout(420)]

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "sitl_sim" / "scenarios" / "default.json"
STARTUP_TIMEOUT_S = 240.0  # the first start may compile the numba kernels
OBSERVE_S = 12.0


def test_companion_flies_the_sitl_over_zenoh(tmp_path):
    import zenoh

    scenario = load_scenario(SCENARIO)
    n_points = scenario.planner.horizon_len + 1
    z_port = free_port(socket.SOCK_STREAM)
    mav_port = free_port(socket.SOCK_DGRAM)
    watch_port = free_port(socket.SOCK_DGRAM)
    endpoint = f"tcp/127.0.0.1:{z_port}"
    tlog = tmp_path / "uav1.tlog"

    conf = zenoh_config(listen=[endpoint])
    mu = mavutil()
    watcher = mu.mavlink_connection(f"udpin:127.0.0.1:{watch_port}", source_system=250)
    procs: list[subprocess.Popen] = []
    with zenoh.open(conf) as session:
        plans, states, alive = Recorder(), Recorder(), Recorder()
        session.declare_subscriber(keys.uav_plan("default", 1), plans)
        session.declare_subscriber(keys.uav_state("default", 1), states)
        session.liveliness().declare_subscriber(keys.alive_uav_all("default"), alive,
                                                history=True)
        try:
            sitl = start(["sitl_sim.autopilot.cli", "--scenario", str(SCENARIO), "--uav-id",
                          "1", "--link", f"udpout:127.0.0.1:{mav_port}", "--link",
                          f"udpout:127.0.0.1:{watch_port}", "--tlog", str(tlog), "-v"],
                         tmp_path / "sitl.log")
            procs.append(sitl)
            comp = start(["companion.daemon.cli", "--scenario", str(SCENARIO), "--uav-id", "1",
                          "--mavlink", f"udpin:127.0.0.1:{mav_port}", "--zenoh-connect",
                          endpoint], tmp_path / "companion.log")
            procs.append(comp)
            _run(session, scenario, comp, watcher, plans, alive, tmp_path)
            # -- SIGINT: exit 0 within 2 s, token withdrawn ------------------------------
            t_sig = time.monotonic()
            comp.send_signal(signal.SIGINT)
            code = comp.wait(timeout=10)
            took = time.monotonic() - t_sig
            log = (tmp_path / "companion.log").read_text()
            assert code == 0, log[-3000:]
            assert took < 2.0, f"shutdown took {took:.2f} s"
            end = time.monotonic() + 3.0
            while time.monotonic() < end and not any(
                    k == "relay/v1/default/alive/uav/1" and kind == zenoh.SampleKind.DELETE
                    for _, k, kind, _ in alive.snapshot()):
                time.sleep(0.05)
            assert any(k == "relay/v1/default/alive/uav/1" and kind == zenoh.SampleKind.DELETE
                       for _, k, kind, _ in alive.snapshot()), "token not withdrawn"
            assert "counters:" in log and "stopped" in log
        finally:
            for proc in procs:
                stop(proc)
            watcher.close()
    # -- what reached the autopilot: the tlog of everything relay-sitl received ----------
    _check_tlog(tlog, mu, plans)
    # -- what the companion published ---------------------------------------------------
    got = [decode_as(Plan, p) for _, k, _, p in plans.snapshot()]
    assert len(got) >= 2 * OBSERVE_S - 4
    for plan in got:
        # The shared ground track: the horizon points and every second between them.
        horizon = plan.times_s[0] + np.concatenate(
            [[0.0], np.cumsum(scenario.planner.horizon_steps_s)])
        assert plan.uav_id == 1 and len(plan.commands_rad_s) == n_points - 1
        assert len(plan.positions_m) == len(plan.times_s) >= n_points
        assert all(np.min(np.abs(np.asarray(plan.times_s) - h)) < 1e-6 for h in horizon)
        assert np.all(np.diff(plan.times_s) <= 1.0 + 1e-6)
        assert all(abs(u) <= scenario.fleet.max_turn_rate_rad_s + 1e-9
                   for u in plan.commands_rad_s)
    stamps = np.array([t for t, *_ in plans.snapshot()])
    firsts = np.array([p.times_s[0] for p in got])
    # Absolute UNIX times: each plan starts at the tick after it was published.
    assert np.all(np.abs(firsts - stamps) < 1.5)
    assert np.all(np.diff(firsts) > 0)
    # The ground fixes reached the planner: with vehicles to relay, the cost is positive.
    assert got[-1].cost > 0 and got[-1].beta >= 0
    st = [decode_as(UavState, p) for _, _, _, p in states.snapshot()]
    assert st and st[-1].mode == "GUIDED" and st[-1].uav_id == 1


def _run(session, scenario, comp, watcher, plans, alive, tmp_path) -> None:
    """Wait for the companion, then publish fixes at 2 Hz while watching the SITL."""
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    token = "relay/v1/default/alive/uav/1"
    while not any(k == token for _, k, _, _ in alive.snapshot()):
        if comp.poll() is not None or time.monotonic() > deadline:
            pytest.fail("companion did not come up:\n"
                        + (tmp_path / "companion.log").read_text()[-3000:])
        time.sleep(0.2)
    pubs = {g.id: session.declare_publisher(keys.ground_gps("default", g.id))
            for g in scenario.ground[:3]}
    seq = 0
    guided_at = None
    t_start = time.monotonic()
    next_fix = t_start
    while True:
        now = time.monotonic()
        if now >= next_fix:
            for i, g in enumerate(scenario.ground[:3]):
                e = g.position_m[0] + 5.0 * (now - t_start) * (1 if i % 2 else -1)
                lat, lon, alt = geodetic_from_enu(e, g.position_m[1], 0.0, scenario.origin)
                fix = GroundFix(g.id, float(lat), float(lon), float(alt), 3.0, seq, time.time())
                pubs[g.id].put(encode(fix))
            seq += 1
            next_fix += 0.5
        msg = watcher.recv_match(type="HEARTBEAT", blocking=False)
        while msg is not None:
            if msg.get_srcSystem() == 1 and msg.custom_mode == PlaneMode.GUIDED \
                    and guided_at is None:
                guided_at = now
            msg = watcher.recv_match(type="HEARTBEAT", blocking=False)
        if guided_at is not None and now - guided_at >= OBSERVE_S:
            break
        if now - t_start > 60.0:
            pytest.fail("the SITL never reached GUIDED:\n"
                        + (tmp_path / "companion.log").read_text()[-3000:])
        assert comp.poll() is None, (tmp_path / "companion.log").read_text()[-3000:]
        time.sleep(0.02)
    for pub in pubs.values():
        pub.undeclare()


def _check_tlog(tlog: Path, mu, plans) -> None:
    log = mu.mavlink_connection(str(tlog))
    stamps, modes = [], []
    while True:
        msg = log.recv_match()
        if msg is None:
            break
        kind = msg.get_type()
        if kind == "SET_ATTITUDE_TARGET" and msg.get_srcComponent() == 191:
            stamps.append(msg._timestamp)
        elif kind == "SET_MODE" and msg.get_srcComponent() == 191:
            modes.append(msg.custom_mode)
    assert modes and set(modes) == {int(PlaneMode.GUIDED)}
    s = np.array(stamps)
    assert len(s) >= 2 * OBSERVE_S
    window = s[s >= s[-1] - 10.0]
    assert 18 <= len(window) <= 22, f"{len(window)} commands in the last 10 s"
    gaps = np.diff(s[-len(window):])
    assert np.median(gaps) == pytest.approx(0.5, abs=0.02)
    assert gaps.max() < 0.8
