"""`relay-sim fast --record`: each companion of a fast-time mission keeps a flight record,
and `relay-sim replay` reproduces 100 % of its commands (real processes, as a user runs
them); recording changes nothing the mission computes."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from protocol.scenario import load_scenario
from sitl_sim.harness.fast_mission import run_fast
from sitl_sim.harness.flight_record import FlightRecord
from sitl_sim.scenarios import DEFAULT_SCENARIO

BIN = Path(sys.executable).parent


def test_each_record_of_a_fast_mission_replays_every_command(tmp_path):
    out = tmp_path / "fast"
    subprocess.run([str(BIN / "relay-sim"), "fast", "--duration", "8", "--out", str(out),
                    "--no-plots", "--quiet", "--record"], check=True, timeout=300)
    records = sorted(out.glob("companion-*.mcap"))
    assert [p.name for p in records] == ["companion-1.mcap", "companion-2.mcap",
                                         "companion-3.mcap"]
    for path in records:
        rec = FlightRecord(path)
        assert rec.meta["daemon"] == {"mode": "fast"} and not rec.truncated
        done = subprocess.run([str(BIN / "relay-sim"), "replay", str(path), "--out",
                               str(tmp_path / path.stem)], capture_output=True, text=True,
                              timeout=300)
        assert done.returncode == 0, done.stderr[-2000:]
        report = json.loads((tmp_path / path.stem / "replay.json").read_text())
        assert report["exact"] and report["ticks"] == 16, report
        assert report["commands"] == {"identical": 16}, report["commands"]
        assert report["cut"] == [] and report["differs"] == [] and report["errors"] == []
        assert report["frames"]["compared"] > 16 and report["frames"]["mismatched"] == []
        assert report["frames"]["unmatched"] == 0
        assert report["publications"]["compared"] >= 2 * 16 - 2
        assert report["publications"]["mismatched"] == []
        assert report["rng"]["checked"] == 16 and report["counters"]["checked"]
        assert report["counters"]["mismatched"] == {}


def test_recording_changes_nothing_the_mission_computes(tmp_path):
    scenario = load_scenario(DEFAULT_SCENARIO)
    plain = run_fast(scenario, 5.0, seed=1)
    recorded = run_fast(scenario, 5.0, seed=1, record_dir=tmp_path)
    assert len(list(tmp_path.glob("companion-*.mcap"))) == 3
    for a, b in zip(plain.records, recorded.records, strict=True):
        assert a.with_uavs == b.with_uavs
        assert np.array_equal(a.uav_pos_m, b.uav_pos_m)
    for uid in plain.command_arrivals_s:
        assert np.array_equal(plain.command_arrivals_s[uid], recorded.command_arrivals_s[uid])
