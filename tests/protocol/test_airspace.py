"""The scenario's airspace object: strict parsing, every error naming its field, the CLI's
one line and exit 2, and the plain geometry the SITL and the recorder share."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from protocol.airspace import Airspace, Separation, inside, inside_point, separated
from protocol.errors import ScenarioError
from protocol.scenario import parse_scenario, scenario_to_json

from .test_scenario import minimal

RELAY_SIM = str(Path(sys.executable).parent / "relay-sim")
KEEP = [[-500, -500], [500, -500], [500, 500], [-500, 500]]
GOOD = {"keep_in_m": KEEP, "altitude_band_m": [60, 140],
        "no_fly_m": [[[200, 200], [300, 200], [300, 300], [200, 300]]],
        "separation": {"horizontal_m": 50, "vertical_m": 15}}


def with_airspace(airspace, **extra):
    return minimal(airspace=airspace, **extra)


def test_airspace_parses_and_round_trips():
    s = parse_scenario(with_airspace(GOOD))
    a = s.airspace
    assert a.keep_in_m[0] == (-500.0, -500.0) and a.altitude_band_m == (60.0, 140.0)
    assert len(a.no_fly_m) == 1 and a.separation == Separation(50.0, 15.0)
    again = parse_scenario(json.loads(json.dumps(scenario_to_json(s))))
    assert again.airspace == a


def test_v1_without_airspace_stays_valid_and_unconstrained():
    assert parse_scenario(minimal()).airspace is None


def test_parts_are_optional_and_separation_defaults_to_50_and_15():
    a = parse_scenario(with_airspace({"keep_in_m": KEEP})).airspace
    assert a.altitude_band_m is None and a.no_fly_m == ()
    assert a.separation == Separation(50.0, 15.0)


UAV_AT = minimal()["uavs"][0]["position_m"]


@pytest.mark.parametrize("airspace, uavs, where, says", [
    ({"keep_in_m": [[0, 0], [10, 10], [10, 0], [0, 10]]}, None,
     "airspace.keep_in_m", "not a simple polygon"),
    ({"keep_in_m": [[0, 0], [10, 10]]}, None, "airspace.keep_in_m", "at least 3"),
    ({"altitude_band_m": [150, 50]}, None, "airspace.altitude_band_m", "min < max"),
    ({"no_fly_m": [[[0, 0], [5, 5], [5, 0], [0, 5]]]}, None, "airspace.no_fly_m[0]",
     "not a simple polygon"),
    ({"separation": {"horizontal_m": -1}}, None, "airspace.separation.horizontal_m", "> 0"),
    ({"separation": {"lateral_m": 5}}, None, "airspace.separation.lateral_m", "unknown"),
    ({"ceiling_m": 5}, None, "airspace.ceiling_m", "unknown"),
    ({"keep_in_m": [[200, 200], [300, 200], [300, 300]]}, None, "uavs[0].position_m",
     "outside airspace.keep_in_m"),
    ({"no_fly_m": [[[-50, -150], [50, -150], [50, -50], [-50, -50]]]}, None,
     "uavs[0].position_m", "inside airspace.no_fly_m[0]"),
    ({"altitude_band_m": [120, 200]}, None, "uavs[0].position_m",
     "outside airspace.altitude_band_m"),
    ({}, [{"id": 1, "position_m": [0, 0, 100]}, {"id": 2, "position_m": [30, 0, 110]}],
     "uavs[1].position_m", "closer than airspace.separation"),
])
def test_bad_airspace_is_named(airspace, uavs, where, says):
    obj = with_airspace(airspace)
    if uavs is not None:
        obj["uavs"] = uavs
    with pytest.raises(ScenarioError) as err:
        parse_scenario(obj)
    assert err.value.path == where and says in err.value.message, str(err.value)


def test_layers_count_as_separated():
    obj = with_airspace({})
    obj["uavs"] = [{"id": 1, "position_m": [0, 0, 100]}, {"id": 2, "position_m": [0, 0, 120]}]
    assert parse_scenario(obj).airspace is not None


@pytest.mark.parametrize("airspace, says", [
    ({"keep_in_m": [[0, 0], [10, 10], [10, 0], [0, 10]]}, "airspace.keep_in_m: not a simple"),
    ({"altitude_band_m": [150, 50]}, "airspace.altitude_band_m: expected [min, max]"),
    ({"keep_in_m": [[200, 200], [300, 200], [300, 300]]}, "uavs[0].position_m: UAV 1 starts"),
])
def test_cli_gives_one_line_and_exit_2(tmp_path, airspace, says):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(with_airspace(airspace)))
    out = subprocess.run([RELAY_SIM, "evaluate", str(path)], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 2
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and says in lines[0], out.stderr


def test_area_violation_and_separation_helpers():
    a = Airspace(tuple(map(tuple, KEEP)), (60.0, 140.0),
                 (((200.0, 200.0), (300.0, 200.0), (300.0, 300.0), (200.0, 300.0)),))
    assert a.area_violation((0, 0, 100)) == ""
    assert "keep_in" in a.area_violation((600, 0, 100))
    assert "no_fly_m[0]" in a.area_violation((250, 250, 100))
    assert "altitude" in a.area_violation((0, 0, 150))
    assert list(inside(KEEP, np.array([[0, 0], [501, 0]]))) == [True, False]
    sep = Separation(50.0, 15.0)
    assert list(separated(np.array([[0, 0, 100], [0, 0, 100], [0, 0, 100]]),
                          np.array([[49, 0, 100], [50, 0, 100], [0, 0, 115]]), sep)) == \
        [False, True, True]


def test_inside_point_agrees_with_the_vectorised_test():
    """The SITL fence's scalar test against `inside`, on random polygons (star-shaped,
    so simple) and points, vertices' coordinates and edges included."""
    rng = np.random.default_rng(7)
    for _ in range(200):
        n = int(rng.integers(3, 12))
        ang = np.sort(rng.uniform(0, 2 * np.pi, n))
        r = rng.uniform(50, 400, n)
        ring = tuple((float(x), float(y)) for x, y in
                     np.round(np.column_stack([r * np.cos(ang), r * np.sin(ang)]), 1))
        pts = np.concatenate([rng.uniform(-450, 450, (50, 2)), np.array(ring),
                              np.round(rng.uniform(-450, 450, (20, 2)))])
        want = inside(ring, pts)
        got = [inside_point(ring, float(x), float(y)) for x, y in pts]
        assert got == list(want)
