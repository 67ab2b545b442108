"""`relay-sim bench` prints the documented JSON keys with finite, positive figures.

Speed targets are measured by the benchmark itself (medians over repeats); this test
checks the contract only, never a timing.
"""

import json
import math
import subprocess
import sys
from pathlib import Path

RELAY_SIM = str(Path(sys.executable).with_name("relay-sim"))


def _bench(suite: str) -> dict:
    out = subprocess.run(
        [RELAY_SIM, "bench", suite, "--json", "--repeats", "1"],
        capture_output=True, text=True, timeout=240, check=True,
    )
    return json.loads(out.stdout)


def _positive(x) -> bool:
    return isinstance(x, float) and math.isfinite(x) and x > 0


def test_bench_comms_keys():
    r = _bench("comms")
    assert _positive(r["segment_box_tests_per_s"])
    assert _positive(r["city3000_118k_segments_ms"])
    assert set(r["tree_us_per_graph"]) == {"15", "50", "100"}
    assert all(_positive(v) for v in r["tree_us_per_graph"].values())


def test_bench_planner_keys():
    r = _bench("planner")
    for planner in ("ga_ms", "exhaustive_ms"):
        assert set(r[planner]) == {"paper", "paper_no_buildings", "paper_airspace", "city"}
        assert all(_positive(v) for v in r[planner].values())


def test_bench_input_keys():
    r = _bench("input")
    for key in ("fixes_per_s", "decode_us_per_fix", "tracker_us_per_fix"):
        assert _positive(r[key]), (key, r)


def test_bench_rejects_bad_repeats():
    out = subprocess.run([RELAY_SIM, "bench", "comms", "--repeats", "0"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "--repeats" in out.stderr
