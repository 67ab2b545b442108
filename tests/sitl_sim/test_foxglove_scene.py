"""The mission scene for Foxglove: its geometry, and the MCAP of a real `relay-sim fast --mcap`.

The mission test runs ONE 4 s fast mission through the real CLI and reads its MCAP
back with the `mcap` reader (protobuf decoded from the descriptors in the file): the
channels, one message per period on every per-period topic, a LocationFix per vehicle
per period (checked against timeseries.csv through the geodesy), the buildings one
per city building, the metrics equal to timeseries.csv's, the tree's weak links equal
to the recorder's count.
"""

import csv
import json
import math
import subprocess
from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import MultiPolygon, Polygon

from protocol.buildings import City, MeshSolid, Prism, load_city, open_edge_count, signed_volume_m3
from protocol.geodesy import geodetic_from_enu
from protocol.scenario import load_scenario
from sitl_sim.harness.fast_time import FAST_EPOCH_UNIX_S
from sitl_sim.harness.foxglove_layout import layout_json, mission_layout
from sitl_sim.harness.foxglove_scene import (
    METRICS_SCHEMA,
    STATIC_TOPICS,
    TOPICS,
    SceneBuilder,
    weight_colour,
)
from sitl_sim.harness.scene_geometry import footprint_prism
from sitl_sim.scenarios import DEFAULT_SCENARIO
from tests.scene_reader import decode_foxglove, read_mcap
from tests.system import RELAY_SIM

ROOT = Path(__file__).resolve().parents[2]
MISSION_S = 4.0
PERIODS = 8
PER_PERIOD = ("/uavs", "/uavs/plans", "/ground/truth", "/ground/tracks", "/ground/fixes",
              "/network/tree", "/metrics", "/tf")


def _closed(points: np.ndarray, indices: np.ndarray) -> tuple[int, float]:
    """(open edges, signed volume) of a triangle list once equal vertices are merged."""
    uniq, inv = np.unique(np.round(points, 9), axis=0, return_inverse=True)
    faces = inv.ravel()[indices].reshape(-1, 3)
    return open_edge_count(faces), signed_volume_m3(uniq, faces)


@pytest.mark.parametrize("region", [
    Polygon([(0, 0), (40, 0), (40, 30), (20, 12), (0, 30)]),  # concave
    Polygon([(0, 0), (30, 0), (30, 30), (0, 30)], [[(10, 10), (20, 10), (20, 20), (10, 20)]]),
    MultiPolygon([Polygon([(0, 0), (5, 0), (5, 5)]), Polygon([(10, 10), (20, 10), (15, 18)])]),
])
def test_a_prism_is_a_closed_outward_surface(region):
    points, indices = footprint_prism(region, 2.0, 27.0)
    n_open, volume = _closed(points, indices)
    assert n_open == 0
    assert volume == pytest.approx(region.area * 25.0, rel=1e-9)  # outward: positive


def test_every_building_kind_is_one_entity_in_building_order():
    tetra = MeshSolid(np.array([[0, 0, 0], [10, 0, 0], [0, 10, 0], [0, 0, 10.0]]),
                      np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]))
    ring = np.array([[50, 0], [80, 0], [80, 30], [50, 30.0]])
    hole = np.array([[60, 10], [70, 10], [70, 20], [60, 20.0]])
    city = City(boxes_m=np.array([[-30, -30, 0, -10, -10, 40.0]]),
                prisms=(Prism((ring, hole), 0.0, 20.0),), meshes=(tetra,))
    scenario = load_scenario(DEFAULT_SCENARIO)
    ents = decode_foxglove(SceneBuilder(scenario, city).buildings(FAST_EPOCH_UNIX_S)).entities
    assert [e.id for e in ents] == ["building/box[0]", "building/prism[0]", "building/mesh[0]"]
    assert len(ents[0].cubes) == 1 and ents[0].cubes[0].size.z == 40.0
    for e, expected in zip(ents[1:], [20.0 * (900 - 100), 1000.0 / 6.0], strict=True):
        tri = e.triangles[0]
        pts = np.array([[p.x, p.y, p.z] for p in tri.points])
        n_open, volume = _closed(pts, np.array(tri.indices))
        assert n_open == 0 and volume == pytest.approx(expected, rel=1e-9)


