"""Failsafes with real processes, on both relay-sitl profiles: the autopilot's answer to a
lost companion, to a lost ground station, and the companion's to a lost autopilot.

* A companion killed with SIGKILL, 20 times out of 20 (the slow variant, whose figures
  SAFETY.md shows; 5 of 5 in the default run). ArduPlane profile: the aircraft stays in
  GUIDED (custom mode 15) and stops holding the last roll GUIDED_TIMEOUT after the last
  command (1 s in the scenario, real time), then loiters about its guided point
  (ArduPlane sends nothing when that happens; relay-sitl's log says it); the next
  companion finds it in GUIDED and first moves the guided point to where the aircraft
  is (MAV_CMD_DO_REPOSITION). PX4 profile: the aircraft leaves OFFBOARD COM_OF_LOSS_T
  (1 s) after the last setpoint, for the COM_OBL_RC_ACT / NAV_RCL_ACT action (Return);
  the next companion streams setpoints and takes OFFBOARD back. One relay-sitl runs
  throughout; each repetition hands it to a fresh relay-companion started in advance
  (the relay forwards the autopilot's traffic to one companion at a time), lets it
  command for a random while, then kills it.
* A hung planner (the companion's hidden ``--fault`` test hook hangs its planner for
  2.25 s every 3.75 s): the companion keeps its heartbeats and stops commanding once its
  last plan's fallback is spent; the autopilot answers as above within its timeout +
  0.2 s, 20 times out of 20 (slow; the default run checks the first 5 hangs), and after
  each hang the companion commands again: on ArduPlane after a DO_REPOSITION to here
  (its commands lapsed longer than the GUIDED_TIMEOUT it read from the autopilot), on
  PX4 by taking OFFBOARD back. A module fixture starts this run first; it runs while
  the other tests of this module do.
* The ground station's heartbeat lost (system 255; the companion's heartbeats and
  commands go on and never count): ArduPlane with FS_GCS_ENABL 1 takes FS_LONG_ACTN
  FS_LONG_TIMEOUT after the last one (RTL; 0 continues in GUIDED), and with the
  default FS_GCS_ENABL 0 does nothing; PX4 with NAV_DLL_ACT 2 returns COM_DL_LOSS_T
  after it.
* The autopilot's heartbeat lost (relay-sitl stopped with SIGSTOP): the companion stops
  commanding 3 s after the last heartbeat it received, keeps its own heartbeat, and
  after SIGCONT commands again (2 Hz in GUIDED; 20 Hz setpoints in OFFBOARD).

Times are arrival times at the test's UDP relay, which sits on the link between the
two processes, so commands and mode announcements are measured on one clock; relay-sitl's
log lines (wall-clock stamps, ms) time the GUIDED timeout, which has no MAVLink event.
"""

from __future__ import annotations

