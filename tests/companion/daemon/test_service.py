"""The service loop on a fake clock: one command per tick on a steady grid, missed ticks,
slow plans, publication, liveliness, bad input and signals."""

from __future__ import annotations

import logging
import os
import signal
from concurrent.futures import Future
from pathlib import Path

import numpy as np
import pytest

from companion.core import InlineRunner
from companion.daemon.config import DaemonConfig
from companion.daemon.service import CompanionService
from protocol import keys
from protocol.links.bus import InMemoryNetwork
from protocol.mavlink_commands import PlaneMode
from protocol.messages import LINK_STATES, CompanionReport, Plan, UavState, decode_as
from protocol.scenario import load_scenario
from tests.companion.daemon.fakes import (
    FakeClock,
    FakeLink,
    IdealAutopilot,
    fix_payload,
    plan_payload,
    write_scenario,
)

UNIX_OFFSET_S = 1.7e9


class Harness:
    """A service wired to an ideal autopilot, an in-memory bus and a fake clock."""

    def __init__(self, tmp_path: Path, *, runner=None, boot_s: float = 0.3,
                 duration_s: float = 12.0, **cfg) -> None:
        self.clock = FakeClock(1000.0)
        runner = runner(self.clock) if runner is not None else InlineRunner()
        self.net = InMemoryNetwork()
        self.ground = self.net.bus()  # the test's publisher of fixes
        self.config = DaemonConfig.flat(scenario=write_scenario(tmp_path), uav_id=1, **cfg)
        self.link = None
        self.duration_s = duration_s
        self.events: list = []  # (fake time, callable) run once that time has come
        self.boot_s = boot_s
        self.service = CompanionService(
            self.config, bus_factory=lambda c: self.net.bus(), link_factory=self._make_link,
            runner=runner, clock=self.clock,
            unix_clock=lambda: self.clock() + UNIX_OFFSET_S)
        self.t0 = None
        self.next_fix_s = 0.0
        self.fix_seq = 0

    def _make_link(self, config):
        s = load_scenario(config.scenario)  # the link is opened before the core is built
        self.autopilot = IdealAutopilot(s.origin, s.fleet, boot_s=self.boot_s)
        self.link = FakeLink(self.autopilot, self.clock, self.clock())
        self.link.on_wait = self._on_wait
        return self.link

    def _on_wait(self) -> None:
        now = self.clock() - self.link.t0_s
        while now >= self.next_fix_s:  # three vehicles at 2 Hz
            for gid, e, n in (("g1", -300.0, 0.0), ("g2", 300.0, 0.0), ("g3", 0.0, 300.0)):
                key, payload = fix_payload(self.service.core.scenario.origin, gid,
                                           e + self.next_fix_s, n,
                                           UNIX_OFFSET_S + self.link.t0_s + self.next_fix_s,
                                           self.fix_seq)
                self.ground.publish(key, payload)
            self.fix_seq += 1
            self.next_fix_s += 0.5
        for event in [e for e in self.events if now >= e[0]]:
            self.events.remove(event)
            event[1]()
        if now >= self.duration_s:
            self.service.should_exit = True

    def run(self) -> None:
        svc = self.service
        svc.startup()
        try:
            svc.main_loop()
        finally:
            svc.shutdown()

    def commands(self):
        return [t - self.link.t0_s for t, _ in self.link.sent_of("SET_ATTITUDE_TARGET")]


def on_grid(times, period, phase):
    return np.allclose(np.remainder(np.asarray(times) - phase + 1e-9, period), 1e-9, atol=1e-6)


def test_one_command_per_tick_on_a_steady_grid_and_everything_published(tmp_path):
    h = Harness(tmp_path)
    plans, states = [], []
    probe = h.net.bus()
    probe.subscribe(keys.uav_plan("default", 1), lambda k, p: plans.append(decode_as(Plan, p)))
    probe.subscribe(keys.uav_state("default", 1), lambda k, p: states.append(decode_as(UavState,
                                                                                       p)))
    alive = []
    probe.subscribe_liveliness(keys.alive_uav_all("default"), lambda k, a: alive.append((k, a)))
    subscribed: set[str] = set()
    h.events.append((1.0, lambda: subscribed.update(
        str(ke) for _, ke, _ in [*h.net._subs, *h.net._live_subs])))
    h.run()
    period = h.service.core.period_s
    cmds = h.commands()
    # Ticks from t = 0 every 0.5 s; the first heartbeat comes at 0.3 s, so commands run
    # from the 0.5 s tick to the end, exactly one per tick and exactly on the grid.
    assert len(cmds) == len(set(np.round(cmds, 6)))
    assert on_grid(cmds, period, 0.0)
    assert np.allclose(np.diff(cmds), period)
    assert cmds[0] == pytest.approx(0.5) and cmds[-1] >= 11.5
    assert h.autopilot.mode == PlaneMode.GUIDED
    c = h.service.core.counters
    assert c.commands_sent == len(cmds) and c.missed_ticks == 0
    assert c.commands_planned == len(cmds) - 1 and c.commands_hold == 1
    # Our heartbeat at 1 Hz; a plan per tick with UNIX horizon times from the next tick.
    beats = np.asarray(h.link.heartbeats) - h.link.t0_s
    assert np.allclose(np.diff(beats), 1.0)
    assert len(plans) >= len(cmds) - 1 and len(states) >= len(cmds)
    t0_unix = UNIX_OFFSET_S + h.link.t0_s
    for plan in plans:
        k = (plan.times_s[0] - t0_unix) / period
        assert k == pytest.approx(round(k), abs=1e-6)
    assert c.fixes_accepted > 60 and plans[-1].beta >= 0
    assert set(h.service.core.subscriptions.values()) <= subscribed
    assert alive[0] == ("relay/v1/default/alive/uav/1", True)
    assert alive[-1] == ("relay/v1/default/alive/uav/1", False)  # withdrawn at shutdown
    assert h.net.alive_keys() == [] and h.link.closed


