"""Ground traffic: vehicles stay on streets, drive as configured, GPS noise as specified."""

import dataclasses
import json
import math
import threading

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import keys
from protocol.errors import ScenarioError
from protocol.geodesy import enu_from_geodetic
from protocol.messages import GroundFix, TruthSample, decode, decode_as
from protocol.params import TrafficParams
from protocol.scenario import GroundSpec, load_scenario
from sitl_sim.citygen import CityParams, generate_city
from sitl_sim.ground.cli import serve, traffic_from_args
from sitl_sim.ground.publisher import GroundPublisher, MemorySink
from sitl_sim.ground.roads import road_graph_for_scenario, scenario_footprints
from sitl_sim.ground.traffic import (
    MIN_ACCURACY_M,
    VERTICAL_RATIO,
    GraphDriver,
    MotionParams,
    Traffic,
    VehicleState,
    ground_fixes,
    sample_gps,
    step_vehicle,
    turn_speed_m_s,
)
from sitl_sim.scenarios import SCENARIO_DIR

DT_S = 0.1


@pytest.fixture(scope="module")
def grid():
    s = generate_city(CityParams(n_ground=12), np.random.default_rng(21), seed=21).scenario
    return s, road_graph_for_scenario(s)


@pytest.fixture(scope="module")
def delft(tmp_path_factory):
    d = tmp_path_factory.mktemp("delft")
    # Starts near the district's buildings, off the road graph: they drive onto it.
    ground = [{"id": f"g{i}", "position_m": [x, y, 1.5]} for i, (x, y) in enumerate(
        [(0.0, 30.0), (-70.0, -30.0), (30.0, -105.0), (130.0, -140.0), (185.0, -115.0)])]
    obj = {
        "version": 1,
        "origin": {"lat_deg": 52.012207, "lon_deg": 4.365796, "alt_m": 0.0},
        "area_m": [-260.0, -168.0, 260.0, 168.0],
        "buildings": [{"cityjson": str(SCENARIO_DIR / "delft.city.json")}],
        "ground": ground,
        "uavs": [],
    }
    path = d / "delft.json"
    path.write_text(json.dumps(obj))
    s = load_scenario(path)
    return s, road_graph_for_scenario(s)


def run(traffic, seconds, dt=DT_S):
    pos, speed = [], []
    for _ in range(int(round(seconds / dt))):
        traffic.step(dt)
        pos.append(traffic.truth_enu_m())
        speed.append(traffic.speeds_m_s())
    return np.array(pos), np.array(speed)


def assert_on_streets(scenario, graph, pos, graph_only_after=0):
    union = shapely.union_all(scenario_footprints(scenario))
    pts = shapely.points(pos[:, :, :2].reshape(-1, 2))
    d = shapely.distance(pts, union)
    assert d.min() > 0.0, "a vehicle entered a building"
    later = shapely.points(pos[graph_only_after:, :, :2].reshape(-1, 2))
    # Once on the road graph a vehicle keeps the street clearance from every wall.
    assert shapely.distance(later, union).min() >= graph.clearance_m - 1e-6
    lines = shapely.union_all(shapely.linestrings(graph.segments_m()))
    assert shapely.distance(later, lines).max() < 1e-6


def test_generated_city_vehicles_stay_on_streets(grid):
    s, g = grid
    t = Traffic.from_scenario(s, np.random.default_rng(1), graph=g)
    pos, speed = run(t, 600.0)
    assert_on_streets(s, g, pos)
    assert speed.max() <= s.traffic.speed_max_m_s + 1e-9 and speed.min() >= 0.0
    # They do drive: each covers kilometres and reaches several destinations.
    travelled = np.hypot(*np.diff(pos[:, :, :2], axis=0).T).sum(axis=1)
    assert (travelled > 1000.0).all()
    assert all(v.legs_done >= 2 for v in t.states)


def test_delft_vehicles_stay_on_streets(delft):
    s, g = delft
    t = Traffic.from_scenario(s, np.random.default_rng(2), graph=g)
    # The first positions are the scenario's: joining vehicles drive onto the graph.
    assert t.truth_enu_m()[:, :2] == pytest.approx(np.array([x.position_m[:2] for x in s.ground]))
    pos, _ = run(t, 400.0)
    assert_on_streets(s, g, pos, graph_only_after=1200)


