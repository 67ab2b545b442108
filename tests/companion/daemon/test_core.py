"""CompanionCore: fixes, peers, telemetry, link supervision and the command pipeline."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.control.planning import (
    PlanInputs,
    UavTrack,
    horizon_times_s,
    plan_step,
    track_positions_m,
)
from companion.core import (
    CompanionCore,
    CorePolicy,
    LinkState,
    LinkSupervisor,
    SequenceGuard,
    command_at,
    extend_track,
    predict_own_state,
    solve,
)
from companion.tracking.motion_models import POS_INDEX
from companion.tracking.tracker import Tracker
from protocol import keys
from protocol.mavlink_commands import PlaneMode, decode_turn_command, mavlink2
from protocol.messages import Plan, UavState, decode, decode_as
from protocol.telemetry import AircraftTelemetry
from tests.companion.daemon.fakes import (
    IdealAutopilot,
    fix_payload,
    plan_payload,
    scenario,
    step,
    wire,
)

M = mavlink2
T0 = 1.7e9  # UNIX time of the tests' start
CORE_LOG = "companion.core"


def make_core(**overrides) -> CompanionCore:
    s = scenario()
    cfg = CorePolicy(uav_id=1, **overrides)
    return CompanionCore(s, cfg, rng=np.random.default_rng(cfg.rng_seed), start_s=T0)


def make_autopilot(core: CompanionCore, **kw) -> IdealAutopilot:
    return IdealAutopilot(core.scenario.origin, core.scenario.fleet, **kw)


def feed(core: CompanionCore, ap: IdealAutopilot, t_s: float) -> None:
    """Fly the autopilot to ``t_s`` and hand the core its telemetry at the sample times."""
    ap.advance_to(t_s - T0)
    for sample_s, msg in ap.take():
        core.on_telemetry(msg, T0 + sample_s)


def deliver(ap: IdealAutopilot, messages) -> None:
    for msg in messages:
        ap.handle(wire(msg, 1, 191))


def run_loop(core, ap, n_ticks, start_k=0, fixes=True):
    """The service's order of work, on exact times: telemetry, fixes, step, send."""
    period = core.period_s
    outs = []
    for k in range(start_k, start_k + n_ticks):
        t = T0 + k * period
        feed(core, ap, t)
        if fixes:
            for gid, e, n in (("g1", -300.0, 0.0), ("g2", 300.0, 0.0),
                              ("g3", 0.0, 300.0)):
                key, payload = fix_payload(core.scenario.origin, gid, e + 2.0 * k, n, t, k)
                core.on_fix(key, payload, t)
        out = step(core, t)
        deliver(ap, out.requests)
        if out.tick.message is not None:
            deliver(ap, [out.tick.message])
        outs.append(out)
    return outs


# -- ground fixes ---------------------------------------------------------------------
def test_fix_enters_the_tracker_in_scenario_enu():
    core = make_core()
    key, payload = fix_payload(core.scenario.origin, "g1", 123.0, -45.0, T0, 0)
    assert core.on_fix(key, payload, T0) == "created"
    x = core.tracker.track("g1").state.x
    assert x[list(POS_INDEX)] == pytest.approx([123.0, -45.0], abs=1e-6)
    assert core.counters.fixes_accepted == 1 and core.counters.fixes_received == 1


def _bad_fixes(origin):
    good_key, good = fix_payload(origin, "g1", 0.0, 0.0, T0, 0)
    plan_key, plan = plan_payload(2, [T0, T0 + 1], [[0, 0, 100], [20, 0, 100]], 1, T0)
    return [
        (good_key, b""),
        (good_key, b"\xff\xfe"),
        (good_key, b"{}"),
        (good_key, good.replace(b'"accuracy_m":3.0', b'"accuracy_m":NaN')),
        (good_key, plan),  # a Plan on a GPS key
        (keys.ground_gps("default", "g2"), good),  # payload id g1 on key g2
        (plan_key, good),  # a GPS payload on a plan key
        ("relay/v1/default/ground/g1", good),  # not a v1 key
    ]


