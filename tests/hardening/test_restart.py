"""A companion restarted mid-mission rejoins within 5 s (real processes).

Two relay-sitl and two relay-companion processes fly UAVs 1 and 2; the test's Zenoh
router session publishes three ground vehicles' fixes at 2 Hz. Once both companions
command with three tracks and one peer each, companion 1 is killed (SIGKILL) and
started again with the same arguments. From its start, within 5 s, it must have
rebuilt its tracks from fresh fixes, picked up its peer's plans, and commanded its
autopilot from a fresh plan ("tracks 3, peers 1, link engaged"); its peer must plan
around it again (peers 1). The numba cache is warm after the first start, so the
restart is the cost of a warm start. On both relay-sitl profiles: ArduPlane stays in
GUIDED meanwhile, and the restarted companion first moves its guided point to where the
aircraft is (MAV_CMD_DO_REPOSITION); PX4 gets its setpoints back before COM_OF_LOSS_T or
is put back in OFFBOARD.
"""

from __future__ import annotations

import re
import time

import numpy as np
import pytest

from protocol import keys
from tests.hardening.support import (
    FixPublisher,
    Relay,
    client_config,
    companion,
    free_port,
    log_lines,
    sitl,
    stop_all,
    write_scenario,
    zenoh_listen,
    zenoh_session,
)

pytestmark = [pytest.mark.system, pytest.mark.timeout(240)]

REJOIN_S = 5.0
_JOINED = r"tick \d+: u=\S+ rad/s \(plan\).*tracks 3, peers 1, link engaged"


def _first(text: str, pattern: str, since_s: float) -> float | None:
    hits = [t for t, _ in log_lines(text, pattern) if t >= since_s]
    return hits[0] if hits else None


PROFILES = {"ardupilot": ((), ()), "px4": (("--profile", "px4"), ("--autopilot", "px4"))}


@pytest.mark.parametrize("profile", list(PROFILES))
def test_a_restarted_companion_rejoins_within_5_s(tmp_path, profile, figures):
    sitl_args, companion_args = PROFILES[profile]
    scenario = write_scenario(tmp_path)
    endpoint = zenoh_listen()
    session = zenoh_session(endpoint)
    plans: list[tuple[float, str]] = []
    session.declare_subscriber(keys.uav_plan_all("default"),
                               lambda s: plans.append((time.time(), str(s.key_expr))))
    fixes = FixPublisher(session)
    fixes.start()
    zenoh = ("--zenoh-config", str(client_config(tmp_path, endpoint)))
    ports = {1: free_port(), 2: free_port()}
    relays = {u: Relay(ports[u]) for u in (1, 2)}
    comps = {u: companion(tmp_path, scenario, ports[u], *companion_args, uav_id=u,
                          zenoh=zenoh, name=f"companion-{u}") for u in (1, 2)}
    aps = {u: sitl(tmp_path, scenario, [relays[u].link], *sitl_args, uav_id=u,
                   name=f"sitl-{u}") for u in (1, 2)}
    restarted = None
    try:
        procs = [*comps.values(), *aps.values()]
        for u in (1, 2):
            assert comps[u].wait_log(_JOINED, 120), comps[u].tail() + aps[u].tail()
        time.sleep(2.0)
        comps[1].kill()
        t_kill = time.time()
        time.sleep(1.0)
        restarted = companion(tmp_path, scenario, ports[1], *companion_args, uav_id=1,
                              zenoh=zenoh, name="companion-1-restarted")
        t_start = restarted.started_s
        procs = [restarted, comps[2], *aps.values()]
        assert restarted.wait_log(_JOINED, 30), restarted.tail()
        peer_back = relays[1].wait_for(
            lambda: _first(comps[2].log(), r"tick \d+: u=.*peers 1,", t_start), 10, procs)
        time.sleep(1.0)
        for p in procs:
            assert p.alive(), p.tail()
    finally:
        stop_all([restarted, *comps.values(), *aps.values()])
        for r in relays.values():
            r.close()
        fixes.stop()
        session.close()
    log = restarted.log()
    t_ready = _first(log, r"relay-companion UAV 1 ready", t_start)
    t_cmd = float(relays[1].commands(since_s=t_start)[0])
    t_joined = _first(log, _JOINED, t_start)
    warm = re.search(r"planner warmed up in ([\d.]+) s", log)
    peer_gone = _first(comps[2].log(), r"tick \d+: u=.*peers 0,", t_kill)
    own_plans = [t for t, k in plans if k.endswith("/uav/1/plan") and t >= t_start]
    print(f"\n[{profile}] restart: ready {t_ready - t_start:.2f} s after the start (planner "
          f"warm-up {warm.group(1)} s), first command {t_cmd - t_start:.2f} s, tracks 3 + peers "
          f"1 + "
          f"planned command {t_joined - t_start:.2f} s, peer plans around it again "
          f"{peer_back - t_start:.2f} s, first plan published {own_plans[0] - t_start:.2f} s")
    assert peer_gone is not None and peer_gone < t_start  # its peer had let it go
    assert t_joined - t_start <= REJOIN_S
    assert peer_back - t_start <= REJOIN_S
    assert own_plans and own_plans[0] - t_start <= REJOIN_S
    # Commanding resumed at 2 Hz (ArduPlane) or 20 Hz (PX4).
    resumed = relays[1].commands(since_s=t_joined)
    assert resumed.size >= 2 and np.all(np.diff(resumed) < 0.65)
    if profile == "ardupilot":
        reposition = [x.t_s for x in relays[1].snapshot() if x.up and x.kind == "COMMAND_INT"
                      and x.msg.command == 192 and x.t_s >= t_start]
        assert reposition and reposition[0] <= t_cmd  # the guided point to here, first
    else:
        streamed = relays[1].commands(since_s=t_joined)  # 20 Hz setpoints
        assert streamed.size >= 10 and np.diff(streamed).max() < 0.15
    for name, value in (("ready_s", t_ready - t_start), ("warmup_s", float(warm.group(1))),
                        ("first_command_s", t_cmd - t_start), ("rejoined_s", t_joined - t_start),
                        ("peer_back_s", peer_back - t_start),
                        ("first_plan_s", own_plans[0] - t_start)):
        figures(f"restart.{profile}.{name}", value)
