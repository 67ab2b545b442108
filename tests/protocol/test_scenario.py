"""Scenario format v1: valid files parse, every malformed field is named in the error."""

import json
import math

import pytest

from protocol.errors import ScenarioError
from protocol.scenario import load_scenario, parse_scenario, scenario_to_json


def minimal(**extra):
    base = {
        "version": 1,
        "origin": {"lat_deg": 52.0, "lon_deg": 4.36, "alt_m": 0.0},
        "buildings": [
            {"box": [0, 0, 0, 10, 10, 20]},
            {"footprint": [[20, 0], [30, 0], [30, 10], [20, 10]], "height_m": 15},
        ],
        "ground": [
            {"id": "g1", "position_m": [-50, 0, 1.5]},
            {"id": "g2", "position_m": [50, 0, 1.5]},
        ],
        "uavs": [{"id": 1, "position_m": [0, -100, 100], "heading_rad": 1.57}],
    }
    base.update(extra)
    return base


def test_minimal_scenario_takes_table_defaults():
    s = parse_scenario(minimal())
    assert s.radio.tx_power_w == 0.01 and s.radio.noise_power_w == 1e-9
    assert s.radio.path_loss_exponent == 3 and s.radio.max_range_m == 300
    assert s.fleet.speed_m_s == 20 and math.isclose(s.fleet.tau_s, 1 / 3)
    assert s.planner.horizon_steps_s == (0.5, 4.5, 5.0, 5.0, 5.0)
    assert s.planner.q_c_value == pytest.approx(200.0)
    assert s.desired_weight == 20.0
    assert [g.id for g in s.ground] == ["g1", "g2"]
    assert s.uav(1).heading_rad == 1.57


def test_desired_probability_is_converted_by_eq_12():
    s = parse_scenario(minimal(desired_probability=0.5))
    assert s.desired_weight == pytest.approx(-math.log(0.5))


def test_round_trip_through_json(tmp_path):
    s = parse_scenario(minimal(radio={"range_policy": "cut"}))
    p = tmp_path / "s.json"
    p.write_text(json.dumps(scenario_to_json(s)))
    s2 = load_scenario(p)
    assert s2.radio == s.radio and s2.buildings == s.buildings
    assert s2.ground == s.ground and s2.uavs == s.uavs and s2.planner == s.planner


@pytest.mark.parametrize(
    "mutate, where",
    [
        (lambda d: d.pop("origin"), "origin: missing"),
        (lambda d: d.update(version=2), "version"),
        (lambda d: d["origin"].update(lat_deg="north"), "origin.lat_deg"),
        (lambda d: d["buildings"][0].update(box=[0, 0, 0, -1, 10, 20]), "buildings[0].box"),
        (lambda d: d["buildings"][0].update(box=[0, 0, 0, 1]), "buildings[0].box"),
        (
            lambda d: d["buildings"][1].update(footprint=[[0, 0], [1, 1], [1, 0], [0, 1]]),
            "buildings[1].footprint",
        ),
        (lambda d: d["buildings"][1].update(height_m=-3), "buildings[1].height_m"),
        (lambda d: d["buildings"].append({"tower": 1}), "buildings[2]"),
        (lambda d: d["ground"][1].update(id="g1"), "ground[1].id"),
        (lambda d: d["ground"][0].update(position_m=[0, 0]), "ground[0].position_m"),
        (lambda d: d["uavs"][0].update(id=0), "uavs[0].id"),
        (lambda d: d.update(radio={"tx_power_w": -1}), "radio.tx_power_w"),
        (lambda d: d.update(radio={"range_policy": "clip"}), "radio.range_policy"),
        (lambda d: d.update(radio={"tx_pwr": 1}), "radio.tx_pwr: unknown field"),
        (lambda d: d.update(fleet={"speed_m_s": -20}), "fleet.speed_m_s"),
        (lambda d: d.update(fleet={"max_turn_rate_rad_s": 0}), "fleet.max_turn_rate_rad_s"),
        (lambda d: d.update(planner={"horizon_steps_s": []}), "planner.horizon_steps_s"),
        (lambda d: d.update(planner={"population": 1}), "planner.population"),
        (lambda d: d.update(desired_probability=1.5), "desired_probability"),
        (lambda d: d.update(desired_weight=float("nan")), "desired_weight"),
    ],
)
def test_malformed_fields_are_named(mutate, where):
    d = minimal()
    mutate(d)
    with pytest.raises(ScenarioError) as err:
        parse_scenario(d)
    assert where in str(err.value)
    assert "\n" not in str(err.value)


def test_file_errors_name_the_file(tmp_path):
    p = tmp_path / "broken.json"
    p.write_text("{ not json")
    with pytest.raises(ScenarioError, match=r"broken.json: invalid JSON at line 1"):
        load_scenario(p)
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "absent.json")