import signal
import struct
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
from protocol.px4_offboard import OFFBOARD_CUSTOM_MODE, PX4_MODES
from tests.hardening.support import (
    GUIDED,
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

pytestmark = [pytest.mark.system, pytest.mark.timeout(900)]

M = mavlink2
REPS = 20  # the slow variants; SAFETY.md's figures
CI_REPS = 5  # the default run
GUIDED_TIMEOUT_S = 1.0  # the scenario's sitl.guided_timeout_s: ArduPlane's GUIDED_TIMEOUT
COM_OF_LOSS_T_S = 1.0  # PX4's default
MARGIN_S = 0.2
HANG = dict(after=4.25, duration=2.25, every=3.75)
READY = "relay-companion UAV 1 ready"
RELEASED = r"GUIDED: no attitude command for [\d.]+ s"
AUTO_RTL = PX4_MODES["AUTO_RTL"]
PX4_INT32 = {"NAV_DLL_ACT", "COM_DL_LOSS_T"}
# What each profile's processes get, the mode that obeys, and the autopilot's timeout.
PROFILES = {
    "ardupilot": dict(sitl=(), companion=(), guided=GUIDED, timeout_s=GUIDED_TIMEOUT_S),
    "px4": dict(sitl=("--profile", "px4"), companion=("--autopilot", "px4"),
                guided=OFFBOARD_CUSTOM_MODE, timeout_s=COM_OF_LOSS_T_S),
}


def _fast_heartbeats(relay: Relay) -> None:
    """Ask relay-sitl for 5 Hz heartbeats on the companion's link (from a test id)."""
    sender = M.MAVLink(None, srcSystem=250, srcComponent=190)
    msg = set_message_interval(M.MAVLINK_MSG_ID_HEARTBEAT, 5.0, target_system=1)
    relay.sitl_sock.sendto(msg.pack(sender), relay.sitl_addr)


def _handbacks(profile: str, relay: Relay, ap) -> list[tuple[float, float]]:
    """(when the autopilot stopped obeying, the last command before it) for each time it
    did: relay-sitl's log line for ArduPlane's GUIDED timeout (no MAVLink event, the mode
    stays GUIDED), the mode announcement leaving OFFBOARD for PX4."""
    commands = relay.commands()
    if profile == "ardupilot":
        times = [t for t, _ in log_lines(ap.log(), RELEASED)]
    else:
        modes = relay.modes()
        times = [t for (_, a), (t, b) in zip(modes, modes[1:], strict=False)
                 if a == OFFBOARD_CUSTOM_MODE and b != OFFBOARD_CUSTOM_MODE]
    out = []
    for t in times:
        earlier = commands[commands < t]
        out.append((t, float(earlier[-1]) if earlier.size else float("nan")))
    return out


def _repositions(relay: Relay, since_s: float = 0.0) -> list[float]:
    return [s.t_s for s in relay.snapshot() if s.up and s.forwarded and s.kind == "COMMAND_INT"
            and s.msg.command == M.MAV_CMD_DO_REPOSITION and s.t_s >= since_s]


@pytest.fixture(scope="module", params=list(PROFILES))
def hang_run(request, tmp_path_factory):
    """relay-sitl + a relay-companion whose planner hangs periodically, left running."""
    profile = request.param
    p = PROFILES[profile]
    tmp = tmp_path_factory.mktemp(f"hang-{profile}")
    scenario = write_scenario(tmp, sitl={"guided_timeout_s": GUIDED_TIMEOUT_S})
    toml = tmp / "companion.toml"
    toml.write_text("fallback_horizon_s = 0.5\n")
    port = free_port()
    relay = Relay(port)
    fault = (f"planner-hang-after={HANG['after']},hang-for={HANG['duration']},"
             f"hang-every={HANG['every']}")
    comp = companion(tmp, scenario, port, "--config", str(toml), "--fault", fault,
                     *p["companion"], name="companion-hang")
    ap = sitl(tmp, scenario, [relay.link], *p["sitl"], name="sitl-hang")
    yield profile, relay, comp, ap
    stop_all([comp, ap])
    relay.close()


def _delays(figures, prefix: str, reps: int, g: np.ndarray) -> None:
    figures(f"{prefix}.repetitions", reps)
    figures(f"{prefix}.handed_back", int(g.size))
    figures(f"{prefix}.delay_min_s", float(g.min()))
    figures(f"{prefix}.delay_median_s", float(np.median(g)))
    figures(f"{prefix}.delay_max_s", float(g.max()))


def _killed(tmp_path, profile: str, reps: int, figures=None) -> None:
    """``reps`` companions in turn, each SIGKILLed: the autopilot takes over every time
    within its timeout + 0.2 s (figures recorded if ``figures`` is given)."""
    p = PROFILES[profile]
    guided = p["guided"]
    scenario = write_scenario(tmp_path, sitl={"guided_timeout_s": GUIDED_TIMEOUT_S})
    rng = np.random.default_rng(20)
    ports = [free_port() for _ in range(reps)]
    relay = Relay(ports[0])
    ap = sitl(tmp_path, scenario, [relay.link], *p["sitl"])
    comps = {k: companion(tmp_path, scenario, ports[k], *p["companion"], name=f"companion-{k}")
             for k in (0, 1)}
    gaps: list[float] = []
    kills: list[float] = []
    try:
        assert relay.wait_for(lambda: relay.sitl_addr, 30, [ap]), ap.tail()
        _fast_heartbeats(relay)
        for k in range(reps):
            comp = comps[k]
            assert comp.wait_log(READY, 120), comp.tail()
            relay.switch(ports[k])
            t_switch = time.time()
            t_guided = relay.wait_for(lambda t=t_switch: relay.mode_after(t, guided), 10,
                                      [ap, comp])
            assert t_guided, f"repetition {k}: not in {guided}\n{comp.tail()}\n{ap.tail()}"
            # commands from this companion (after the switch: in GUIDED it stayed)
            assert relay.wait_for(lambda t=t_switch: relay.commands(since_s=t).size >= 1, 5,
                                  [comp]), comp.tail()
            if profile == "ardupilot" and k > 0:
                # found in GUIDED: the guided point moved to here before its first command
                first = relay.commands(since_s=t_switch)[0]
                assert any(t_switch <= t <= first for t in _repositions(relay, t_switch)), \
                    f"repetition {k}: no DO_REPOSITION first\n{comp.tail()}"
            time.sleep(rng.uniform(0.1, 0.6))
            comp.kill()
            t_kill = time.time()
            kills.append(t_kill)
            if k + 2 < reps:
                comps[k + 2] = companion(tmp_path, scenario, ports[k + 2], *p["companion"],
                                         name=f"companion-{k + 2}")
            done = relay.wait_for(
                lambda t=t_kill: [h for h in _handbacks(profile, relay, ap) if h[0] > t], 5,
                [ap])
            assert done, f"repetition {k}: the autopilot did not take over\n{ap.tail()}"
            t_back, last_cmd = done[0]
            assert last_cmd <= t_kill + 0.05
            gaps.append(t_back - last_cmd)
        modes = relay.modes()
    finally:
        stop_all([*comps.values(), ap])
        relay.close()
    g = np.array(gaps)
    print(f"\n[{profile}] SIGKILL -> the autopilot takes over after the last command: "
          f"n={g.size}, min {g.min():.3f} s, median {np.median(g):.3f} s, max {g.max():.3f} s"
          f" (timeout {p['timeout_s']} s)")
    assert g.size == reps
    # Never early (the commands held it: a physics step and a loop pass of slack), never
    # later than the timeout + 0.2 s.
    assert np.all(g >= p["timeout_s"] - 0.1), g
    assert np.all(g <= p["timeout_s"] + MARGIN_S), g
    after_first = [m for t, m in modes if t >= kills[0]]
    if profile == "ardupilot":
        assert set(after_first) == {GUIDED}  # the GUIDED timeout is no mode change
    else:
        assert set(after_first) <= {OFFBOARD_CUSTOM_MODE, AUTO_RTL}
    if figures is not None:
        _delays(figures, f"failsafe.{profile}.killed", reps, g)
        figures(f"failsafe.{profile}.killed.timeout_s", p["timeout_s"])


def test_killed_companion_hands_back_to_the_autopilot_5_of_5(tmp_path, hang_run):
    _killed(tmp_path, hang_run[0], CI_REPS)  # the hung-planner run goes on meanwhile


@pytest.mark.slow
def test_killed_companion_hands_back_to_the_autopilot_20_of_20(tmp_path, hang_run, figures):
    _killed(tmp_path, hang_run[0], REPS, figures)  # the hung-planner run goes on meanwhile


def _gcs_case(tmp_path, profile, params, expect_mode, fs_timeout_s):
    """GCS heartbeats (system 255) for 2 s, the companion's (system 1) and its commands
    throughout; the mode and when it changed, relative to the last GCS heartbeat."""
    scenario = write_scenario(tmp_path)
    port = free_port()
    ap = sitl(tmp_path, scenario, [f"udpin:127.0.0.1:{port}"], *PROFILES[profile]["sitl"])
    client = mavlink_client(f"udpout:127.0.0.1:{port}", system=255, component=190)
    gcs_hb = M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3)
    co = M.MAVLink(None, srcSystem=1, srcComponent=191)

    def as_companion(msg):
        client.write(msg.pack(co))

    def recv(kind, cond=lambda m: True, timeout_s=5.0):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            m = client.recv_match(type=kind, blocking=True, timeout=0.05)
            if m is not None and m.get_srcSystem() == 1 and m.get_srcComponent() == 1 \
                    and cond(m):
                return m
        return None

    guided = PROFILES[profile]["guided"]
    try:
        deadline = time.monotonic() + 30
        while recv("HEARTBEAT", timeout_s=0.2) is None:
            client.mav.send(gcs_hb)
            assert time.monotonic() < deadline and ap.alive(), ap.tail()
        for name, value in params:
            wire_value, kind = float(value), M.MAV_PARAM_TYPE_REAL32
            if profile == "px4" and name in PX4_INT32:  # PX4 sends integers bytewise
                wire_value = struct.unpack("<f", struct.pack("<i", int(value)))[0]
                kind = M.MAV_PARAM_TYPE_INT32
            client.mav.send(param_set(name, wire_value, target_system=1, param_type=kind))
            got = recv("PARAM_VALUE", lambda m, n=name: m.param_id == n)
            assert got is not None, name
            back = got.param_value
            if kind == M.MAV_PARAM_TYPE_INT32:
                back = struct.unpack("<i", struct.pack("<f", back))[0]
            assert back == pytest.approx(value), name
        t0 = time.time()
        last_gcs = 0.0
        next_cmd = t0
        changed = None
        texts: list[str] = []
        requested = False
        while time.time() < t0 + 2.0 + 2 * fs_timeout_s + 1.0:
            now = time.time()
            if now < t0 + 2.0 and now - last_gcs >= 0.5:
                client.mav.send(gcs_hb)
                last_gcs = now
            if now >= next_cmd:  # the companion: heartbeat and commands, never stopping
                as_companion(companion_heartbeat())
                if profile == "ardupilot":
                    as_companion(bank_command(0.05, 20.0, target_system=1))
                else:
                    from protocol.px4_offboard import attitude_setpoint

                    as_companion(attitude_setpoint(0.1, 0.03, 0.0, 0.3, target_system=1))
                next_cmd += 0.05 if profile == "px4" else 0.5
            if not requested and now > t0 + 0.3:
                as_companion(set_mode(guided, target_system=1) if profile == "ardupilot" else
                             M.MAVLink_set_mode_message(1, 1, guided))
                requested = True
            m = client.recv_match(type=["HEARTBEAT", "STATUSTEXT"], blocking=True,
                                  timeout=0.01)
            if m is None or m.get_srcSystem() != 1:
                continue
            if m.get_type() == "STATUSTEXT":
                texts.append(str(m.text))
            elif m.get_srcComponent() == 1 and now > t0 + 1.0 and m.custom_mode != guided:
                changed = (time.time(), m.custom_mode)
                break
        end = time.monotonic() + 1.0  # the announcement follows the mode's HEARTBEAT
        while changed is not None and time.monotonic() < end:
            m = client.recv_match(type="STATUSTEXT", blocking=True, timeout=0.05)
            if m is not None and m.get_srcSystem() == 1:
                texts.append(str(m.text))
        return changed, last_gcs, texts
    finally:
        client.close()
        stop_all([ap])


