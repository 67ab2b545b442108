"""Failsafes with real processes: the autopilot's answer to a lost companion and back.

* A companion killed with SIGKILL: relay-sitl loiters (custom mode 12) within
  GUIDED_TIMEOUT + 0.2 s of the last turn command it received, 20 times out of 20.
  One relay-sitl runs throughout (GUIDED_TIMEOUT = 1 s in its scenario, real time);
  each repetition hands it to a fresh relay-companion that was started in advance (the
  relay forwards the autopilot's traffic to one companion at a time), lets it command
  for a random while, kills it and times the LOITER announcement.
* A hung planner (the companion's hidden ``--fault`` test hook hangs its planner for
  2.25 s every 3.75 s): the companion keeps its heartbeats, stops commanding once its
  last plan's fallback is spent, and relay-sitl loiters within GUIDED_TIMEOUT + 0.2 s
  of the last command, 20 times out of 20; after each hang the companion plans again
  and takes GUIDED back. This run needs no interaction, so a module fixture starts it
  first and it runs while the other tests of this module do (its test comes last).
* The companion's heartbeat lost (its commands still flowing): relay-sitl takes its
  FS_ACTION, LOITER or RTL, FS_GCS_TIMEOUT after the last heartbeat.
* The autopilot's heartbeat lost (relay-sitl stopped with SIGSTOP): the companion stops
  commanding 3 s after the last heartbeat it received, keeps its own heartbeat, and
  after SIGCONT commands again at 2 Hz in GUIDED.

Times are arrival times at the test's UDP relay, which sits on the link between the
two processes, so commands and mode announcements are measured on one clock.
"""

from __future__ import annotations

import signal
import time

import numpy as np
import pytest

from protocol.mavlink_commands import (
    bank_command,
    companion_heartbeat,
    mavlink2,
    param_set,
    set_message_interval,
    set_mode,
)
from tests.hardening.support import (
    GUIDED,
    LOITER,
    RTL,
    Relay,
    companion,
    free_port,
    log_lines,
    mavlink_client,
    sitl,
    stop_all,
    write_scenario,
)

pytestmark = [pytest.mark.system, pytest.mark.timeout(600)]

M = mavlink2
REPS = 20
GUIDED_TIMEOUT_S = 1.0
MARGIN_S = 0.2
HANG = dict(after=4.25, duration=2.25, every=3.75)
READY = "relay-companion UAV 1 ready"


def _fast_heartbeats(relay: Relay) -> None:
    """Ask relay-sitl for 5 Hz heartbeats on the companion's link (from a test id)."""
    sender = M.MAVLink(None, srcSystem=250, srcComponent=190)
    msg = set_message_interval(M.MAVLINK_MSG_ID_HEARTBEAT, 5.0, target_system=1)
    relay.sitl_sock.sendto(msg.pack(sender), relay.sitl_addr)


def _loiter_transitions(relay: Relay) -> list[tuple[float, float]]:
    """(time of each GUIDED -> LOITER announcement, time of the last command before it)."""
    out = []
    modes = relay.modes()
    commands = relay.commands()
    for (_, before), (t, mode) in zip(modes, modes[1:], strict=False):
        if before == GUIDED and mode == LOITER:
            earlier = commands[commands < t]
            out.append((t, float(earlier[-1]) if earlier.size else float("nan")))
    return out


@pytest.fixture(scope="module")
def hang_run(tmp_path_factory):
    """relay-sitl + a relay-companion whose planner hangs periodically, left running."""
    tmp = tmp_path_factory.mktemp("hang")
    scenario = write_scenario(tmp, sitl={"guided_timeout_s": GUIDED_TIMEOUT_S})
    toml = tmp / "companion.toml"
    toml.write_text("fallback_horizon_s = 0.5\n")
    port = free_port()
    relay = Relay(port)
    fault = (f"planner-hang-after={HANG['after']},hang-for={HANG['duration']},"
             f"hang-every={HANG['every']}")
    comp = companion(tmp, scenario, port, "--config", str(toml), "--fault", fault,
                     name="companion-hang")
    ap = sitl(tmp, scenario, [relay.link], name="sitl-hang")
    yield relay, comp, ap, time.time()
    stop_all([comp, ap])
    relay.close()