def test_invalid_fixes_are_counted_logged_rate_limited_and_lose_nothing(caplog):
    core = make_core()
    origin = core.scenario.origin
    oracle = Tracker(core.policy.tracker)
    bad = _bad_fixes(origin)
    caplog.set_level(logging.WARNING, logger=CORE_LOG)
    for k in range(4):
        t = T0 + k
        key, payload = fix_payload(origin, "g1", 10.0 * k, 0.0, t, k)
        assert core.on_fix(key, payload, t) in ("created", "accepted")
        oracle.update("g1", t, _enu(origin, payload), 3.0)
        for bad_key, bad_payload in bad:
            assert core.on_fix(bad_key, bad_payload, t + 0.1) == "invalid"
    assert core.counters.fixes_invalid == 4 * len(bad)
    assert core.counters.fixes_accepted == 4
    # One warning per invalid_log_interval_s (5 s): the 4 s of this test give one.
    warnings = [r for r in caplog.records if r.name == CORE_LOG]
    assert len(warnings) == 1 and "invalid ground fix" in warnings[0].getMessage()
    key, payload = bad[0]
    core.on_fix(key, payload, T0 + 10.0)
    last = [r for r in caplog.records if r.name == CORE_LOG][-1].getMessage()
    assert f"({4 * len(bad) - 1} more since the last such warning)" in last
    # Nothing already received was lost: the filter equals one fed the valid fixes only.
    np.testing.assert_allclose(core.tracker.track("g1").state.x, oracle.track("g1").state.x)
    np.testing.assert_allclose(core.tracker.track("g1").state.P, oracle.track("g1").state.P)


def _enu(origin, payload):
    from protocol.geodesy import enu_from_geodetic

    fix = decode(payload)
    e, n, u = enu_from_geodetic(fix.lat_deg, fix.lon_deg, fix.alt_m, origin)
    return [float(e), float(n), float(u)]


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=300))
def test_arbitrary_bytes_never_raise(payload):
    core = make_core()
    assert core.on_fix(keys.ground_gps("default", "g1"), payload, T0) == "invalid"
    assert core.on_peer_plan(keys.uav_plan("default", 2), payload, T0) == "invalid"
    assert core.counters.fixes_invalid == 1 and core.counters.plans_invalid == 1


def test_replayed_old_and_restarted_sequences():
    core = make_core()
    origin = core.scenario.origin
    c = core.counters
    assert core.on_fix(*fix_payload(origin, "g1", 0, 0, T0 + 10, 5), T0) == "created"
    assert core.on_fix(*fix_payload(origin, "g1", 0, 0, T0 + 10, 5), T0) == "replayed"
    assert core.on_fix(*fix_payload(origin, "g1", 1, 0, T0 + 9.5, 4), T0) == "replayed"
    assert c.fixes_replayed == 2
    # The sender restarted: seq 0 again, but a newer stamp.
    assert core.on_fix(*fix_payload(origin, "g1", 2, 0, T0 + 11, 0), T0) == "accepted"
    # A new seq with a stamp the track already has: the tracker calls it a duplicate.
    assert core.on_fix(*fix_payload(origin, "g1", 2, 0, T0 + 11, 1), T0) == "duplicate"
    assert (c.fixes_accepted, c.fixes_duplicate, c.fixes_replayed) == (2, 1, 2)


@given(st.lists(st.tuples(st.integers(0, 20), st.integers(0, 20)), max_size=40))
def test_sequence_guard_accepts_only_progress(messages):
    guard = SequenceGuard()
    accepted: list[tuple[int, int]] = []
    epoch = -math.inf  # stamp of the last restart
    for seq, stamp in messages:
        verdict = guard.check("a", seq, stamp)
        if accepted:
            newest = max(s for _, s in accepted)
            in_run = seq > accepted[-1][0] and stamp >= epoch
            assert verdict == (SequenceGuard.NEW if in_run else SequenceGuard.RESTART
                               if stamp > newest else SequenceGuard.REPLAY)
        else:
            assert verdict == SequenceGuard.NEW
        if verdict == SequenceGuard.RESTART:
            epoch = stamp
        if verdict != SequenceGuard.REPLAY:
            accepted.append((seq, stamp))
    for seq, stamp in accepted:  # an exact replay of anything accepted is refused
        assert guard.check("a", seq, stamp) == SequenceGuard.REPLAY


