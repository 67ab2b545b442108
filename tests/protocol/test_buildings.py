"""Building specs resolved into geometry: boxes, footprints, mesh files and GeoJSON."""

import json
import math

import numpy as np
import pytest
import trimesh
from shapely.geometry import Polygon

from protocol.buildings import (
    City,
    MeshSolid,
    Prism,
    load_buildings,
    load_city,
    open_edge_count,
    signed_volume_m3,
)
from protocol.errors import ProtocolError, ScenarioError
from protocol.geodesy import geodetic_from_enu
from protocol.geojson_city import read_geojson
from protocol.scenario import MeshSpec, Origin, parse_scenario

ORIGIN = Origin(52.0, 4.36, 0.0)


def lonlat_ring(ring_enu):
    """ENU metres -> closed GeoJSON ring [lon, lat] (the inverse transform as oracle)."""
    r = np.asarray(ring_enu, dtype=float)
    lat, lon, _ = geodetic_from_enu(r[:, 0], r[:, 1], np.zeros(len(r)), ORIGIN)
    pts = [[float(a), float(b)] for a, b in zip(lon, lat, strict=True)]
    return pts + [pts[0]]


def feature(rings_enu, props=None, kind="Polygon", fid=None):
    if kind == "Polygon":
        coords = [lonlat_ring(r) for r in rings_enu]
    else:
        coords = [[lonlat_ring(r) for r in poly] for poly in rings_enu]
    f = {"type": "Feature", "properties": props if props is not None else {"height": 12.0},
         "geometry": {"type": kind, "coordinates": coords}}
    if fid is not None:
        f["id"] = fid
    return f


def collection(*features):
    return {"type": "FeatureCollection", "features": list(features)}


SQUARE = [(0, 0), (20, 0), (20, 10), (0, 10)]
HOLE = [(5, 3), (5, 7), (9, 7), (9, 3)]


def write_mesh(path, mesh):
    mesh.export(str(path))
    return path.name


def scenario_dict(buildings):
    return {
        "version": 1,
        "origin": {"lat_deg": ORIGIN.lat_deg, "lon_deg": ORIGIN.lon_deg, "alt_m": 0.0},
        "buildings": buildings,
        "ground": [{"id": "g1", "position_m": [0, 0, 1.5]}],
        "uavs": [{"id": 1, "position_m": [0, 0, 100]}],
    }


def test_every_spec_kind_in_building_order(tmp_path):
    write_mesh(tmp_path / "tower.stl", trimesh.creation.box(extents=(4, 4, 30)).apply_translation(
        (100, 0, 15)))
    (tmp_path / "blocks.geojson").write_text(json.dumps(collection(
        feature([SQUARE, HOLE], {"height": 12.0, "min_height": 2.0}, fid="court"),
        feature([[[(40, 0), (50, 0), (50, 5)]], [[(60, 0), (70, 0), (70, 8), (60, 8)]]],
                {}, kind="MultiPolygon"),
    )))
    s = parse_scenario(scenario_dict([
        {"box": [0, 20, 0, 10, 30, 15]},
        {"mesh": "tower.stl"},
        {"footprint": [[20, 20], [30, 20], [25, 28]], "height_m": 9, "base_m": 1},
        {"geojson": "blocks.geojson", "default_height_m": 7.5},
    ]), base_dir=tmp_path)
    city = load_city(s)
    assert city.n_buildings == 5 and not city.warnings
    assert city.labels == ("buildings[0]", "buildings[2]", "court",
                           "buildings[3].geojson.features[1]", "buildings[1]")
    np.testing.assert_array_equal(city.boxes_m, [[0, 20, 0, 10, 30, 15]])
    tri, court, multi = city.prisms
    assert (tri.zmin_m, tri.zmax_m) == (1.0, 10.0)
    assert (court.zmin_m, court.zmax_m) == (2.0, 12.0)
    assert (multi.zmin_m, multi.zmax_m) == (0.0, 7.5)
    # WGS84 round trip: the footprints come back where they were drawn (< 1 mm).
    np.testing.assert_allclose(court.rings_m[0], SQUARE, atol=1e-3)
    np.testing.assert_allclose(court.rings_m[1], HOLE, atol=1e-3)
    areas = [g.area for g in city.footprints()]
    np.testing.assert_allclose(areas, [100, 40, 200 - 16, 25 + 80, 16], rtol=1e-5)
    (mesh,) = city.meshes
    assert mesh.volume_m3 == pytest.approx(480.0)
    np.testing.assert_allclose(city.bounds_m, [0, -2, 0, 102, 30, 30], atol=1e-3)
    np.testing.assert_allclose(city.building_bounds_m[4], [98, -2, 0, 102, 2, 30], atol=1e-9)