def test_link_colours():
    wd = 20.0
    assert weight_colour(0.0, wd) == (0.0, 0.8, 0.2)  # green
    assert weight_colour(10.0, wd) == pytest.approx((1.0, 0.85, 0.0))  # yellow at W_d / 2
    assert weight_colour(20.0, wd) == pytest.approx((1.0, 0.5, 0.0))  # orange at W_d
    assert weight_colour(20.001, wd) == weight_colour(1e9, wd) == (0.9, 0.05, 0.05)  # weak
    assert weight_colour(math.nan, wd) == (0.9, 0.05, 0.05)


def test_the_shipped_layout_is_the_generated_one_and_names_real_topics():
    assert (ROOT / "docs/foxglove/relay-mission.json").read_text() == layout_json()
    layout = mission_layout()
    three_d = layout["configById"]["3D!relay-scene"]
    assert set(three_d["topics"]) <= set(TOPICS)
    fields = set(METRICS_SCHEMA["properties"]["with_uavs"]["properties"])
    for key, cfg in layout["configById"].items():
        for path in cfg.get("paths", []):
            topic, side, name = path["value"].split(".")
            assert topic == "/metrics" and side in ("with_uavs", "ground_only")
            assert name in fields, key


# -- one real mission --------------------------------------------------------------------
@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    out = tmp_path_factory.mktemp("fast-scene")
    mcap = out / "nested" / "scene.mcap"
    proc = subprocess.run([RELAY_SIM, "fast", "--duration", str(MISSION_S), "--seed", "2",
                           "--out", str(out), "--mcap", str(mcap), "--no-plots", "--quiet"],
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr
    with open(out / "timeseries.csv", newline="") as f:
        rows = [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]
    return {"scene": read_mcap(mcap), "rows": rows, "stderr": proc.stderr,
            "summary": json.loads((out / "summary.json").read_text())}


def test_channels_and_counts(mission):
    scene, s = mission["scene"], mission["summary"]
    assert s["periods"] == PERIODS == len(mission["rows"])
    sc = load_scenario(DEFAULT_SCENARIO)
    maps = {f"/map/uav/{u.id}" for u in sc.uavs} | {f"/map/ground/{g.id}" for g in sc.ground}
    assert set(scene.messages) == set(STATIC_TOPICS) | set(PER_PERIOD) | maps
    for topic in STATIC_TOPICS:
        assert scene.count(topic) == 1, topic
    for topic in (*PER_PERIOD, *maps):
        assert scene.count(topic) == PERIODS, topic
    assert scene.schemas["/uavs"] == "foxglove.SceneUpdate"
    assert scene.schemas["/metrics"] == "relay.Metrics"
    assert scene.schemas["/map/uav/1"] == "foxglove.LocationFix"
    assert scene.schemas["/tf"] == "foxglove.FrameTransforms"
    # Log times: the period's mission time on the fast-time epoch, in order.
    stamps = [t for t, _ in scene.messages["/metrics"]]
    assert stamps == [round((FAST_EPOCH_UNIX_S + 0.5 * k) * 1e9) for k in range(PERIODS)]
    meta = scene.metadata["relay-mission"]
    assert (meta["mode"], meta["seed"], meta["planner"]) == ("fast", "2", "ga")


def test_buildings_and_airspace(mission):
    scene = mission["scene"]
    sc = load_scenario(DEFAULT_SCENARIO)
    city = load_city(sc)
    ents = scene.latest("/city/buildings").entities
    assert len(ents) == city.n_buildings == 30
    assert sum(len(e.cubes) for e in ents) == len(city.boxes_m)
    assert [e.id for e in ents] == [f"building/{label}" for label in city.labels]
    b = city.boxes_m[0]
    cube = ents[0].cubes[0]
    assert [cube.pose.position.x, cube.size.z] == pytest.approx([(b[0] + b[3]) / 2, b[5] - b[2]])
    air = {e.id: e for e in scene.latest("/airspace").entities}
    assert set(air) == {"keep-in"} | {f"no-fly/{k}" for k in range(len(sc.airspace.no_fly_m))}
    geo = json.loads(scene.latest("/map/city").geojson)
    assert len(geo["features"]) == 30 + 1 + len(sc.airspace.no_fly_m)


def test_location_fixes_are_the_true_positions_in_wgs84(mission):
    scene, rows = mission["scene"], mission["rows"]
    sc = load_scenario(DEFAULT_SCENARIO)
    for u in sc.uavs:
        for (_, fix), row in zip(scene.messages[f"/map/uav/{u.id}"], rows, strict=True):
            lat, lon, alt = geodetic_from_enu(row[f"uav{u.id}_x_m"], row[f"uav{u.id}_y_m"],
                                              row[f"uav{u.id}_z_m"], sc.origin)
            # timeseries.csv keeps 6 significant digits (0.01 m at 1 km); 1e-6 deg is 0.1 m.
            assert (fix.latitude, fix.longitude) == pytest.approx((float(lat), float(lon)),
                                                                  abs=1e-6)
            assert fix.altitude == pytest.approx(float(alt), abs=0.2)


def test_metrics_tree_and_vehicles_per_period(mission):
    scene, rows = mission["scene"], mission["rows"]
    sc = load_scenario(DEFAULT_SCENARIO)
    n_nodes = len(sc.uavs) + len(sc.ground)
    for (_, m), row, (_, tree), (_, uavs), (_, truth), (_, tracks), (_, tfs) in zip(
            scene.messages["/metrics"], rows, scene.messages["/network/tree"],
            scene.messages["/uavs"], scene.messages["/ground/truth"],
            scene.messages["/ground/tracks"], scene.messages["/tf"], strict=True):
        assert m["t_s"] == row["t_s"]
        for side in ("with_uavs", "ground_only"):
            for name in ("gmc", "wcc", "mgmc", "beta", "weak_links"):
                assert m[side][name] == pytest.approx(row[f"{name}_{side}"], rel=1e-5)
        # Every update replaces its topic's entities.
        assert [d.type for d in tree.deletions] == [1]  # SceneEntityDeletion ALL
        (entity,) = tree.entities
        meta = {kv.key: kv.value for kv in entity.metadata}
        assert int(meta["edges"]) == n_nodes - 1
        assert int(meta["weak_links"]) == m["with_uavs"]["weak_links"]
        points = sum(len(line.points) for line in entity.lines)
        assert points == 2 * (n_nodes - 1)
        assert len(entity.texts) == n_nodes - 1
        assert [e.id for e in uavs.entities] == [f"uav/{u.id}" for u in sc.uavs]
        # /tf and the arrow agree: each UAV's frame is where and how its arrow points.
        for e, tf in zip(uavs.entities, tfs.transforms, strict=True):
            pose = e.arrows[0].pose
            assert tf.child_frame_id == "uav" + e.id.split("/")[1]
            assert (tf.translation.x, tf.rotation.z, tf.rotation.w) == pytest.approx(
                (pose.position.x, pose.orientation.z, pose.orientation.w))
        assert [e.id for e in truth.entities] == [f"ground/{g.id}" for g in sc.ground]
        assert [e.id for e in tracks.entities] == [f"tracks/uav{u.id}" for u in sc.uavs]
    # Once the companions have fixes, each holds a track of every vehicle.
    last = scene.latest("/ground/tracks").entities
    assert all(len(e.spheres) == len(sc.ground) for e in last)
    # Every UAV's plan is on the bus from the second period on: a 20 s predicted track.
    plans = scene.latest("/uavs/plans").entities
    assert [e.id for e in plans] == [f"plan/{u.id}" for u in sc.uavs]
    assert all(len(e.lines[0].points) >= 2 for e in plans)
    assert len(scene.latest("/ground/fixes").entities[0].spheres) == len(sc.ground)