# -- peers ----------------------------------------------------------------------------
def _peer_plan(t0, seq, uav_id=2, speed=20.0):
    times = [t0, t0 + 0.5, t0 + 5.0, t0 + 10.0]
    pos = [[speed * (t - t0), 200.0, 100.0] for t in times]
    return plan_payload(uav_id, times, pos, seq, t0)


def _ready_core(**overrides):
    """A core that has autopilot telemetry (so it can plan) at T0."""
    core = make_core(**overrides)
    ap = make_autopilot(core)
    feed(core, ap, T0 + 0.05)
    core.poll(T0 + 0.05)  # heartbeat heard: engaging, so the configured planner plans
    return core, ap


def test_own_plans_are_ignored_and_peer_plans_are_used():
    core, _ = _ready_core()
    assert core.on_peer_plan(*_peer_plan(T0, 1, uav_id=1), T0) == "own"
    assert core.on_peer_plan(*_peer_plan(T0, 1), T0) == "used"
    assert core.on_peer_plan(*_peer_plan(T0, 1), T0) == "replayed"
    req = core.prepare_plan(T0 + 0.5, T0 + 0.1)
    assert req.peer_ids == (2,)
    times = horizon_times_s(core.scenario.planner, T0 + 0.5)
    got = track_positions_m(req.inputs.peer_tracks[0], times)
    # Linear inside the plan, then along its last segment (20 m/s east) beyond its end.
    np.testing.assert_allclose(got[:, 0], 20.0 * (times - T0), atol=1e-6)
    np.testing.assert_allclose(got[:, 1:], [[200.0, 100.0]] * len(times), atol=1e-9)
    c = core.counters
    assert (c.plans_received, c.plans_own, c.plans_used, c.plans_replayed) == (3, 1, 1, 1)


def test_the_planner_sees_the_peer_where_its_plan_says():
    core, _ = _ready_core()
    core.on_peer_plan(*_peer_plan(T0, 1), T0)
    req = core.prepare_plan(T0 + 0.5, T0 + 0.1)
    got = solve(req, np.random.default_rng(3), budget_s=None, clock=lambda: 0.0)
    s = core.scenario
    times = horizon_times_s(s.planner, T0 + 0.5)
    peer = UavTrack(times, 20.0 * np.column_stack([times - T0, 0 * times, 0 * times])
                    + [0.0, 200.0, 100.0])
    i = req.inputs
    _, want = plan_step(core.planner, PlanInputs(
        own_state_enu=i.own_state_enu, previous_command_rad_s=i.previous_command_rad_s,
        altitude_m=i.altitude_m, ground_enu_m=i.ground_enu_m, peer_tracks=[peer],
        plan_for_s=T0 + 0.5, desired_weight=s.desired_weight, radio=s.radio, fleet=s.fleet,
        planner=s.planner), np.random.default_rng(3))
    assert got.result.cost == pytest.approx(want.cost, rel=1e-9)
    np.testing.assert_array_equal(got.result.commands_rad_s, want.commands_rad_s)


def test_liveliness_delete_drops_the_peer_until_it_is_back(caplog):
    core, _ = _ready_core()
    alive = keys.alive_uav("default", 2)
    core.on_peer_liveliness(alive, True, T0)
    core.on_peer_plan(*_peer_plan(T0, 1), T0)
    assert core.prepare_plan(T0 + 0.5, T0 + 0.1).peer_ids == (2,)
    caplog.set_level(logging.INFO, logger=CORE_LOG)
    core.on_peer_liveliness(alive, False, T0 + 0.2)
    assert core.prepare_plan(T0 + 0.5, T0 + 0.25).peer_ids == ()
    assert core.on_peer_plan(*_peer_plan(T0 + 0.3, 2), T0 + 0.3) == "dropped"
    assert core.prepare_plan(T0 + 1.0, T0 + 0.35).peer_ids == ()
    core.on_peer_liveliness(alive, True, T0 + 0.4)
    assert core.on_peer_plan(*_peer_plan(T0 + 0.5, 3), T0 + 0.5) == "used"
    assert core.prepare_plan(T0 + 1.0, T0 + 0.6).peer_ids == (2,)
    assert core.counters.peers_dropped == 1 and core.counters.plans_dropped == 1
    assert sum("withdrew its token" in r.getMessage() for r in caplog.records) == 1
    core.on_peer_liveliness(alive.replace("/2", "/x"), True, T0)
    core.on_peer_liveliness(keys.alive_uav("default", 1), False, T0)  # our own: ignored
    assert core.counters.liveliness_invalid == 1


