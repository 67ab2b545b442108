"""City geometry in local ENU metres, resolved from a scenario's building specs.

Theory of operation. Eq. 6 weighs a link by l_b, the length of the line of sight that
lies inside buildings, so every building must be a closed region of space with a
well-defined inside. Three kinds cover every spec the scenario format accepts:

- a box: an axis-aligned ``[xmin, ymin, zmin, xmax, ymax, zmax]``;
- a `Prism`: a footprint extruded from ``zmin_m`` to ``zmax_m``. The footprint is the
  even-odd interior of all its rings, so a polygon with holes or a multipolygon is one
  prism with several rings (a point is inside when a ray from it crosses the rings an
  odd number of times);
- a `MeshSolid`: a closed, consistently wound triangle mesh (outward normals). Closed
  means that every directed edge (i, j) is matched by an edge (j, i) of some other face,
  so the winding number of the surface is defined everywhere off it; a point is inside
  where that winding number is positive.

`City` holds them in building order: boxes first, then prisms, then meshes. ``labels``,
``footprints()`` and every per-building array of a consumer follow that order.

`load_city` / `load_buildings` read the specs; the file formats have their own modules
(`protocol.mesh_city`, `protocol.geojson_city`, `protocol.cityjson`), imported only when
a scenario uses them, so that parsing a box-only scenario stays cheap.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from functools import cached_property, reduce
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from protocol.errors import ProtocolError, ScenarioError
from protocol.scenario import (
    BoxSpec,
    BuildingSpec,
    CityJsonSpec,
    FootprintSpec,
    GeoJsonSpec,
    MeshSpec,
    Origin,
)

if TYPE_CHECKING:
    from protocol.scenario import Scenario

__all__ = [
    "Prism",
    "MeshSolid",
    "City",
    "open_edge_count",
    "signed_volume_m3",
    "load_buildings",
    "load_city",
]

logger = logging.getLogger(__name__)

# Projected triangles smaller than this are walls seen edge-on, not ground cover.
SLIVER_AREA_M2 = 1e-9


def open_edge_count(faces: np.ndarray) -> int:
    """Unmatched directed edges of a triangle list: 0 exactly when the surface is closed.

    Each face (a, b, c) contributes the directed edges a->b, b->c, c->a. The surface is a
    closed, consistently oriented 2-cycle when, for every vertex pair, the edges i->j and
    j->i occur equally often; the count returned is the sum of the imbalances.
    """
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if len(f) == 0:
        return 0
    e = np.stack([f, np.roll(f, -1, axis=1)], axis=-1).reshape(-1, 2)
    e = e[e[:, 0] != e[:, 1]]
    lo = np.minimum(e[:, 0], e[:, 1])
    hi = np.maximum(e[:, 0], e[:, 1])
    sign = np.where(e[:, 0] < e[:, 1], 1.0, -1.0)
    _, inverse = np.unique(lo * (int(f.max()) + 1) + hi, return_inverse=True)
    balance = np.bincount(inverse.ravel(), weights=sign)
    return int(np.abs(balance).sum())


def signed_volume_m3(vertices_m: np.ndarray, faces: np.ndarray) -> float:
    """Signed volume enclosed by a closed mesh (divergence theorem): sum of det(a, b, c) / 6.

    Positive when the faces are wound counter-clockwise seen from outside. Vertices are
    taken relative to their mean, which keeps the determinants well conditioned far from
    the frame origin.
    """
    v = np.asarray(vertices_m, dtype=float)
    if len(faces) == 0:
        return 0.0
    v = v - v.mean(axis=0)
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def _as_ring(ring: object, where: str) -> np.ndarray:
    r = np.array(ring, dtype=np.float64)
    if r.ndim != 2 or r.shape[1] != 2:
        raise ProtocolError(where, f"expected an array of shape (V, 2), got {r.shape}")
    if len(r) > 3 and np.array_equal(r[0], r[-1]):
        r = r[:-1]  # an explicitly closed ring
    if len(r) < 3:
        raise ProtocolError(where, f"a ring needs at least 3 vertices, got {len(r)}")
    if not np.isfinite(r).all():
        raise ProtocolError(where, "ring coordinates must be finite")
    r.setflags(write=False)
    return r


@dataclass(frozen=True, eq=False)
class Prism:
    """Footprint rings (ENU metres, each (V, 2), implicitly closed) extruded in z.

    The inside is the even-odd interior of all rings times ``(zmin_m, zmax_m)``.
    """

    rings_m: tuple[np.ndarray, ...]
    zmin_m: float
    zmax_m: float

    def __post_init__(self) -> None:
        if len(self.rings_m) == 0:
            raise ProtocolError("Prism.rings_m", "needs at least one ring")
        rings = tuple(_as_ring(r, f"Prism.rings_m[{i}]") for i, r in enumerate(self.rings_m))
        object.__setattr__(self, "rings_m", rings)
        zmin, zmax = float(self.zmin_m), float(self.zmax_m)
        if not (np.isfinite(zmin) and np.isfinite(zmax)):
            raise ProtocolError("Prism.zmin_m", f"heights must be finite, got {zmin}, {zmax}")
        if not zmax > zmin:
            raise ProtocolError("Prism.zmax_m", f"must be > zmin_m ({zmin:g}), got {zmax:g}")
        object.__setattr__(self, "zmin_m", zmin)
        object.__setattr__(self, "zmax_m", zmax)

    @property
    def n_vertices(self) -> int:
        return sum(len(r) for r in self.rings_m)

    @cached_property
    def bounds_m(self) -> np.ndarray:
        """[xmin, ymin, zmin, xmax, ymax, zmax]."""
        xy = np.concatenate(self.rings_m)
        lo, hi = xy.min(axis=0), xy.max(axis=0)
        return np.array([lo[0], lo[1], self.zmin_m, hi[0], hi[1], self.zmax_m])

    def footprint(self):
        """The even-odd region of the rings as a shapely geometry (XOR of the rings)."""
        import shapely
        from shapely.geometry import Polygon

        polys = [shapely.make_valid(Polygon(r)) for r in self.rings_m]
        return reduce(lambda p, q: p.symmetric_difference(q), polys)


@dataclass(frozen=True, eq=False)
class MeshSolid:
    """A closed triangle mesh in ENU metres with outward normals (positive volume)."""

    vertices_m: np.ndarray
    faces: np.ndarray

    def __post_init__(self) -> None:
        v = np.array(self.vertices_m, dtype=np.float64)
        f = np.array(self.faces)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4:
            raise ProtocolError("MeshSolid.vertices_m", f"expected (V >= 4, 3), got {v.shape}")
        if not np.isfinite(v).all():
            raise ProtocolError("MeshSolid.vertices_m", "coordinates must be finite")
        if f.ndim != 2 or f.shape[1] != 3 or len(f) < 4 or not np.issubdtype(f.dtype, np.integer):
            raise ProtocolError(
                "MeshSolid.faces",
                f"expected integers of shape (F >= 4, 3), got {f.shape} {f.dtype}",
            )
        f = f.astype(np.int64)
        if f.min() < 0 or f.max() >= len(v):
            raise ProtocolError(
                "MeshSolid.faces", f"vertex index out of range [0, {len(v)}): {f.min()}..{f.max()}"
            )
        n_open = open_edge_count(f)
        if n_open:
            raise ProtocolError("MeshSolid.faces", f"surface is not closed ({n_open} open edges)")
        volume = signed_volume_m3(v, f)
        if not volume > 0:
            raise ProtocolError(
                "MeshSolid.faces",
                f"signed volume must be > 0 (outward normals), got {volume:g} m^3",
            )
        v.setflags(write=False)
        f.setflags(write=False)
        object.__setattr__(self, "vertices_m", v)
        object.__setattr__(self, "faces", f)

    @cached_property
    def bounds_m(self) -> np.ndarray:
        return np.concatenate([self.vertices_m.min(axis=0), self.vertices_m.max(axis=0)])

    @property
    def volume_m3(self) -> float:
        return signed_volume_m3(self.vertices_m, self.faces)

    def footprint(self):
        """Union of the faces projected on the ground (edge-on walls dropped)."""
        return triangles_footprint(self.vertices_m, self.faces)


def triangles_footprint(vertices_m: np.ndarray, faces: np.ndarray):
    """shapely union of the xy projections of triangles, without zero-area slivers."""
    import shapely

    tri = np.asarray(vertices_m, dtype=float)[np.asarray(faces)][:, :, :2]
    d1, d2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    area = 0.5 * np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
    tri = tri[area > SLIVER_AREA_M2]
    polys = shapely.polygons(np.concatenate([tri, tri[:, :1]], axis=1))
    return shapely.union_all(polys)


def _empty_boxes() -> np.ndarray:
    return np.zeros((0, 6))


@dataclass(frozen=True, eq=False)
class City:
    """All buildings of a scenario in ENU metres, in building order boxes, prisms, meshes."""

    boxes_m: np.ndarray = field(default_factory=_empty_boxes)
    prisms: tuple[Prism, ...] = ()
    meshes: tuple[MeshSolid, ...] = ()
    # One label per building in building order; empty means "box[i]", "prism[j]", ...
    labels: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        boxes = np.array(self.boxes_m, dtype=np.float64).reshape(-1, 6)
        if not np.isfinite(boxes).all():
            raise ProtocolError("City.boxes_m", "box bounds must be finite")
        thin = np.nonzero(~(boxes[:, 3:] > boxes[:, :3]).all(axis=1))[0]
        if len(thin):
            raise ProtocolError(
                f"City.boxes_m[{thin[0]}]", f"max must be > min on every axis, got {boxes[thin[0]]}"
            )
        boxes.setflags(write=False)
        object.__setattr__(self, "boxes_m", boxes)
        object.__setattr__(self, "prisms", tuple(self.prisms))
        object.__setattr__(self, "meshes", tuple(self.meshes))
        for name, items, cls in (
            ("prisms", self.prisms, Prism),
            ("meshes", self.meshes, MeshSolid),
        ):
            for i, item in enumerate(items):
                if not isinstance(item, cls):
                    raise ProtocolError(f"City.{name}[{i}]", f"expected a {cls.__name__}")
        labels = tuple(self.labels)
        if not labels:
            labels = (
                tuple(f"box[{i}]" for i in range(len(boxes)))
                + tuple(f"prism[{i}]" for i in range(len(self.prisms)))
                + tuple(f"mesh[{i}]" for i in range(len(self.meshes)))
            )
        if len(labels) != self.n_buildings:
            raise ProtocolError(
                "City.labels",
                f"need one label per building ({self.n_buildings}), got {len(labels)}",
            )
        object.__setattr__(self, "labels", labels)
        object.__setattr__(self, "warnings", tuple(self.warnings))

    @property
    def n_buildings(self) -> int:
        return len(self.boxes_m) + len(self.prisms) + len(self.meshes)

    @cached_property
    def building_bounds_m(self) -> np.ndarray:
        """(n_buildings, 6) bounding boxes [xmin, ymin, zmin, xmax, ymax, zmax], building order."""
        parts = [self.boxes_m]
        parts += [p.bounds_m[None] for p in self.prisms]
        parts += [m.bounds_m[None] for m in self.meshes]
        out = np.concatenate(parts).reshape(-1, 6)
        out.setflags(write=False)
        return out

    @cached_property
    def bounds_m(self) -> np.ndarray:
        """Bounds of the whole city, [xmin, ymin, zmin, xmax, ymax, zmax]; zeros when empty."""
        bb = self.building_bounds_m
        if len(bb) == 0:
            return np.zeros(6)
        return np.concatenate([bb[:, :3].min(axis=0), bb[:, 3:].max(axis=0)])

    def footprints(self) -> list:
        """One shapely geometry per building, in building order (boxes, prisms, meshes)."""
        from shapely.geometry import box

        out: list = [box(b[0], b[1], b[3], b[4]) for b in self.boxes_m]
        out += [p.footprint() for p in self.prisms]
        out += [m.footprint() for m in self.meshes]
        return out


def _resolve(base_dir: Path, name: str, where: str) -> Path:
    path = Path(name)
    if not path.is_absolute():
        path = base_dir / path
    if not path.is_file():
        raise ScenarioError(where, f"file not found: {path}")
    return path


def load_buildings(
    specs: tuple[BuildingSpec, ...] | list[BuildingSpec],
    base_dir: Path | str,
    origin: Origin,
) -> City:
    """Resolve building specs into a `City`; file paths are relative to ``base_dir``.

    Errors are `ScenarioError`s naming the spec (``buildings[2].mesh``) and the problem.
    """
    base = Path(base_dir)
    boxes: list[tuple[float, ...]] = []
    box_labels: list[str] = []
    prisms: list[Prism] = []
    prism_labels: list[str] = []
    meshes: list[MeshSolid] = []
    mesh_labels: list[str] = []
    warnings: list[str] = []
    for i, spec in enumerate(specs):
        where = f"buildings[{i}]"
        if isinstance(spec, BoxSpec):
            boxes.append(tuple(spec.box_m))
            box_labels.append(where)
        elif isinstance(spec, FootprintSpec):
            try:
                prism = Prism(
                    (np.asarray(spec.footprint_m),), spec.base_m, spec.base_m + spec.height_m
                )
            except ProtocolError as exc:
                raise ScenarioError(f"{where}.footprint", exc.message) from None
            prisms.append(prism)
            prism_labels.append(where)
        elif isinstance(spec, MeshSpec):
            from protocol.mesh_city import load_mesh_solid

            path = _resolve(base, spec.path, f"{where}.mesh")
            meshes.append(load_mesh_solid(path, f"{where}.mesh"))
            mesh_labels.append(where)
        elif isinstance(spec, GeoJsonSpec):
            from protocol.geojson_city import load_geojson

            path = _resolve(base, spec.path, f"{where}.geojson")
            for label, prism in load_geojson(
                path,
                origin,
                height_property=spec.height_property,
                default_height_m=spec.default_height_m,
                where=f"{where}.geojson",
            ):
                prisms.append(prism)
                prism_labels.append(label)
        elif isinstance(spec, CityJsonSpec):
            from protocol.cityjson import load_cityjson

            model = load_cityjson(
                _resolve(base, spec.path, f"{where}.cityjson"), origin, where=f"{where}.cityjson"
            )
            prisms.extend(model.prisms)
            prism_labels.extend(model.prism_labels)
            meshes.extend(model.meshes)
            mesh_labels.extend(model.mesh_labels)
            warnings.extend(f"{where}.cityjson: {w}" for w in model.warnings)
        else:
            raise ScenarioError(where, f"unknown building spec {type(spec).__name__}")
    for w in warnings:
        logger.warning("%s", w)
    return City(
        boxes_m=np.array(boxes, dtype=np.float64).reshape(-1, 6),
        prisms=tuple(prisms),
        meshes=tuple(meshes),
        labels=tuple(box_labels + prism_labels + mesh_labels),
        warnings=tuple(warnings),
    )


# Cities already loaded in this process, by `_city_key`. A harness needs the city of one
# scenario in several places (traffic roads, obstruction, plots); a real city model is
# then parsed once and its warning logged once. A `City` is immutable, so sharing is safe.
_CITIES: dict[tuple, City] = {}
_CITIES_MAX = 8


def _city_key(scenario: Scenario) -> tuple | None:
    """The geometry's identity: the specs, the origin, and the version (size, mtime) of
    every file they read; None when a file is missing (load_buildings names it)."""
    base = Path(scenario.base_dir)
    files = []
    for spec in scenario.buildings:
        name = getattr(spec, "path", None)
        if name is None:
            continue
        path = Path(name) if Path(name).is_absolute() else base / name
        try:
            st = path.stat()
        except OSError:
            return None
        files.append((str(path.resolve()), st.st_size, st.st_mtime_ns))
    key = (tuple(scenario.buildings), str(base.resolve()), scenario.origin, tuple(files))
    try:
        hash(key)
    except TypeError:
        return None
    return key


def load_city(scenario: Scenario) -> City:
    """The geometry of ``scenario.buildings``, files read relative to ``scenario.base_dir``.

    Loaded once per process for the same specs, origin and file versions (`_CITIES`).
    """
    key = _city_key(scenario)
    if key is None:
        return load_buildings(scenario.buildings, scenario.base_dir, scenario.origin)
    city = _CITIES.get(key)
    if city is None:
        city = load_buildings(scenario.buildings, scenario.base_dir, scenario.origin)
        if len(_CITIES) >= _CITIES_MAX:
            _CITIES.clear()
        _CITIES[key] = city
    return city