def test_bad_bus_input_is_counted_and_the_loop_goes_on(tmp_path):
    h = Harness(tmp_path, duration_s=6.0)
    junk = h.net.bus()
    h.events.append((2.0, lambda: [junk.publish(keys.ground_gps("default", "g1"), b"\x00"),
                                   junk.publish(keys.uav_plan("default", 2), b"{}"),
                                   junk.publish(keys.ground_gps("default", "g9"), b"[1]")]))
    h.run()
    c = h.service.core.counters
    assert c.fixes_invalid == 2 and c.plans_invalid == 1
    cmds = h.commands()
    assert on_grid(cmds, 0.5, 0.0) and cmds[-1] >= 5.5 and len(cmds) == 11


def _peer_comes_and_goes(h: Harness, up_s: float, down_s: float) -> None:
    """UAV 2's token from ``up_s``, a plan every 0.5 s, its bus closed at ``down_s``."""
    peer = {}

    def up():
        peer["bus"] = h.net.bus()
        peer["bus"].declare_token(keys.alive_uav("default", 2))

    def plan(k):
        t = UNIX_OFFSET_S + h.clock()
        key, payload = plan_payload(2, [t, t + 0.5, t + 5.0], [[0, 200, 100], [10, 200, 100],
                                                                [100, 200, 100]], k, t)
        peer["bus"].publish(key, payload)

    h.events.append((up_s, up))
    n = int((down_s - up_s) / 0.5)
    h.events += [(up_s + 0.5 * k, lambda k=k: plan(k + 1)) for k in range(n)]
    h.events.append((down_s, lambda: peer["bus"].close()))


def test_peers_over_the_bus_are_planned_around_then_dropped(tmp_path):
    h = Harness(tmp_path, duration_s=9.0)
    seen = {}

    def look():
        seen["peers"] = tuple(h.service.core.active_peers(UNIX_OFFSET_S + h.clock()))

    _peer_comes_and_goes(h, 1.0, 5.2)  # 8 plans, then its token is withdrawn
    h.events.append((4.2, look))
    h.run()
    c = h.service.core.counters
    assert seen["peers"] == (2,)
    assert c.plans_used == 8 and c.peers_dropped == 1
    assert h.service.core.active_peers(UNIX_OFFSET_S + h.clock()) == {}
    assert c.plans_own > 10  # our own plans echoed back, ignored


