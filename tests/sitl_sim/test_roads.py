"""Road graph: centre-lines clear of every building, connected, exact geometry helpers."""

import heapq
import json
import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from protocol.errors import ProtocolError, ScenarioError
from protocol.scenario import load_scenario
from sitl_sim.citygen import CityParams, generate_city
from sitl_sim.ground.road_params import RoadParams
from sitl_sim.ground.roads import build_road_graph, road_graph_for_scenario, scenario_footprints
from sitl_sim.scenarios import SCENARIO_DIR


@pytest.fixture(scope="module")
def grid_city():
    city = generate_city(CityParams(), np.random.default_rng(11), seed=11)
    return city.scenario, road_graph_for_scenario(city.scenario)


@pytest.fixture(scope="module")
def delft(tmp_path_factory):
    d = tmp_path_factory.mktemp("delft")
    obj = {
        "version": 1,
        "origin": {"lat_deg": 52.012207, "lon_deg": 4.365796, "alt_m": 0.0},
        "buildings": [{"cityjson": str(SCENARIO_DIR / "delft.city.json")}],
        "ground": [{"id": "g1", "position_m": [0.0, 0.0, 1.5]}],
        "uavs": [{"id": 1, "position_m": [0.0, 0.0, 100.0]}],
    }
    path = d / "delft.json"
    path.write_text(json.dumps(obj))
    s = load_scenario(path)
    return s, road_graph_for_scenario(s)


def footprint_union(scenario):
    return shapely.union_all(scenario_footprints(scenario))


def assert_clear(graph, union, clearance_m):
    lines = shapely.linestrings(graph.segments_m())
    d = shapely.distance(lines, union)
    # The obstacles are mitred buffers, which contain the exact clearance discs.
    assert d.min() >= clearance_m - 1e-6, d.min()


def assert_well_formed(graph):
    k = graph.n_nodes
    e = graph.edge_nodes
    assert (e[:, 0] != e[:, 1]).all(), "self loop"
    assert len(np.unique(np.sort(e, axis=1), axis=0)) == len(e), "parallel edges"
    for i, (a, b) in enumerate(e):
        p = graph.polylines_m[i]
        assert np.allclose(p[0], graph.nodes_m[a]) and np.allclose(p[-1], graph.nodes_m[b])
    adj = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(k, k))
    n_comp, _ = connected_components(adj, directed=False)
    assert n_comp == 1
    assert (graph.degree >= 1).all()


def test_grid_city_roads_clear_and_connected(grid_city):
    s, g = grid_city
    assert_well_formed(g)
    assert_clear(g, footprint_union(s), s.traffic.street_clearance_m)
    xmin, ymin, xmax, ymax = s.area_m
    pts = g.segments_m().reshape(-1, 2)
    assert (pts[:, 0] >= xmin - 1e-9).all() and (pts[:, 0] <= xmax + 1e-9).all()
    assert (pts[:, 1] >= ymin - 1e-9).all() and (pts[:, 1] <= ymax + 1e-9).all()
    # Every street corridor of the grid carries road along most of its length.
    lines = shapely.union_all(shapely.linestrings(g.segments_m()))
    w = 20.0
    h = 500.0
    for x in np.linspace(-h + w, h - w, 9):
        # A north-south sweep line crosses at least one road per east-west street.
        crossings = shapely.get_num_geometries(
            shapely.intersection(lines, shapely.linestrings([(x, -h), (x, h)])))
        assert crossings >= 6


def test_delft_roads_clear_and_connected(delft):
    s, g = delft
    assert_well_formed(g)
    assert_clear(g, footprint_union(s), s.traffic.street_clearance_m)
    assert g.total_length_m > 1500.0  # ring roads round the district and its streets
    assert (g.degree >= 3).sum() >= 4


def test_corridor_centre_line_is_the_midline():
    # Two long walls 30 m apart: the road between them runs on y = 0.
    a = shapely.box(-200, 15, 200, 60)
    b = shapely.box(-200, -60, 200, -15)
    g = build_road_graph([a, b], (-300, -100, 300, 100), RoadParams(ring_distance_m=0))
    # Between the walls the road covers the whole length, on the midline.
    cover = shapely.intersection(shapely.union_all(shapely.linestrings(g.segments_m())),
                                 shapely.box(-150, -14, 150, 14))
    assert shapely.length(cover) == pytest.approx(300.0, rel=0.01)
    assert np.abs(shapely.get_coordinates(cover)[:, 1]).max() < 0.5


def test_a_gap_narrower_than_two_clearances_is_closed():
    # Walls 4 m apart with a 3 m clearance: no vehicle fits between them.
    a = shapely.box(-50, 2, 50, 40)
    b = shapely.box(-50, -40, 50, -2)
    g = build_road_graph([a, b], (-120, -100, 120, 100))
    lines = shapely.linestrings(g.segments_m())
    assert not shapely.intersects(lines, shapely.box(-40, -2, 40, 2)).any()
    assert_clear(g, shapely.union_all([a, b]), 3.0)


def test_ring_roads_hug_isolated_buildings():
    b = shapely.box(-20, -20, 20, 20)
    on = build_road_graph([b], (-150, -150, 150, 150), RoadParams(ring_distance_m=15.0))
    off = build_road_graph([b], (-150, -150, 150, 150), RoadParams(ring_distance_m=0.0))
    d_on = shapely.distance(shapely.points(on.segments_m().reshape(-1, 2)), b)
    d_off = shapely.distance(shapely.points(off.segments_m().reshape(-1, 2)), b)
    # With rings, part of the road runs 15 m from the walls; without, only the far line.
    assert np.isclose(d_on, 15.0, atol=0.6).sum() >= 8
    assert d_off.min() > 40.0
    assert_well_formed(on)
    assert_clear(on, b, 3.0)