def _delays(figures, prefix: str, g: np.ndarray) -> None:
    figures(f"{prefix}.repetitions", REPS)
    figures(f"{prefix}.loitered", int(g.size))
    figures(f"{prefix}.delay_min_s", float(g.min()))
    figures(f"{prefix}.delay_median_s", float(np.median(g)))
    figures(f"{prefix}.delay_max_s", float(g.max()))


def test_killed_companion_loiters_within_guided_timeout_20_of_20(tmp_path, hang_run, figures):
    scenario = write_scenario(tmp_path, sitl={"guided_timeout_s": GUIDED_TIMEOUT_S})
    rng = np.random.default_rng(20)
    ports = [free_port() for _ in range(REPS)]
    relay = Relay(ports[0])
    ap = sitl(tmp_path, scenario, [relay.link])
    comps = {k: companion(tmp_path, scenario, ports[k], name=f"companion-{k}")
             for k in (0, 1)}
    gaps: list[float] = []
    try:
        assert relay.wait_for(lambda: relay.sitl_addr, 30, [ap]), ap.tail()
        _fast_heartbeats(relay)
        for k in range(REPS):
            comp = comps[k]
            assert comp.wait_log(READY, 120), comp.tail()
            relay.switch(ports[k])
            t_switch = time.time()
            t_guided = relay.wait_for(lambda t=t_switch: relay.mode_after(t, GUIDED), 10,
                                      [ap, comp])
            assert t_guided, f"repetition {k}: no GUIDED\n{comp.tail()}\n{ap.tail()}"
            assert relay.wait_for(lambda t=t_guided: relay.commands(since_s=t).size >= 1, 5,
                                  [comp]), comp.tail()
            time.sleep(rng.uniform(0.1, 0.6))
            comp.kill()
            t_kill = time.time()
            if k + 2 < REPS:
                comps[k + 2] = companion(tmp_path, scenario, ports[k + 2],
                                         name=f"companion-{k + 2}")
            t_loiter = relay.wait_for(lambda t=t_kill: relay.mode_after(t, LOITER), 5, [ap])
            assert t_loiter, f"repetition {k}: relay-sitl did not loiter\n{ap.tail()}"
            last_cmd = relay.commands(until_s=t_loiter)[-1]
            assert last_cmd <= t_kill + 0.05
            gaps.append(t_loiter - last_cmd)
        modes = relay.modes()
    finally:
        stop_all([*comps.values(), ap])
        relay.close()
    g = np.array(gaps)
    print(f"\nSIGKILL -> LOITER after the last command: n={g.size}, min {g.min():.3f} s, "
          f"median {np.median(g):.3f} s, max {g.max():.3f} s "
          f"(GUIDED_TIMEOUT {GUIDED_TIMEOUT_S} s)")
    assert g.size == REPS
    # Never early (the commands held GUIDED: a physics step and a loop pass of
    # slack), never later than the timeout + 0.2 s.
    assert np.all(g >= GUIDED_TIMEOUT_S - 0.1), g
    assert np.all(g <= GUIDED_TIMEOUT_S + MARGIN_S), g
    assert all(m in (GUIDED, LOITER) for _, m in modes)
    _delays(figures, "failsafe.killed", g)