def test_a_silent_peer_times_out_logged_once(caplog):
    core, ap = _ready_core(peer_timeout_s=1.5)
    core.on_peer_plan(*_peer_plan(T0, 1), T0)
    caplog.set_level(logging.INFO, logger=CORE_LOG)
    assert core.prepare_plan(T0 + 0.5, T0 + 1.4).peer_ids == (2,)
    for dt in (1.6, 1.7, 1.8):
        feed(core, ap, T0 + dt)
        assert core.prepare_plan(T0 + dt + 0.5, T0 + dt).peer_ids == ()
        core.poll(T0 + dt)
    assert sum("dropped: no plan" in r.getMessage() for r in caplog.records) == 1
    assert core.counters.peers_dropped == 1
    assert core.on_peer_plan(*_peer_plan(T0 + 2.0, 2), T0 + 2.0) == "used"
    assert any("is back" in r.getMessage() for r in caplog.records)


@given(st.lists(st.integers(-10_000, 10_000), min_size=2, max_size=6, unique=True),
       st.floats(0.0, 50.0), st.integers(0, 2**32))
def test_extend_track_continues_the_last_segment(times_ms, extra, seed):
    t = np.sort(np.asarray(times_ms)) * 1e-3
    p = np.random.default_rng(seed).uniform(-500, 500, (len(t), 3))
    tr = UavTrack(t, p)
    until = t[-1] + extra
    ext = extend_track(tr, until)
    if until <= t[-1]:
        assert ext is tr
        return
    extra = until - t[-1]
    np.testing.assert_array_equal(ext.times_s[:-1], t)
    np.testing.assert_array_equal(ext.positions_m[:-1], p)
    v = (p[-1] - p[-2]) / (t[-1] - t[-2])
    np.testing.assert_allclose(ext.positions_m[-1], p[-1] + v * extra, rtol=1e-9, atol=1e-6)
    one = UavTrack(t[:1], p[:1])
    assert extend_track(one, t[0] + 5.0) is one  # held
    burst = UavTrack(np.array([0.0, 1e-9]), np.array([[0.0, 0, 0], [1e6, 0, 0]]))
    assert extend_track(burst, 20.0) is burst  # no velocity from a 1 ns segment


@given(st.lists(st.floats(0.0, 100.0), min_size=2, max_size=7, unique=True),
       st.floats(-10.0, 110.0))
def test_command_at_matches_brute_force(times, at):
    t = np.sort(np.asarray(times))
    u = np.arange(len(t) - 1, dtype=float)
    want = None
    for k in range(len(t) - 1):
        if t[k] <= at < t[k + 1]:
            want = u[k]
    assert command_at(t, u, at) == want


# -- own state ------------------------------------------------------------------------
@settings(max_examples=40, deadline=None)
@given(st.floats(-3.0, 3.0), st.sampled_from([-0.2, -0.1, 0.0, 0.1, 0.2]),
       st.sampled_from([-0.2, -0.1, 0.0, 0.1, 0.2]), st.floats(0.01, 0.45),
       st.floats(0.0, 0.1))