def test_speeds_accelerations_and_cruise(grid):
    s, g = grid
    m = MotionParams()
    t = Traffic.from_scenario(s, np.random.default_rng(3), graph=g, motion=m)
    for v in t.states:
        c = v.route.cruise_m_s
        assert (c >= s.traffic.speed_min_m_s).all() and (c <= s.traffic.speed_max_m_s).all()
    _, speed = run(t, 300.0)
    dv = np.diff(speed, axis=0)
    assert dv.max() <= m.accel_m_s2 * DT_S + 1e-9
    # Braking is bounded too, except the final snap onto a stop from creeping speed.
    assert dv.min() >= -(m.decel_m_s2 * DT_S + m.creep_m_s) - 1e-9


def test_stops_at_junctions(grid):
    s, g = grid
    always = dataclasses.replace(s.traffic, stop_prob_per_node=1.0, stop_duration_s=(3.0, 3.0))
    never = dataclasses.replace(s.traffic, stop_prob_per_node=0.0)
    _, sp_always = run(Traffic(s.ground, always, np.random.default_rng(4), g), 300.0)
    _, sp_never = run(Traffic(s.ground, never, np.random.default_rng(4), g), 300.0)
    # Without stops a vehicle never halts once started (U-turn speed > 0).
    assert (sp_never[20:] > 0).all()
    stopped = sp_always == 0.0
    assert stopped[20:].any(axis=0).all()
    # Each halt lasts the configured 3 s: runs of zero speed are 30 steps (+-1 at the edges).
    for k in range(stopped.shape[1]):
        col = np.r_[0, stopped[:, k].astype(int), 0]
        starts, ends = np.flatnonzero(np.diff(col) == 1), np.flatnonzero(np.diff(col) == -1)
        runs = (ends - starts)[(starts > 20) & (ends < len(stopped))]
        assert ((runs >= 29) & (runs <= 31)).all(), runs


def test_corner_speed_cap():
    m = MotionParams()
    assert turn_speed_m_s(math.pi / 2, m) == pytest.approx(
        math.sqrt(m.lateral_accel_m_s2 * m.turn_arc_m / (math.pi / 2)))
    assert math.isinf(float(turn_speed_m_s(0.0, m)))
    # A right-angle corner between two long straight legs: the vehicle rounds it at or
    # under the cap, and cruises on the straights.
    wp = np.array([[0.0, 0.0], [200.0, 0.0], [200.0, 200.0], [0.0, 200.0]])
    tp = TrafficParams(stop_prob_per_node=0.0, speed_min_m_s=12.0, speed_max_m_s=12.0)
    t = Traffic([GroundSpec("a", (0.0, 0.0, 1.5), tuple(map(tuple, wp)))], tp,
                np.random.default_rng(0))
    pos, speed = run(t, 60.0)
    cap = float(turn_speed_m_s(math.pi / 2, m))
    # On the approach the speed stays under the braking curve sqrt(cap^2 + 2 b d) of the
    # corner d metres ahead, so it reaches the corner at the cap.
    first_lap = np.arange(len(pos)) < np.argmax(pos[:, 0, 1] > 1.0)
    d = 200.0 - pos[:, 0, 0]
    approach = first_lap & (d < 40.0) & (pos[:, 0, 1] == 0.0)
    curve = np.sqrt(cap**2 + 2 * m.decel_m_s2 * np.maximum(d, 0.0))
    assert approach.sum() > 10
    assert (speed[approach, 0] <= curve[approach] + 1e-6).all()
    assert speed[approach, 0].min() == pytest.approx(cap, abs=0.05)
    assert speed[:, 0].max() == pytest.approx(12.0)


def test_waypoint_vehicles_loop_their_route():
    wp = ((0.0, 0.0), (100.0, 0.0), (100.0, 50.0))
    tp = TrafficParams(stop_prob_per_node=0.0)
    t = Traffic([GroundSpec("w", (-20.0, 0.0, 2.0), wp)], tp, np.random.default_rng(5))
    pos, _ = run(t, 400.0)
    assert (pos[:, 0, 2] == 2.0).all()
    loop = shapely.LineString([(-20.0, 0.0), *wp, wp[0]])
    assert shapely.distance(shapely.points(pos[:, 0, :2]), loop).max() < 1e-9
    # Visits the waypoints in order, again and again.
    near = [np.flatnonzero(np.hypot(*(pos[:, 0, :2] - np.array(w)).T) < 3.0) for w in wp]
    firsts = [int(n[0]) for n in near]
    assert firsts == sorted(firsts)
    assert t.states[0].legs_done >= 3