@pytest.mark.parametrize("action, mode", [(0, LOITER), (1, RTL)])
def test_lost_companion_heartbeat_takes_the_failsafe_action(tmp_path, action, mode, figures):
    scenario = write_scenario(tmp_path)
    port = free_port()
    ap = sitl(tmp_path, scenario, [f"udpin:127.0.0.1:{port}"])
    client = mavlink_client(f"udpout:127.0.0.1:{port}", system=1, component=191)
    fs_timeout_s = 1.5
    try:
        def recv(kind, cond=lambda m: True, timeout_s=5.0):
            end = time.monotonic() + timeout_s
            while time.monotonic() < end:
                m = client.recv_match(type=kind, blocking=True, timeout=0.05)
                if m is not None and m.get_srcSystem() == 1 and m.get_srcComponent() == 1 \
                        and cond(m):
                    return m
            return None

        deadline = time.monotonic() + 30
        while recv("HEARTBEAT", timeout_s=0.2) is None:
            client.mav.send(companion_heartbeat())
            assert time.monotonic() < deadline and ap.alive(), ap.tail()
        for name, value in (("FS_GCS_TIMEOUT", fs_timeout_s), ("FS_ACTION", float(action))):
            client.mav.send(param_set(name, value, target_system=1))
            got = recv("PARAM_VALUE", lambda m, n=name: m.param_id == n)
            assert got is not None and got.param_value == pytest.approx(value)
        client.mav.send(set_mode(GUIDED, target_system=1))
        assert recv("HEARTBEAT", lambda m: m.custom_mode == GUIDED) is not None
        # Commands at 2 Hz throughout; heartbeats at 1 Hz for 2 s, then none.
        t0 = time.time()
        last_hb = 0.0
        changed = None
        texts: list[str] = []
        next_cmd = t0
        while time.time() < t0 + 2.0 + fs_timeout_s + 2.0:
            now = time.time()
            if now < t0 + 2.0 and now - last_hb >= 1.0:
                client.mav.send(companion_heartbeat())
                last_hb = now
            if now >= next_cmd:
                client.mav.send(bank_command(0.05, 20.0, target_system=1))
                next_cmd += 0.5
            m = client.recv_match(type=["HEARTBEAT", "STATUSTEXT"], blocking=True,
                                  timeout=0.02)
            if m is not None and m.get_type() == "STATUSTEXT":
                texts.append(str(m.text))
            if m is not None and m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1 \
                    and m.custom_mode != GUIDED:
                changed = (time.time(), m.custom_mode)
                break
        assert changed is not None, ap.tail()
        t_mode, got_mode = changed
        print(f"\nFS_ACTION {action}: mode {got_mode} {t_mode - last_hb:.3f} s after the last "
              f"heartbeat (FS_GCS_TIMEOUT {fs_timeout_s} s)")
        assert got_mode == mode
        assert fs_timeout_s - 0.1 <= t_mode - last_hb <= fs_timeout_s + MARGIN_S
        assert any("Failsafe: no GCS heartbeat" in t for t in texts), texts
        prefix = f"failsafe.lost_heartbeat.{'loiter' if mode == LOITER else 'rtl'}"
        figures(f"{prefix}.fs_gcs_timeout_s", fs_timeout_s)
        figures(f"{prefix}.after_s", t_mode - last_hb)
    finally:
        client.close()
        stop_all([ap])


