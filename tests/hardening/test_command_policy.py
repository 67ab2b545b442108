"""The pure decisions behind the failsafe promises, on exact times (no processes).

* No fresh plan: the latest plan's continuation for at most ``fallback_horizon_s``,
  then nothing (withheld), never a stale command; the hold command only before the
  first plan, for at most ``startup_hold_s``.
* GUIDED is asked for again only when a command can follow, and at most once per
  ``guided_retry_s`` however the autopilot's mode flaps.
* The link pins the autopilot's address, drops other senders unread, follows an
  autopilot that comes back elsewhere once the pin lapses; signing round-trips.

relay-sitl's GCS failsafe (ArduPlane's FS_GCS_ENABL / FS_LONG_TIMEOUT / FS_LONG_ACTN, for
the ground station's heartbeats only) is tested in tests/sitl_sim/test_autopilot.py.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import pytest

from companion.core import CompanionCore, CorePolicy, LinkState, LinkSupervisor
from companion.daemon.autopilot_link import AutopilotLink, LinkSigning, MemoryTransport
from protocol.mavlink_commands import (
    PlaneMode,
    bank_command,
    companion_heartbeat,
    mavlink2,
    set_mode,
)
from protocol.mavlink_input import FrameReader
from protocol.scenario import parse_scenario
from protocol.signing import SigningVerifier, TimestampClock, enable_outgoing
from protocol.telemetry import AircraftTelemetry
from tests.companion.daemon.fakes import IdealAutopilot, scenario, step, wire
from tests.hardening.support import SCENARIO

M = mavlink2
T0 = 1.7e9
KEY = bytes(range(7, 39))


def _core(**overrides) -> CompanionCore:
    cfg = CorePolicy(uav_id=1, **overrides)
    return CompanionCore(scenario(), cfg, rng=np.random.default_rng(1), start_s=T0)


def _feed(core, ap, t_s):
    ap.advance_to(t_s - T0)
    for sample_s, msg in ap.take():
        core.on_telemetry(msg, T0 + sample_s)


def _deliver(ap, messages):
    for msg in messages:
        if msg is not None:
            ap.handle(wire(msg, 1, 191))


def test_a_planner_that_stops_leaves_the_aircraft_to_the_autopilot():
    core = _core()
    ap = IdealAutopilot(core.scenario.origin, core.scenario.fleet)
    period = core.period_s
    for k in range(8):  # normal service: a plan every tick
        t = T0 + k * period
        _feed(core, ap, t)
        out = step(core, t)
        _deliver(ap, out.requests + [out.tick.message])
    assert core.link_state is LinkState.ENGAGED and out.tick.source == "plan"
    last_plan_for = out.plan.request.plan_for_s
    # The planner stops: ticks without plans.
    sources = []
    for k in range(8, 16):
        t = T0 + k * period
        _feed(core, ap, t)
        _deliver(ap, core.poll(t))
        tick = core.begin_tick(t)
        _deliver(ap, [tick.message])
        sources.append((round(t - last_plan_for, 3), tick.source, tick.message is None))
    horizon = core.policy.fallback_horizon_s
    for dt, source, silent in sources:
        if dt == 0.0:  # the last plan was made for this tick
            assert source == "plan" and not silent
        elif dt <= horizon + 1e-9:
            assert source == "fallback" and not silent
        else:
            assert source == "withheld" and silent  # never a stale command, never "hold"
    assert core.counters.commands_withheld == sum(dt > horizon for dt, _, _ in sources)


def test_the_hold_command_stands_in_only_before_the_first_plan_and_not_for_long():
    core = _core(startup_hold_s=2.0)
    ap = IdealAutopilot(core.scenario.origin, core.scenario.fleet)
    period = core.period_s
    seen = []
    for k in range(10):  # heard and engaged, but no plan is ever made
        t = T0 + k * period
        _feed(core, ap, t)
        _deliver(ap, core.poll(t))
        tick = core.begin_tick(t)
        _deliver(ap, [tick.message])
        seen.append((t, tick.source))
    holds = [t for t, s in seen if s == "hold"]
    assert holds and holds[-1] - holds[0] <= 2.0 + 1e-9
    assert all(s == "withheld" for t, s in seen if t > holds[-1])
    # With nothing to command, GUIDED is no longer requested either.
    assert not core.can_command(seen[-1][0])


def _hb(mode: int):
    return wire(M.MAVLink_heartbeat_message(
        M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
        M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED, int(mode),
        M.MAV_STATE_ACTIVE, 3), 1)


def test_guided_comes_back_with_a_fresh_plan_and_is_never_flooded(figures):
    sup = LinkSupervisor(guided_mode=int(PlaneMode.GUIDED), heartbeat_timeout_s=3.0,
                         guided_retry_s=1.0, stream_retry_s=5.0, telemetry_timeout_s=2.0,
                         own_silence_s=0.75)
    t = AircraftTelemetry(parse_scenario(SCENARIO).origin, 1).apply(_hb(PlaneMode.GUIDED), 0.0)
    G = LinkSupervisor.REQUEST_GUIDED
    sup.update(t, 0.0, None)
    assert sup.state is LinkState.ENGAGED
    # Our commands stopped at 2.0 s (a hung planner); the GUIDED timeout answers at 3.0 s.
    t = t.apply(_hb(PlaneMode.LOITER), 3.0)
    assert G not in sup.update(t, 3.0, 2.0, can_command=False)
    assert sup.state is LinkState.ENGAGING
    for now in np.arange(3.05, 6.0, 0.05):  # still no plan: no request
        assert G not in sup.update(t.apply(_hb(PlaneMode.LOITER), now), now, 2.0, False)
    assert G in sup.update(t, 6.0, 2.0, can_command=True)  # a fresh plan: GUIDED at once
    # An autopilot that flaps GUIDED / LOITER every 20 ms gets one request a second.
    requests = []
    for i, now in enumerate(np.arange(6.02, 16.0, 0.02)):
        mode = PlaneMode.GUIDED if i % 2 else PlaneMode.LOITER
        t = t.apply(_hb(mode), now)
        if G in sup.update(t, now, None, can_command=True):
            requests.append(now)
    assert len(requests) <= 10 and np.all(np.diff(requests) >= 1.0 - 1e-9)
    figures("command_policy.flapping.flap_period_ms", 20)
    figures("command_policy.flapping.duration_s", 10)
    figures("command_policy.flapping.requests", len(requests))
    figures("command_policy.flapping.min_spacing_s", float(np.diff(requests).min()))


def _frame(msg, system=1, component=1, key: bytes | None = None) -> bytes:
    mav = M.MAVLink(None, srcSystem=system, srcComponent=component)
    if key is not None:
        enable_outgoing(mav, key, 0)
        mav.signing.timestamp = TimestampClock().next(time.time())
    return bytes(msg.pack(mav))


def test_the_link_pins_the_autopilot_and_follows_it_after_a_silence():
    clock = [100.0]
    transport = MemoryTransport(peer=None)
    link = AutopilotLink(transport, system_id=1, pin_timeout_s=3.0, clock=lambda: clock[0])
    a, b = ("10.0.0.1", 14550), ("10.0.0.66", 40000)
    assert not link.send(companion_heartbeat())  # no address yet: unsent
    hb = M.MAVLink_heartbeat_message(1, 3, 0, 15, 4, 3)
    transport.deliver(_frame(hb), a)
    assert [m.get_type() for m in link.receive()] == ["HEARTBEAT"] and link.peer == a
    transport.deliver(_frame(hb), b)  # a second "autopilot": dropped unread
    transport.deliver(_frame(set_mode(12, target_system=1)), b)
    assert link.receive() == [] and link.counters.foreign == 2
    assert link.send(companion_heartbeat()) and transport.peer == a
    clock[0] += 3.5  # the pinned autopilot has been silent longer than the pin lasts
    transport.deliver(_frame(hb), b)
    assert [m.get_type() for m in link.receive()] == ["HEARTBEAT"] and link.peer == b
    assert (link.counters.received, link.counters.unsent) == (2, 1)


def test_the_link_signs_and_accepts_only_signed_frames():
    clock = TimestampClock()
    transport = MemoryTransport()
    link = AutopilotLink(transport, system_id=1, signing=LinkSigning(KEY, clock))
    hb = M.MAVLink_heartbeat_message(1, 3, 0, 15, 4, 3)
    transport.deliver(_frame(hb))  # unsigned
    transport.deliver(_frame(hb, key=bytes(32 * [9])))  # another key
    transport.deliver(_frame(hb, key=KEY))
    assert [m.get_type() for m in link.receive()] == ["HEARTBEAT"]
    c = link.counters
    assert (c.unsigned, c.bad_signature, c.received) == (1, 1, 1)
    assert link.send(bank_command(0.1, 20.0, target_system=1))
    frames = FrameReader(SigningVerifier(KEY, TimestampClock())).feed(transport.written[-1],
                                                                      T0)
    assert [f.verdict.value for f in frames] == ["ok"]
    assert "LinkSigning(" in repr(link.signing) and KEY.hex() not in repr(link.signing)


def test_the_fault_hook_is_hidden_and_its_windows_are_exact():
    from companion.daemon.cli import build_parser, parse_fault

    assert "--fault" not in build_parser().format_help()
    f = parse_fault("planner-hang-after=4,hang-for=2,hang-every=5")
    assert [f.hang_until(t) for t in (3.9, 4.0, 5.9, 6.0, 9.0, 10.5, 11.0)] == \
        [None, 6.0, 6.0, None, 11.0, 11.0, None]
    assert parse_fault("planner-hang-after=1").hang_until(1e9) == math.inf
    for bad in ("planner-hang-after=x", "hang-for=2", "planner-hang-after=1,hang-every=3",
                "planner-hang-after=1,hang-for=3,hang-every=2", "sleep=1"):
        with pytest.raises(argparse.ArgumentTypeError):  # argparse: one line, exit 2
            parse_fault(bad)


def test_signing_key_and_the_new_timings_in_the_toml_file(tmp_path):
    from companion.daemon.config import ConfigError, build_config, load_toml

    toml = tmp_path / "companion.toml"
    toml.write_text('signing_key = "keys/fleet.key"\nfallback_horizon_s = 0.5\n'
                    "startup_hold_s = 2.0\n")
    cfg = build_config(load_toml(toml), {"scenario": "s.json", "uav_id": 1},
                       file_name=str(toml))
    assert cfg.signing_key == tmp_path / "keys" / "fleet.key"
    assert (cfg.policy.fallback_horizon_s, cfg.policy.startup_hold_s) == (0.5, 2.0)
    toml.write_text("startup_hold_s = 0\n")
    with pytest.raises(ConfigError, match="startup_hold_s: must be > 0"):
        build_config(load_toml(toml), {"scenario": "s.json", "uav_id": 1},
                     file_name=str(toml))