def test_predicted_state_matches_the_aircraft(heading, u1, u2, lag_s, att_age_s):
    core = make_core()
    fleet = core.scenario.fleet
    ap = make_autopilot(core, mode=int(PlaneMode.GUIDED),
                        state=np.array([10.0, -50.0, heading, 0.05]))
    ap.command = u1
    # The attitude is sampled ``att_age_s`` before the position (separate messages).
    t_pos = 3.0
    ap.advance_to(t_pos - att_age_s)
    t = AircraftTelemetry(core.scenario.origin, 1).apply(ap.heartbeat(), T0)
    t = t.apply(ap.telemetry()[1], T0 + t_pos - att_age_s)
    ap.advance_to(t_pos)
    gpi, _, hud = ap.telemetry()
    t = t.apply(gpi, T0 + t_pos).apply(hud, T0 + t_pos)
    # u1 was in effect before the telemetry, u2 from the next tick on.
    tick = t_pos + lag_s
    commands = [(T0 + t_pos - 0.4, u1), (T0 + tick, u2)]
    pred = predict_own_state(t, T0 + tick + 0.5, commands, fleet, obeyed=True)
    ap.advance_to(tick)
    ap.command = u2
    ap.advance_to(tick + 0.5)
    # degE7 positions (about 1 cm) and float32 angles; after 3 s the lag has settled,
    # so carrying the heading by omega dt is exact.
    assert pred[:2] == pytest.approx(ap.state[:2], abs=0.05)
    assert math.remainder(pred[2] - ap.state[2], 2 * math.pi) == pytest.approx(0.0, abs=1e-5)
    assert pred[3] == pytest.approx(ap.state[3], abs=1e-5)


def test_outside_guided_the_measured_turn_rate_is_held():
    core = make_core()
    fleet = core.scenario.fleet
    ap = make_autopilot(core, state=np.array([0.0, 0.0, 0.3, -0.2]))
    feed(core, ap, T0 + 1.0)
    pred = predict_own_state(core.telemetry, T0 + 3.0, [(T0 + 1.5, 0.2)], fleet,
                             obeyed=False)
    ap.advance_to(3.0)
    assert pred[:2] == pytest.approx(ap.state[:2], abs=0.05)


# -- link supervision -----------------------------------------------------------------
def _hb(mode, system=1):
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | M.MAV_MODE_FLAG_SAFETY_ARMED
    return wire(M.MAVLink_heartbeat_message(M.MAV_TYPE_FIXED_WING,
                                            M.MAV_AUTOPILOT_ARDUPILOTMEGA, base, int(mode),
                                            M.MAV_STATE_ACTIVE, 3), system)


def test_supervisor_engages_yields_loses_and_resumes(caplog):
    sup = LinkSupervisor(guided_mode=int(PlaneMode.GUIDED), heartbeat_timeout_s=3.0,
                         guided_retry_s=1.0, stream_retry_s=5.0, telemetry_timeout_s=2.0)
    t = AircraftTelemetry(scenario().origin, 1)
    G, L = LinkSupervisor.REQUEST_GUIDED, LinkSupervisor.REQUEST_STREAMS
    S = LinkSupervisor.REQUEST_SETUP  # the autopilot's setup (fence, parameters)
    assert sup.update(t, 0.0, None) == [] and sup.state is LinkState.WAITING
    t = t.apply(_hb(PlaneMode.LOITER), 0.5)
    assert sup.update(t, 0.5, None) == [L, S, G] and sup.state is LinkState.ENGAGING
    assert sup.update(t, 1.0, None) == []  # the retry waits guided_retry_s
    t = t.apply(_hb(PlaneMode.LOITER), 1.5)
    assert sup.update(t, 1.5, None) == [G]
    t = t.apply(_hb(PlaneMode.GUIDED), 1.8)
    assert sup.update(t, 1.8, 1.5) == [] and sup.state is LinkState.ENGAGED
    assert sup.commanding
    # The pilot switches to LOITER while we command: hands off, no GUIDED requests.
    caplog.set_level(logging.INFO, logger=CORE_LOG)
    t = t.apply(_hb(PlaneMode.LOITER), 2.0)
    assert sup.update(t, 2.0, 1.9) == [] and sup.state is LinkState.YIELDED
    for now in (2.5, 3.5, 4.5):
        t = t.apply(_hb(PlaneMode.LOITER), now)
        assert G not in sup.update(t, now, 1.9)
    assert not sup.commanding
    t = t.apply(_hb(PlaneMode.GUIDED), 5.0)
    sup.update(t, 5.0, 1.9)
    assert sup.state is LinkState.ENGAGED
    # Heartbeat silence: LOST after 3 s, logged once.
    for now in (7.0, 8.1, 9.0, 10.0):
        sup.update(t, now, now)
    assert sup.state is LinkState.LOST and not sup.commanding
    assert sum("heartbeat lost" in r.getMessage() for r in caplog.records) == 1
    # It returns in LOITER (its failsafe answered the outage): GUIDED is re-requested.
    t = t.apply(_hb(PlaneMode.LOITER), 10.5)
    assert sup.update(t, 10.5, 8.0) == [L, S, G] and sup.state is LinkState.ENGAGING
    # Until the setup is ready (the fence confirmed) GUIDED waits, and nothing commands.
    t = t.apply(_hb(PlaneMode.LOITER), 11.5)
    assert sup.update(t, 11.5, 8.0, ready=False) == [] and not sup.commanding
    t = t.apply(_hb(PlaneMode.LOITER), 12.5)
    assert sup.update(t, 12.5, 8.0, ready=True) == [G]