def test_lost_autopilot_heartbeat_stops_commanding_and_it_resumes(tmp_path, figures):
    scenario = write_scenario(tmp_path)
    port = free_port()
    relay = Relay(port)
    comp = companion(tmp_path, scenario, port)
    ap = sitl(tmp_path, scenario, [relay.link])
    try:
        assert comp.wait_log(READY, 120), comp.tail()
        t_guided = relay.wait_for(lambda: relay.mode_after(0.0, GUIDED), 20, [ap, comp])
        assert t_guided, comp.tail()
        time.sleep(2.0)
        ap.signal(signal.SIGSTOP)
        t_stop = time.time()
        time.sleep(5.0)
        beats_down = relay.times_of("HEARTBEAT", up=False)
        t_last_hb = float(beats_down[beats_down <= t_stop][-1])
        cmds = relay.commands()
        last_cmd = float(cmds[cmds < t_stop + 5.0][-1])
        print(f"\nSIGSTOP: last command {last_cmd - t_last_hb:.3f} s after the last autopilot "
              "heartbeat")
        # Commanding stops once the heartbeat is 3 s old (one loop pass of slack).
        assert 2.4 <= last_cmd - t_last_hb <= 3.0 + 0.1
        ours = relay.times_of("HEARTBEAT", up=True, since_s=t_stop)
        assert ours.size >= 4 and np.diff(ours).max() < 1.3  # our heartbeat goes on
        ap.signal(signal.SIGCONT)
        t_cont = time.time()
        t_back = relay.wait_for(lambda: relay.commands(since_s=t_cont).size >= 10, 15,
                                [ap, comp])
        assert t_back, comp.tail() + ap.tail()
        resumed = relay.commands(since_s=t_cont)
        first_hb = relay.times_of("HEARTBEAT", up=False, since_s=t_cont)[0]
        print(f"SIGCONT: first command {resumed[0] - first_hb:.3f} s after the heartbeat "
              "came back")
        assert resumed[0] - first_hb < 2.0
        gaps = np.diff(resumed)
        assert np.all(np.abs(gaps - 0.5) < 0.1), gaps  # a clean 2 Hz, no burst
        assert relay.modes()[-1][1] == GUIDED
        log = comp.log()
        assert log.count("autopilot heartbeat lost") == 1
        assert "autopilot heartbeat back" in log
        lost = log_lines(log, r"tick \d+: no command \(autopilot link lost\)")
        assert lost and all(t_stop < t < t_cont + 1.0 for t, _ in lost)
        prefix = "failsafe.autopilot_lost"
        figures(f"{prefix}.last_command_after_s", last_cmd - t_last_hb)
        figures(f"{prefix}.own_heartbeat_gap_max_s", float(np.diff(ours).max()))
        figures(f"{prefix}.first_command_after_s", resumed[0] - first_hb)
        figures(f"{prefix}.period_s", float(np.median(gaps)))
        figures(f"{prefix}.period_deviation_max_s", float(np.abs(gaps - 0.5).max()))
    finally:
        ap.signal(signal.SIGCONT)
        stop_all([comp, ap])
        relay.close()


def test_hung_planner_loiters_within_guided_timeout_20_of_20(hang_run, figures):
    relay, comp, ap, t_start = hang_run
    assert comp.wait_log(READY, 120), comp.tail()
    deadline = time.time() + 240
    while len(_loiter_transitions(relay)) < REPS + 1 and time.time() < deadline:
        assert comp.alive() and ap.alive(), comp.tail() + ap.tail()
        time.sleep(0.5)
    transitions = _loiter_transitions(relay)[:REPS]
    assert len(transitions) == REPS, f"{len(transitions)} hangs seen\n{comp.tail()}"
    g = np.array([t - last for t, last in transitions])
    print(f"\nhung planner -> LOITER after the last command: n={g.size}, min {g.min():.3f} s,"
          f" median {np.median(g):.3f} s, max {g.max():.3f} s")
    assert np.all(g >= GUIDED_TIMEOUT_S - 0.1), g
    assert np.all(g <= GUIDED_TIMEOUT_S + MARGIN_S), g
    t_end = transitions[-1][0]
    # The heartbeats never stopped: at most 1 s (+ scheduling) between two.
    beats = relay.times_of("HEARTBEAT", up=True, since_s=transitions[0][1] - 2.0)
    beats = beats[beats <= t_end]
    assert beats.size >= 10 and np.diff(beats).max() < 1.3
    # Each hang ends in GUIDED again, commanded by fresh plans.
    modes = relay.modes()
    for t, _ in transitions:
        assert any(m == GUIDED and t < tm < t + HANG["every"] for tm, m in modes)
    log = comp.log()
    assert log.count("fault injection: the planner hangs") >= REPS
    assert "turn commands withheld" in log and "TEST HOOK ACTIVE" in log
    _delays(figures, "failsafe.hung", g)
    figures("failsafe.hung.heartbeat_gap_max_s", float(np.diff(beats).max()))
    figures("failsafe.hung.guided_again", sum(
        any(m == GUIDED and t < tm < t + HANG["every"] for tm, m in modes)
        for t, _ in transitions))