@pytest.mark.parametrize("profile, params, expect", [
    ("ardupilot", (("FS_GCS_ENABL", 1.0), ("FS_LONG_TIMEOUT", 1.5), ("FS_LONG_ACTN", 1.0)),
     RTL),
    ("ardupilot", (("FS_GCS_ENABL", 1.0), ("FS_LONG_TIMEOUT", 1.5), ("FS_LONG_ACTN", 0.0)),
     None),  # GUIDED, continue
    ("ardupilot", (("FS_LONG_TIMEOUT", 1.5), ("FS_LONG_ACTN", 1.0)), None),  # FS_GCS_ENABL 0
    ("px4", (("NAV_DLL_ACT", 2.0), ("COM_DL_LOSS_T", 5.0)), AUTO_RTL),
], ids=["ardupilot-rtl", "ardupilot-continue", "ardupilot-off", "px4-return"])
def test_lost_gcs_heartbeat_takes_the_failsafe_action(tmp_path, profile, params, expect,
                                                     figures, request):
    fs_timeout_s = dict(params).get("FS_LONG_TIMEOUT", dict(params).get("COM_DL_LOSS_T"))
    changed, last_gcs, texts = _gcs_case(tmp_path, profile, params, expect, fs_timeout_s)
    prefix = f"failsafe.gcs.{request.node.callspec.id.replace('-', '_')}"
    figures(f"{prefix}.timeout_s", fs_timeout_s)
    if expect is None:
        assert changed is None, changed  # still in GUIDED, obeying, 2 timeouts later
        if dict(params).get("FS_GCS_ENABL"):
            assert any("GCS Failsafe On: switched to GUIDED" in t for t in texts), texts
        else:
            assert not any("Failsafe" in t for t in texts), texts
        figures(f"{prefix}.mode_changes", 0)
        return
    assert changed is not None
    t_mode, got = changed
    print(f"\n[{profile}] {dict(params)}: mode {got} {t_mode - last_gcs:.3f} s after the last "
          f"GCS heartbeat")
    assert got == expect
    assert fs_timeout_s - 0.1 <= t_mode - last_gcs <= fs_timeout_s + MARGIN_S + 0.5
    word = "GCS Failsafe On" if profile == "ardupilot" else "data link lost"
    assert any(word in t for t in texts), texts
    figures(f"{prefix}.after_s", t_mode - last_gcs)


