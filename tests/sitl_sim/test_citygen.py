"""City/scenario generator: reproducible, counts as asked, vehicles on streets, valid files."""

import json
import math

import numpy as np
import pytest
import shapely
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from protocol.errors import ProtocolError
from protocol.params import PlannerParams
from protocol.scenario import BoxSpec, load_scenario, parse_scenario
from sitl_sim.citygen import CityParams, generate_city, generated_city_json, plan_layout
from sitl_sim.harness import cli
from sitl_sim.scenarios import DEFAULT_SCENARIO


def boxes(city):
    return [shapely.box(b.box_m[0], b.box_m[1], b.box_m[3], b.box_m[4])
            for b in city.scenario.buildings]


def check_city(city, p: CityParams):
    s = city.scenario
    assert len(s.buildings) == p.n_buildings
    assert len(s.ground) == p.n_ground
    assert len(s.uavs) == p.n_uavs
    assert all(isinstance(b, BoxSpec) for b in s.buildings)
    fp = boxes(city)
    h = 0.5 * p.size_m
    area = shapely.box(-h, -h, h, h)
    streets = shapely.union_all([shapely.box(*r) for r in city.layout.streets_m()])
    for i, (b, spec) in enumerate(zip(fp, s.buildings, strict=True)):
        assert area.contains(b), f"building {i} leaves the area"
        # Touching a corridor edge is allowed, overlapping its interior is not.
        assert shapely.intersection(b, streets).area == 0.0, f"building {i} is on a street"
        lo, hi = p.height_range_m
        assert spec.box_m[2] == 0.0 and lo <= spec.box_m[5] <= hi
    if len(fp) > 1:
        tree = shapely.STRtree(fp)
        pairs = tree.query(fp, predicate="intersects")
        assert (pairs[0] == pairs[1]).all(), "two buildings touch or overlap"
    union = shapely.union_all(fp) if fp else None
    for g in s.ground:
        pt = shapely.Point(g.position_m[:2])
        assert area.contains(pt)
        if union is not None:
            # On the road graph: outside every building by the street clearance (cm rounding).
            assert union.distance(pt) >= p.traffic.street_clearance_m - 0.01, g
        assert g.position_m[2] == p.ground_z_m
    ids = [u.id for u in s.uavs]
    assert ids == list(range(1, p.n_uavs + 1))
    for u in s.uavs:
        assert u.position_m[2] == p.uav_altitude_m
        assert -math.pi < u.heading_rad <= math.pi


def test_same_seed_same_scenario_other_seed_another():
    p = CityParams()
    a = generated_city_json(generate_city(p, np.random.default_rng(7), seed=7))
    b = generated_city_json(generate_city(p, np.random.default_rng(7), seed=7))
    c = generated_city_json(generate_city(p, np.random.default_rng(8), seed=8))
    assert json.dumps(a) == json.dumps(b)
    assert a["buildings"] != c["buildings"] and a["ground"] != c["ground"]


@pytest.mark.parametrize(
    "kw",
    [
        {},  # the paper's dynamic setting: 3 UAVs, 12 ground, 30 buildings
        {"n_uavs": 2, "n_buildings": 31, "n_ground": 5, "uav_start": "centre"},
        {"n_buildings": 400, "size_m": 800.0, "n_ground": 20},  # blocks split into lots
        {"n_buildings": 1, "n_ground": 3, "n_uavs": 1, "size_m": 200.0},
        {"n_buildings": 12, "street_width_m": 40.0, "height_range_m": (25.0, 25.0)},
    ],
)
def test_counts_streets_and_vehicles(kw):
    p = CityParams(**kw)
    city = generate_city(p, np.random.default_rng(3), seed=3)
    check_city(city, p)


def test_layout_arithmetic():
    # S = (n + 1) w + n b per axis, and enough lots for every building.
    for n, size in ((30, 1000.0), (400, 800.0), (3000, 2000.0), (7, 300.0)):
        p = CityParams(n_buildings=n, size_m=size, n_ground=0)
        lay = plan_layout(p)
        bx, by = lay.block_m
        assert (lay.blocks_x + 1) * lay.street_width_m + lay.blocks_x * bx == pytest.approx(size)
        assert (lay.blocks_y + 1) * lay.street_width_m + lay.blocks_y * by == pytest.approx(size)
        assert lay.n_lots >= n
        assert len(lay.lots()) == lay.n_lots
        assert min(lay.lot_m) >= p.min_lot_m
    assert plan_layout(CityParams()).n_lots == 30  # 6 x 5 blocks, one building each


def test_uav_starts():
    p = CityParams(n_uavs=4, uav_altitude_m=120.0)
    for u in generate_city(p, np.random.default_rng(1)).scenario.uavs:
        x, y, z = u.position_m
        assert z == 120.0
        assert math.hypot(x, y) == pytest.approx(500.0, abs=0.02)
        # Heading at the centre: the unit heading vector is minus the unit position.
        assert math.cos(u.heading_rad) == pytest.approx(-x / math.hypot(x, y), abs=1e-4)
        assert math.sin(u.heading_rad) == pytest.approx(-y / math.hypot(x, y), abs=1e-4)
    p = CityParams(n_uavs=3, uav_start="centre")
    uavs = generate_city(p, np.random.default_rng(1)).scenario.uavs
    r = p.fleet.loiter_radius_m  # v / omega_max = 100 m
    for u in uavs:
        x, y, _ = u.position_m
        assert math.hypot(x, y) == pytest.approx(r, abs=0.02)
        # Tangential, counter-clockwise: heading vector is the position turned by +90 deg.
        assert math.cos(u.heading_rad) == pytest.approx(-y / r, abs=1e-3)
        assert math.sin(u.heading_rad) == pytest.approx(x / r, abs=1e-3)
    angles = sorted(math.atan2(u.position_m[1], u.position_m[0]) for u in uavs)
    gaps = np.diff(angles + [angles[0] + 2 * math.pi])
    assert gaps == pytest.approx([2 * math.pi / 3] * 3, abs=1e-3)