def test_inward_wound_mesh_files_are_turned_outward(tmp_path):
    m = trimesh.creation.icosphere(2, 3.0)
    m = trimesh.Trimesh(m.vertices, m.faces[:, ::-1], process=False)
    name = write_mesh(tmp_path / "inside_out.obj", m)
    city = load_buildings((MeshSpec(name),), tmp_path, ORIGIN)
    assert city.meshes[0].volume_m3 == pytest.approx(trimesh.creation.icosphere(2, 3.0).volume)


def test_non_watertight_mesh_names_the_spec(tmp_path):
    m = trimesh.creation.box(extents=(2, 2, 2))
    open_mesh = trimesh.Trimesh(m.vertices, m.faces[:-1], process=False)
    name = write_mesh(tmp_path / "open.stl", open_mesh)
    ok = MeshSpec(write_mesh(tmp_path / "ok.stl", m))
    with pytest.raises(ScenarioError, match=r"buildings\[2\].mesh: .*open.stl: mesh is not "
                       r"watertight \(3 open edges\)"):
        load_buildings((ok, ok, MeshSpec(name)), tmp_path, ORIGIN)


@pytest.mark.parametrize("spec, where", [
    ({"mesh": "missing.stl"}, r"buildings\[0\].mesh: file not found: .*missing.stl"),
    ({"geojson": "missing.geojson"}, r"buildings\[0\].geojson: file not found"),
    ({"cityjson": "missing.json"}, r"buildings\[0\].cityjson: file not found"),
])
def test_missing_files_name_the_spec(tmp_path, spec, where):
    s = parse_scenario(scenario_dict([spec]), base_dir=tmp_path)
    with pytest.raises(ScenarioError, match=where):
        load_city(s)


def test_unloadable_and_empty_mesh_files(tmp_path):
    (tmp_path / "junk.stl").write_bytes(b"\x00\x01 not a mesh")
    (tmp_path / "empty.obj").write_text("# nothing\n")
    for name in ("junk.stl", "empty.obj"):
        with pytest.raises(ScenarioError, match=r"buildings\[0\].mesh"):
            load_buildings((MeshSpec(name),), tmp_path, ORIGIN)


@pytest.mark.parametrize("feat, where", [
    (feature([SQUARE], {}), r"features\[1\].properties.height: missing"),
    (feature([SQUARE], {"height": "tall"}), r"features\[1\].properties.height: expected a finite"),
    (feature([SQUARE], {"height": 3, "min_height": 5}), r"features\[1\].properties.height: "
     r"height 3 m must exceed"),
    (feature([[(0, 0), (10, 10), (10, 0), (0, 10)]]), r"features\[1\].geometry: polygon 0 is "
     r"not valid: Self-intersection"),
    ({"type": "Feature", "properties": {"height": 3},
      "geometry": {"type": "Point", "coordinates": [4.36, 52.0]}},
     r"features\[1\].geometry.type: expected Polygon or MultiPolygon"),
    ({"type": "Feature", "properties": {"height": 3}, "geometry": None},
     r"features\[1\].geometry: expected a geometry object"),
    ({"type": "Feature", "properties": {"height": 3},
      "geometry": {"type": "Polygon", "coordinates": [[[4.36, 52.0], [4.37], [4.36, 52.01],
                                                        [4.36, 52.0]]]}},
     r"features\[1\].geometry.coordinates\[0\]\[0\]\[1\]: expected \[lon, lat\]"),
    (feature([[[(0, 0), (10, 0), (10, 10), (0, 10)]], [[(5, 5), (15, 5), (15, 15)]]],
             kind="MultiPolygon"), r"features\[1\].geometry: the polygons of the "
     r"MultiPolygon overlap"),
    ({"type": "Feature", "properties": {"height": 3}}, r"features\[1\].geometry: expected a "
     r"geometry object"),
])
def test_bad_geojson_features_name_the_feature(feat, where):
    good = feature([SQUARE])
    with pytest.raises(ScenarioError, match=where):
        read_geojson(collection(good, feat), ORIGIN, where="g")
    with pytest.raises(ScenarioError, match="FeatureCollection"):
        read_geojson({"type": "Feature"}, ORIGIN)


