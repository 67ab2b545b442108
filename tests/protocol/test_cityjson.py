"""CityJSON 1.1 / 2.0 city models: the real Delft district and small hand-built files."""

import copy
import json
import logging
import os

import numpy as np
import pymap3d
import pytest
from pyproj import Transformer
from shapely.geometry import Polygon

from companion.comms.obstruction import Obstruction
from protocol.buildings import City, load_buildings, load_city
from protocol.cityjson import epsg_code, load_cityjson, read_cityjson
from protocol.errors import ScenarioError
from protocol.scenario import CityJsonSpec, Origin, parse_scenario
from sitl_sim.scenarios import SCENARIO_DIR

DELFT = SCENARIO_DIR / "delft.city.json"
ORIGIN = Origin(52.012207, 4.365796, 0.0)
ANCHOR_RD = (85000.0, 447500.0)  # metres, EPSG:28992, inside Delft
SCALE = 0.001


# -- the real city -----------------------------------------------------------------------
@pytest.fixture(scope="module")
def delft():
    return load_cityjson(DELFT, ORIGIN)


def test_delft_loads_160_buildings_with_one_fallback_warning(delft, caplog):
    model = delft
    assert model.n_buildings == 160 and len(model.prisms) == 160 and not model.meshes
    assert model.n_prism_fallback == 160
    assert len(model.warnings) == 1 and "160 of 160" in model.warnings[0]
    with caplog.at_level(logging.WARNING):
        city = load_buildings((CityJsonSpec("delft.city.json"),), SCENARIO_DIR, ORIGIN)
    assert city.n_buildings == 160 and len(city.warnings) == 1
    assert sum("prism of its ground footprint" in r.getMessage() for r in caplog.records) == 1
    assert len(set(city.labels)) == 160 and all(lab.startswith("b") for lab in city.labels)


def test_delft_prisms_match_the_file_heights_and_vertices(delft):
    """Oracle: pyproj (RD New -> WGS84) then pymap3d, applied here to the raw file."""
    model = delft
    raw = json.loads(DELFT.read_text())
    v = np.array(raw["vertices"], float) * raw["transform"]["scale"] + raw["transform"]["translate"]
    to_wgs84 = Transformer.from_crs("EPSG:28992", "EPSG:4326", always_xy=True)
    lon, lat = to_wgs84.transform(v[:, 0], v[:, 1])
    e, n, u = pymap3d.geodetic2enu(lat, lon, v[:, 2], ORIGIN.lat_deg, ORIGIN.lon_deg, 0.0)
    enu = np.column_stack([e, n, u])
    exact = []
    for label, prism in zip(model.prism_labels, model.prisms, strict=True):
        obj = raw["CityObjects"][label]
        idx = np.unique(np.array(obj["geometry"][0]["boundaries"]).ravel())
        mine = enu[idx]
        # Heights: lowest and highest point (the Earth's curvature moves them < 1 cm here).
        assert prism.zmin_m == pytest.approx(mine[:, 2].min(), abs=1e-9)
        assert prism.zmax_m == pytest.approx(mine[:, 2].max(), abs=1e-9)
        assert prism.zmax_m == pytest.approx(obj["attributes"]["measuredHeight"], abs=0.02)
        # Footprint vertices are the building's own vertices, or (where the union nodes
        # nearly collinear edges at a T-junction) within 0.1 mm of one.
        xy = np.concatenate(prism.rings_m)
        d = np.linalg.norm(xy[:, None, :] - mine[None, :, :2], axis=2).min(axis=1)
        assert d.max() < 1e-4
        exact.append(d < 1e-9)
    assert np.mean(np.concatenate(exact)) > 0.85


def test_delft_footprint_areas_match_the_roofs(delft):
    """LOD1 blocks: the footprint is the union of the (horizontal) roof triangles."""
    model = delft
    raw = json.loads(DELFT.read_text())
    v = np.array(raw["vertices"], float) * raw["transform"]["scale"] + raw["transform"]["translate"]
    for label, prism in list(zip(model.prism_labels, model.prisms, strict=True))[:40]:
        tris = np.array(raw["CityObjects"][label]["geometry"][0]["boundaries"][0])[:, 0, :]
        p = v[tris]
        zmax = v[np.unique(tris), 2].max()
        roof = p[np.all(np.abs(p[:, :, 2] - zmax) < 1e-6, axis=1)]
        d1, d2 = roof[:, 1] - roof[:, 0], roof[:, 2] - roof[:, 0]
        roof_area = 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]).sum()
        # RD New's scale factor near Delft is 1 within 1e-4; areas within 0.1 %.
        assert prism.footprint().area == pytest.approx(roof_area, rel=1e-3)


