"""Hostile MAVLink input with valid CRCs (`tests.hardening.mavlink_fuzz_frames`) into
relay-sitl and relay-companion, in process and as real processes over UDP.

In process, every frame goes through the same reader and handlers as in the daemons
(`protocol.mavlink_input.FrameReader`, `Autopilot.handle`, `AutopilotLink` and
`CompanionCore.on_telemetry`): nothing may raise, and every frame must be counted
once.

With real processes, relay-sitl flies for relay-companion through the test's UDP relay
while, for the length of the run,

* relay-sitl gets the fuzz on a link of its own (a ground station's port);
* relay-companion gets it twice over: from the autopilot's own address (the relay
  injects it, so it reaches the parser and the core), and from a foreign address
  (which it must drop unread).

Without signing, a valid frame that carries a real command from the real sender is
indistinguishable from the genuine article (that is what MAVLink 2 signing is for,
test_signing). Frames that a reference instance would act on (relay-sitl: a pure
`Autopilot` whose mode, arming, parameters, altitude target or turn command they would
change; relay-companion: telemetry from the autopilot's own ids that a reference
`AircraftTelemetry` would take) are therefore left out; they are rare and counted. The
rest is hostile noise the processes must survive: no crash, no hang (streams and the
2 Hz commands go on, relay-sitl obeys every genuine command and stays in GUIDED), each
bad frame counted exactly, a bounded number of log lines, and the planning goes on.
"""

from __future__ import annotations

import collections
import socket
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from companion.core import CompanionCore, CorePolicy
from companion.daemon.autopilot_link import AutopilotLink, MemoryTransport
from protocol.errors import MessageError
from protocol.mavlink_commands import PlaneMode, mavlink2, set_mode
from protocol.mavlink_input import FrameReader, Verdict
from protocol.scenario import parse_scenario
from protocol.telemetry import AircraftTelemetry
from sitl_sim.autopilot import Autopilot, AutopilotConfig
from tests.companion.daemon.fakes import step
from tests.hardening.mavlink_fuzz_frames import generate
from tests.hardening.support import (
    GUIDED,
    SCENARIO,
    Relay,
    companion,
    final_counters,
    free_port,
    log_lines,
    sitl,
    sitl_input_counters,
    stop_all,
    write_scenario,
)

CI_FRAMES = 5_000
FULL_FRAMES = 100_000
T0 = 1.7e9
_TELEMETRY = ("HEARTBEAT", "GLOBAL_POSITION_INT", "ATTITUDE", "VFR_HUD")


def _frames(datagram: bytes) -> list:
    return FrameReader(None).feed(datagram)


def _signature(ap: Autopilot) -> tuple:
    p = ap.params
    return (ap.mode, ap.armed, tuple(p.value(i) for i in range(p.count)), ap.target_alt_m,
            ap.counters.turn_commands, ap.home_enu_m)


class SitlReference:
    """A pure Autopilot in GUIDED: which datagrams would make it act?"""

    def __init__(self) -> None:
        self._fresh()

    def _fresh(self) -> None:
        s = parse_scenario(SCENARIO)
        self.ap = Autopilot(AutopilotConfig.from_scenario(s, 1, n_links=2))
        self.ap.handle(_wire(set_mode(GUIDED, target_system=1)), 0)
        assert self.ap.mode == PlaneMode.GUIDED

    def acts(self, datagram: bytes) -> bool:
        before = _signature(self.ap)
        for f in _frames(datagram):
            if f.verdict in (Verdict.OK, Verdict.BAD_DATA, Verdict.UNKNOWN):
                self.ap.handle(f.msg, 1)
        if _signature(self.ap) != before:
            self._fresh()
            return True
        return False


def _wire(msg):
    """``msg`` from the companion (1, 191), packed and parsed back."""
    return _frames(bytes(msg.pack(mavlink2.MAVLink(None, srcSystem=1, srcComponent=191))))[0].msg


