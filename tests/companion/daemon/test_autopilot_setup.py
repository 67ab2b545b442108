"""The core per autopilot: PX4's streamed setpoints and OFFBOARD, ArduPlane's bank command,
its GUIDED timeout and the reposition after a lapse, and the fence gate on GUIDED."""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.autopilot.setup import RELEASE_GUIDED_TIMEOUT_S, fence_plan
from companion.core import CompanionCore, CorePolicy, LinkState
from protocol.geodesy import enu_from_geodetic
from protocol.mavlink_commands import STANDARD_GRAVITY_M_S2, PlaneMode, euler_from_quaternion
from protocol.px4_offboard import OFFBOARD_CUSTOM_MODE
from tests.companion.daemon.fakes import (
    AIRSPACE_JSON,
    IdealAutopilot,
    fix_payload,
    scenario,
    step,
    wire,
)

T0 = 1.7e9
# Ground vehicles west of the UAV, which flies north: the plans turn left, then straight.
GROUND = (("g1", -700.0, -300.0), ("g2", -800.0, -100.0), ("g3", -600.0, -200.0))


def make(airspace=None, params=None, **overrides):
    s = scenario(airspace)
    cfg = CorePolicy(uav_id=1, **overrides)
    core = CompanionCore(s, cfg, rng=np.random.default_rng(1), start_s=T0)
    ap = IdealAutopilot(s.origin, s.fleet, params=dict(params or {}),
                        obeys_mode=cfg.guided_mode, state=np.array([0.0, -200.0, 1.5, 0.0]))
    return core, ap


def fly(core, ap, t0_s, t1_s, *, ticks=True, dt_s=0.01):
    """The service's order of work at ``dt_s`` steps: telemetry, fixes, then a step on
    every tick (``ticks``) or a poll in between; what is sent is delivered at once."""
    period = core.period_s
    k = round(t0_s / dt_s)
    while k * dt_s < t1_s - 1e-9:
        t_rel = k * dt_s
        t = T0 + t_rel
        ap.advance_to(t_rel)
        for sample_s, msg in ap.take():
            core.on_telemetry(msg, T0 + sample_s)
        on_tick = abs(t_rel / period - round(t_rel / period)) < 1e-6
        if ticks and on_tick:
            tick_k = round(t_rel / period)
            for gid, e, n in GROUND:
                key, payload = fix_payload(core.scenario.origin, gid, e + 2.0 * tick_k, n, t,
                                           tick_k)
                core.on_fix(key, payload, t)
            out = step(core, t)
            sent = out.requests + list(out.tick.before) + (
                [out.tick.message] if out.tick.message is not None else [])
        else:
            sent = core.poll(t)
        for msg in sent:
            ap.handle(wire(msg, 1, 191))
        k += 1


def _roll(msg) -> float:
    return euler_from_quaternion(tuple(msg.q))[0]


def test_ardupilot_gets_a_roll_only_command_per_tick_and_guided_15():
    core, ap = make()
    fly(core, ap, 0.0, 4.0)
    assert all(m.custom_mode == 15 for _, m in ap.sent_of("SET_MODE"))
    cmds = ap.sent_of("SET_ATTITUDE_TARGET")
    assert cmds and all(m.type_mask == 198 for _, m in cmds)
    # one per tick: ArduPlane holds the roll GUIDED_TIMEOUT long, no stream is needed
    assert len(cmds) <= round(4.0 / core.period_s)
    assert core.counters.setpoints_streamed == 0


def test_px4_streams_attitude_and_thrust_at_the_setpoint_rate_in_offboard():
    core, ap = make(autopilot="px4")
    fly(core, ap, 0.0, 6.0)
    modes = ap.sent_of("SET_MODE")
    assert modes and all(m.custom_mode == OFFBOARD_CUSTOM_MODE == 393216 for _, m in modes)
    assert ap.mode == OFFBOARD_CUSTOM_MODE and core.link_state is LinkState.ENGAGED
    # OFFBOARD asked for once the setpoints have streamed 0.2 s (PX4 wants them first)
    first_setpoint = ap.sent_of("SET_ATTITUDE_TARGET")[0][0]
    assert modes[0][0] >= first_setpoint + 0.2 - 1e-9 and len(modes) == 1
    cmds = [(t, m) for t, m in ap.sent_of("SET_ATTITUDE_TARGET") if t >= 2.0]
    assert all(m.type_mask == 7 and 0.0 <= m.thrust <= 1.0 for _, m in cmds)
    rate_hz = len(cmds) / 4.0
    assert rate_hz >= 10.0 and rate_hz == pytest.approx(core.policy.setpoint_rate_hz, rel=0.1)
    # The plan's u still changes every control period: between two ticks the roll
    # stays that of the last tick's u, atan(-v u / g) (NED roll of the ENU turn rate).
    v = core.scenario.fleet.speed_m_s
    u_of_tick = {round((tick_s - T0) / core.period_s): u
                 for tick_s, u in core.commanding.sent.history}
    rolls_by_tick: dict[int, set] = {}
    for t, m in cmds:
        k = math.floor(t / core.period_s + 1e-6)
        rolls_by_tick.setdefault(k, set()).add(round(_roll(m), 6))
        assert _roll(m) == pytest.approx(math.atan(-v * u_of_tick[k] / STANDARD_GRAVITY_M_S2),
                                         abs=1e-6)
    assert all(len(r) == 1 for r in rolls_by_tick.values())
    assert len({round(u, 9) for u in u_of_tick.values()}) > 1  # the plan does change
    assert core.counters.setpoints_streamed > core.counters.commands_sent