# -- small hand-built files --------------------------------------------------------------
class Builder:
    """A CityJSON document in local metres around ANCHOR_RD."""

    def __init__(self, version="2.0", crs="https://www.opengis.net/def/crs/EPSG/0/7415"):
        self.vertices: list[list[int]] = []
        self.index: dict[tuple, int] = {}
        self.doc = {
            "type": "CityJSON",
            "version": version,
            "transform": {"scale": [SCALE] * 3, "translate": [ANCHOR_RD[0], ANCHOR_RD[1], 0.0]},
            "metadata": {"referenceSystem": crs},
            "CityObjects": {},
            "vertices": self.vertices,
        }

    def v(self, x, y, z) -> int:
        key = (round(x / SCALE), round(y / SCALE), round(z / SCALE))
        if key not in self.index:
            self.index[key] = len(self.vertices)
            self.vertices.append(list(key))
        return self.index[key]

    def extruded(self, rings, z0, z1):
        """Surfaces of a prism: outer ring CCW, holes CW (seen from above), outward."""
        bottom = [[self.v(x, y, z0) for x, y in r] for r in rings]
        top = [[self.v(x, y, z1) for x, y in r] for r in rings]
        surfaces = [[b[::-1] for b in bottom], top]
        for b, t in zip(bottom, top, strict=True):
            for i in range(len(b)):
                j = (i + 1) % len(b)
                surfaces.append([[b[i], b[j], t[j], t[i]]])
        return surfaces

    def add(self, oid, geometry, type_="Building", **extra):
        self.doc["CityObjects"][oid] = {"type": type_, "geometry": geometry, **extra}


def sq(x0, y0, x1, y1, cw=False):
    r = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
    return r[::-1] if cw else r


def solid(surfaces, lod="1"):
    return {"type": "Solid", "lod": lod, "boundaries": [surfaces]}


def read(doc, **kw):
    return read_cityjson(copy.deepcopy(doc), ORIGIN, **kw)


def test_closed_solids_become_meshes_and_open_ones_prisms():
    b = Builder()
    b.add("cube", [solid(b.extruded([sq(0, 0, 10, 10)], 0, 10))])
    donut = b.extruded([sq(30, 0, 50, 20), sq(36, 6, 44, 14, cw=True)], 0, 10)
    b.add("donut", [solid(donut)])
    inward = [[r[::-1] for r in s] for s in b.extruded([sq(60, 0, 70, 10)], 0, 5)]
    b.add("inward", [solid(inward)])
    open_box = b.extruded([sq(80, 0, 90, 10)], 0, 4)[1:]  # no floor
    b.add("open", [{"type": "MultiSurface", "lod": "2", "boundaries": open_box}])
    model = read(b.doc)
    assert model.mesh_labels == ("cube", "donut", "inward")
    vols = [m.volume_m3 for m in model.meshes]
    # ENU distorts lengths by < 1e-4 here (RD scale and the tangent plane).
    assert vols == pytest.approx([1000.0, (400 - 64) * 10.0, 500.0], rel=1e-3)
    assert model.prism_labels == ("open",)
    assert model.prisms[0].zmax_m - model.prisms[0].zmin_m == pytest.approx(4.0, abs=1e-3)
    assert model.prisms[0].footprint().area == pytest.approx(100.0, rel=1e-3)
    assert len(model.warnings) == 1 and "1 of 4 buildings" in model.warnings[0]
    # The donut's hole is free space: a vertical line through it meets nothing.
    obs = Obstruction(City(meshes=model.meshes, prisms=model.prisms))
    hole_c = model.meshes[1].vertices_m[:, :2].mean(axis=0)
    assert obs.length_m((*hole_c, -1.0), (*hole_c, 20.0)) == 0.0
    wall = hole_c + (7.0, 0.0)  # inside the donut's ring
    assert obs.length_m((*wall, -1.0), (*wall, 20.0)) == pytest.approx(10.0, abs=1e-3)