def test_file_parses_with_the_papers_defaults(tmp_path):
    city = generate_city(CityParams(), np.random.default_rng(2), seed=2)
    path = tmp_path / "city.json"
    path.write_text(json.dumps(generated_city_json(city)))
    s = load_scenario(path)
    assert s.buildings == city.scenario.buildings
    assert s.ground == city.scenario.ground and s.uavs == city.scenario.uavs
    assert s.area_m == (-500.0, -500.0, 500.0, 500.0)
    assert s.desired_weight == 20.0  # Sec. 5.1.1
    assert s.radio.tx_power_w == 0.01 and s.radio.max_range_m == 300.0  # Table 1
    assert s.fleet.speed_m_s == 20.0 and s.planner.population == 15  # Table 2
    assert s.name == "grid-3u12g30b-s2"
    assert json.loads(path.read_text())["description"].startswith("Generated grid city")


def test_cli_writes_identical_files(tmp_path):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    args = ["scenario", "--seed", "5", "--uavs", "2", "--ground", "6", "--buildings", "20",
            "--size-m", "600", "--uav-start", "centre", "--altitude-m", "90",
            "--no-fly-zones", "0"]
    assert cli.main(args + ["-o", str(a)]) == 0
    assert cli.main(args + ["-o", str(b)]) == 0
    assert a.read_bytes() == b.read_bytes()
    s = load_scenario(a)
    assert len(s.uavs) == 2 and len(s.ground) == 6 and len(s.buildings) == 20
    assert {u.position_m[2] for u in s.uavs} == {90.0}


def test_shipped_default_is_the_documented_command(tmp_path):
    out = tmp_path / "default.json"
    assert cli.main(["scenario", "--seed", "1", "--uavs", "3", "--ground", "12",
                     "--buildings", "30", "-o", str(out)]) == 0
    s, fresh = load_scenario(DEFAULT_SCENARIO), load_scenario(out)
    assert (len(s.uavs), len(s.ground), len(s.buildings)) == (3, 12, 30)
    # Buildings and UAVs come from the seeded generator alone: bit for bit.
    assert s.buildings == fresh.buildings and s.uavs == fresh.uavs and s.name == fresh.name
    assert s.planner == fresh.planner and s.planner.min_beta == 2
    # Vehicles sit on the road graph (Qhull / GEOS arithmetic): allow last-digit drift.
    for a, b in zip(s.ground, fresh.ground, strict=True):
        assert a.id == b.id and a.position_m == pytest.approx(b.position_m, abs=0.05)


def test_min_beta_flag_lands_in_the_planner(tmp_path):
    for value in (0, 4):
        out = tmp_path / f"mb{value}.json"
        assert cli.main(["scenario", "--min-beta", str(value), "-o", str(out)]) == 0
        assert load_scenario(out).planner.min_beta == value
    # Everything else about the planner stays at the paper's defaults (Table 2).
    assert load_scenario(out).planner == PlannerParams(min_beta=4)


@pytest.mark.parametrize(
    "argv, flag",
    [
        (["--buildings", "3000", "--size-m", "300"], "--buildings"),
        (["--street-width-m", "4"], "--street-width-m"),
        (["--ground", "-1"], "--ground"),
        (["--height-min-m", "50", "--height-max-m", "20"], "--height-min-m/--height-max-m"),
        (["--altitude-m", "0"], "--altitude-m"),
        (["--origin-lat-deg", "95"], "--origin-lat-deg"),
        (["--uavs", "300"], "--uavs"),
        (["--seed", "-3"], "--seed"),
        (["--min-beta", "-1"], "--min-beta"),
    ],
)
def test_bad_arguments_give_one_line_and_exit_2(tmp_path, capsys, argv, flag):
    out = tmp_path / "x.json"
    assert cli.main(["scenario", *argv, "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and flag in err, err
    assert not out.exists()


def test_argparse_errors_exit_2(tmp_path):
    with pytest.raises(SystemExit) as exc:
        cli.main(["scenario", "--uavs", "three", "-o", str(tmp_path / "x.json")])
    assert exc.value.code == 2


def test_bad_params_name_the_field():
    with pytest.raises(ProtocolError, match="footprint_fraction"):
        CityParams(footprint_fraction=(0.9, 0.5))
    with pytest.raises(ProtocolError, match="uav_start"):
        CityParams(uav_start="top")
    with pytest.raises(ProtocolError, match="n_buildings"):
        CityParams(n_buildings=2.5)  # type: ignore[arg-type]


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    seed=st.integers(0, 2**32 - 1),
    n_buildings=st.integers(1, 80),
    n_ground=st.integers(0, 8),
    n_uavs=st.integers(0, 5),
    size_m=st.floats(300.0, 1500.0),
    street_width_m=st.floats(8.0, 40.0),
)
def test_generator_invariants(seed, n_buildings, n_ground, n_uavs, size_m, street_width_m):
    p = CityParams(n_buildings=n_buildings, n_ground=n_ground, n_uavs=n_uavs, size_m=size_m,
                   street_width_m=street_width_m)
    city = generate_city(p, np.random.default_rng(seed), seed=seed)
    check_city(city, p)
    parse_scenario(generated_city_json(city))