def impersonates_autopilot(datagram: bytes, origin) -> bool:
    """Telemetry from the autopilot's ids that a reference snapshot would take."""
    t = AircraftTelemetry(origin, 1, 1)
    for f in _frames(datagram):
        if f.accepted and f.msg.get_type() in _TELEMETRY and \
                (f.msg.get_srcSystem(), f.msg.get_srcComponent()) == (1, 1):
            try:
                if t.apply(f.msg, T0) is not t:
                    return True
            except MessageError:
                continue
    return False


def expected_verdicts(datagrams) -> collections.Counter:
    reader = FrameReader(None)
    c = collections.Counter()
    for d in datagrams:
        for f in reader.feed(d):
            c[f.verdict.value] += 1
    return c


# -- in process -----------------------------------------------------------------------
def _in_process(n: int, seed: int, figures, prefix: str) -> None:
    rng = np.random.default_rng(seed)
    s = parse_scenario(SCENARIO)
    # relay-sitl's autopilot, in GUIDED, flying between the frames.
    ap = Autopilot(AutopilotConfig.from_scenario(s, 1))
    ap.handle(_wire(set_mode(GUIDED, target_system=1)))
    reader = FrameReader(None)
    n_frames = 1  # the SET_MODE above
    for i, (_, datagram) in enumerate(generate(rng, n)):
        for f in reader.feed(datagram):
            n_frames += 1
            if f.verdict in (Verdict.OK, Verdict.BAD_DATA, Verdict.UNKNOWN):
                ap.handle(f.msg)
            else:
                ap.note_rejected(f.verdict.value)
        if i % 50 == 0:
            ap.advance(ap.now_s + 0.02)
    c = ap.counters
    assert c.received == n_frames == c.outcomes
    assert c.internal_errors == 0
    # relay-companion's link and core: half the frames from the autopilot's own ids.
    core = CompanionCore(s, CorePolicy(uav_id=1),
                         rng=np.random.default_rng(0), start_s=T0)
    transport = MemoryTransport()
    link = AutopilotLink(transport, system_id=1)
    mixed = [x for pair in zip(generate(rng, n // 2, src=(1, 1)), generate(rng, n // 2),
                               strict=True) for x in pair]
    now = T0
    for i, (_, datagram) in enumerate(mixed):
        transport.deliver(datagram)
        for msg in link.receive():
            core.on_telemetry(msg, now)
        if i % 25 == 0:
            now += 0.01
            core.poll(now)
        if i % 250 == 0:
            step(core, now)
    lc = link.counters
    want = expected_verdicts(d for _, d in mixed)
    assert (lc.received, lc.truncated, lc.unknown, lc.bad_frames) == (
        want["ok"], want["truncated"], want["unknown"], want["bad_data"])
    assert core.counters.telemetry_invalid > 0  # the bad values were seen, and counted
    figures(f"{prefix}.datagrams_sitl", n)
    figures(f"{prefix}.datagrams_companion", len(mixed))
    figures(f"{prefix}.frames_counted_sitl", c.received)
    figures(f"{prefix}.frames_counted_companion", lc.received + lc.truncated + lc.unknown
            + lc.bad_frames)
    figures(f"{prefix}.internal_errors", c.internal_errors)


def test_fuzz_in_process_never_raises_and_counts_every_frame(figures):
    _in_process(20_000, seed=1, figures=figures, prefix="mavlink_fuzz.in_process")


@pytest.mark.slow
def test_fuzz_in_process_full(figures):
    _in_process(FULL_FRAMES, seed=2, figures=figures, prefix="mavlink_fuzz.in_process_full")


# -- real processes -------------------------------------------------------------------
class Sender(threading.Thread):
    """Sends datagrams at a steady rate from one socket (or through ``send``)."""

    def __init__(self, datagrams, rate_hz: float, send) -> None:
        super().__init__(daemon=True)
        self.datagrams, self.rate_hz, self.send = datagrams, rate_hz, send
        self.sent = 0

    def run(self) -> None:
        t0 = time.monotonic()
        for i, d in enumerate(self.datagrams):
            self.send(d)
            self.sent += 1
            if i % 10 == 9:
                time.sleep(max(0.0, t0 + (i + 1) / self.rate_hz - time.monotonic()))


def _processes(tmp_path: Path, n: int, seed: int) -> dict:
    rng = np.random.default_rng(seed)
    origin = parse_scenario(SCENARIO).origin
    ref = SitlReference()
    to_sitl, skipped_sitl = [], 0
    for _, d in generate(rng, n, target_system=1):
        if ref.acts(d):
            skipped_sitl += 1
        else:
            to_sitl.append(d)
    to_comp, skipped_comp = [], 0
    for _, d in generate(rng, n // 2, src=(1, 1)) + generate(rng, n - n // 2):
        if impersonates_autopilot(d, origin):
            skipped_comp += 1
        else:
            to_comp.append(d)
    foreign = [d for _, d in generate(rng, n)]
    duration_s = max(6.0, n / 2000.0)
    rate = len(to_sitl) / duration_s

    scenario = write_scenario(tmp_path)
    port, fuzz_port = free_port(), free_port()
    relay = Relay(port)
    comp = companion(tmp_path, scenario, port)
    ap = sitl(tmp_path, scenario, [relay.link, f"udpin:127.0.0.1:{fuzz_port}"])
    attacker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    outsider = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        t_guided = relay.wait_for(lambda: relay.mode_after(0.0, GUIDED), 120, [comp, ap])
        assert t_guided, comp.tail() + ap.tail()
        time.sleep(2.0)  # steady commanding first
        senders = [
            Sender(to_sitl, rate, lambda d: attacker.sendto(d, ("127.0.0.1", fuzz_port))),
            Sender(to_comp, len(to_comp) / duration_s, relay.inject_down),
            Sender(foreign, len(foreign) / duration_s,
                   lambda d: outsider.sendto(d, ("127.0.0.1", port))),
        ]
        t_a = time.time()
        for s in senders:
            s.start()
        for s in senders:
            s.join(duration_s * 3 + 30)
            assert not s.is_alive()
        t_b = time.time()
        time.sleep(1.0)
        assert comp.alive() and ap.alive(), comp.tail() + ap.tail()
        # The companion first, so that relay-sitl has read everything it was sent.
        results = {"comp_stop": comp.stop()}
        time.sleep(0.5)
        results["sitl_stop"] = ap.stop()
    finally:
        stop_all([comp, ap])
        relay.close()
        attacker.close()
        outsider.close()
    results.update(
        t_a=t_a, t_b=t_b, relay=relay, comp=comp, ap=ap, to_sitl=to_sitl, to_comp=to_comp,
        foreign=foreign, skipped_sitl=skipped_sitl, skipped_comp=skipped_comp)
    return results


def _check(r: dict, figures, prefix: str) -> None:
    t_a, t_b, relay = r["t_a"], r["t_b"], r["relay"]
    assert r["sitl_stop"][0] == 0 and r["comp_stop"][0] == 0
    # The companion commanded at 2 Hz right through, and relay-sitl streamed and stayed
    # in GUIDED.
    cmds = relay.commands(since_s=t_a - 0.5, until_s=t_b + 0.5)
    gaps = np.diff(cmds)
    assert cmds.size >= 2 * (t_b - t_a) and gaps.max() < 0.65, gaps.max()
    att = relay.times_of("ATTITUDE", up=False, since_s=t_a)
    att = att[att <= t_b]
    assert att.size >= 9 * (t_b - t_a) and np.diff(att).max() < 0.35
    assert all(m == GUIDED for t, m in relay.modes(since_s=t_a - 1.0))
    # relay-sitl: every frame counted once, the fuzz's bad ones exactly.
    sc = sitl_input_counters(r["ap"].log())
    want = expected_verdicts(r["to_sitl"])
    genuine_up = sum(1 for s in relay.snapshot() if s.up and s.forwarded)
    assert sc["received"] == sum(want.values()) + genuine_up
    assert sc["received"] == sc["handled"] + sum(
        v for k, v in sc.items() if k not in ("received", "handled"))
    assert (sc["truncated"], sc["unknown_messages"], sc["bad_frames"]) == (
        want["truncated"], want["unknown"], want["bad_data"])
    assert sc["internal_errors"] == 0
    assert sc["turn_commands"] == relay.commands().size  # it obeyed every genuine one
    # relay-companion: the same, and the foreign datagrams dropped unread.
    cc = final_counters(r["comp"].log())
    want_c = expected_verdicts(r["to_comp"])
    assert cc["mavlink_foreign"] == len(r["foreign"])
    assert (cc.get("mavlink_truncated", 0), cc.get("mavlink_unknown", 0),
            cc.get("mavlink_bad_frames", 0)) == (want_c["truncated"], want_c["unknown"],
                                                 want_c["bad_data"])
    assert cc.get("handler_errors", 0) == 0 and cc.get("missed_ticks", 0) == 0
    # The planning went on: every tick of the run commanded a fresh plan.
    ticks = [m.group(1) for t, m in log_lines(r["comp"].log(), r"tick \d+: u=\S+ rad/s \((\w+)\)")
             if t_a <= t <= t_b]
    assert len(ticks) >= 2 * (t_b - t_a) - 2 and set(ticks) == {"plan"}, collections.Counter(ticks)
    # Rate-limited logging: a few lines per kind per 5 s, never one per frame.
    window = t_b - t_a
    for proc, per_kind in ((r["ap"], 8), (r["comp"], 10)):
        lines = [m for t, m in log_lines(proc.log(), r".*") if t_a <= t <= t_b + 1.0
                 and " tick " not in m.group(0)]
        assert len(lines) <= per_kind * (window / 5.0 + 2), (proc.name, len(lines))
    for key, value in (
            ("datagrams", len(r["to_sitl"]) + r["skipped_sitl"]),
            ("to_sitl", len(r["to_sitl"])), ("skipped_sitl", r["skipped_sitl"]),
            ("to_companion", len(r["to_comp"])), ("skipped_companion", r["skipped_comp"]),
            ("foreign", len(r["foreign"])), ("foreign_dropped", cc["mavlink_foreign"]),
            ("duration_s", window), ("internal_errors", sc["internal_errors"]),
            ("truncated", sc["truncated"]), ("unknown", sc["unknown_messages"]),
            ("bad_content", sc["bad_frames"]), ("command_gap_max_s", float(gaps.max())),
            ("exit_codes_nonzero", int(r["sitl_stop"][0] != 0) + int(r["comp_stop"][0] != 0))):
        figures(f"{prefix}.{key}", value)
    print(f"\nfuzz: {len(r['to_sitl'])} datagrams into relay-sitl "
          f"({r['skipped_sitl']} acting ones left out), {len(r['to_comp'])} + "
          f"{len(r['foreign'])} into relay-companion ({r['skipped_comp']} impersonations "
          f"left out) over {window:.1f} s; relay-sitl input {sc}; companion "
          f"{ {k: v for k, v in cc.items() if k.startswith('mavlink_')} }; "
          f"command gap max {gaps.max():.3f} s")


@pytest.mark.system
@pytest.mark.timeout(300)
def test_fuzz_processes(tmp_path, figures):
    _check(_processes(tmp_path, CI_FRAMES, seed=3), figures, "mavlink_fuzz.processes")


@pytest.mark.system
@pytest.mark.slow
@pytest.mark.timeout(900)
def test_fuzz_processes_full(tmp_path, figures):
    _check(_processes(tmp_path, FULL_FRAMES, seed=4), figures, "mavlink_fuzz.processes_full")