def test_leaving_guided_after_our_own_silence_re_requests_it():
    sup = LinkSupervisor(guided_mode=int(PlaneMode.GUIDED), heartbeat_timeout_s=3.0,
                         guided_retry_s=1.0, stream_retry_s=5.0, telemetry_timeout_s=2.0)
    t = AircraftTelemetry(scenario().origin, 1).apply(_hb(PlaneMode.GUIDED), 0.0)
    sup.update(t, 0.0, None)
    assert sup.state is LinkState.ENGAGED
    # Our process stalled 4 s, and the autopilot went to LOITER meanwhile (a GCS, a
    # failsafe, or a release that leaves GUIDED on its timeout).
    t = t.apply(_hb(PlaneMode.LOITER), 4.2)
    assert LinkSupervisor.REQUEST_GUIDED in sup.update(t, 4.2, 0.0)
    assert sup.state is LinkState.ENGAGING


def test_streams_are_re_requested_while_telemetry_is_missing():
    sup = LinkSupervisor(guided_mode=int(PlaneMode.GUIDED), heartbeat_timeout_s=3.0,
                         guided_retry_s=1.0, stream_retry_s=5.0, telemetry_timeout_s=2.0)
    t = AircraftTelemetry(scenario().origin, 1)
    L = LinkSupervisor.REQUEST_STREAMS
    requests = []
    for k in range(25):
        now = 0.5 * k
        t = t.apply(_hb(PlaneMode.GUIDED), now)
        requests += [now for a in sup.update(t, now, now) if a == L]
    assert requests == [0.0, 5.0, 10.0]


# -- the pipeline ---------------------------------------------------------------------
def test_no_commands_before_the_autopilot_is_heard():
    core = make_core()
    out = step(core, T0)
    assert out.tick.message is None and out.tick.link_state is LinkState.WAITING
    assert out.plan is None and out.requests == []
    assert core.counters.commands_sent == 0


def test_pipeline_sends_exactly_one_planned_command_per_tick():
    core = make_core()
    ap = make_autopilot(core, state=np.array([0.0, -200.0, 0.0, -0.13]), boot_s=0.3)
    period = core.period_s
    outs = run_loop(core, ap, 24)
    # Tick 0: nothing heard yet. Tick 1: first heartbeat -> GUIDED requested, the hold
    # command (the measured -0.13 rad/s snapped to the grid).
    assert outs[0].tick.message is None
    first = outs[1].tick
    assert first.source == "hold" and first.command_rad_s == pytest.approx(-0.1)
    assert [m.get_type() for m in outs[1].requests].count("SET_MODE") == 1
    for k in range(2, 24):
        tick, prev = outs[k].tick, outs[k - 1].plan
        assert tick.message is not None and tick.source == "plan"
        assert tick.tick_s == pytest.approx(T0 + k * period)
        # Planned during the previous period, for this tick, from the state there.
        assert prev.request.plan_for_s == pytest.approx(tick.tick_s)
        assert tick.command_rad_s == prev.result.command_rad_s
        cmd = decode_turn_command(wire(tick.message, 1, 191), core.scenario.fleet.speed_m_s)
        assert cmd.turn_rate_rad_s == pytest.approx(tick.command_rad_s, abs=1e-6)
        assert cmd.style == "bank"
    # Exactly one SET_ATTITUDE_TARGET reached the autopilot per commanding tick.
    sat = ap.sent_of("SET_ATTITUDE_TARGET")
    times = [round(t / period, 6) for t, _ in sat]
    assert times == [float(k) for k in range(1, 24)]
    assert ap.mode == PlaneMode.GUIDED and core.link_state is LinkState.ENGAGED
    c = core.counters
    assert (c.ticks, c.commands_sent, c.commands_planned, c.commands_hold) == (24, 23, 22, 1)


