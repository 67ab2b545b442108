"""Overload and lifecycle with real processes.

* Both cores busy (two ``python -c "while 1: pass"`` spinners, started by the test)
  while the test publishes three ground vehicles' fixes at 2 Hz over Zenoh: for 30 s
  (slow, SAFETY.md's figures; 10 s in the default run) the command cadence holds (p99
  of |period - 0.5 s| within 50 ms, no missed tick, every tick commands a fresh plan)
  while the anytime planner degrades. The scenario sets the GA's generation count so
  high that only the deadline stops it (the paper's 15 generations take a few ms here
  and would never feel the load): every loaded plan must stop by "deadline" and still
  be commanded. The CPU the planner gets shows in its evaluation count, unloaded and
  loaded; the test prints and records both but does not compare them, because on a
  shared host the unloaded count is itself a timing and swings by more than the load
  takes away (a CI run saw 247,080-362,535 within six unloaded seconds).
* 10 (CI) or 100 (slow) start/stop cycles of relay-companion against one relay-sitl:
  start, wait for its first command, SIGINT; it must exit 0 within 2 s every time.
"""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from tests.hardening.support import (
    GUIDED,
    FixPublisher,
    Relay,
    client_config,
    companion,
    final_counters,
    free_port,
    log_lines,
    sitl,
    stop_all,
    write_scenario,
    zenoh_listen,
    zenoh_session,
)
from tests.hardening.test_failsafe import READY, _fast_heartbeats

pytestmark = pytest.mark.system

LOADED_S = 30.0  # the slow variant; SAFETY.md's figures
CI_LOADED_S = 10.0  # the default run
BASELINE_S = 6.0
_TICK = r"tick \d+: u=\S+ rad/s \((\w+)\).* plan (\d+) ms \((\w+), (\d+) evaluations\)"


def _busy_cores(tmp_path, loaded_s: float, figures=None) -> None:
    """Both cores spun for ``loaded_s`` after a baseline: cadence held, every plan cut by
    its deadline (figures recorded if ``figures`` is given)."""
    scenario = write_scenario(tmp_path, planner={"generations": 1_000_000})
    port = free_port()
    relay = Relay(port)
    endpoint = zenoh_listen()
    session = zenoh_session(endpoint)
    fixes = FixPublisher(session)
    fixes.start()
    comp = companion(tmp_path, scenario, port, zenoh=(
        "--zenoh-config", str(client_config(tmp_path, endpoint))))
    ap = sitl(tmp_path, scenario, [relay.link])
    spinners: list[subprocess.Popen] = []
    try:
        t_guided = relay.wait_for(lambda: relay.mode_after(0.0, GUIDED), 120, [comp, ap])
        assert t_guided, comp.tail() + ap.tail()
        time.sleep(2.0)
        t_base = time.time()
        time.sleep(BASELINE_S)
        spinners = [subprocess.Popen([sys.executable, "-c", "while 1: pass"])
                    for _ in range(2)]
        time.sleep(1.0)  # let the scheduler settle
        t_a = time.time()
        time.sleep(loaded_s)
        t_b = time.time()
        for s in spinners:
            s.kill()
            s.wait()
        code, took = comp.stop()
        assert code == 0 and took < 2.0, comp.tail()
    finally:
        for s in spinners:
            if s.poll() is None:
                s.kill()
                s.wait()
        stop_all([comp, ap])
        relay.close()
        fixes.stop()
        session.close()
    cmds = relay.commands(since_s=t_a, until_s=t_b)
    gaps = np.diff(cmds)
    jitter = np.abs(gaps - 0.5)
    p99 = float(np.percentile(jitter, 99))
    ticks = log_lines(comp.log(), _TICK)
    base = [int(m.group(4)) for t, m in ticks if t_base <= t < t_base + BASELINE_S]
    loaded = [(m.group(1), m.group(3), int(m.group(4))) for t, m in ticks if t_a <= t < t_b]
    counters = final_counters(comp.log())
    print(f"\nunder load: {cmds.size} commands in {t_b - t_a:.1f} s, period p99 jitter "
          f"{1e3 * p99:.1f} ms, max gap {gaps.max():.3f} s; evaluations per plan: median "
          f"{np.median(base):.0f} unloaded, {np.median([e for *_, e in loaded]):.0f} loaded; "
          f"missed ticks {counters.get('missed_ticks', 0)}, late plans "
          f"{counters.get('plans_late', 0)}")
    assert cmds.size >= 2 * (t_b - t_a) - 1
    assert p99 <= 0.050 and gaps.max() < 0.75, sorted(jitter)[-5:]
    assert counters.get("missed_ticks", 0) == 0
    assert len(loaded) >= 2 * (t_b - t_a) - 2
    assert {src for src, _, _ in loaded} == {"plan"}  # every tick: a fresh plan
    assert {why for _, why, _ in loaded} == {"deadline"}
    assert all(int(m.group(1)) == 3 for t, m in log_lines(comp.log(), r"tracks (\d+),")
               if t_a <= t < t_b)  # it planned for the three ground vehicles throughout
    if figures is None:
        return
    for name, value in (("loaded_s", t_b - t_a), ("commands", int(cmds.size)),
                        ("p99_jitter_ms", 1e3 * p99), ("max_gap_s", float(gaps.max())),
                        ("missed_ticks", counters.get("missed_ticks", 0)),
                        ("late_plans", counters.get("plans_late", 0)),
                        ("evaluations_unloaded", int(np.median(base))),
                        ("evaluations_loaded", int(np.median([e for *_, e in loaded]))),
                        ("loaded_plans", len(loaded)),
                        ("loaded_plans_by_deadline", sum(w == "deadline" for _, w, _ in loaded))):
        figures(f"overload.busy_cores.{name}", value)