def test_px4_body_rate_style_sends_rates_with_thrust():
    core, ap = make(autopilot="px4", command_style="body_rate")
    fly(core, ap, 0.0, 3.0)
    cmds = ap.sent_of("SET_ATTITUDE_TARGET")
    assert cmds and all(m.type_mask == 128 and 0.0 <= m.thrust <= 1.0 for _, m in cmds)
    assert all(math.isfinite(m.body_roll_rate) and math.isfinite(m.body_pitch_rate)
               for _, m in cmds)


def test_px4_setpoints_stop_with_the_ticks():
    core, ap = make(autopilot="px4")
    fly(core, ap, 0.0, 3.0)
    n = len(ap.sent_of("SET_ATTITUDE_TARGET"))
    fly(core, ap, 3.0, 5.0, ticks=False)  # the planner loop stalls: polls only
    later = [t for t, _ in ap.sent_of("SET_ATTITUDE_TARGET")[n:]]
    # the last tick's setpoint streams until 1.25 periods after it, then nothing
    assert later and max(later) <= 3.0 - core.period_s + 1.25 * core.period_s + 0.02
    assert core.next_setpoint_s == math.inf


def test_an_unanswered_guided_timeout_means_the_release_3_s():
    core, ap = make()
    fly(core, ap, 0.0, 5.0)
    reads = ap.sent_of("PARAM_REQUEST_READ")
    assert [m.param_id for _, m in reads] == ["GUIDED_TIMEOUT"] * 3  # tries, then absent
    assert core.setup.guided_timeout_s == RELEASE_GUIDED_TIMEOUT_S == 3.0


@pytest.mark.parametrize("given, has, expect", [
    (None, 10.0, 10.0),  # read
    (2.0, 10.0, 2.0),  # set, and the autopilot's PARAM_VALUE confirms it
])
def test_guided_timeout_is_read_or_set(given, has, expect):
    core, ap = make(params={"GUIDED_TIMEOUT": has}, guided_timeout_s=given)
    fly(core, ap, 0.0, 2.0)
    assert core.setup.guided_timeout_s == expect
    assert ap.params["GUIDED_TIMEOUT"] == expect
    assert bool(ap.sent_of("PARAM_SET")) == (given is not None)


def _lapse(core, ap, gap_s):
    """Fly 5 s, stall the companion's loop for ``gap_s``, fly on; the COMMAND_INTs sent
    after the gap and where the aircraft was at each tick after it."""
    fly(core, ap, 0.0, 5.0)
    assert core.link_state is LinkState.ENGAGED
    fly(core, ap, 5.0, 5.0 + gap_s, ticks=False)  # polls only
    n = len(ap.received)
    where = {}
    for k in range(round(3.0 / core.period_s)):
        t0 = 5.0 + gap_s + k * core.period_s
        fly(core, ap, t0, t0 + 0.01)  # the tick
        where[round(t0, 6)] = ap.state[:2].copy()
        fly(core, ap, t0 + 0.01, t0 + core.period_s)
    return [(t, m) for t, m in ap.received[n:] if m.get_type() == "COMMAND_INT"], where