def test_plans_are_published_with_valid_payloads_on_the_exact_key():
    core = make_core()
    ap = make_autopilot(core, boot_s=0.3)
    outs = run_loop(core, ap, 8)
    n = core.scenario.planner.horizon_len
    published = [o.plan for o in outs if o.plan is not None]
    assert len(published) == 7
    for k, out in enumerate(published, start=1):
        assert out.key == "relay/v1/default/uav/1/plan" == keys.uav_plan("default", 1)
        plan = decode_as(Plan, out.payload)
        assert plan.uav_id == 1 and plan.seq == k and plan.metric == "mgmc"
        assert len(plan.commands_rad_s) == n
        # The ground track: absolute UNIX times from the tick it plans for, every horizon
        # point among them, at most a second apart, through the predicted states.
        want = horizon_times_s(core.scenario.planner, T0 + (k + 1) * core.period_s)
        times = np.asarray(plan.times_s)
        assert times[0] == pytest.approx(want[0]) and times[-1] == pytest.approx(want[-1])
        assert np.all(np.diff(times) <= 1.0 + 1e-9)
        at = [int(np.argmin(np.abs(times - w))) for w in want]
        np.testing.assert_allclose(times[at], want)
        np.testing.assert_allclose(np.asarray(plan.positions_m)[at], out.result.positions_m,
                                   atol=1e-9)
        assert plan.positions_m[0][2] == pytest.approx(100.0, abs=0.01)
        assert plan.beta == out.beta and plan.cost == pytest.approx(out.result.cost)
    assert outs[-1].plan.fields["tracks"] == 3
    state = decode_as(UavState, core.state_message(T0 + 4.0))
    assert state.uav_id == 1 and state.mode == "GUIDED"
    assert core.state_key == "relay/v1/default/uav/1/state"


@pytest.mark.parametrize("planner", ["ga", "random"])
def test_the_planner_follows_the_seed(planner):
    def commands(seed):
        core = make_core(seed=seed, planner=planner)
        return [o.tick.command_rad_s for o in run_loop(core, make_autopilot(core), 12)]

    assert commands(7) == commands(7)
    if planner == "random":  # the GA finds this scene's optimum from any seed
        assert len({tuple(commands(s)) for s in (1, 2, 3, 4)}) > 1


def test_a_missed_tick_falls_back_on_the_plan_and_late_plans_are_discarded():
    core = make_core()
    ap = make_autopilot(core)
    outs = run_loop(core, ap, 6)
    plan = outs[-1].plan  # planned for tick 6
    period = core.period_s
    # Tick 6 is missed (the service skips it); at tick 7 the plan's own continuation,
    # the command its sequence holds at t_7 = t_6 + 0.5 s, stands in.
    core.note_missed_ticks(1)
    t7 = T0 + 7 * period
    feed(core, ap, t7)
    tick = core.begin_tick(t7)
    assert tick.source == "fallback"
    assert tick.command_rad_s == plan.result.commands_rad_s[1]
    # A plan for tick 7 that finishes after tick 7 has been sent is discarded.
    request = core.prepare_plan(t7, t7 - 0.4)
    late = core.accept_plan(request, solve(request, core.rng, budget_s=None,
                                           clock=lambda: 0.0), t7 + 0.01)
    assert late.status == "late" and late.payload is None
    assert core.counters.plans_late == 1 and core.counters.missed_ticks == 1
    # Long after the last plan nothing is sent: no stale command, no hold; the
    # autopilot's GUIDED timeout takes over.
    t_far = t7 + core.policy.fallback_horizon_s + 1.0
    feed(core, ap, t_far)
    far = core.begin_tick(t_far)
    assert far.source == "withheld" and far.message is None
    assert core.counters.commands_withheld == 1


def test_planner_errors_are_counted_and_the_loop_goes_on():
    core = make_core()
    ap = make_autopilot(core)
    run_loop(core, ap, 3)
    request = core.prepare_plan(T0 + 2 * core.period_s, T0 + 1.4)
    out = core.accept_plan(request, ValueError("own_state: bad"), T0 + 1.45)
    assert out.status == "error" and core.counters.plan_errors == 1
    outs = run_loop(core, ap, 3, start_k=3)
    assert all(o.tick.message is not None for o in outs)


