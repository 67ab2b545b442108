"""Scenario file, format version 1 (JSON). See docs/SCENARIO.md.

A scenario fixes everything a mission needs: the local ENU frame (``origin``), the
radio (Table 1), the city (``buildings``), the ground vehicles and UAVs with their
start states, the communication requirement (P_d or W_d, Eq. 12), and optional
fleet / planner / traffic / SITL parameter sets (Table 2 defaults).

`parse_scenario` validates a decoded JSON object; `load_scenario` reads a file.
Building entries stay *specifications* here (a box, a footprint, a file path);
`protocol.buildings.load_city` turns them into geometry, reading the referenced
files relative to the scenario's directory.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

from protocol.airspace import Airspace, Separation
from protocol.errors import ProtocolError, ScenarioError, fmt_value
from protocol.fields import Fields, join_path, params_from_mapping
from protocol.params import FleetParams, PlannerParams, RadioParams, SitlParams, TrafficParams

__all__ = [
    "FORMAT_VERSION",
    "Origin",
    "BoxSpec",
    "FootprintSpec",
    "MeshSpec",
    "GeoJsonSpec",
    "CityJsonSpec",
    "BuildingSpec",
    "GroundSpec",
    "UavSpec",
    "Scenario",
    "parse_scenario",
    "load_scenario",
    "scenario_to_json",
    "airspace_to_json",
]

FORMAT_VERSION = 1


@dataclass(frozen=True)
class Origin:
    """WGS84 origin of the local ENU frame (x east, y north, z up, metres)."""

    lat_deg: float
    lon_deg: float
    alt_m: float = 0.0


@dataclass(frozen=True)
class BoxSpec:
    """Axis-aligned box ``[xmin, ymin, zmin, xmax, ymax, zmax]`` in ENU metres."""

    box_m: tuple[float, float, float, float, float, float]


@dataclass(frozen=True)
class FootprintSpec:
    """A simple polygon (ENU metres) extruded from ``base_m`` to ``base_m + height_m``."""

    footprint_m: tuple[tuple[float, float], ...]
    height_m: float
    base_m: float = 0.0


@dataclass(frozen=True)
class MeshSpec:
    """A watertight mesh file that trimesh loads, in ENU metres."""

    path: str


@dataclass(frozen=True)
class GeoJsonSpec:
    """Building footprints (WGS84 lon/lat) with a height property."""

    path: str
    height_property: str = "height"
    default_height_m: float | None = None  # used where the property is missing


@dataclass(frozen=True)
class CityJsonSpec:
    """A CityJSON 1.1 / 2.0 city model; every Building and BuildingPart."""

    path: str


BuildingSpec = BoxSpec | FootprintSpec | MeshSpec | GeoJsonSpec | CityJsonSpec


@dataclass(frozen=True)
class GroundSpec:
    id: str
    position_m: tuple[float, float, float]
    # Optional route: the vehicle drives these points in order instead of a random
    # route on the road graph.
    waypoints_m: tuple[tuple[float, float], ...] = ()


@dataclass(frozen=True)
class UavSpec:
    id: int  # also the MAVLink system id
    position_m: tuple[float, float, float]
    heading_rad: float = 0.0  # ENU heading: 0 = east, pi/2 = north (Eq. 18's psi)


@dataclass(frozen=True)
class Scenario:
    origin: Origin
    radio: RadioParams
    buildings: tuple[BuildingSpec, ...]
    ground: tuple[GroundSpec, ...]
    uavs: tuple[UavSpec, ...]
    desired_weight: float  # W_d = -ln(P_d), Eq. 12
    fleet: FleetParams = field(default_factory=FleetParams)
    planner: PlannerParams = field(default_factory=PlannerParams)
    traffic: TrafficParams = field(default_factory=TrafficParams)
    sitl: SitlParams = field(default_factory=SitlParams)
    name: str = ""
    # Horizontal area of interest [xmin, ymin, xmax, ymax]; None = derived from content.
    area_m: tuple[float, float, float, float] | None = None
    # Keep-in, altitude band, no-fly zones and separation (protocol.airspace); None = the
    # paper's unconstrained setting.
    airspace: Airspace | None = None
    base_dir: Path = Path(".")  # where relative building paths are resolved
    source: str = "<memory>"  # file name, for messages

    def uav(self, uav_id: int) -> UavSpec:
        for u in self.uavs:
            if u.id == uav_id:
                return u
        raise ScenarioError("uavs", f"no UAV with id {uav_id} (have {[u.id for u in self.uavs]})")

    @property
    def desired_probability(self) -> float:
        return math.exp(-self.desired_weight)


def _box(f: Fields, i: int) -> BoxSpec:
    b = f.vector("box", 6)
    names = ("x", "y", "z")
    for a in range(3):
        if not b[a + 3] > b[a]:
            f.fail("box", f"{names[a]}max ({b[a + 3]:g}) must be > {names[a]}min ({b[a]:g})")
    return BoxSpec(b)  # type: ignore[arg-type]


def _footprint(f: Fields) -> FootprintSpec:
    from shapely.geometry import Polygon
    from shapely.validation import explain_validity

    pts = f.array("footprint", min_len=3)
    sub = Fields({}, join_path(f.path, "footprint"), f.error)
    ring = tuple(tuple(sub.check_vector(p, k, 2)) for k, p in enumerate(pts))
    if len(ring) > 3 and ring[0] == ring[-1]:
        ring = ring[:-1]  # accept an explicitly closed ring
    if len(ring) < 3:
        f.fail("footprint", "needs at least 3 distinct vertices")
    poly = Polygon(ring)
    if not poly.is_valid or poly.area <= 0:
        f.fail("footprint", f"not a simple polygon: {explain_validity(poly)}")
    height = f.number("height_m")
    if height <= 0:
        f.fail("height_m", f"must be > 0, got {fmt_value(height)}")
    base = f.number("base_m", 0.0)
    return FootprintSpec(ring, height, base)  # type: ignore[arg-type]


def _ring(raw: object, path: str) -> tuple[tuple[float, float], ...]:
    if not isinstance(raw, list) or len(raw) < 3:
        raise ScenarioError(path, f"expected a polygon: a list of at least 3 [x, y] "
                                  f"vertices, got {fmt_value(raw)}")
    sub = Fields({}, path, ScenarioError)
    ring = tuple(tuple(sub.check_vector(p, k, 2)) for k, p in enumerate(raw))
    if len(ring) > 3 and ring[0] == ring[-1]:
        ring = ring[:-1]  # accept an explicitly closed ring
    return ring  # type: ignore[return-value]


def _airspace(f: Fields) -> Airspace:
    keep_in = _ring(f.raw("keep_in_m"), join_path(f.path, "keep_in_m")) \
        if f.has("keep_in_m") else None
    band = None
    if f.has("altitude_band_m"):
        band = f.vector("altitude_band_m", 2)
        if not band[0] < band[1]:
            f.fail("altitude_band_m", f"expected [min, max] with min < max, got "
                                      f"[{band[0]:g}, {band[1]:g}]")
    zones = tuple(_ring(z, f"{join_path(f.path, 'no_fly_m')}[{i}]")
                  for i, z in enumerate(f.array("no_fly_m", [])))
    sep = Separation()
    s = f.obj_at("separation", None)
    if s is not None:
        try:
            sep = Separation(s.number("horizontal_m", sep.horizontal_m),
                             s.number("vertical_m", sep.vertical_m))
        except ProtocolError as exc:
            s.fail(exc.path, exc.message)
        s.done()
    f.done()
    try:
        return Airspace(keep_in, band, zones, sep)  # type: ignore[arg-type]
    except ProtocolError as exc:
        f.fail(exc.path, exc.message)


def _check_uavs_in_airspace(airspace: Airspace, uavs: list[UavSpec]) -> None:
    """A UAV must start inside the area, and separated from every other UAV."""
    for i, u in enumerate(uavs):
        why = airspace.area_violation(u.position_m)
        if why:
            raise ScenarioError(f"uavs[{i}].position_m",
                                f"UAV {u.id} starts at {list(u.position_m)}: {why}")
    sep = airspace.separation
    for i, a in enumerate(uavs):
        for b in uavs[:i]:
            dh = math.hypot(a.position_m[0] - b.position_m[0], a.position_m[1] - b.position_m[1])
            dv = abs(a.position_m[2] - b.position_m[2])
            if dh < sep.horizontal_m and dv < sep.vertical_m:
                raise ScenarioError(
                    f"uavs[{i}].position_m",
                    f"UAV {a.id} starts {dh:.1f} m from UAV {b.id} horizontally and {dv:.1f} m "
                    f"vertically: closer than airspace.separation ({sep.horizontal_m:g} m / "
                    f"{sep.vertical_m:g} m)")


def _path(f: Fields, key: str) -> str:
    p = f.string(key)
    if not p.strip():
        f.fail(key, "empty path")
    return p


def _building(item: object, path: str) -> BuildingSpec:
    f = Fields(item, path, ScenarioError)
    kinds = [k for k in ("box", "footprint", "mesh", "geojson", "cityjson") if f.has(k)]
    if len(kinds) != 1:
        raise ScenarioError(
            path,
            "expected exactly one of box, footprint, mesh, geojson, cityjson; "
            f"got {kinds or sorted(f.obj)}",
        )
    kind = kinds[0]
    spec: BuildingSpec
    if kind == "box":
        spec = _box(f, 0)
    elif kind == "footprint":
        spec = _footprint(f)
    elif kind == "mesh":
        spec = MeshSpec(_path(f, "mesh"))
    elif kind == "geojson":
        spec = GeoJsonSpec(
            _path(f, "geojson"),
            f.string("height_property", "height"),
            f.number("default_height_m", None, positive=True),
        )
    else:
        spec = CityJsonSpec(_path(f, "cityjson"))
    f.done()
    return spec


def parse_scenario(
    obj: object, *, base_dir: Path | str = ".", source: str = "<memory>"
) -> Scenario:
    """Validate a decoded JSON scenario. Raises `ScenarioError` naming the field path."""
    f = Fields(obj, "", ScenarioError)
    version = f.raw("version")
    if version != FORMAT_VERSION or isinstance(version, bool):
        f.fail("version", f"unsupported format version {fmt_value(version)}; expected 1")

    o = f.obj_at("origin")
    assert o is not None
    origin = Origin(
        o.number("lat_deg", min=-90.0, max=90.0),
        o.number("lon_deg", min=-180.0, max=180.0),
        o.number("alt_m", 0.0),
    )
    o.done()

    def params(key: str, cls):
        if not f.has(key):
            return cls()
        return params_from_mapping(cls, f.raw(key), key, ScenarioError)

    radio = params("radio", RadioParams)
    fleet = params("fleet", FleetParams)
    planner = params("planner", PlannerParams)
    traffic = params("traffic", TrafficParams)
    sitl = params("sitl", SitlParams)

    buildings = tuple(
        _building(item, f"buildings[{i}]") for i, item in enumerate(f.array("buildings", []))
    )

    ground: list[GroundSpec] = []
    seen_g: set[str] = set()
    for i, item in enumerate(f.array("ground", [])):
        g = Fields(item, f"ground[{i}]", ScenarioError)
        gid = g.string("id")
        if not gid or "/" in gid or any(c in gid for c in "*$?#"):
            g.fail("id", f"must be a non-empty name without '/', '*', '$', '?', '#'; got {gid!r}")
        if gid in seen_g:
            g.fail("id", f"duplicate ground id {gid!r}")
        seen_g.add(gid)
        pos = g.vector("position_m", 3)
        wps_raw = g.array("waypoints_m", [])
        wsub = Fields({}, join_path(g.path, "waypoints_m"), ScenarioError)
        wps = tuple(tuple(wsub.check_vector(p, k, 2)) for k, p in enumerate(wps_raw))
        g.done()
        ground.append(GroundSpec(gid, pos, wps))  # type: ignore[arg-type]

    uavs: list[UavSpec] = []
    seen_u: set[int] = set()
    for i, item in enumerate(f.array("uavs", [])):
        u = Fields(item, f"uavs[{i}]", ScenarioError)
        uid = u.integer("id", min=1, max=255)
        if uid in seen_u:
            u.fail("id", f"duplicate UAV id {uid}")
        seen_u.add(uid)
        pos = u.vector("position_m", 3)
        heading = u.number("heading_rad", 0.0)
        u.done()
        uavs.append(UavSpec(uid, pos, heading))  # type: ignore[arg-type]

    has_p, has_w = f.has("desired_probability"), f.has("desired_weight")
    if has_p and has_w:
        f.fail("desired_weight", "give desired_probability or desired_weight, not both")
    if has_p:
        p_d = f.number("desired_probability")
        if not 0.0 < p_d <= 1.0:
            f.fail("desired_probability", f"must be in (0, 1], got {fmt_value(p_d)}")
        w_d = -math.log(p_d)  # Eq. 12
    else:
        w_d = f.number("desired_weight", 20.0, min=0.0)  # Sec. 5.1.1 uses W_d = 20

    area = None
    if f.has("area_m"):
        area = f.vector("area_m", 4)
        if not (area[2] > area[0] and area[3] > area[1]):
            f.fail("area_m", f"expected [xmin, ymin, xmax, ymax] with max > min, got {area}")
    airspace = None
    a = f.obj_at("airspace", None)
    if a is not None:
        airspace = _airspace(a)
        _check_uavs_in_airspace(airspace, uavs)
    name = f.string("name", "")
    f.raw("description", None)  # free text, ignored
    f.done()
    return Scenario(
        origin=origin,
        radio=radio,
        buildings=buildings,
        ground=tuple(ground),
        uavs=tuple(uavs),
        desired_weight=w_d,
        fleet=fleet,
        planner=planner,
        traffic=traffic,
        sitl=sitl,
        name=name,
        area_m=area,  # type: ignore[arg-type]
        airspace=airspace,
        base_dir=Path(base_dir),
        source=source,
    )


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file. Errors are prefixed with the file name."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(str(p), f"cannot read scenario file: {exc.strerror}") from None
    try:
        obj = json.loads(text)
    except json.JSONDecodeError as exc:
        raise ScenarioError(
            str(p), f"invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}"
        ) from None
    try:
        return parse_scenario(obj, base_dir=p.resolve().parent, source=str(p))
    except ScenarioError as exc:
        raise ScenarioError(f"{p}: {exc.path}", exc.message) from None


def _params_json(obj) -> dict:
    from dataclasses import asdict

    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(obj).items()}


def scenario_to_json(s: Scenario) -> dict:
    """The JSON object for ``s`` (format version 1); parse_scenario inverts it."""
    buildings: list[dict] = []
    for b in s.buildings:
        if isinstance(b, BoxSpec):
            buildings.append({"box": list(b.box_m)})
        elif isinstance(b, FootprintSpec):
            buildings.append(
                {"footprint": [list(p) for p in b.footprint_m], "height_m": b.height_m,
                 "base_m": b.base_m}
            )
        elif isinstance(b, MeshSpec):
            buildings.append({"mesh": b.path})
        elif isinstance(b, GeoJsonSpec):
            d: dict = {"geojson": b.path, "height_property": b.height_property}
            if b.default_height_m is not None:
                d["default_height_m"] = b.default_height_m
            buildings.append(d)
        else:
            buildings.append({"cityjson": b.path})
    out: dict = {
        "version": FORMAT_VERSION,
        "name": s.name,
        "origin": {"lat_deg": s.origin.lat_deg, "lon_deg": s.origin.lon_deg,
                   "alt_m": s.origin.alt_m},
        "radio": _params_json(s.radio),
        "desired_weight": s.desired_weight,
        "buildings": buildings,
        "ground": [
            {"id": g.id, "position_m": list(g.position_m)}
            | ({"waypoints_m": [list(w) for w in g.waypoints_m]} if g.waypoints_m else {})
            for g in s.ground
        ],
        "uavs": [
            {"id": u.id, "position_m": list(u.position_m), "heading_rad": u.heading_rad}
            for u in s.uavs
        ],
        "fleet": _params_json(s.fleet),
        "planner": _params_json(s.planner),
        "traffic": _params_json(s.traffic),
        "sitl": _params_json(s.sitl),
    }
    if s.area_m is not None:
        out["area_m"] = list(s.area_m)
    if s.airspace is not None:
        out["airspace"] = airspace_to_json(s.airspace)
    return out


def airspace_to_json(a: Airspace) -> dict:
    """The scenario's ``airspace`` object for ``a``; `_airspace` inverts it."""
    out: dict = {}
    if a.keep_in_m is not None:
        out["keep_in_m"] = [list(p) for p in a.keep_in_m]
    if a.altitude_band_m is not None:
        out["altitude_band_m"] = list(a.altitude_band_m)
    out["no_fly_m"] = [[list(p) for p in ring] for ring in a.no_fly_m]
    out["separation"] = {"horizontal_m": a.separation.horizontal_m,
                         "vertical_m": a.separation.vertical_m}
    return out
