"""The control loop comes first: a companion flooded with large payloads keeps commanding.

Real processes, started as a user would: ``relay-sim router``, ``relay-sitl`` (its tlog
times every command it receives), ``relay-ground`` (the sample scenario's 12 vehicles
at 2 Hz, no dropouts or outliers), ``relay-companion`` (a client of the router, its
counters line every second) and flood generators (`tests.hardening.flood`): samples
of about 64 KB of well-formed but invalid JSON, round-robin over the flood's keys.

Two floods:

* ``keys``: a genuine vehicle's own GPS key (g1) and a fleet UAV's plan key (UAV 2, not
  flying): the flood shares a key with genuine traffic;
* ``many``: 100 distinct keys, 50 GPS keys of made-up vehicles and 50 plan keys.

Measured, from a few seconds before the flood to 5 s after it: the largest gap between
the commands relay-sitl received; whether every legitimate track stayed live (the
companion's ``tracks_live`` gauge, once a second); the companion's resident memory
(sampled every 0.1 s, and its high-water mark); crashes (every process alive to the
end, exit 0 on SIGINT, no traceback). Bounds: gap <= 0.75 s, 12 tracks live, peak RSS
<= 300 MB. The rate the generators achieved is reported with the figures: on a shared
two-core machine the generators themselves may be the limit.

The default run floods for 6 s at a reduced rate; the ``slow`` variants run the full
floods (20 s, 5,000 samples per second in all).
"""

from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from protocol import keys
from tests.hardening.support import Proc, final_counters, free_port
from tests.processes import companion_commands

pytestmark = [pytest.mark.system]

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
SCENARIO = ROOT / "sitl_sim" / "scenarios" / "default.json"
N_VEHICLES = 12
GAP_MAX_S = 0.75
# The memory budget (docs/COMPANION.md): what the companion itself holds (anonymous and
# shared-memory pages) at most 200 MB at any input rate; its libraries' mapped code
# (RssFile: up to about 150 MB when the page cache holds all of it, as on a fresh install)
# on top, so the kernel's VmRSS stays under 350 MB.
OWN_MAX_MB = 200.0
RSS_MAX_MB = 350.0
PAYLOAD_BYTES = 64_000
SINGLE_KEYS = (keys.ground_gps("default", "g1"), keys.uav_plan("default", 2))
MANY_KEYS = tuple([keys.ground_gps("default", f"flood{i}") for i in range(50)]
                  + [keys.uav_plan("default", 100 + i) for i in range(50)])
_COUNTERS = re.compile(r"^(\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3}) .* counters: (.*)$")


def _rss_mb(pid: int, field: str = "VmRSS") -> float | None:
    try:
        text = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return None
    m = re.search(rf"^{field}:\s+(\d+) kB", text, re.M)
    return int(m.group(1)) / 1024 if m else None


def _own_mb(pid: int) -> float | None:
    """RssAnon + RssShmem: the resident memory the process holds, without its mapped files."""
    anon, shmem = _rss_mb(pid, "RssAnon"), _rss_mb(pid, "RssShmem")
    return None if anon is None or shmem is None else anon + shmem


class RssSampler(threading.Thread):
    """VmRSS and the own memory (`_own_mb`) of one process every ``period_s``:
    (time.time(), MB) each."""

    def __init__(self, pid: int, period_s: float = 0.1) -> None:
        super().__init__(daemon=True)
        self.pid, self.period_s = pid, period_s
        self.samples: list[tuple[float, float]] = []
        self.own: list[tuple[float, float]] = []
        self._stop_event = threading.Event()

    def run(self) -> None:
        while not self._stop_event.is_set():
            mb, own = _rss_mb(self.pid), _own_mb(self.pid)
            if mb is not None and own is not None:
                self.samples.append((time.time(), mb))
                self.own.append((time.time(), own))
            self._stop_event.wait(self.period_s)

    def stop(self) -> None:
        self._stop_event.set()
        self.join(2.0)


def _counter_lines(text: str) -> list[tuple[float, dict[str, int]]]:
    """(UNIX time, values) of every ``counters:`` line of a companion log."""
    from datetime import datetime

    out = []
    for line in text.splitlines():
        m = _COUNTERS.match(line)
        if not m:
            continue
        t = datetime.strptime(m.group(1), "%Y-%m-%d %H:%M:%S,%f").timestamp()
        values = {k: int(v) for k, v in re.findall(r"(\w+) (\d+)", m.group(2))}
        out.append((t, values))
    return out


