"""Airspace safety in real-process missions, scored from the SITLs' own telemetry at 10 Hz.

Two missions through the real CLI (`relay-sim run`): the shipped default scenario (its
airspace: keep-in, a no-fly zone, 50 m / 15 m), shared with test_mission_run, and a
head-on encounter, two relays 600 m apart flying at each other along one street.
"""

import json

import pytest

from protocol.scenario import scenario_to_json
from sitl_sim.harness.experiments.missions import MissionSpec, scenario_for
from tests.system import cli_mission, tail
from tests.system.test_mission_run import MISSION_ARGS, MISSION_S

pytestmark = pytest.mark.system


def assert_safe(summary, duration_s):
    a = summary["airspace"]
    assert a["constrained"] is True
    # 10 Hz from the first telemetry to the end of the mission.
    assert a["samples"] >= 10 * (duration_s - 3.0), a["samples"]
    assert a["separation_losses"] == 0, a["pairs"]
    assert a["outside_keep_in_samples"] == 0 and a["inside_no_fly_samples"] == 0, a
    assert a["outside_band_samples"] == 0, a
    assert a["min_separation_m"] >= 50.0


def record(figures, prefix, summary, duration_s):
    a = summary["airspace"]
    figures(f"{prefix}.duration_s", duration_s)
    figures(f"{prefix}.uavs", len(summary["uavs"]))
    for key in ("samples", "separation_losses", "min_separation_m", "outside_keep_in_samples",
                "inside_no_fly_samples", "outside_band_samples"):
        figures(f"{prefix}.{key}", a[key])


def test_default_mission_keeps_the_airspace(figures):
    m = cli_mission(*MISSION_ARGS)
    assert m.returncode == 0, tail(m.stderr)
    assert_safe(m.summary, MISSION_S)
    record(figures, "airspace_run.default", m.summary, MISSION_S)


def test_head_on_relays_pass_separated(tmp_path, figures):
    sc = scenario_for(MissionSpec(0, 30.0, n_uavs=2, scene="head-on", airspace=True,
                                  min_beta=2))
    path = tmp_path / "head-on.json"
    path.write_text(json.dumps(scenario_to_json(sc)))
    m = cli_mission(str(path), "--duration", "25", "--seed", "0")
    assert m.returncode == 0, tail(m.stderr)
    assert_safe(m.summary, 25.0)
    # They did meet: the closest approach is within the encounter, not at the start.
    pair = m.summary["airspace"]["pairs"][0]
    assert pair["min_horizontal_m"] < 450.0 and pair["at_s"] > 1.0, pair
    record(figures, "airspace_run.head_on", m.summary, 25.0)
    figures("airspace_run.head_on.closest_at_s", pair["at_s"])
