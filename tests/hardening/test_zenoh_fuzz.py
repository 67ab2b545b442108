"""Hostile and broken Zenoh input: the companion counts each bad input and loses nothing.

Two levels, the same fuzz (`tests.hardening.fuzz_inputs`):

* in process: a `CompanionCore` on an in-memory bus, fed genuine fixes of three vehicles
  and a peer's genuine plans at 2 Hz with the fuzz interleaved, planning every period.
  Every bad input must land in exactly the counter it was made for, the tracks must
  equal an oracle tracker fed the genuine fixes alone, the peer must be the one its
  genuine plans say, and every planning problem's inputs must be finite;
* system: a real ``relay-companion`` flying a real ``relay-sitl`` over UDP MAVLink,
  connected to this test's Zenoh session, which publishes the fuzz on every key the
  companion subscribes to (ground fixes, peers' plans, liveliness tokens appearing and
  disappearing) next to genuine traffic. The companion must keep commanding at 2 Hz
  (counted in the SITL's tlog), keep publishing plans, count every bad input in its
  ``counters:`` log line (read at shutdown), not flood its log, and exit 0 on SIGINT.
  The fuzz comes in bursts: when one burst holds more than the inbox keeps for a key
  (128 KiB: a few of the ~50 KB deeply nested payloads) the surplus is shed there,
  before decoding, and counted ``shed_*``: then every bad input is in the counter it
  was made for or in the shed count of its kind, and no genuine one is lost.

The default run fuzzes 1,000 inputs per key; the ``slow`` variants 10,000.
"""

from __future__ import annotations

import json
import math
import signal
import socket
import subprocess
import time
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from companion.tracking.tracker import Tracker
from protocol import keys
from protocol.errors import MessageError
from protocol.geodesy import enu_from_geodetic
from protocol.links.zenoh_config import zenoh_config
from protocol.messages import Plan, decode_as
from protocol.scenario import load_scenario
from tests.hardening.fuzz_inputs import (
    GPS_COUNTERS,
    PLAN_COUNTERS,
    REPLAY_FIX_AGE_S,
    REPLAY_PLAN_AGE_S,
    Fuzzer,
    good_fix,
    good_plan,
)
from tests.hardening.rig import T0, CoreRig, request_inputs_finite
from tests.processes import (
    ROOT,
    Recorder,
    companion_commands,
    counters_of,
    free_port,
    log_lines,
    start,
    stop,
)

SCENARIO = ROOT / "sitl_sim" / "scenarios" / "default.json"
CI_COUNT = 1_000
FULL_COUNT = 10_000


# -- in process -------------------------------------------------------------------------
def _recent(sent: list, now_s: float, age_s: float) -> list:
    return [(k, p) for k, p, t in sent if now_s - t <= age_s]