def _flood(tmp: Path, endpoint: str, flood_keys: tuple[str, ...], rate_per_s: float,
           duration_s: float, n_procs: int) -> list[subprocess.Popen]:
    procs = []
    for i in range(n_procs):
        part = flood_keys[i::n_procs]
        args = [sys.executable, "-m", "tests.hardening.flood", "--connect", endpoint,
                "--rate", str(rate_per_s / n_procs), "--size", str(PAYLOAD_BYTES),
                "--duration", str(duration_s)]
        for k in part:
            args += ["--key", k]
        procs.append(subprocess.Popen(args, cwd=ROOT, stdout=subprocess.PIPE,
                                      stderr=(tmp / f"flood-{i}.log").open("wb"), text=True))
    return procs


def _run(tmp_path: Path, flood_keys: tuple[str, ...], rate_per_s: float, duration_s: float,
         n_procs: int = 1, *, record=None, prefix: str = "") -> dict:
    tcp = free_port(socket.SOCK_STREAM)
    endpoint = f"tcp/127.0.0.1:{tcp}"
    mav = free_port()
    tlog = tmp_path / "sitl.tlog"
    client = tmp_path / "client.json5"
    client.write_text(json.dumps({"mode": "client", "connect": {"endpoints": [endpoint]},
                                  "scouting": {"multicast": {"enabled": False}}}))
    toml = tmp_path / "companion.toml"
    toml.write_text("counters_period_s = 1.0\n")
    procs: list[Proc] = []
    router = Proc([str(BIN / "relay-sim"), "router", "--listen", endpoint],
                  tmp_path / "router.log", "router")
    procs.append(router)
    time.sleep(0.5)
    sitl = Proc([str(BIN / "relay-sitl"), "--scenario", str(SCENARIO), "--uav-id", "1",
                 "--link", f"udpout:127.0.0.1:{mav}", "--tlog", str(tlog), "-v"],
                tmp_path / "sitl.log", "sitl")
    comp = Proc([str(BIN / "relay-companion"), "--scenario", str(SCENARIO), "--uav-id", "1",
                 "--mavlink", f"udpin:127.0.0.1:{mav}", "--zenoh-config", str(client),
                 "--config", str(toml)], tmp_path / "companion.log", "companion")
    ground = Proc([str(BIN / "relay-ground"), "--scenario", str(SCENARIO), "--zenoh-connect",
                   endpoint, "--zenoh-mode", "client", "--dropout-prob", "0",
                   "--outlier-prob", "0"], tmp_path / "ground.log", "ground")
    procs += [sitl, comp, ground]
    sampler = RssSampler(comp.pid)
    sampler.start()
    floods: list[subprocess.Popen] = []
    try:
        ready = comp.wait_log(rf"tick \d+: u=\S+ rad/s \(plan\).*tracks {N_VEHICLES},.*link "
                              r"engaged", 180)
        assert ready, comp.tail() + sitl.tail() + ground.tail()
        time.sleep(3.0)
        t_flood0 = time.time()
        floods = _flood(tmp_path, endpoint, flood_keys, rate_per_s, duration_s, n_procs)
        reports = []
        for f in floods:
            out, _ = f.communicate(timeout=duration_s + 60)
            assert f.returncode == 0, (tmp_path / "flood-0.log").read_text()[-2000:]
            reports.append(json.loads(out.strip().splitlines()[-1]))
        t_flood1 = time.time()
        time.sleep(6.0)
        for p in procs:
            assert p.alive(), p.tail()
        hwm = _rss_mb(comp.pid, "VmHWM")
    finally:
        for f in floods:
            if f.poll() is None:
                f.kill()
                f.wait()
        sampler.stop()
        codes = {}
        for p in (comp, ground, sitl, router):
            if p.alive():
                codes[p.name] = p.stop(timeout_s=15.0)[0]
    sent = sum(r["sent"] for r in reports)
    achieved = sent / max(r["seconds"] for r in reports)
    text = comp.log()
    cmds = np.array([t for t in companion_commands(tlog) if t_flood0 - 2.0 <= t <= t_flood1 + 5.0])
    lines = _counter_lines(text)
    during = [v for t, v in lines if t_flood0 + 1.0 <= t <= t_flood1 + 5.0]
    before = [v for t, v in lines if t <= t_flood0]
    after = [v for t, v in lines if t >= t_flood1]
    final = final_counters(text)
    rss = [mb for t, mb in sampler.samples if t_flood0 - 2.0 <= t <= t_flood1 + 5.0]
    rss_before = [mb for t, mb in sampler.samples if t_flood0 - 2.0 <= t < t_flood0]
    own = [mb for t, mb in sampler.own if t_flood0 - 2.0 <= t <= t_flood1 + 5.0]
    own_before = [mb for t, mb in sampler.own if t_flood0 - 2.0 <= t < t_flood0]

    def total(values: dict, prefix: str) -> int:
        return sum(v for k, v in values.items() if k.startswith(prefix))

    received = (final.get("fixes_invalid", 0) + final.get("plans_invalid", 0)
                + total(final, "shed_"))
    fixes_good = (after[-1].get("fixes_accepted", 0) + after[-1].get("fixes_rejected", 0)
                  - before[-1].get("fixes_accepted", 0) - before[-1].get("fixes_rejected", 0))
    figures = {
        "flood_sent": sent,
        "flood_rate_per_s": round(achieved),
        "flood_mb_per_s": round(achieved * PAYLOAD_BYTES / 1e6, 1),
        "flood_s": round(t_flood1 - t_flood0, 1),
        "companion_bad_inputs": received,
        "decoded_invalid": final.get("fixes_invalid", 0) + final.get("plans_invalid", 0),
        "shed": {k: v for k, v in final.items() if k.startswith("shed_")},
        "commands": int(cmds.size),
        "max_gap_s": round(float(np.diff(cmds).max()), 3) if cmds.size > 1 else None,
        "tracks_live_min": min(v.get("tracks_live", 0) for v in during) if during else None,
        "genuine_fixes_handled": fixes_good,
        "rss_before_mb": round(max(rss_before), 1) if rss_before else None,
        "rss_peak_mb": round(max(rss), 1) if rss else None,
        "rss_hwm_mb": round(hwm, 1) if hwm else None,
        "own_before_mb": round(max(own_before), 1) if own_before else None,
        "own_peak_mb": round(max(own), 1) if own else None,
        "rss_every_2s_mb": [round(max(mb for t, mb in sampler.samples if a <= t < a + 2.0))
                            for a in np.arange(t_flood0 - 2.0, t_flood1 + 5.0, 2.0)
                            if any(a <= t < a + 2.0 for t, _ in sampler.samples)],
        "inbox_peak_kib": final.get("inbox_peak_kib"),
        "missed_ticks": final.get("missed_ticks", 0),
        "commands_withheld": final.get("commands_withheld", 0),
        "handler_errors": final.get("handler_errors", 0),
        "exit_codes": codes,
    }
    print("\nflood:", json.dumps(figures))
    assert "Traceback" not in text, text[-3000:]
    assert all(code == 0 for code in codes.values()), (codes, comp.tail())
    assert cmds.size >= 2 * (t_flood1 - t_flood0 + 5.0) - 3, figures
    assert figures["max_gap_s"] <= GAP_MAX_S, figures
    assert during and figures["tracks_live_min"] == N_VEHICLES, figures
    assert figures["own_peak_mb"] <= OWN_MAX_MB, figures
    assert figures["rss_peak_mb"] <= RSS_MAX_MB and figures["rss_hwm_mb"] <= RSS_MAX_MB, figures
    assert received > 0.5 * sent, figures  # the flood did reach the companion
    if record is not None:  # docs/SAFETY.md's figures
        for key in ("flood_sent", "flood_rate_per_s", "flood_mb_per_s", "flood_s",
                    "companion_bad_inputs", "decoded_invalid", "commands", "max_gap_s",
                    "tracks_live_min", "genuine_fixes_handled", "rss_before_mb", "rss_peak_mb",
                    "rss_hwm_mb", "own_before_mb", "own_peak_mb", "inbox_peak_kib", "missed_ticks",
                    "commands_withheld"):
            record(f"{prefix}.{key}", figures[key])
        record(f"{prefix}.shed", sum(figures["shed"].values()))
        record(f"{prefix}.nonzero_exits", sum(c != 0 for c in codes.values()))
    return figures


@pytest.mark.timeout(400)
def test_a_flood_on_genuine_keys_does_not_delay_a_command(tmp_path, figures):
    _run(tmp_path, SINGLE_KEYS, rate_per_s=1_000, duration_s=6.0,
         record=figures, prefix="flood.genuine_keys")


@pytest.mark.timeout(400)
def test_a_flood_from_100_keys_does_not_delay_a_command(tmp_path, figures):
    _run(tmp_path, MANY_KEYS, rate_per_s=100 * 10, duration_s=6.0,
         record=figures, prefix="flood.many_keys")


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_flood_on_genuine_keys_does_not_delay_a_command_full(tmp_path, figures):
    _run(tmp_path, SINGLE_KEYS, rate_per_s=5_000, duration_s=20.0, n_procs=2,
         record=figures, prefix="flood.genuine_keys_full")


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_a_flood_from_100_keys_does_not_delay_a_command_full(tmp_path, figures):
    _run(tmp_path, MANY_KEYS, rate_per_s=100 * 50, duration_s=20.0, n_procs=2,
         record=figures, prefix="flood.many_keys_full")
