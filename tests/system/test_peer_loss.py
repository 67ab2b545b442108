"""Peer loss: one companion is SIGKILLed in the middle of a real-time mission.

Its autopilot must fall back to LOITER within GUIDED_TIMEOUT + 0.5 s (seen on the
recorder's MAVLink link, HEARTBEAT.custom_mode), the other companions must drop it
within the Zenoh lease + 1 s (their logs) and keep commanding their own aircraft.
"""

import signal
import time

import pytest

from protocol.mavlink_commands import PlaneMode
from protocol.scenario import load_scenario
from sitl_sim.harness.router import LEASE_S
from sitl_sim.harness.run_cmd import LiveMission, RunConfig
from sitl_sim.scenarios import DEFAULT_SCENARIO

pytestmark = pytest.mark.system

DURATION_S = 20.0
KILL_AT_S = 8.0
VICTIM = 2


def test_killed_companion(tmp_path):
    guided_timeout_s = load_scenario(DEFAULT_SCENARIO).sitl.guided_timeout_s
    state: dict = {}

    def kill_victim(mission: LiveMission, record) -> None:
        if record.t_s >= KILL_AT_S and "kill_unix" not in state:
            assert mission.aircraft.mode_number(VICTIM) == PlaneMode.GUIDED
            child = mission.processes.get(f"companion-{VICTIM}")
            mission.processes.signal(child, signal.SIGKILL)
            state["kill_unix"] = time.time()
            state["kill_t"] = record.t_s

    config = RunConfig(scenario_path=DEFAULT_SCENARIO, out_dir=tmp_path, duration_s=DURATION_S,
                       progress=False, plots=False)
    mission = LiveMission(config, on_period=kill_victim)
    result = mission.run()
    kill_unix = state["kill_unix"]
    codes = result.extras["exit_codes"]
    assert codes.pop(f"companion-{VICTIM}") == -signal.SIGKILL
    assert all(c == 0 for c in codes.values()), codes

    # The victim's autopilot: GUIDED until the kill, LOITER within GUIDED_TIMEOUT + 0.5 s.
    modes = mission.aircraft.modes(VICTIM)
    before = [m for m in modes if m.recv_unix_s < kill_unix]
    assert before[-1].mode_number == PlaneMode.GUIDED
    after = [m for m in modes if m.recv_unix_s >= kill_unix]
    assert after and after[0].mode_number == PlaneMode.LOITER, after
    loiter_s = after[0].recv_unix_s - kill_unix
    print(f"UAV {VICTIM} in LOITER {loiter_s:.3f} s after the kill "
          f"(GUIDED_TIMEOUT {guided_timeout_s:g} s)")
    assert loiter_s <= guided_timeout_s + 0.5
    # Its commands stopped with the kill.
    victim_cmds = result.command_arrivals_s[VICTIM]
    kill_t = mission.to_mission_time(kill_unix)
    assert victim_cmds.max() <= kill_t + 0.05

    for uid in (1, 3):
        log = mission.companion_log(uid)
        drop = log.first_drop_after(VICTIM, kill_unix - 0.01)
        assert drop is not None, f"companion {uid} never dropped UAV {VICTIM}"
        print(f"companion {uid} dropped UAV {VICTIM} {drop.unix_s - kill_unix:.3f} s after the "
              f"kill ({drop.kind})")
        assert drop.unix_s - kill_unix <= LEASE_S + 1.0
        # ... and kept commanding its own aircraft, without a gap, to the end.
        arrivals = result.command_arrivals_s[uid]
        later = arrivals[arrivals > kill_t - 1.0]
        assert later.max() >= DURATION_S - 1.0
        assert (later[1:] - later[:-1]).max() <= 0.75
        assert mission.aircraft.mode_number(uid) == PlaneMode.GUIDED
        # After the drop it plans around the one peer left.
        peers_after = [p for t, p in log.tick_peers if t > drop.unix_s + 0.6]
        assert peers_after and set(peers_after) == {1}