def test_building_parts_are_not_double_counted():
    b = Builder()
    b.add("whole", [solid(b.extruded([sq(0, 0, 20, 10)], 0, 8))], children=["p1", "p2"])
    b.add("p1", [solid(b.extruded([sq(0, 0, 10, 10)], 0, 8))], "BuildingPart", parents=["whole"])
    b.add("p2", [solid(b.extruded([sq(10, 0, 20, 10)], 0, 5))], "BuildingPart",
          parents=["whole"])
    b.add("solo", [solid(b.extruded([sq(40, 0, 50, 10)], 0, 8))], children=["empty"])
    b.add("empty", [], "BuildingPart", parents=["solo"])
    b.add("road", [{"type": "MultiSurface", "lod": "1", "boundaries": [[[b.v(0, 20, 0),
          b.v(10, 20, 0), b.v(10, 30, 0)]]]}], "Road")
    model = read(b.doc)
    assert sorted(model.mesh_labels) == ["p1", "p2", "solo"]
    assert any("without a surface or solid geometry" in w for w in model.warnings)


def test_lod_choice_and_geometry_instances():
    b = Builder(version="1.1", crs="urn:ogc:def:crs:EPSG::7415")
    lod1 = solid(b.extruded([sq(0, 0, 10, 10)], 0, 10), "1")
    lod2 = solid(b.extruded([sq(0, 0, 10, 10)], 0, 12), "2.2")
    b.add("house", [lod1, lod2])
    # A 4 x 4 x 3 m template placed twice, once scaled x2 in z.
    tb = Builder()
    t_surfaces = tb.extruded([sq(0, 0, 4, 4)], 0, 3)
    b.doc["geometry-templates"] = {
        "templates": [{"type": "Solid", "lod": "1", "boundaries": [t_surfaces]}],
        "vertices-templates": [[x * SCALE for x in v] for v in tb.vertices],
    }
    for k, (x, sz) in enumerate(((30.0, 1.0), (40.0, 2.0))):
        b.add(f"kiosk{k}", [{"type": "GeometryInstance", "template": 0,
                             "boundaries": [b.v(x, 0, 0)],
                             "transformationMatrix": [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, sz, 0,
                                                      0, 0, 0, 1]}])
    high = read(b.doc)
    low = read(b.doc, lod="1")
    assert high.meshes[0].bounds_m[5] == pytest.approx(12.0, abs=1e-2)
    assert low.meshes[0].bounds_m[5] == pytest.approx(10.0, abs=1e-2)
    kiosks = [m for lab, m in zip(high.mesh_labels, high.meshes, strict=True)
              if lab.startswith("kiosk")]
    assert [m.volume_m3 for m in kiosks] == pytest.approx([48.0, 96.0], rel=1e-3)


def test_epsg_code_forms():
    assert epsg_code("https://www.opengis.net/def/crs/EPSG/0/7415") == 7415
    assert epsg_code("http://www.opengis.net/def/crs/EPSG/0/28992") == 28992
    assert epsg_code("urn:ogc:def:crs:EPSG::7415") == 7415
    assert epsg_code("urn:ogc:def:crs:EPSG:8.9:7415") == 7415
    assert epsg_code("EPSG:7415") == 7415
    with pytest.raises(ScenarioError, match="referenceSystem"):
        epsg_code("WGS84")


def _good():
    b = Builder()
    b.add("cube", [solid(b.extruded([sq(0, 0, 10, 10)], 0, 10))])
    return b.doc


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda d: d["CityObjects"]["cube"]["geometry"][0]["boundaries"][0][0][0].__setitem__(
            1, 99999), r"CityObjects\['cube'\].geometry\[0\].boundaries.*vertex index 99999"),
        (lambda d: d["CityObjects"]["cube"]["geometry"][0]["boundaries"][0][0][0].__setitem__(
            1, "a"), r"'cube'.*vertex indices"),
        (lambda d: d["CityObjects"]["cube"]["geometry"][0].__setitem__("boundaries", [[7]]),
         r"'cube'"),
        (lambda d: d.__setitem__("version", "1.0"), "unsupported CityJSON version '1.0'"),
        (lambda d: d.__setitem__("type", "GeoJSON"), "not a CityJSON file"),
        (lambda d: d.pop("transform"), "transform"),
        (lambda d: d["transform"].__setitem__("scale", [0, 1, 1]), "transform.scale"),
        (lambda d: d["metadata"].__setitem__("referenceSystem", "local"), "referenceSystem"),
        (lambda d: d["metadata"].__setitem__("referenceSystem", "EPSG:999999"), "EPSG:999999"),
        (lambda d: d.__setitem__("vertices", [[1, 2]]), "vertices"),
        (lambda d: d["CityObjects"]["cube"].__setitem__("children", ["ghost"]),
         "unknown object 'ghost'"),
        (lambda d: d["CityObjects"]["cube"]["geometry"].append(
            {"type": "GeometryInstance", "template": 3, "boundaries": [0],
             "transformationMatrix": [1] * 16}), "no geometry template 3"),
    ],
)
def test_malformed_files_name_the_problem(mutate, match):
    doc = _good()
    mutate(doc)
    with pytest.raises(ScenarioError, match=match):
        read(doc)