@pytest.mark.parametrize("profile", list(PROFILES))
def test_lost_autopilot_heartbeat_stops_commanding_and_it_resumes(tmp_path, profile,
                                                                 figures):
    p = PROFILES[profile]
    scenario = write_scenario(tmp_path)
    port = free_port()
    relay = Relay(port)
    comp = companion(tmp_path, scenario, port, *p["companion"])
    ap = sitl(tmp_path, scenario, [relay.link], *p["sitl"])
    period = 0.5 if profile == "ardupilot" else 0.05
    try:
        assert comp.wait_log(READY, 120), comp.tail()
        t_guided = relay.wait_for(lambda: relay.mode_after(0.0, p["guided"]), 20, [ap, comp])
        assert t_guided, comp.tail()
        time.sleep(2.0)
        ap.signal(signal.SIGSTOP)
        t_stop = time.time()
        time.sleep(5.0)
        beats_down = relay.times_of("HEARTBEAT", up=False)
        t_last_hb = float(beats_down[beats_down <= t_stop][-1])
        cmds = relay.commands()
        last_cmd = float(cmds[cmds < t_stop + 5.0][-1])
        print(f"\n[{profile}] SIGSTOP: last command {last_cmd - t_last_hb:.3f} s after the last "
              "autopilot heartbeat")
        # Commanding stops once the heartbeat is 3 s old (one loop pass of slack).
        assert 3.0 - period - 0.1 <= last_cmd - t_last_hb <= 3.0 + 0.1
        ours = relay.times_of("HEARTBEAT", up=True, since_s=t_stop)
        assert ours.size >= 4 and np.diff(ours).max() < 1.3  # our heartbeat goes on
        ap.signal(signal.SIGCONT)
        t_cont = time.time()
        t_back = relay.wait_for(
            lambda: relay.mode_after(t_cont + 0.1, p["guided"]) and
            relay.commands(since_s=t_cont).size >= 10, 15, [ap, comp])
        assert t_back, comp.tail() + ap.tail()
        resumed = relay.commands(since_s=t_cont)
        first_hb = relay.times_of("HEARTBEAT", up=False, since_s=t_cont)[0]
        print(f"[{profile}] SIGCONT: first command {resumed[0] - first_hb:.3f} s after the "
              "heartbeat came back")
        assert resumed[0] - first_hb < 2.0
        time.sleep(2.0)
        steady = relay.commands(since_s=relay.mode_after(t_cont + 0.1, p["guided"]))
        gaps = np.diff(steady)
        assert np.all(np.abs(gaps - period) < max(0.1, period)), gaps  # steady, no burst
        assert relay.modes()[-1][1] == p["guided"]
        prefix = f"failsafe.{profile}.autopilot_lost"
        figures(f"{prefix}.last_command_after_s", last_cmd - t_last_hb)
        figures(f"{prefix}.own_heartbeat_gap_max_s", float(np.diff(ours).max()))
        figures(f"{prefix}.first_command_after_s", resumed[0] - first_hb)
        figures(f"{prefix}.period_s", float(np.median(gaps)))
        figures(f"{prefix}.period_deviation_max_s", float(np.abs(gaps - period).max()))
        log = comp.log()
        assert log.count("autopilot heartbeat lost") == 1
        assert "autopilot heartbeat back" in log
        lost = log_lines(log, r"tick \d+: no command \(autopilot link lost\)")
        assert lost and all(t_stop < t < t_cont + 1.0 for t, _ in lost)
    finally:
        ap.signal(signal.SIGCONT)
        stop_all([comp, ap])
        relay.close()