def test_a_single_waypoint_is_driven_to_and_parked_at():
    t = Traffic([GroundSpec("p", (0.0, 0.0, 1.5), ((50.0, 0.0),))], TrafficParams(),
                np.random.default_rng(7))
    pos, speed = run(t, 120.0)
    assert pos[-1, 0, :2] == pytest.approx((50.0, 0.0))
    assert (speed[-200:] == 0.0).all()
    with pytest.raises(ScenarioError, match="waypoints_m"):
        Traffic([GroundSpec("q", (5.0, 5.0, 1.5), ((5.0, 5.0),))], TrafficParams(),
                np.random.default_rng(7))


def test_start_inside_a_building_starts_on_the_graph(grid, caplog):
    s, g = grid
    b = s.buildings[0].box_m
    inside = GroundSpec("x", (0.5 * (b[0] + b[3]), 0.5 * (b[1] + b[4]), 1.5))
    t = Traffic([inside], s.traffic, np.random.default_rng(6), g)
    assert "no clear way" in caplog.text
    assert g.project(t.truth_enu_m()[0]).distance_m < 1e-6


def test_same_seed_same_traffic_and_pure_step_agrees(grid):
    s, g = grid
    a = Traffic.from_scenario(s, np.random.default_rng(9), graph=g)
    b = Traffic.from_scenario(s, np.random.default_rng(9), graph=g)
    c = Traffic.from_scenario(s, np.random.default_rng(10), graph=g)
    pa, _ = run(a, 120.0)
    pb, _ = run(b, 120.0)
    pc, _ = run(c, 120.0)
    assert np.array_equal(pa, pb) and not np.allclose(pa, pc)
    # The wrapper is step_vehicle over per-vehicle streams spawned in order.
    streams = np.random.default_rng(9).spawn(len(s.ground) + 1)
    m = MotionParams()
    for k, spec in enumerate(s.ground):
        drv = GraphDriver(g)
        route = drv.first_route(spec.position_m, s.traffic, m, streams[k])
        v = VehicleState(spec.id, route, z_m=spec.position_m[2])
        for _ in range(1200):
            v = step_vehicle(v, DT_S, drv, s.traffic, m, streams[k])
        assert v.position_m == pytest.approx(tuple(pa[-1, k]), abs=1e-9)


def test_one_long_step_equals_many_short_ones(grid):
    s, g = grid
    a = Traffic.from_scenario(s, np.random.default_rng(12), graph=g)
    b = Traffic.from_scenario(s, np.random.default_rng(12), graph=g)
    for _ in range(100):
        a.step(0.5)
    for _ in range(500):
        b.step(0.1)
    assert a.truth_enu_m() == pytest.approx(b.truth_enu_m(), abs=1e-6)


# The compiled drive (sitl_sim.ground.drive) against the same source run by the
# interpreter (NUMBA_DISABLE_JIT=1, in a fresh process): generated cities with no stops,
# some and a stop at every junction, stepped at irregular intervals across many routes.
_DRIVE_PROBE = """
import dataclasses, json, sys
import numpy as np
from sitl_sim.citygen import CityParams, generate_city
from sitl_sim.ground.roads import road_graph_for_scenario
from sitl_sim.ground.traffic import Traffic
out = []
for seed, stop_prob in ((31, 0.0), (32, 0.3), (33, 1.0)):
    sc = generate_city(CityParams(n_ground=6), np.random.default_rng(seed), seed=seed).scenario
    tp = dataclasses.replace(sc.traffic, stop_prob_per_node=stop_prob)
    t = Traffic(sc.ground, tp, np.random.default_rng(seed), road_graph_for_scenario(sc))
    dts = np.random.default_rng(seed + 100).choice([0.05, 0.1, 0.25, 0.5, 0.73, 3.0], 300)
    for dt in dts.tolist():
        t.step(dt)
        out.append([[float(v.s_m), float(v.speed_m_s), float(v.stop_left_s), v.legs_done]
                    for v in t.states])
json.dump(out, sys.stdout)
"""


def test_compiled_drive_equals_the_interpreted_one_bit_for_bit():
    import json
    import os
    import subprocess
    import sys

    from tests.processes import ROOT

    def states(**env):
        res = subprocess.run([sys.executable, "-c", _DRIVE_PROBE], cwd=ROOT, capture_output=True,
                             text=True, timeout=600, env={**os.environ, **env})
        assert res.returncode == 0, res.stderr[-2000:]
        return json.loads(res.stdout)

    compiled, interpreted = states(), states(NUMBA_DISABLE_JIT="1")
    assert len(compiled) == 900 and max(v[3] for row in compiled for v in row) >= 2
    assert any(v[2] > 0 for row in compiled for v in row)  # stops were made
    assert compiled == interpreted  # json floats round-trip: the same bits