def test_commands_stop_when_the_heartbeat_is_lost_and_resume_with_guided():
    core = make_core()
    ap = make_autopilot(core)
    period = core.period_s
    # The autopilot goes silent from 5 s to 10 s and its failsafe loiters meanwhile.
    ap.silent.append((5.0, 10.0))
    outs = run_loop(core, ap, 12)
    ap.set_mode(int(PlaneMode.LOITER))
    outs += run_loop(core, ap, 20, start_k=12)
    sent_at = [round(o.tick.tick_s - T0, 3) for o in outs if o.tick.message is not None]
    # Commands until the heartbeat is 3 s old (last at 4.0 s: stop after 7.0 s), none
    # while lost, and after it returns at 10 s none until a fresh plan (planned at
    # 10.5 s, once the position streams again) is due at 11 s.
    assert 6.5 in sent_at and 7.5 not in sent_at
    assert not any(7.5 <= t < 11.0 for t in sent_at)
    assert 11.0 in sent_at
    modes = [t for t, m in ap.sent_of("SET_MODE")]
    assert any(t >= 10.0 for t in modes)  # GUIDED re-requested on resuming
    assert ap.mode == PlaneMode.GUIDED
    assert outs[-1].tick.source == "plan"
    assert len(outs) * period == 16.0


def test_two_companions_plan_around_each_other():
    cores, aps = [], []
    for uav_id in (1, 2):
        s = scenario()
        cfg = CorePolicy(uav_id=uav_id)
        core = CompanionCore(s, cfg, rng=np.random.default_rng(uav_id), start_s=T0)
        start = s.uav(uav_id)
        ap = IdealAutopilot(s.origin, s.fleet, system_id=uav_id, state=np.array(
            [start.position_m[0], start.position_m[1], start.heading_rad, 0.0]))
        cores.append(core)
        aps.append(ap)
    period = cores[0].period_s
    last = {}
    for k in range(10):
        t = T0 + k * period
        for core, ap in zip(cores, aps, strict=True):
            ap.advance_to(t - T0)
            for sample_s, msg in ap.take():
                core.on_telemetry(msg, T0 + sample_s)
            out = step(core, t)
            for msg in out.requests + [out.tick.message]:
                if msg is not None:
                    ap.handle(wire(msg, core.uav_id, 191))
            if out.plan is not None and out.plan.payload is not None:
                last[core.uav_id] = out.plan
                other = cores[1] if core is cores[0] else cores[0]
                assert other.on_peer_plan(out.plan.key, out.plan.payload, t) == "used"
    for core, other_id in ((cores[0], 2), (cores[1], 1)):
        request = core.prepare_plan(T0 + 10 * period, T0 + 9.5 * period)
        assert request.peer_ids == (other_id,)
        shared = last[other_id].plan
        np.testing.assert_allclose(request.inputs.peer_tracks[0].times_s[:len(shared.times_s)],
                                   shared.times_s)
        np.testing.assert_allclose(request.inputs.peer_tracks[0].positions_m[:len(shared.times_s)],
                                   shared.positions_m)


def test_each_plan_keeps_to_the_latest_published_one_while_peers_may_hold_it():
    core = make_core()
    ap = make_autopilot(core)
    outs = run_loop(core, ap, 8)
    latest = outs[-1].plan  # published, for tick 7
    assert latest.status == "ok" and latest.payload is not None
    t8 = T0 + 8 * core.period_s
    request = core.prepare_plan(t8, t8 - 0.4)
    own = request.inputs.own_plan
    np.testing.assert_array_equal(own.times_s, latest.result.times_s)
    np.testing.assert_array_equal(own.commands_rad_s, latest.result.commands_rad_s)
    # Older than the peers' timeout, nobody holds it any more: nothing to keep to.
    t_far = latest.request.plan_for_s + core.policy.peer_timeout_s + core.period_s
    feed(core, ap, t_far - 0.4)
    assert core.prepare_plan(t_far, t_far - 0.4).inputs.own_plan is None
