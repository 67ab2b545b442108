"""`relay-sim run`: a whole mission as real processes, its outputs, Ctrl-C, no orphans.

The main test runs ONE 32 s mission of the default scenario (3 UAVs, 12 ground
vehicles, 30 buildings) through the real CLI and checks most of the acceptance
properties on it: 2 Hz commands without gaps, peers seen, the companions' diagnostics
against their own counters, the relays' benefit, clean exits, jitter, outputs and plots.
`test_fast_vs_run` reuses the same mission.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from sitl_sim.harness.processes import ChildSpec, ProcessGroup
from tests.processes import counters_of
from tests.system import RELAY_SIM, cli_mission, tail

pytestmark = pytest.mark.system

MISSION_S = 32.0
MISSION_ARGS = ("--duration", str(MISSION_S), "--seed", "0", "--planner", "ga")
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def mission():
    m = cli_mission(*MISSION_ARGS)
    assert m.returncode == 0, tail(m.stderr)
    return m


def test_every_sitl_is_commanded_at_2_hz_without_gaps(mission):
    s = mission.summary
    assert [u["id"] for u in s["uavs"]] == [1, 2, 3]
    for u in s["uavs"]:
        # After the first command, one per 0.5 s period until the end of the mission.
        expected = (MISSION_S - u["first_command_s"]) / 0.5
        assert u["commands_sent"] >= expected - 2, u
        assert u["max_command_gap_s"] <= 0.75, u
        assert abs(u["mean_period_s"] - 0.5) < 0.01, u
        assert u["first_command_s"] < 5.0, u
    assert s["command_jitter_p99_s"] <= 0.050


def test_every_companion_plans_around_both_peers(mission):
    ids = {1, 2, 3}
    diag = mission.summary["diagnostics"]
    assert sorted(diag) == ["1", "2", "3"]
    for uid in ids:
        d = diag[str(uid)]
        assert d["peers_seen"] == sorted(ids - {uid})
        assert d["max_peers"] == 2
        # A report every tick reached the recorder, and the last one at shutdown.
        assert d["final"] and d["reports_missed"] == 0 and d["restarts"] == 0
        assert d["reports"] == d["last_tick"] + 2 and d["ticks"] == d["last_tick"] + 1
        assert d["counters"]["commands_sent"] >= MISSION_S / 0.5 - 10
        assert d["link"] == "engaged" and d["link_changes"][-1][1] == "engaged"
        assert d["plan_conflicts"] == d["plans_substituted"] == 0
    # The recorder saw every companion's plans on the bus too.
    assert all(n >= MISSION_S / 0.5 - 10 for n in mission.summary["plans_seen"].values())


def test_diagnostics_are_the_companions_own_counters(mission):
    # The last report each companion published (at its shutdown, on the diag key) holds
    # exactly the counters of the last counters line it logged.
    for uid in (1, 2, 3):
        logged = counters_of(mission.out / "logs" / f"companion-{uid}.log")
        d = mission.summary["diagnostics"][str(uid)]
        assert {k: v for k, v in d["counters"].items() if v} == logged, uid
        assert logged["ticks"] == d["ticks"] and logged["plans_made"] == d["plans_made"]
        assert d["inputs_shed"] == sum(v for k, v in logged.items() if k.startswith("shed_"))
        # Every command the companion counted reached its SITL's tlog, but for at most
        # the last one or two (every child gets its SIGINT at once; a SITL may stop first).
        sent = next(u for u in mission.summary["uavs"] if u["id"] == uid)["commands_sent"]
        assert 0 <= logged["commands_sent"] - sent <= 2, (uid, logged["commands_sent"], sent)


def test_relays_improve_the_true_network(mission):
    s = mission.summary
    assert s["mean_mgmc_with_uavs"] < s["mean_mgmc_ground_only"]
    assert s["mean_weak_links_with_uavs"] <= s["mean_weak_links_ground_only"]
    assert s["periods"] == int(MISSION_S / 0.5)
    assert s["duration_s"] == MISSION_S


def test_all_processes_exit_0(mission):
    codes = mission.summary["exit_codes"]
    assert sorted(codes) == ["companion-1", "companion-2", "companion-3", "ground",
                             "sitl-1", "sitl-2", "sitl-3"]
    assert all(c == 0 for c in codes.values()), codes
    assert mission.summary["end_reason"] == "duration"


def test_outputs_and_plots(mission):
    out = mission.out
    for name in ("map.png", "metrics.png"):
        data = (out / name).read_bytes()
        assert data.startswith(PNG) and len(data) > 10_000, name
    for uid in (1, 2, 3):
        assert (out / f"uav{uid}.tlog").stat().st_size > 10_000
        assert (out / "logs" / f"sitl-{uid}.log").exists()
    rows = (out / "timeseries.csv").read_text().splitlines()
    header = rows[0].split(",")
    assert header[:6] == ["t_s", "gmc_with_uavs", "wcc_with_uavs", "mgmc_with_uavs",
                          "beta_with_uavs", "weak_links_with_uavs"]
    assert "mgmc_ground_only" in header and "uav3_y_m" in header
    assert len(rows) == 1 + int(MISSION_S / 0.5)
    t = [float(r.split(",")[0]) for r in rows[1:]]
    assert t == [0.5 * k for k in range(len(t))]
    summary = json.loads((out / "summary.json").read_text())
    for key in ("duration_s", "uavs", "mean_mgmc_with_uavs", "mean_mgmc_ground_only",
                "mean_weak_links_with_uavs", "mean_weak_links_ground_only"):
        assert key in summary
    # The console: a progress line, then the summary ending with the folder.
    assert "relay-sim run:" in mission.stderr
    assert mission.stderr.rstrip().endswith(str(out.resolve()))


def _children_of(pid: int) -> list[int]:
    kids = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        if ppid == pid:
            kids.append(int(entry.name))
    return kids


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_ctrl_c_stops_every_child(tmp_path):
    out = tmp_path / "interrupted"
    proc = subprocess.Popen([RELAY_SIM, "run", "--duration", "120", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        kids: list[int] = []
        while time.monotonic() < deadline:
            kids = _children_of(proc.pid)
            if len(kids) == 7 and (out / "uav3.tlog").exists():
                break
            assert proc.poll() is None, proc.communicate()[1]
            time.sleep(0.2)
        assert len(kids) == 7, kids
        time.sleep(3.0)  # the mission is under way
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, tail(err)
    assert not [k for k in kids if _alive(k)]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["end_reason"] == "interrupted"
    assert all(c == 0 for c in summary["exit_codes"].values()), summary["exit_codes"]


# -- the process group, with plain Python children -------------------------------------

PY = sys.executable


def test_children_log_and_stop_on_sigint(tmp_path):
    script = ("import signal, sys, time\n"
              "print('hello', flush=True)\n"
              "print('to stderr', file=sys.stderr, flush=True)\n"
              "signal.signal(signal.SIGINT, lambda *a: sys.exit(0))\n"
              "time.sleep(60)\n")
    with ProcessGroup(tmp_path, grace_s=5.0) as group:
        child = group.start(ChildSpec("polite", (PY, "-c", script)))
        time.sleep(0.5)
        assert child.running()
        codes = group.stop_all()
    assert codes == {"polite": 0}
    assert child.stopped_by == "SIGINT"
    text = (tmp_path / "polite.log").read_text()
    assert "hello" in text and "to stderr" in text


def test_stubborn_children_are_escalated_to_sigkill(tmp_path):
    script = ("import signal, time\n"
              "signal.signal(signal.SIGINT, signal.SIG_IGN)\n"
              "signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
              "print('ready', flush=True)\n"
              "time.sleep(60)\n")
    group = ProcessGroup(tmp_path, grace_s=0.5, term_s=0.5)
    child = group.start(ChildSpec("stubborn", (PY, "-c", script)))
    while "ready" not in (tmp_path / "stubborn.log").read_text():
        time.sleep(0.05)
    t0 = time.monotonic()
    codes = group.stop_all()
    assert codes == {"stubborn": -signal.SIGKILL}
    assert child.stopped_by == "SIGKILL"
    assert time.monotonic() - t0 < 5.0
    assert not _alive(child.pid)


def test_a_killed_harness_leaves_no_orphan(tmp_path):
    # A stand-in harness starts one child through ProcessGroup, prints its pid and is
    # then SIGKILLed: the kernel must take the child down with it.
    harness = (
        "import sys, time\n"
        "from sitl_sim.harness.processes import ChildSpec, ProcessGroup\n"
        f"g = ProcessGroup({str(tmp_path)!r})\n"
        f"c = g.start(ChildSpec('sleeper', ({PY!r}, '-c', 'import time; time.sleep(60)')))\n"
        "print(c.pid, flush=True)\n"
        "time.sleep(60)\n"
    )
    proc = subprocess.Popen([PY, "-c", harness], stdout=subprocess.PIPE, text=True)
    child_pid = None
    try:
        child_pid = int(proc.stdout.readline())
        assert _alive(child_pid)
        proc.kill()
        proc.wait()
        deadline = time.monotonic() + 5.0
        while _alive(child_pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(child_pid)
    finally:
        if proc.poll() is None:
            proc.kill()
        if child_pid is not None and _alive(child_pid):
            os.kill(child_pid, signal.SIGKILL)


def test_bad_input_exits_2(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text('{"version": 1}')
    proc = subprocess.run([RELAY_SIM, "run", str(bad), "--out", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "error" in proc.stderr
    proc = subprocess.run([RELAY_SIM, "run", "--zenoh-router", "nonsense"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "--zenoh-router" in proc.stderr