def test_open_edge_count_and_volume_against_trimesh():
    rng = np.random.default_rng(0)
    for mesh in (trimesh.creation.box(extents=(1, 2, 3)), trimesh.creation.icosphere(2, 1.5),
                 trimesh.creation.torus(4.0, 1.0)):
        mesh.apply_translation(rng.uniform(-1e4, 1e4, 3))
        assert open_edge_count(mesh.faces) == 0
        assert signed_volume_m3(mesh.vertices, mesh.faces) == pytest.approx(mesh.volume, rel=1e-9)
        assert signed_volume_m3(mesh.vertices, mesh.faces[:, ::-1]) == pytest.approx(-mesh.volume)
        assert open_edge_count(mesh.faces[1:]) == 3
        flipped = mesh.faces.copy()
        flipped[0] = flipped[0, ::-1]
        assert open_edge_count(flipped) == 6


def test_prism_even_odd_footprint_and_validation():
    a = np.array([[0, 0], [4, 0], [4, 4], [0, 4.0]])
    p = Prism((a, a + 2), 0, 3)
    assert p.footprint().area == pytest.approx(16 + 16 - 2 * 4)  # XOR of the rings
    closed = Prism((np.vstack([a, a[:1]]),), 0, 1)
    assert len(closed.rings_m[0]) == 4
    with pytest.raises(ProtocolError, match=r"Prism.rings_m\[0\]"):
        Prism((np.zeros((2, 2)),), 0, 1)
    with pytest.raises(ProtocolError, match="Prism.zmax_m"):
        Prism((a,), 2, 1)
    with pytest.raises(ProtocolError, match="Prism.rings_m"):
        Prism((), 0, 1)
    with pytest.raises(ProtocolError, match="finite"):
        Prism((a * np.nan,), 0, 1)


def test_city_validation_and_default_labels():
    box = trimesh.creation.box()
    city = City(boxes_m=[[0, 0, 0, 1, 1, 1]], prisms=(Prism((np.eye(3)[:, :2] * 5,), 0, 1),),
                meshes=(MeshSolid(box.vertices, box.faces),))
    assert city.labels == ("box[0]", "prism[0]", "mesh[0]")
    assert City().n_buildings == 0 and City().bounds_m.tolist() == [0.0] * 6
    with pytest.raises(ProtocolError, match=r"City.boxes_m\[1\]"):
        City(boxes_m=[[0, 0, 0, 1, 1, 1], [0, 0, 0, 1, 0, 1]])
    with pytest.raises(ProtocolError, match="City.labels"):
        City(boxes_m=[[0, 0, 0, 1, 1, 1]], labels=("a", "b"))
    with pytest.raises(ProtocolError, match=r"City.prisms\[0\]"):
        City(prisms=("not a prism",))
    with pytest.raises(ProtocolError, match="MeshSolid.faces"):
        MeshSolid(box.vertices, box.faces + 100)


def test_geojson_heights_are_metres_above_the_origin():
    """z is relative to the origin altitude; the footprint lies on the tangent plane."""
    origin = Origin(52.0, 4.36, 37.0)
    ring = [(300.0, 0.0), (310.0, 0.0), (310.0, 10.0), (300.0, 10.0)]
    lat, lon, _ = geodetic_from_enu([r[0] for r in ring], [r[1] for r in ring], [0.0] * 4,
                                    origin)
    coords = [[float(b), float(a)] for a, b in zip(lat, lon, strict=True)]
    doc = collection({"type": "Feature", "properties": {"height": 20.0},
                      "geometry": {"type": "Polygon", "coordinates": [coords + [coords[0]]]}})
    ((_, prism),) = read_geojson(doc, origin)
    np.testing.assert_allclose(prism.rings_m[0], ring, atol=1e-6)
    assert (prism.zmin_m, prism.zmax_m) == (0.0, 20.0)
    assert Polygon(prism.rings_m[0]).area == pytest.approx(100.0, rel=1e-6)
    assert math.isclose(prism.bounds_m[3], 310.0, abs_tol=1e-6)