def _dijkstra(graph, src):
    """Textbook Dijkstra over the edge list, the oracle of RoadGraph.path_nodes."""
    adj = [[] for _ in range(graph.n_nodes)]
    for i, (a, b) in enumerate(graph.edge_nodes.tolist()):
        adj[a].append((b, graph.lengths_m[i]))
        adj[b].append((a, graph.lengths_m[i]))
    dist = [math.inf] * graph.n_nodes
    dist[src] = 0.0
    heap = [(0.0, src)]
    while heap:
        d, u = heapq.heappop(heap)
        if d > dist[u]:
            continue
        for v, w in adj[u]:
            if d + w < dist[v]:
                dist[v] = d + w
                heapq.heappush(heap, (d + w, v))
    return dist


def test_shortest_paths_match_dijkstra(grid_city):
    _, g = grid_city
    rng = np.random.default_rng(0)
    for src in rng.integers(g.n_nodes, size=5):
        oracle = _dijkstra(g, int(src))
        for dst in rng.integers(g.n_nodes, size=5):
            nodes = g.path_nodes(int(src), int(dst))
            assert nodes[0] == src and nodes[-1] == dst
            pts, idx = g.path_polyline(nodes)
            length = float(np.hypot(*np.diff(pts, axis=0).T).sum())
            assert length == pytest.approx(oracle[int(dst)], rel=1e-9, abs=1e-6)
            assert np.allclose(pts[idx], g.nodes_m[nodes])


@settings(max_examples=60, deadline=None)
@given(x=st.floats(-600, 600), y=st.floats(-600, 600))
def test_projection_is_the_nearest_point(grid_city, x, y):
    _, g = grid_city
    gp = g.project((x, y))
    lines = shapely.union_all(shapely.linestrings(g.segments_m()))
    assert gp.distance_m == pytest.approx(shapely.distance(shapely.Point(x, y), lines), abs=1e-6)
    assert g.point_at(gp.edge, gp.offset_m) == pytest.approx(gp.point_m, abs=1e-6)
    assert math.dist((x, y), gp.point_m) == pytest.approx(gp.distance_m, abs=1e-9)


def test_sample_points_lie_on_the_graph(grid_city):
    _, g = grid_city
    pts = g.sample_points(200, np.random.default_rng(4))
    assert max(g.project(p).distance_m for p in pts) < 1e-6


def test_large_generated_city_builds():
    city = generate_city(CityParams(n_buildings=3000, size_m=4000.0, n_ground=0),
                         np.random.default_rng(1))
    footprints = scenario_footprints(city.scenario)
    g = build_road_graph(footprints, city.scenario.area_m)
    assert_well_formed(g)
    lines = shapely.linestrings(g.segments_m())
    tree = shapely.STRtree(footprints)
    near = tree.query(lines, predicate="dwithin", distance=3.0 - 1e-6)
    assert near.size == 0


def test_no_street_and_bad_params_are_errors():
    with pytest.raises(ValueError, match="no drivable street"):
        build_road_graph([shapely.box(-10, -10, 10, 10)], (-11, -11, 11, 11))
    with pytest.raises(ValueError, match="area_m"):
        build_road_graph([shapely.box(0, 0, 1, 1)], (5, 0, 1, 10))
    with pytest.raises(ProtocolError, match="max_sample_spacing_m"):
        RoadParams(min_sample_spacing_m=2.0, max_sample_spacing_m=1.0)
    with pytest.raises(ProtocolError, match="clearance_m"):
        RoadParams(clearance_m=-1.0)


def test_scenario_without_streets_is_a_scenario_error(tmp_path):
    obj = {
        "version": 1,
        "origin": {"lat_deg": 52.0, "lon_deg": 4.0},
        "area_m": [-11, -11, 11, 11],
        "buildings": [{"box": [-10, -10, 0, 10, 10, 20]}],
        "ground": [{"id": "g1", "position_m": [0, 0, 1.5]}],
    }
    path = tmp_path / "s.json"
    path.write_text(json.dumps(obj))
    with pytest.raises(ScenarioError, match="buildings"):
        road_graph_for_scenario(load_scenario(path))


def test_the_same_inputs_give_the_same_graph_once_built():
    """build_road_graph keeps its last graphs by their exact inputs: the generated city's
    graph and its scenario's are one build, and a shared graph cannot be written."""
    from sitl_sim.ground import roads

    blocks = [shapely.box(x, y, x + 80.0, y + 60.0) for x in (-200.0, 0.0, 150.0)
              for y in (-150.0, 50.0)]
    area = (-320.0, -300.0, 320.0, 300.0)
    built = []
    real = roads._build_road_graph
    roads._build_road_graph = lambda *a: built.append(a) or real(*a)
    try:
        first = build_road_graph(blocks, area, RoadParams())
        again = build_road_graph([shapely.box(*b.bounds) for b in blocks], list(area),
                                 RoadParams())
        other = build_road_graph(blocks, area, RoadParams(clearance_m=12.0))
        moved = build_road_graph(blocks[:-1] + [shapely.box(150.0, 50.0, 230.0, 110.5)],
                                 area, RoadParams())
    finally:
        roads._build_road_graph = real
    assert again is first and len(built) == 3
    assert other is not first and moved is not first
    with pytest.raises(ValueError, match="read-only"):
        first.nodes_m[0, 0] = 1.0