# -- GPS ---------------------------------------------------------------------------------


def test_gps_noise_statistics_match_the_configuration():
    n = 200_000
    tp = TrafficParams(gps_noise_m=3.0, gps_dropout_prob=0.1, gps_outlier_prob=0.05,
                       gps_outlier_m=100.0)
    truth = np.column_stack([np.linspace(-500, 500, n), np.zeros(n), np.full(n, 1.5)])
    b = sample_gps(truth, tp, np.random.default_rng(42))
    err = b.enu_m - truth
    ok = b.valid & ~b.outlier
    m = int(ok.sum())
    sigma = np.array([3.0, 3.0, 3.0 * VERTICAL_RATIO])
    # Mean within 4 standard errors of 0; std within 4 standard errors of sigma.
    assert np.abs(err[ok].mean(axis=0)).max() < 4 * sigma.max() / math.sqrt(m)
    assert np.abs(err[ok].std(axis=0) / sigma - 1).max() < 4 / math.sqrt(2 * m)
    # Dropout and outlier rates: binomial, within 4 standard errors.
    assert abs((~b.valid).mean() - 0.1) < 4 * math.sqrt(0.1 * 0.9 / n)
    assert abs(b.outlier.mean() - 0.05) < 4 * math.sqrt(0.05 * 0.95 / n)
    assert np.isnan(b.enu_m[~b.valid]).all()
    # Outliers are displaced by gps_outlier_m in a uniform direction (plus the noise).
    out = b.valid & b.outlier
    r = np.hypot(err[out, 0], err[out, 1])
    assert np.abs(r - 100.0).max() < 6 * 3.0
    ang = np.arctan2(err[out, 1], err[out, 0])
    hist, _ = np.histogram(ang, bins=8, range=(-math.pi, math.pi))
    expected = out.sum() / 8
    assert np.abs(hist - expected).max() < 5 * math.sqrt(expected)


@settings(max_examples=30, deadline=None)
@given(sigma=st.floats(0.0, 20.0), p_drop=st.floats(0.0, 1.0), p_out=st.floats(0.0, 1.0))
def test_gps_draws_do_not_depend_on_probabilities(sigma, p_drop, p_out):
    truth = np.zeros((50, 3))
    base = sample_gps(truth, TrafficParams(gps_noise_m=sigma), np.random.default_rng(1))
    other = sample_gps(truth, TrafficParams(gps_noise_m=sigma, gps_dropout_prob=p_drop,
                                            gps_outlier_prob=p_out), np.random.default_rng(1))
    # Where neither is dropped nor an outlier the noise is the very same draw.
    same = other.valid & ~other.outlier
    assert np.array_equal(base.enu_m[same], other.enu_m[same])


def test_fixes_through_wgs84_keep_the_statistics(grid):
    s, g = grid
    tp = dataclasses.replace(s.traffic, gps_noise_m=4.0)
    t = Traffic(s.ground, tp, np.random.default_rng(13), g)
    errs = []
    for k in range(400):
        t.step(0.5)
        truth = t.truth_enu_m()
        fixes = ground_fixes(t.ids, t.gps(), s.origin, tp.gps_noise_m, [k] * len(t.ids), 1e9)
        lat = [f.lat_deg for f in fixes]
        lon = [f.lon_deg for f in fixes]
        alt = [f.alt_m for f in fixes]
        e, n, u = enu_from_geodetic(lat, lon, alt, s.origin)
        errs.append(np.column_stack([e, n, u]) - truth)
        assert {f.accuracy_m for f in fixes} == {4.0}
    err = np.concatenate(errs)
    m = len(err)
    assert np.abs(err.mean(axis=0)).max() < 4 * 6.0 / math.sqrt(m)
    assert np.abs(err[:, :2].std(axis=0) / 4.0 - 1).max() < 4 / math.sqrt(2 * m)


def test_noise_free_fixes_are_the_truth(grid):
    s, g = grid
    tp = dataclasses.replace(s.traffic, gps_noise_m=0.0)
    t = Traffic(s.ground, tp, np.random.default_rng(14), g)
    t.step(30.0)
    fixes = ground_fixes(t.ids, t.gps(), s.origin, 0.0, [0] * len(t.ids), 1e9)
    e, n, u = enu_from_geodetic([f.lat_deg for f in fixes], [f.lon_deg for f in fixes],
                                [f.alt_m for f in fixes], s.origin)
    assert np.column_stack([e, n, u]) == pytest.approx(t.truth_enu_m(), abs=1e-6)
    assert {f.accuracy_m for f in fixes} == {MIN_ACCURACY_M}