def test_file_errors_name_the_spec(tmp_path):
    with pytest.raises(ScenarioError, match=r"buildings\[0\].cityjson: file not found"):
        load_buildings((CityJsonSpec("nope.city.json"),), tmp_path, ORIGIN)
    (tmp_path / "bad.json").write_text("{not json")
    with pytest.raises(ScenarioError, match=r"buildings\[0\].cityjson.*not valid JSON"):
        load_buildings((CityJsonSpec("bad.json"),), tmp_path, ORIGIN)
    doc = _good()
    doc["CityObjects"]["cube"]["geometry"][0]["boundaries"][0][2][0][0] = 12345
    (tmp_path / "broken.json").write_text(json.dumps(doc))
    with pytest.raises(ScenarioError, match=r"buildings\[0\].cityjson: CityObjects\['cube'\]"):
        load_buildings((CityJsonSpec("broken.json"),), tmp_path, ORIGIN)


def test_polygon_with_hole_is_triangulated_in_its_plane():
    """A tilted roof with a skylight hole (non-triangular surfaces) still closes."""
    b = Builder()
    outer = sq(0, 0, 10, 10)
    hole = sq(4, 4, 6, 6, cw=True)
    surfaces = b.extruded([outer, hole], 0, 6)
    # Tilt the roof: replace the top surface by one whose z rises with x.
    surfaces[1] = [[b.v(x, y, 6 + 0.2 * x) for x, y in r] for r in (outer, hole)]
    top = {(x, y): b.v(x, y, 6 + 0.2 * x) for r in (outer, hole) for x, y in r}
    for s in surfaces[2:]:
        ring = s[0]
        for k, vi in enumerate(ring):
            x, y, z = (np.array(b.vertices[vi]) * SCALE)
            if z > 1:
                ring[k] = top[(round(x, 3), round(y, 3))]
    b.add("tilted", [solid(surfaces)])
    model = read(b.doc)
    assert model.mesh_labels == ("tilted",)
    # Volume: (100 - 4) m^2 under a roof whose mean height over the area is 6 + 0.2 * 5.
    assert model.meshes[0].volume_m3 == pytest.approx(96 * 7.0, rel=1e-3)
    assert Polygon(model.meshes[0].footprint().exterior).area == pytest.approx(100, rel=1e-3)


def test_load_city_parses_a_scenario_once_per_file_version(tmp_path, caplog):
    """A harness asks for one scenario's city in several places: one parse, one warning;
    a changed file is parsed again."""
    b = Builder()
    b.add("open", [{"type": "MultiSurface", "lod": "2",
                    "boundaries": b.extruded([sq(0, 0, 10, 10)], 0, 4)[1:]}])
    path = tmp_path / "c.city.json"
    path.write_text(json.dumps(b.doc))
    obj = {"version": 1, "origin": {"lat_deg": ORIGIN.lat_deg, "lon_deg": ORIGIN.lon_deg,
                                    "alt_m": 0.0},
           "buildings": [{"cityjson": "c.city.json"}], "ground": [], "uavs": []}
    scenario = parse_scenario(obj, base_dir=tmp_path)
    with caplog.at_level(logging.WARNING):
        first, again = load_city(scenario), load_city(parse_scenario(obj, base_dir=tmp_path))
    assert first is again and first.n_buildings == 1
    assert sum("prism of its ground footprint" in r.getMessage() for r in caplog.records) == 1
    b.add("cube", [solid(b.extruded([sq(20, 0, 30, 10)], 0, 10))])
    path.write_text(json.dumps(b.doc))
    os.utime(path, ns=(path.stat().st_atime_ns, path.stat().st_mtime_ns + 10**9))
    changed = load_city(scenario)
    assert changed is not first and changed.n_buildings == 2
    path.unlink()
    with pytest.raises(ScenarioError, match=r"buildings\[0\].cityjson: file not found"):
        load_city(scenario)