@pytest.mark.timeout(240)
def test_cadence_holds_and_the_planner_degrades_with_both_cores_busy_for_10_s(tmp_path):
    _busy_cores(tmp_path, CI_LOADED_S)


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_cadence_holds_and_the_planner_degrades_with_both_cores_busy(tmp_path, figures):
    _busy_cores(tmp_path, LOADED_S, figures)


def _cycles(tmp_path, n: int, figures, prefix: str) -> None:
    scenario = write_scenario(tmp_path, sitl={"guided_timeout_s": 1.0})
    port = free_port()
    relay = Relay(port)
    ap = sitl(tmp_path, scenario, [relay.link])
    to_command, to_exit = [], []
    try:
        assert relay.wait_for(lambda: relay.sitl_addr, 30, [ap]), ap.tail()
        _fast_heartbeats(relay)
        for k in range(n):
            comp = companion(tmp_path, scenario, port, name=f"companion-{k % 3}")
            t0 = time.time()
            assert comp.wait_log(READY, 120), comp.tail()
            first = relay.wait_for(lambda t=t0: relay.commands(since_s=t).size, 15, [comp, ap])
            assert first, f"cycle {k}: no command\n{comp.tail()}\n{ap.tail()}"
            to_command.append(relay.commands(since_s=t0)[0] - t0)
            code, took = comp.stop(timeout_s=10.0)
            assert code == 0, f"cycle {k}: exit {code}\n{comp.tail()}"
            assert took < 2.0, f"cycle {k}: took {took:.2f} s to exit"
            to_exit.append(took)
    finally:
        stop_all([ap])
        relay.close()
    print(f"\n{n} start/stop cycles: start -> first command median {np.median(to_command):.2f} "
          f"s (max {max(to_command):.2f}); SIGINT -> exit 0 median {np.median(to_exit):.3f} s "
          f"(max {max(to_exit):.3f})")
    figures(f"{prefix}.cycles", n)
    figures(f"{prefix}.exited_0", len(to_exit))
    figures(f"{prefix}.exit_median_s", float(np.median(to_exit)))
    figures(f"{prefix}.exit_max_s", float(max(to_exit)))
    figures(f"{prefix}.first_command_median_s", float(np.median(to_command)))


@pytest.mark.timeout(300)
def test_start_stop_cycles(tmp_path, figures):
    _cycles(tmp_path, 10, figures, "overload.start_stop")


@pytest.mark.slow
@pytest.mark.timeout(1800)
def test_start_stop_cycles_full(tmp_path, figures):
    _cycles(tmp_path, 100, figures, "overload.start_stop_full")