# -- publisher ----------------------------------------------------------------------------


def published(sink, cls):
    out = {}
    for key, payload in sink.items:
        msg = decode(payload)
        if isinstance(msg, cls):
            out.setdefault(key, []).append(msg)
    return out


def test_publisher_schedule_seq_and_stamps(grid):
    s, g = grid
    tp = dataclasses.replace(s.traffic, gps_rate_hz=2.0, gps_dropout_prob=0.2)
    sink = MemorySink()
    pub = GroundPublisher(Traffic(s.ground, tp, np.random.default_rng(15), g), sink, s.origin,
                          fleet="f1", truth_rate_hz=10.0, epoch_unix_s=1.7e9)
    pub.publish_until(60.0)
    fixes, truth = published(sink, GroundFix), published(sink, TruthSample)
    assert set(fixes) == {keys.ground_gps("f1", x.id) for x in s.ground}
    assert set(truth) == {keys.truth_ground("f1", x.id) for x in s.ground}
    for key, msgs in truth.items():
        assert len(msgs) == 601  # t = 0, 0.1, ..., 60 s
        assert [m.seq for m in msgs] == list(range(601))
        assert [m.stamp_s for m in msgs] == pytest.approx(1.7e9 + np.arange(601) / 10.0)
        assert key.endswith("/" + msgs[0].id)
    total = 0
    for msgs in fixes.values():
        # Dropped fixes are not sent and use no sequence number; stamps stay on the grid.
        assert [m.seq for m in msgs] == list(range(len(msgs)))
        k = (np.array([m.stamp_s for m in msgs]) - 1.7e9) * 2.0
        assert np.allclose(k, np.round(k)) and (np.diff(k) >= 1 - 1e-9).all()
        total += len(msgs)
    epochs = 121 * len(s.ground)
    assert pub.stats.fixes == total and pub.stats.fixes + pub.stats.dropouts == epochs
    assert abs(pub.stats.dropouts / epochs - 0.2) < 4 * math.sqrt(0.2 * 0.8 / epochs)


def test_truth_matches_the_traffic_at_its_stamp(grid):
    s, g = grid
    sink = MemorySink()
    t = Traffic(s.ground, s.traffic, np.random.default_rng(16), g)
    ref = Traffic(s.ground, s.traffic, np.random.default_rng(16), g)
    pub = GroundPublisher(t, sink, s.origin, epoch_unix_s=0.0)
    pub.publish_until(10.0)
    ref.advance_to(10.0)
    last = {m.id: m for msgs in published(sink, TruthSample).values() for m in msgs}
    for k, vid in enumerate(ref.ids):
        assert last[vid].stamp_s == 10.0
        assert last[vid].position_m == pytest.approx(tuple(ref.truth_enu_m()[k]), abs=1e-9)


def test_serve_keeps_the_rate_in_fast_time(grid):
    s, g = grid
    sink = MemorySink()
    pub = GroundPublisher(Traffic(s.ground, s.traffic, np.random.default_rng(17), g), sink,
                          s.origin)
    serve(pub, threading.Event(), speedup=100.0, duration_s=20.0)
    fixes = published(sink, GroundFix)
    assert all(len(m) == 41 for m in fixes.values())  # 2 Hz over [0, 20] s
    stop = threading.Event()
    stop.set()
    sink2 = MemorySink()
    pub2 = GroundPublisher(Traffic(s.ground, s.traffic, np.random.default_rng(17), g), sink2,
                           s.origin)
    serve(pub2, stop)
    assert sink2.items == []


def test_flag_overrides_are_validated():
    class Args:
        rate_hz, noise_m, dropout_prob, outlier_prob = 5.0, 1.0, None, None

    tp = traffic_from_args(TrafficParams(), Args)
    assert tp.gps_rate_hz == 5.0 and tp.gps_noise_m == 1.0 and tp.gps_dropout_prob == 0.0
    Args.dropout_prob = 1.5
    with pytest.raises(ValueError, match="--dropout-prob"):
        traffic_from_args(TrafficParams(), Args)


def test_payloads_decode_strictly(grid):
    s, g = grid
    sink = MemorySink()
    GroundPublisher(Traffic(s.ground, s.traffic, np.random.default_rng(18), g), sink,
                    s.origin, epoch_unix_s=1.7e9).publish_until(1.0)
    for key, payload in sink.items:
        _, kind, vid = keys.parse_key(key)
        msg = decode_as(GroundFix if kind == "gps" else TruthSample, payload)
        assert msg.id == vid