def _in_process(n_per_key: int, seed: int, figures, prefix: str) -> None:
    rig = CoreRig(planner="ga")
    core = rig.core
    s = core.scenario
    origin = s.origin
    vehicles = tuple(g.id for g in s.ground)
    fuzz = Fuzzer(np.random.default_rng(seed), fleet="default", origin=origin,
                  vehicles=vehicles, peer_id=2, fleet_ids=tuple(u.id for u in s.uavs), own_id=1)
    oracle = Tracker(core.policy.tracker)
    expected: Counter = Counter()
    fixes_sent: list = []
    plans_sent: list = []
    good_fixes = good_plans = 0
    rig.ground.declare_token(keys.alive_uav("default", 2))
    period = core.period_s
    n_periods = 60
    per_period = math.ceil(n_per_key / n_periods)
    done = Counter()
    for k in range(n_periods + 4):
        t = T0 + k * period
        for i, g in enumerate(s.ground):
            e = g.position_m[0] + 3.0 * k * period * (1 if i % 2 else -1)
            key, payload = good_fix("default", origin, g.id, e, g.position_m[1], t, k)
            rig.publish(key, payload, t + 0.01)
            fixes_sent.append((key, payload, t))
            good_fixes += 1
            oracle.update(g.id, t, tuple(float(c) for c in
                                         enu_from_geodetic(*_lla(payload), origin)), 3.0)
        key, payload = good_plan("default", 2, (0.0, 200.0, 100.0), t, k)
        rig.publish(key, payload, t + 0.02)
        plans_sent.append((key, payload, t))
        good_plans += 1
        rig.tick(t + 0.05)
        now = t + 0.1
        for _ in range(min(per_period, n_per_key - done["gps"])):
            item = fuzz.gps(now, _recent(fixes_sent, now, REPLAY_FIX_AGE_S))
            _deliver(rig, "fix", item.key, item.payload, now)
            expected[item.counter] += 1
            done["gps"] += 1
        for _ in range(min(per_period, n_per_key - done["plan"])):
            item = fuzz.plan(now, _recent(plans_sent, now, REPLAY_PLAN_AGE_S))
            _deliver(rig, "plan", item.key, item.payload, now)
            expected[item.counter] += 1
            done["plan"] += 1
        for _ in range(min(per_period, n_per_key - done["alive"])):
            key, bad = fuzz.token_key()
            _deliver(rig, "alive", key, True, now)
            _deliver(rig, "alive", key, False, now)
            expected["liveliness_invalid"] += 2 * bad
            done["alive"] += 1
    for what in ("gps", "plan"):
        item = fuzz.huge(what, T0)
        _deliver(rig, "fix" if what == "gps" else "plan", item.key, item.payload, T0 + 1.0)
        expected[item.counter] += 1
    assert done == {"gps": n_per_key, "plan": n_per_key, "alive": n_per_key}
    c = core.counters
    for name in (*GPS_COUNTERS, *PLAN_COUNTERS, "liveliness_invalid"):
        assert getattr(c, name) == expected[name], name
    assert c.fixes_accepted + c.fixes_rejected == good_fixes
    assert c.plans_used == good_plans
    assert rig.bus.counters.oversized >= 2 and rig.bus.counters.handler_errors == 0
    # Nothing already received was lost: each track equals the oracle's.
    assert set(core.tracker.vehicle_ids) == set(vehicles)
    for gid in vehicles:
        np.testing.assert_allclose(core.tracker.track(gid).state.x, oracle.track(gid).state.x)
    # Planning went on, with finite inputs, around the genuine peer only.
    assert len(rig.requests) >= n_periods
    assert all(request_inputs_finite(r) for r in rig.requests)
    assert all(r.peer_ids == (2,) for r in rig.requests[2:])
    assert all(o.status == "ok" and math.isfinite(o.result.cost) for o in rig.outputs)
    figures(f"{prefix}.per_key", n_per_key)
    figures(f"{prefix}.bad_inputs", sum(expected.values()))
    figures(f"{prefix}.handler_errors", rig.bus.counters.handler_errors)


def _lla(payload: bytes) -> tuple[float, float, float]:
    obj = json.loads(payload)
    return obj["lat_deg"], obj["lon_deg"], obj["alt_m"]


def _deliver(rig: CoreRig, kind: str, key: str, value, now_s: float) -> None:
    """Through the bus when the key is concrete; straight to the handler (as Zenoh
    delivers a put on a key expression) when it has wildcards."""
    rig.at(now_s)
    concrete = not any(c in key for c in "*$")
    if kind == "alive":
        if concrete:
            if value:
                rig.tokens[key] = rig.ground.declare_token(key)
            else:
                rig.tokens.pop(key).undeclare()
        else:
            rig.core.on_peer_liveliness(key, value, now_s)
    elif concrete:
        rig.ground.publish(key, value)
    elif kind == "fix":
        rig.core.on_fix(key, value, now_s)
    else:
        rig.core.on_peer_plan(key, value, now_s)


def test_every_bad_input_is_counted_and_nothing_is_lost_in_process(figures):
    _in_process(CI_COUNT, seed=11, figures=figures, prefix="zenoh_fuzz.in_process")


@pytest.mark.slow
def test_every_bad_input_is_counted_and_nothing_is_lost_in_process_full(figures):
    _in_process(FULL_COUNT, seed=12, figures=figures, prefix="zenoh_fuzz.in_process_full")