def test_a_report_every_tick_and_a_last_one_with_the_logged_counters(tmp_path, caplog):
    h = Harness(tmp_path, duration_s=9.0)
    reports: list[CompanionReport] = []
    h.net.bus().subscribe(keys.uav_diag_all("default"),
                          lambda k, p: reports.append((k, decode_as(CompanionReport, p))))
    _peer_comes_and_goes(h, 1.0, 5.2)
    with caplog.at_level(logging.INFO, logger="companion.daemon.service"):
        h.run()
    assert {k for k, _ in reports} == {keys.uav_diag("default", 1)}
    reports = [r for _, r in reports]
    core = h.service.core
    ticks = core.counters.ticks
    # One per tick (indices 0, 1, ...), stamped at its tick, then the last one at shutdown.
    assert len(reports) == ticks + 1
    assert [r.seq for r in reports] == list(range(1, ticks + 2))
    assert [r.tick for r in reports[:-1]] == list(range(ticks))
    assert reports[-1].tick == ticks - 1
    assert [r.final for r in reports] == [False] * ticks + [True]
    t0_unix = UNIX_OFFSET_S + h.link.t0_s
    for r in reports[:-1]:
        assert r.stamp_s - (t0_unix + 0.5 * r.tick) == pytest.approx(0.0, abs=1e-6)
        assert r.counters["ticks"] == r.tick + 1 and r.uav_id == 1
    # The link: waiting for the first heartbeat (0.3 s), then engaged.
    assert reports[0].link == "waiting" and reports[-1].link == "engaged"
    # The peers of each tick's plan: UAV 2 while its plans come, none once it has gone.
    used = {round(r.stamp_s - t0_unix, 3): r.peers_used for r in reports[:-1]}
    assert used[0.5] == () and used[2.0] == (2,) and used[5.0] == (2,)
    assert used[5.5] == () and used[8.5] == ()
    assert reports[-1].plan_seq == core._plan_seq_out > 10
    assert all(b.plan_seq >= a.plan_seq for a, b in zip(reports, reports[1:], strict=False))
    # Counters only grow; the last report's are the last counters line's, zeros aside.
    for a, b in zip(reports, reports[1:], strict=False):
        assert all(b.counters.get(k, 0) >= v for k, v in a.counters.items())
    last = reports[-1].counters
    assert last == h.service.counter_values()
    line = [r.getMessage() for r in caplog.records if r.getMessage().startswith("counters: ")][-1]
    logged = {k: int(v) for k, v in (item.rsplit(" ", 1) for item in
                                     line.removeprefix("counters: ").split(", "))}
    assert logged == {k: v for k, v in last.items() if v}
    assert last["peers_dropped"] == 1 and last["plans_used"] == 8
    assert last["tracks_live"] == 3 and "inbox_peak_kib" in last


def test_reports_every_few_ticks(tmp_path):
    h = Harness(tmp_path, duration_s=6.0, diag_every_ticks=4)
    reports = []
    h.net.bus().subscribe(keys.uav_diag("default", 1),
                          lambda k, p: reports.append(decode_as(CompanionReport, p)))
    h.run()
    ticks = h.service.core.counters.ticks
    assert [r.tick for r in reports[:-1]] == list(range(0, ticks, 4))
    assert reports[-1].tick == ticks - 1 and reports[-1].counters["ticks"] == ticks


def test_the_report_link_states_are_the_supervisors():
    from companion.core import LinkState

    assert tuple(s.value for s in LinkState) == LINK_STATES


def test_a_stall_skips_to_the_next_tick_on_the_grid(tmp_path):
    h = Harness(tmp_path, duration_s=8.0)

    def stall():
        h.clock.now_s += 1.7  # the process was suspended for 1.7 s

    h.events.append((3.1, stall))
    h.run()
    cmds = h.commands()
    assert on_grid(cmds, 0.5, 0.0)
    gaps = np.diff(cmds)
    # 3.5, 4.0, 4.5 missed; at 5.0 the latest plan (for 3.0) is past the fallback
    # horizon, so the first command after the stall is the fresh plan's, at 5.5.
    assert gaps.max() == pytest.approx(2.5)
    assert h.service.core.counters.missed_ticks == 3
    assert h.service.core.counters.commands_sent == len(cmds)


class SlowRunner:
    """A worker whose plans take ``delay_s`` of fake time (a futures stand-in)."""

    def __init__(self, clock: FakeClock, delay_s: float) -> None:
        self.clock, self.delay_s = clock, delay_s
        self.jobs: list = []

    def submit(self, fn):
        fut = _TimedFuture(self.clock, self.clock() + self.delay_s, fn)
        self.jobs.append(fut)
        return fut

    def shutdown(self, wait):
        return None


class _TimedFuture(Future):
    def __init__(self, clock, ready_s, fn):
        super().__init__()
        self._clock, self._ready_s, self._fn = clock, ready_s, fn

    def done(self):
        if not super().done() and self._clock() >= self._ready_s:
            self.set_result(self._fn())
        return super().done()


def test_slow_plans_never_delay_a_command(tmp_path):
    h = Harness(tmp_path, duration_s=8.0, runner=lambda clock: SlowRunner(clock, 0.7))
    h.run()
    cmds = h.commands()
    assert on_grid(cmds, 0.5, 0.0) and np.allclose(np.diff(cmds), 0.5)
    c, overruns = h.service.core.counters, h.service.counter_values()["plans_overrun"]
    # Each plan takes 0.7 s > T: every one comes after its tick and is discarded, the
    # next tick finds it still running; the commands are the hold command throughout.
    assert c.plans_late >= 5 and overruns >= 5 and c.commands_planned == 0
    assert c.commands_sent == len(cmds) == c.commands_hold + c.commands_fallback


def test_signal_handlers_only_set_flags():
    svc = CompanionService(DaemonConfig.flat(scenario=Path("s.json"), uav_id=1))
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        svc.install_signal_handlers()
        os.kill(os.getpid(), signal.SIGINT)
        assert svc.should_exit and not svc.force_exit
        os.kill(os.getpid(), signal.SIGTERM)
        assert svc.force_exit
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