def _hung(hang_run, reps: int, figures=None) -> None:
    """The first ``reps`` hangs of the module's run: each handed back within the timeout
    + 0.2 s, the heartbeats going on, commanding again after it."""
    profile, relay, comp, ap = hang_run
    p = PROFILES[profile]
    assert comp.wait_log(READY, 120), comp.tail()
    deadline = time.time() + 240
    while len(_handbacks(profile, relay, ap)) < reps + 1 and time.time() < deadline:
        assert comp.alive() and ap.alive(), comp.tail() + ap.tail()
        time.sleep(0.5)
    handbacks = _handbacks(profile, relay, ap)[:reps]
    assert len(handbacks) == reps, f"{len(handbacks)} hangs seen\n{comp.tail()}"
    g = np.array([t - last for t, last in handbacks])
    print(f"\n[{profile}] hung planner -> the autopilot takes over after the last command: "
          f"n={g.size}, min {g.min():.3f} s, median {np.median(g):.3f} s, max {g.max():.3f} s")
    assert np.all(g >= p["timeout_s"] - 0.1), g
    assert np.all(g <= p["timeout_s"] + MARGIN_S), g
    t_end = handbacks[-1][0]
    # The heartbeats never stopped: at most 1 s (+ scheduling) between two.
    beats = relay.times_of("HEARTBEAT", up=True, since_s=handbacks[0][1] - 2.0)
    beats = beats[beats <= t_end]
    assert beats.size >= 10 and np.diff(beats).max() < 1.3
    # After each hang the companion commands again, from fresh plans: ArduPlane after
    # moving its guided point to here (its commands lapsed past GUIDED_TIMEOUT, which
    # it read: 1 s), PX4 by taking OFFBOARD back.
    commands = relay.commands()
    for t, _ in handbacks:
        nxt = commands[commands > t]
        assert nxt.size and nxt[0] < t + HANG["every"], t
        if profile == "ardupilot":
            assert any(t < r <= nxt[0] for r in _repositions(relay, t)), t
        else:
            assert relay.mode_after(t, OFFBOARD_CUSTOM_MODE) is not None
    if profile == "ardupilot":
        assert all(m == GUIDED for _, m in relay.modes(since_s=handbacks[0][0] - 5.0))
        assert "autopilot parameter GUIDED_TIMEOUT = 1" in comp.log()
    log = comp.log()
    assert log.count("fault injection: the planner hangs") >= reps
    assert "turn commands withheld" in log and "TEST HOOK ACTIVE" in log
    if figures is not None:
        _delays(figures, f"failsafe.{profile}.hung", reps, g)
        figures(f"failsafe.{profile}.hung.heartbeat_gap_max_s", float(np.diff(beats).max()))


def test_hung_planner_hands_back_within_the_timeout_5_of_5(hang_run):
    _hung(hang_run, CI_REPS)


@pytest.mark.slow
def test_hung_planner_hands_back_within_the_timeout_20_of_20(hang_run, figures):
    _hung(hang_run, REPS, figures)