# -- system -----------------------------------------------------------------------------
STARTUP_TIMEOUT_S = 240.0  # the first start may compile the numba kernels
PERIOD_S = 0.5
GENUINE = ("g1", "g2", "g3")
PEER = 2


def _system(tmp_path: Path, n_per_key: int, n_huge: int, duration_s: float, seed: int,
            figures, prefix: str) -> None:
    import zenoh

    scenario = load_scenario(SCENARIO)
    origin = scenario.origin
    z_port = free_port(socket.SOCK_STREAM)
    mav_port = free_port(socket.SOCK_DGRAM)
    endpoint = f"tcp/127.0.0.1:{z_port}"
    tlog = tmp_path / "uav1.tlog"
    comp_log = tmp_path / "companion.log"
    conf = zenoh_config(listen=[endpoint])
    block = zenoh.CongestionControl.BLOCK  # every sample is delivered: exact counts
    fuzz = Fuzzer(np.random.default_rng(seed), fleet="default", origin=origin,
                  vehicles=tuple(g.id for g in scenario.ground), peer_id=PEER,
                  fleet_ids=tuple(u.id for u in scenario.uavs), own_id=1)
    expected: Counter = Counter()
    good = Counter()
    procs: list[subprocess.Popen] = []
    with zenoh.open(conf) as session:
        plans, alive = Recorder(), Recorder()
        session.declare_subscriber(keys.uav_plan("default", 1), plans)
        session.liveliness().declare_subscriber(keys.alive_uav_all("default"), alive,
                                                history=True)
        try:
            procs.append(start(["sitl_sim.autopilot.cli", "--scenario", str(SCENARIO),
                                "--uav-id", "1", "--link", f"udpout:127.0.0.1:{mav_port}",
                                "--tlog", str(tlog)], tmp_path / "sitl.log"))
            comp = start(["companion.daemon.cli", "--scenario", str(SCENARIO), "--uav-id", "1",
                          "--mavlink", f"udpin:127.0.0.1:{mav_port}", "--zenoh-connect",
                          endpoint], comp_log)
            procs.append(comp)
            _wait_for(comp, comp_log, lambda: any(
                k == keys.alive_uav("default", 1) for _, k, _, _ in alive.snapshot()),
                STARTUP_TIMEOUT_S, "the companion's token")
            token = session.liveliness().declare_token(keys.alive_uav("default", PEER))
            fix_pubs = {g: session.declare_publisher(keys.ground_gps("default", g),
                                                     congestion_control=block)
                        for g in GENUINE}
            plan_pub = session.declare_publisher(keys.uav_plan("default", PEER),
                                                 congestion_control=block)
            peer_start = next(u.position_m for u in scenario.uavs if u.id == PEER)
            ground = {g.id: g.position_m for g in scenario.ground}
            fixes_sent: list = []
            plans_sent: list = []
            k = 0

            def genuine(now: float) -> None:
                nonlocal k
                for i, g in enumerate(GENUINE):
                    e = ground[g][0] + 4.0 * k * PERIOD_S * (1 if i % 2 else -1)
                    key, payload = good_fix("default", origin, g, e, ground[g][1], now, k)
                    fix_pubs[g].put(payload)
                    fixes_sent.append((key, payload, now))
                    good["fixes"] += 1
                key, payload = good_plan("default", PEER, peer_start, now, k)
                plan_pub.put(payload)
                plans_sent.append((key, payload, now))
                good["plans"] += 1
                k += 1

            # Genuine traffic until the companion plans (its autopilot link is up).
            t_next = time.time()
            deadline = time.monotonic() + 90.0
            while not plans.snapshot():
                if time.time() >= t_next:
                    genuine(time.time())
                    t_next += PERIOD_S
                assert comp.poll() is None, comp_log.read_text()[-3000:]
                assert time.monotonic() < deadline, "no plan:\n" + comp_log.read_text()[-3000:]
                time.sleep(0.01)
            # -- the fuzz, interleaved with the genuine traffic ----------------------------
            n_ticks = int(duration_s / PERIOD_S)
            per_tick = math.ceil(n_per_key / n_ticks)
            huge_at = set(np.linspace(2, n_ticks - 2, n_huge).astype(int).tolist())
            done = Counter()
            tokens: dict = {}
            t_fuzz0 = time.time()
            for tick in range(n_ticks):
                now = time.time()
                if now < t_next:
                    time.sleep(t_next - now)
                now = time.time()
                genuine(now)
                t_next += PERIOD_S
                for _ in range(min(per_tick, n_per_key - done["gps"])):
                    item = fuzz.gps(now, _recent(fixes_sent, now, REPLAY_FIX_AGE_S))
                    session.put(item.key, item.payload, congestion_control=block)
                    expected[item.counter] += 1
                    done["gps"] += 1
                for _ in range(min(per_tick, n_per_key - done["plan"])):
                    item = fuzz.plan(now, _recent(plans_sent, now, REPLAY_PLAN_AGE_S))
                    session.put(item.key, item.payload, congestion_control=block)
                    expected[item.counter] += 1
                    done["plan"] += 1
                for _ in range(min(per_tick, n_per_key - done["alive"])):
                    key, bad = fuzz.token_key()
                    tokens[key] = session.liveliness().declare_token(key)
                    tokens.pop(key).undeclare()
                    expected["liveliness_invalid"] += 2 * bad
                    done["alive"] += 1
                if tick in huge_at:
                    for what in ("gps", "plan"):
                        item = fuzz.huge(what, now)
                        session.put(item.key, item.payload, congestion_control=block)
                        expected[item.counter] += 1
                assert comp.poll() is None, comp_log.read_text()[-3000:]
            t_fuzz1 = time.time()
            assert done == {"gps": n_per_key, "plan": n_per_key, "alive": n_per_key}, done
            for _ in range(4):  # genuine traffic only, while the last samples drain
                time.sleep(max(0.0, t_next - time.time()))
                genuine(time.time())
                t_next += PERIOD_S
            time.sleep(1.0)
            comp.send_signal(signal.SIGINT)
            code = comp.wait(timeout=15)
            assert code == 0, comp_log.read_text()[-3000:]
            token.undeclare()
        finally:
            for proc in procs:
                stop(proc)
    _check_system(comp_log, tlog, plans, expected, good, t_fuzz0, t_fuzz1, figures, prefix)
    figures(f"{prefix}.per_key", n_per_key)
    figures(f"{prefix}.huge_payloads", 2 * n_huge)
    figures(f"{prefix}.huge_mib", len(fuzz.huge("gps", 0.0).payload) // 2**20)


def _plan_of(payload: bytes) -> int | None:
    """The UAV id of a Plan payload; None for anything else (the fuzz also lands on our
    own plan key: wildcards, and plans of UAV 2 there)."""
    try:
        return decode_as(Plan, payload).uav_id
    except MessageError:
        return None


def _wait_for(proc, log_path: Path, ready, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while not ready():
        if proc.poll() is not None or time.monotonic() > deadline:
            pytest.fail(f"no {what}:\n" + log_path.read_text()[-3000:])
        time.sleep(0.1)


def _check_system(comp_log: Path, tlog: Path, plans: Recorder, expected: Counter,
                  good: Counter, t0: float, t1: float, figures, prefix: str) -> None:
    text = comp_log.read_text(errors="replace")
    assert "Traceback" not in text, text[-3000:]
    # -- every bad input counted, every genuine one kept -----------------------------------
    c = counters_of(comp_log)
    got = {name: c.get(name, 0) for name in (*GPS_COUNTERS, *PLAN_COUNTERS,
                                              "liveliness_invalid")}
    shed = {lane: sum(v for k, v in c.items() if k.startswith(f"shed_{lane}_"))
            for lane in ("fix", "plan", "alive")}
    assert all(got[name] <= expected[name] for name in got), (got, expected)
    # What a lane shed is the bad inputs not counted, plus, on the plan lane, any of our
    # own plans echoed back by the bus that went with them (a fuzzed key of ours holds
    # only its newest samples): at most the plans made but never seen echoed.
    own_unseen = c.get("plans_made", 0) - c.get("plans_own", 0)
    for lane, names, slack in (("fix", GPS_COUNTERS, 0), ("plan", PLAN_COUNTERS, own_unseen)):
        missing = sum(expected[name] - got[name] for name in names)
        assert missing <= shed[lane] <= missing + slack, (lane, got, expected, shed, slack)
    assert expected["liveliness_invalid"] - got["liveliness_invalid"] <= shed["alive"]
    assert sum(shed.values()) <= 0.02 * sum(expected.values()), shed  # bursts only
    assert c.get("fixes_accepted", 0) + c.get("fixes_rejected", 0) == good["fixes"]
    assert c.get("plans_used", 0) == good["plans"]
    for name in ("handler_errors", "plan_errors"):
        assert c.get(name, 0) == 0, (name, c)
    # -- no hang: one command per 0.5 s all through the fuzz (the SITL's tlog) --------------
    cmds = np.array([t for t in companion_commands(tlog) if t0 - 1.0 <= t <= t1 + 1.0])
    assert len(cmds) >= 2 * (t1 - t0) - 2, f"{len(cmds)} commands in {t1 - t0:.1f} s"
    assert np.diff(cmds).max() < 0.8, f"largest gap between commands {np.diff(cmds).max()}"
    # -- planning went on: plans kept coming, with finite costs ---------------------------
    own_key = keys.uav_plan("default", 1)
    ours = [(t, decode_as(Plan, p)) for t, k, _, p in plans.snapshot()
            if t0 <= t <= t1 and k == own_key and _plan_of(p) == 1]
    assert len(ours) >= 2 * (t1 - t0) - 4, f"{len(ours)} plans in {t1 - t0:.1f} s"
    assert all(math.isfinite(p.cost) and p.cost >= 0 for _, p in ours)
    assert np.diff([t for t, _ in ours]).max() < 1.5
    assert all(b.seq > a.seq for (_, a), (_, b) in zip(ours, ours[1:], strict=False))
    # -- the log did not flood: rate-limited warnings ------------------------------------
    # From the first commanded tick on: the start-up lines (ready, the fence, the mode),
    # a fixed burst, may fall into the fuzz's first second on a loaded machine.
    lines = log_lines(comp_log)
    t_engaged = next((t for t, _, line in lines if "autopilot in GUIDED" in line), t0)
    window = [(t, level) for t, level, _ in lines if max(t0, t_engaged) <= t <= t1]
    per_second = Counter(int(t) for t, _ in window)
    warnings = sum(level == "WARNING" for _, level in window)
    assert max(per_second.values()) <= 15, per_second.most_common(3)
    assert len(window) / (t1 - t0) < 6.0, f"{len(window)} log lines in {t1 - t0:.1f} s"
    assert warnings <= 12 * ((t1 - t0) / 5.0 + 2), warnings
    assert not any(level in ("ERROR", "CRITICAL") for _, level in window)
    figures(f"{prefix}.bad_inputs", sum(expected.values()))
    figures(f"{prefix}.duration_s", t1 - t0)
    figures(f"{prefix}.commands", len(cmds))
    figures(f"{prefix}.max_command_gap_ms", 1e3 * float(np.diff(cmds).max()))
    figures(f"{prefix}.plans", len(ours))
    figures(f"{prefix}.log_lines", len(window))
    figures(f"{prefix}.warnings", warnings)
    figures(f"{prefix}.max_lines_per_s", max(per_second.values()))


@pytest.mark.system
@pytest.mark.timeout(600)
def test_relay_companion_survives_fuzzed_zenoh_input(tmp_path, figures):
    _system(tmp_path, CI_COUNT, n_huge=1, duration_s=15.0, seed=21, figures=figures,
            prefix="zenoh_fuzz.system")


@pytest.mark.system
@pytest.mark.slow
@pytest.mark.timeout(900)
def test_relay_companion_survives_fuzzed_zenoh_input_full(tmp_path, figures):
    _system(tmp_path, FULL_COUNT, n_huge=3, duration_s=60.0, seed=22, figures=figures,
            prefix="zenoh_fuzz.system_full")