def test_a_repeated_handler_exception_logs_one_traceback_and_a_bounded_rate(tmp_path,
                                                                            caplog, figures):
    # A bug hit by every fix (the core's handler raising) must not flood the log: one
    # traceback for the site, then at most one line per invalid_log_interval_s.
    h = Harness(tmp_path, duration_s=20.0)
    junk = h.net.bus()

    def broken_on_fix(key, payload, now_s):
        raise RuntimeError(f"handler bug on {key}")

    def flood():
        for i in range(5000):
            junk.publish(keys.ground_gps("default", f"v{i % 50}"), b"{}")

    h.events.append((2.0, flood))
    h.events.append((10.0, flood))
    svc = h.service
    with caplog.at_level(logging.INFO, logger="companion.daemon.service"):
        svc.startup()
        svc.core.on_fix = broken_on_fix
        try:
            svc.main_loop()
        finally:
            svc.shutdown()
    errors = [r for r in caplog.records if "error while handling" in r.getMessage()]
    shed = sum(svc._inbox.shed().values())  # a key holds its newest 64: the rest is shed
    assert svc.counters.handler_errors > 6000 and svc.counters.handler_errors + shed >= 10_000
    assert sum(r.exc_info is not None for r in errors) == 1
    assert len(errors) <= 20.0 / h.config.policy.invalid_log_interval_s + 1, len(errors)
    assert "more since the last such line" in errors[-1].getMessage()
    print(f"\n{svc.counters.handler_errors} failing samples in 20 s: {len(errors)} lines, "
          f"{sum(r.exc_info is not None for r in errors)} traceback")
    figures("service.handler_exceptions.failing", svc.counters.handler_errors)
    figures("service.handler_exceptions.duration_s", 20.0)
    figures("service.handler_exceptions.log_lines", len(errors))
    figures("service.handler_exceptions.tracebacks", sum(r.exc_info is not None for r in errors))
    cmds = h.commands()  # and the loop kept its clock
    assert on_grid(cmds, 0.5, 0.0) and cmds[-1] >= 19.5


def test_input_work_per_period_is_bounded_by_count(tmp_path, figures):
    # 30,000 samples at once: each control period handles at most input_max_per_period of
    # them, the tick runs on time, and what waits is shed per key, never more than the
    # inbox's bound.
    h = Harness(tmp_path, duration_s=8.0, input_max_per_period=500)
    junk = h.net.bus()
    h.events.append((2.0, lambda: [junk.publish(keys.ground_gps("default", f"v{i % 300}"),
                                                b'{"v":1}') for i in range(30_000)]))
    handled: list[float] = []
    svc = h.service
    svc.startup()
    real_on_fix = svc.core.on_fix

    def counting_on_fix(key, payload, now_s):
        handled.append(h.clock())
        return real_on_fix(key, payload, now_s)

    svc.core.on_fix = counting_on_fix
    try:
        svc.main_loop()
    finally:
        svc.shutdown()
    per_period = np.bincount(np.floor((np.array(handled) - h.link.t0_s) / 0.5).astype(int))
    assert per_period.max() <= 500, per_period
    print(f"\n{len(handled)} samples handled, at most {per_period.max()} in a period")
    figures("service.input_bound.samples_sent", 30_000)
    figures("service.input_bound.handled", len(handled))
    figures("service.input_bound.max_per_period", int(per_period.max()))
    figures("service.input_bound.bound", 500)
    shed = svc._inbox.shed()
    assert shed.get("shed_fix_other_keys", 0) > 0  # only 128 made-up keys are held at once
    assert svc.counters.input_deferred > 0
    cmds = h.commands()
    assert on_grid(cmds, 0.5, 0.0) and np.allclose(np.diff(cmds), 0.5)


def test_px4_setpoints_stream_between_ticks_on_their_own_grid(tmp_path):
    h = Harness(tmp_path, duration_s=8.0, autopilot="px4")
    h.run()
    assert h.autopilot.mode == 6 << 16  # OFFBOARD, entered once the setpoints flowed
    cmds = np.array(h.commands())
    late = cmds[cmds >= 3.0]
    # The service wakes for each setpoint: 20 Hz on the grid of the ticks, no gap.
    assert len(late) / (late[-1] - late[0]) == pytest.approx(20.0, rel=0.05)
    off = np.remainder(late + 0.025, 0.05) - 0.025  # UNIX-time floats: 1e-6 s apart
    assert np.abs(off).max() < 1e-5 and np.diff(late).max() <= 0.05 + 1e-5
    c = h.service.core.counters
    assert c.setpoints_streamed > 9 * c.commands_sent * 0.9