def test_after_a_lapse_the_guided_point_moves_to_here_before_commanding_again(figures):
    core, ap = make()  # no GUIDED_TIMEOUT: 3 s
    reposition, where = _lapse(core, ap, 4.0)
    assert len(reposition) == 1 and core.counters.repositions == 1
    t, m = reposition[0]
    # at the first command after the gap (a fresh plan first), just before it
    first = next((tt, mm) for tt, mm in ap.sent_of("SET_ATTITUDE_TARGET") if tt > 9.0)
    assert t == first[0] and ap.received.index((t, m)) < ap.received.index(first)
    assert m.command == 192 and m.param2 == 1.0  # DO_REPOSITION, MAV_DO_REPOSITION_FLAGS_
    assert m.frame == 5 and m.z == pytest.approx(100.0, abs=0.5)  # CHANGE_MODE; GLOBAL_INT
    e, n, _ = enu_from_geodetic(m.x / 1e7, m.y / 1e7, m.z, core.scenario.origin)
    # where the aircraft is (the telemetry is at most 0.1 s old: 2 m at 20 m/s)
    here = where[round(t, 6)]
    assert math.hypot(e - here[0], n - here[1]) < 3.0
    figures("autopilot_setup.lapse.gap_s", 4.0)
    figures("autopilot_setup.lapse.guided_timeout_s", core.setup.guided_timeout_s)
    figures("autopilot_setup.lapse.repositions", len(reposition))
    figures("autopilot_setup.lapse.reposition_from_aircraft_m", math.hypot(e - here[0],
                                                                           n - here[1]))


def test_a_gap_shorter_than_the_guided_timeout_is_no_lapse(figures):
    core, ap = make(params={"GUIDED_TIMEOUT": 10.0})
    assert _lapse(core, ap, 4.0)[0] == [] and core.counters.repositions == 0
    figures("autopilot_setup.short_gap.gap_s", 4.0)
    figures("autopilot_setup.short_gap.guided_timeout_s", core.setup.guided_timeout_s)
    figures("autopilot_setup.short_gap.repositions", core.counters.repositions)


def test_guided_is_not_requested_until_the_fence_is_confirmed(figures):
    core, ap = make(AIRSPACE_JSON)  # the ideal autopilot has no mission protocol
    fly(core, ap, 0.0, 8.0)
    assert ap.sent_of("MISSION_REQUEST_LIST")  # the fence download was tried
    assert not ap.sent_of("SET_MODE") and not ap.sent_of("SET_ATTITUDE_TARGET")
    assert core.link_state is LinkState.ENGAGING and not core.setup.ready
    assert ap.mode == int(PlaneMode.LOITER)
    figures("autopilot_setup.no_fence.flown_s", 8.0)
    figures("autopilot_setup.no_fence.set_mode", len(ap.sent_of("SET_MODE")))
    figures("autopilot_setup.no_fence.commands", len(ap.sent_of("SET_ATTITUDE_TARGET")))


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_no_fence_upload_commands_at_once(autopilot):
    core, ap = make(AIRSPACE_JSON, autopilot=autopilot, fence_upload=False)
    fly(core, ap, 0.0, 3.0)
    assert not ap.sent_of("MISSION_REQUEST_LIST") and not ap.sent_of("MISSION_COUNT")
    assert ap.sent_of("SET_MODE") and ap.sent_of("SET_ATTITUDE_TARGET")
    assert core.link_state is LinkState.ENGAGED


def test_fence_plan_per_autopilot():
    s = scenario(AIRSPACE_JSON)
    items, params = fence_plan(s, "ardupilot", home_height_m=10.0)
    assert [i.vertex_count for i in items] == [4] * 4 + [3] * 3
    assert {p.name: p.value for p in params} == {
        "FENCE_ALT_MIN": 30.0, "FENCE_ALT_MAX": 150.0, "FENCE_TYPE": 13, "FENCE_ENABLE": 1}
    assert params[-1].name == "FENCE_ENABLE"  # enabled once the rest is in place
    items4, params4 = fence_plan(s, "px4", home_height_m=10.0)
    assert items4 == items and {p.name: p.value for p in params4} == {"GF_MAX_VER_DIST": 150.0}
    assert fence_plan(scenario(), "ardupilot", 0.0) == ((), ())


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_found_in_guided_the_guided_point_moves_to_here_first(autopilot, figures):
    core, ap = make(autopilot=autopilot)
    ap.mode = ap.obeys_mode  # already in GUIDED / OFFBOARD: another companion put it there
    fly(core, ap, 0.0, 3.0)
    first_cmd = ap.sent_of("SET_ATTITUDE_TARGET")[0]
    reposition = [(t, m) for t, m in ap.received if m.get_type() == "COMMAND_INT"]
    if autopilot == "px4":  # PX4's DO_REPOSITION would leave OFFBOARD: never sent
        assert reposition == [] and core.counters.repositions == 0
        figures("autopilot_setup.found_in_guided.px4_repositions", len(reposition))
        return
    assert len(reposition) == 1 and reposition[0][1].command == 192
    assert ap.received.index(reposition[0]) < ap.received.index(first_cmd)
    assert not ap.sent_of("SET_MODE")  # it was in GUIDED already
    figures("autopilot_setup.found_in_guided.repositions_before_first_command",
            sum(ap.received.index(r) < ap.received.index(first_cmd) for r in reposition))
