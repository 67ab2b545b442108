"""Peer loss: one companion is SIGKILLed in the middle of a real-time mission, on both
relay-sitl profiles.

Its autopilot takes over within its timeout + 0.5 s: ArduPlane stays in GUIDED (the
recorder's MAVLink link, HEARTBEAT.custom_mode 15) and, GUIDED_TIMEOUT after the last
command, loiters about its guided point, the point where GUIDED was entered, not where
the aircraft is (relay-sitl's log; ArduPlane sends nothing); PX4 leaves OFFBOARD
COM_OF_LOSS_T after the last setpoint. The other companions drop the victim within the
Zenoh lease + 1 s (their CompanionReports: the peers each tick's plan used) and keep
commanding their own aircraft.
"""

import math
import re
import signal
import time
from datetime import datetime

import numpy as np
import pytest

from protocol.mavlink_commands import PlaneMode
from protocol.px4_offboard import OFFBOARD_CUSTOM_MODE
from protocol.scenario import load_scenario
from sitl_sim.harness.live_mission import LiveMission, RunConfig
from sitl_sim.harness.router import LEASE_S
from sitl_sim.scenarios import DEFAULT_SCENARIO

pytestmark = pytest.mark.system

DURATION_S = 20.0
KILL_AT_S = 8.0
VICTIM = 2
COM_OF_LOSS_T_S = 1.0
RELEASED = re.compile(r"^(\S+ \S+) .*GUIDED: no attitude command for [\d.]+ s .*guided point "
                      r"ENU \((-?[\d.]+), (-?[\d.]+)\)")


def _released(log_text: str) -> list[tuple[float, float, float]]:
    out = []
    for line in log_text.splitlines():
        m = RELEASED.match(line)
        if m:
            t = datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S,%f").timestamp()
            out.append((t, float(m.group(2)), float(m.group(3))))
    return out


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_killed_companion(tmp_path, autopilot, figures):
    scenario = load_scenario(DEFAULT_SCENARIO)
    guided = OFFBOARD_CUSTOM_MODE if autopilot == "px4" else int(PlaneMode.GUIDED)
    timeout_s = COM_OF_LOSS_T_S if autopilot == "px4" else scenario.sitl.guided_timeout_s
    state: dict = {}

    def kill_victim(mission: LiveMission, record) -> None:
        if record.t_s >= KILL_AT_S and "kill_unix" not in state:
            assert mission.aircraft.mode_number(VICTIM) == guided
            child = mission.processes.get(f"companion-{VICTIM}")
            mission.processes.signal(child, signal.SIGKILL)
            state["kill_unix"] = time.time()
            state["kill_t"] = record.t_s
            state["kill_pos"] = mission._uav_position(scenario.uav(VICTIM), state["kill_unix"])

    config = RunConfig(scenario_path=DEFAULT_SCENARIO, out_dir=tmp_path, duration_s=DURATION_S,
                       progress=False, plots=False, autopilot=autopilot)
    mission = LiveMission(config, on_period=kill_victim)
    result = mission.run()
    kill_unix = state["kill_unix"]
    codes = result.extras["exit_codes"]
    assert codes.pop(f"companion-{VICTIM}") == -signal.SIGKILL
    assert all(c == 0 for c in codes.values()), codes
    victim_cmds = result.command_arrivals_s[VICTIM]
    kill_t = mission.to_mission_time(kill_unix)
    assert victim_cmds.max() <= kill_t + 0.05  # its commands stopped with the kill

    modes = mission.aircraft.modes(VICTIM)
    before = [m for m in modes if m.recv_unix_s < kill_unix]
    after = [m for m in modes if m.recv_unix_s >= kill_unix]
    assert before[-1].mode_number == guided
    if autopilot == "ardupilot":
        # Still GUIDED (no mode change at all); the log says when the roll was let go
        # and which point it circles.
        assert after == [] and mission.aircraft.mode_number(VICTIM) == guided, after
        released = [r for r in _released((tmp_path / "logs" / f"sitl-{VICTIM}.log")
                                         .read_text()) if r[0] >= kill_unix - 1.0]
        assert released, "relay-sitl never let go of the last roll"
        t_rel, cx, cy = released[0]
        start = scenario.uav(VICTIM).position_m
        here = state["kill_pos"]
        print(f"UAV {VICTIM} loiters about ({cx:.0f}, {cy:.0f}) {t_rel - kill_unix:.3f} s after "
              f"the kill (GUIDED_TIMEOUT {timeout_s:g} s); it entered GUIDED near "
              f"({start[0]:.0f}, {start[1]:.0f}) and was at ({here[0]:.0f}, {here[1]:.0f})")
        assert t_rel - kill_unix <= timeout_s + 0.5
        # the guided-entry point (GUIDED came within ~1 s of the start, at 20 m/s)...
        assert math.hypot(cx - start[0], cy - start[1]) < 40.0
        # ... not where the aircraft was when its companion died (8 s of flight away)
        assert math.hypot(cx - here[0], cy - here[1]) > 80.0
        prefix = "peer_loss.ardupilot"
        figures(f"{prefix}.released_after_s", t_rel - kill_unix)
        figures(f"{prefix}.timeout_s", timeout_s)
        figures(f"{prefix}.centre_from_entry_m", math.hypot(cx - start[0], cy - start[1]))
        figures(f"{prefix}.centre_from_aircraft_m", math.hypot(cx - here[0], cy - here[1]))
    else:
        assert after, "the victim never left OFFBOARD"
        left = after[0]
        assert left.mode_number != guided, after
        print(f"UAV {VICTIM} left OFFBOARD {left.recv_unix_s - kill_unix:.3f} s after the kill "
              f"(COM_OF_LOSS_T {timeout_s:g} s)")
        assert left.recv_unix_s - kill_unix <= timeout_s + 0.5
        figures("peer_loss.px4.left_offboard_after_s", left.recv_unix_s - kill_unix)
        figures("peer_loss.px4.timeout_s", timeout_s)

    period = result.command_interval_s
    drops = []
    for uid in (1, 3):
        # Its reports (one per tick, over the bus) say which peers each plan used.
        reports = mission.reports(uid)
        assert reports.final and reports.missed == 0
        drop_unix = reports.first_drop_after(VICTIM, kill_unix - 0.01)
        assert drop_unix is not None, f"companion {uid} never dropped UAV {VICTIM}"
        print(f"companion {uid} planned without UAV {VICTIM} from "
              f"{drop_unix - kill_unix:.3f} s after the kill")
        assert drop_unix - kill_unix <= LEASE_S + 1.0
        drops.append(drop_unix - kill_unix)
        # ... and kept commanding its own aircraft, without a gap, to the end.
        arrivals = result.command_arrivals_s[uid]
        later = np.sort(arrivals[arrivals > kill_t - 1.0])
        assert later.max() >= DURATION_S - 1.0
        assert np.diff(later).max() <= 1.5 * period + 0.05
        assert mission.aircraft.mode_number(uid) == guided
        # From the drop on it plans around the one peer left.
        assert reports.peers_from(drop_unix) == {tuple({1, 3} - {uid})}
        assert result.diagnostics[uid].counters["peers_dropped"] >= 1
    figures(f"peer_loss.{autopilot}.dropped_after_max_s", max(drops))
