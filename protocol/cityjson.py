"""CityJSON 1.1 / 2.0 city models: every Building and BuildingPart as a building.

Theory of operation.

- Vertices are integers scaled by ``transform`` (x = i * scale + translate) in the
  projected CRS named by ``metadata.referenceSystem`` (an EPSG URL or URN). The
  horizontal part of that CRS (for EPSG:7415, RD New + NAP: RD New) is taken to WGS84
  with pyproj, heights are kept as metres in the file's vertical datum, and the points
  go to the local ENU frame through the scenario origin, whose ``alt_m`` is read in that
  same vertical datum (so ground at NAP 0 m is z = 0 for an origin at alt_m = 0).
- Which objects: a Building or BuildingPart contributes its own geometry only when none
  of its descendant BuildingParts has geometry. A building split into parts thus counts
  once, as its parts; a Building whose parts have no geometry counts as itself.
- Which geometry: Solid, MultiSolid, CompositeSolid, MultiSurface or CompositeSurface
  (also through a GeometryInstance), of the highest LOD the object has, or of the LOD
  asked for.
- Surfaces are triangulated (a polygon with holes by shapely's constrained Delaunay
  triangulation in its own plane, Newell's normal) keeping the ring orientation. When
  every shell is then a closed surface (`protocol.buildings.open_edge_count` is 0) the
  object is a `MeshSolid` (outer shells turned outward, inner shells inward). Otherwise,
  the usual case for LOD1/LOD2 data with T-junctions, it becomes the prism of its ground
  footprint, the union of its triangles projected on the ground (shapely, zero-area
  walls dropped), from its lowest to its highest point, which contains the solid; one
  warning says how many buildings were modelled so.
"""

from __future__ import annotations

import json
import logging
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from protocol.buildings import SLIVER_AREA_M2, MeshSolid, Prism, open_edge_count, signed_volume_m3
from protocol.errors import ScenarioError, fmt_value
from protocol.geodesy import enu_from_geodetic
from protocol.mesh_city import merge_vertices, orient_components
from protocol.scenario import Origin

__all__ = ["SUPPORTED_VERSIONS", "CityModel", "epsg_code", "read_cityjson", "load_cityjson"]

logger = logging.getLogger(__name__)

SUPPORTED_VERSIONS = ("1.1", "2.0")
BUILDING_TYPES = ("Building", "BuildingPart")
SOLID_TYPES = ("Solid",)
MULTI_SOLID_TYPES = ("MultiSolid", "CompositeSolid")
SURFACE_TYPES = ("MultiSurface", "CompositeSurface")
VOLUME_TYPES = SOLID_TYPES + MULTI_SOLID_TYPES + SURFACE_TYPES

# A ring is a list of vertex indices, a surface a list of rings (outer first), a shell a
# list of surfaces. Each shell carries its role: +1 outer (outward), -1 inner (cavity),
# 0 an open collection of surfaces (MultiSurface), oriented by its own volume.
Ring = list[int]
Surface = list[Ring]


@dataclass(frozen=True)
class CityModel:
    """The buildings of one CityJSON file, in ENU metres."""

    prisms: tuple[Prism, ...]
    prism_labels: tuple[str, ...]
    meshes: tuple[MeshSolid, ...]
    mesh_labels: tuple[str, ...]
    warnings: tuple[str, ...]
    n_prism_fallback: int  # closed-solid geometry that had to become a footprint prism

    @property
    def n_buildings(self) -> int:
        return len(self.prisms) + len(self.meshes)


def epsg_code(reference_system: object, where: str = "metadata.referenceSystem") -> int:
    """EPSG code of ``https://www.opengis.net/def/crs/EPSG/0/7415``, ``urn:ogc:def:crs:EPSG::7415``
    or ``EPSG:7415``."""
    if isinstance(reference_system, str):
        m = re.search(
            r"(?:/EPSG/\d+/|EPSG:[\d.]*:|^EPSG:)(\d+)\s*$", reference_system.strip(), re.IGNORECASE
        )
        if m:
            return int(m.group(1))
    raise ScenarioError(
        where, f"expected an EPSG CRS such as 'https://www.opengis.net/def/crs/EPSG/0/7415', "
        f"got {fmt_value(reference_system)}"
    )


def _horizontal_crs(epsg: int, where: str):
    from pyproj import CRS
    from pyproj.exceptions import CRSError

    try:
        crs = CRS.from_epsg(epsg)
    except CRSError as exc:
        raise ScenarioError(where, f"unknown CRS EPSG:{epsg}: {exc}") from None
    if crs.is_compound:
        crs = crs.sub_crs_list[0]
    if crs.is_geocentric:
        raise ScenarioError(where, f"EPSG:{epsg} is geocentric; expected a projected CRS")
    return crs


def _enu(xyz: np.ndarray, epsg: int, origin: Origin, where: str) -> np.ndarray:
    """CRS coordinates (N, 3) -> ENU metres through WGS84 lon/lat (heights kept)."""
    from pyproj import CRS, Transformer

    horizontal = _horizontal_crs(epsg, where)
    to_wgs84 = Transformer.from_crs(horizontal, CRS.from_epsg(4326), always_xy=True)
    lon, lat = to_wgs84.transform(xyz[:, 0], xyz[:, 1])
    lon, lat = np.asarray(lon), np.asarray(lat)
    if not (np.isfinite(lon).all() and np.isfinite(lat).all()):
        raise ScenarioError(where, f"coordinates outside the area of EPSG:{epsg}")
    e, n, u = enu_from_geodetic(lat, lon, xyz[:, 2], origin)
    return np.column_stack([e, n, u])


def _is_index(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


class _Reader:
    """Walks one decoded CityJSON object; every error names the object and geometry."""

    def __init__(self, obj: object, origin: Origin, where: str, lod: str | None) -> None:
        self.where = where
        self.lod = lod
        if not isinstance(obj, dict) or obj.get("type") != "CityJSON":
            raise ScenarioError(where, "not a CityJSON file (expected \"type\": \"CityJSON\")")
        version = obj.get("version")
        major_minor = ".".join(version.split(".")[:2]) if isinstance(version, str) else None
        if major_minor not in SUPPORTED_VERSIONS:
            raise ScenarioError(
                f"{where}: version",
                f"unsupported CityJSON version {fmt_value(version)}; supported: "
                f"{', '.join(SUPPORTED_VERSIONS)}",
            )
        self.objects = obj.get("CityObjects")
        if not isinstance(self.objects, dict):
            raise ScenarioError(f"{where}: CityObjects", "expected an object of city objects")
        self.xyz_crs = self._vertices(obj.get("vertices"), obj.get("transform"), "vertices")
        meta = obj.get("metadata")
        ref = meta.get("referenceSystem") if isinstance(meta, dict) else None
        self.epsg = epsg_code(ref, f"{where}: metadata.referenceSystem")
        self.origin = origin
        self.enu = self.xyz_crs
        if len(self.xyz_crs):
            self.enu = _enu(self.xyz_crs, self.epsg, origin, where)
        templates = obj.get("geometry-templates")
        self.templates: list = []
        self.template_xyz = np.zeros((0, 3))
        if templates is not None:
            if not isinstance(templates, dict) or not isinstance(templates.get("templates"), list):
                raise ScenarioError(f"{where}: geometry-templates", "expected {templates, ...}")
            self.templates = templates["templates"]
            tv = np.array(templates.get("vertices-templates", []), dtype=object)
            try:
                self.template_xyz = np.asarray(tv, dtype=np.float64).reshape(-1, 3)
            except (TypeError, ValueError):
                raise ScenarioError(
                    f"{where}: geometry-templates.vertices-templates", "expected [x, y, z] numbers"
                ) from None

    def _vertices(self, vertices: object, transform: object, key: str) -> np.ndarray:
        where = f"{self.where}: {key}"
        if not isinstance(vertices, list):
            raise ScenarioError(where, "expected a list of [x, y, z] integers")
        try:
            v = np.array(vertices, dtype=np.float64)
        except (TypeError, ValueError):
            raise ScenarioError(where, "expected a list of [x, y, z] integers") from None
        if len(vertices) == 0:
            v = np.zeros((0, 3))
        if v.ndim != 2 or v.shape[1] != 3 or not np.isfinite(v).all():
            raise ScenarioError(
                where, f"expected a list of [x, y, z] integers, got shape {v.shape}"
            )
        if not isinstance(transform, dict):
            raise ScenarioError(f"{self.where}: transform", "missing (required since CityJSON 1.1)")
        scale, translate = transform.get("scale"), transform.get("translate")
        for name, vec in (("scale", scale), ("translate", translate)):
            if not (
                isinstance(vec, list)
                and len(vec) == 3
                and all(isinstance(c, int | float) and not isinstance(c, bool) for c in vec)
                and all(math.isfinite(c) for c in vec)
            ):
                raise ScenarioError(
                    f"{self.where}: transform.{name}", f"expected 3 numbers, got {fmt_value(vec)}"
                )
        if not all(c > 0 for c in scale):
            raise ScenarioError(f"{self.where}: transform.scale", f"must be > 0, got {scale}")
        return v * np.array(scale) + np.array(translate)

    # -- selection -----------------------------------------------------------------
    def _has_geometry(self, oid: str) -> bool:
        return self._choose_geometry(oid, self.objects[oid]) is not None

    def _part_has_geometry(self, oid: str, seen: set[str]) -> bool:
        """Does a descendant BuildingPart of ``oid`` have usable geometry?"""
        obj = self.objects[oid]
        children = obj.get("children", [])
        if not isinstance(children, list):
            raise ScenarioError(f"{self.where}: CityObjects[{oid!r}].children", "expected a list")
        for cid in children:
            if cid not in self.objects:
                raise ScenarioError(
                    f"{self.where}: CityObjects[{oid!r}].children",
                    f"refers to unknown object {fmt_value(cid)}",
                )
            if cid in seen:
                continue
            seen.add(cid)
            child = self.objects[cid]
            if isinstance(child, dict) and child.get("type") == "BuildingPart":
                if self._has_geometry(cid) or self._part_has_geometry(cid, seen):
                    return True
        return False

    def _choose_geometry(self, oid: str, obj: dict) -> tuple[int, dict] | None:
        """(index, geometry) of the chosen LOD among the volume geometries, or None."""
        geoms = obj.get("geometry", [])
        if not isinstance(geoms, list):
            raise ScenarioError(f"{self.where}: CityObjects[{oid!r}].geometry", "expected a list")
        best: tuple[float, int, int, dict] | None = None
        for g, geom in enumerate(geoms):
            if not isinstance(geom, dict):
                raise ScenarioError(
                    f"{self.where}: CityObjects[{oid!r}].geometry[{g}]", "expected an object"
                )
            resolved = self._resolve_instance(oid, g, geom)
            gtype = resolved.get("type")
            if gtype not in VOLUME_TYPES:
                continue
            lod = str(resolved.get("lod", geom.get("lod", "")))
            if self.lod is not None:
                if lod != self.lod:
                    continue
                rank = 0.0
            else:
                try:
                    rank = float(lod)
                except ValueError:
                    rank = -1.0
            solid_first = 0 if gtype in SURFACE_TYPES else 1  # a solid beats surfaces at one LOD
            key = (rank, solid_first, -g)
            if best is None or key > best[:3]:
                best = (rank, solid_first, -g, geom)
        if best is None:
            return None
        return -best[2], best[3]

    def _resolve_instance(self, oid: str, g: int, geom: dict) -> dict:
        if geom.get("type") != "GeometryInstance":
            return geom
        where = f"{self.where}: CityObjects[{oid!r}].geometry[{g}]"
        t = geom.get("template")
        if not _is_index(t) or not 0 <= t < len(self.templates):
            raise ScenarioError(f"{where}.template", f"no geometry template {fmt_value(t)}")
        template = self.templates[t]
        if not isinstance(template, dict):
            raise ScenarioError(f"{where}.template", f"template {t} is not a geometry object")
        return template

    # -- geometry ------------------------------------------------------------------
    def _instance_vertices(self, oid: str, g: int, geom: dict) -> np.ndarray:
        """ENU vertices of a GeometryInstance: reference point + matrix x template vertex."""
        where = f"{self.where}: CityObjects[{oid!r}].geometry[{g}]"
        ref = geom.get("boundaries")
        if not (isinstance(ref, list) and len(ref) == 1 and _is_index(ref[0])):
            raise ScenarioError(f"{where}.boundaries", "expected [vertex index] of the anchor")
        if not 0 <= ref[0] < len(self.xyz_crs):
            raise ScenarioError(
                f"{where}.boundaries",
                f"vertex index {ref[0]} out of range (the file has {len(self.xyz_crs)} vertices)",
            )
        m = geom.get("transformationMatrix")
        try:
            mat = np.asarray(m, dtype=np.float64).reshape(4, 4)
        except (TypeError, ValueError):
            raise ScenarioError(f"{where}.transformationMatrix", "expected 16 numbers") from None
        homo = np.column_stack([self.template_xyz, np.ones(len(self.template_xyz))])
        xyz = (homo @ mat.T)[:, :3] + self.xyz_crs[ref[0]]
        if len(xyz) == 0:
            return np.zeros((0, 3))
        return _enu(xyz, self.epsg, self.origin, where)

    def _shells(self, oid: str, g: int, gtype: str, boundaries: object, n_vertices: int):
        """[(role, [surface, ...]), ...] with validated rings of vertex indices."""
        where = f"{self.where}: CityObjects[{oid!r}].geometry[{g}].boundaries"

        def ring(r: object, path: str) -> Ring:
            if not isinstance(r, list) or not all(_is_index(i) for i in r):
                raise ScenarioError(where, f"{path}: expected a list of vertex indices")
            for i in r:
                if not 0 <= i < n_vertices:
                    raise ScenarioError(
                        where,
                        f"{path}: vertex index {i} out of range "
                        f"(the file has {n_vertices} vertices)",
                    )
            out = [i for k, i in enumerate(r) if i != r[k - 1]] if len(r) > 1 else list(r)
            return out

        def surface(s: object, path: str) -> Surface:
            if not isinstance(s, list) or not s:
                raise ScenarioError(where, f"{path}: expected a list of rings")
            return [ring(r, f"{path}[{k}]") for k, r in enumerate(s)]

        def shell(sh: object, path: str) -> list[Surface]:
            if not isinstance(sh, list):
                raise ScenarioError(where, f"{path}: expected a list of surfaces")
            return [surface(s, f"{path}[{k}]") for k, s in enumerate(sh)]

        def solid(so: object, path: str) -> list[tuple[int, list[Surface]]]:
            if not isinstance(so, list) or not so:
                raise ScenarioError(where, f"{path}: expected a list of shells")
            return [(1 if k == 0 else -1, shell(sh, f"{path}[{k}]")) for k, sh in enumerate(so)]

        if gtype in SURFACE_TYPES:
            return [(0, shell(boundaries, ""))]
        if gtype in SOLID_TYPES:
            return solid(boundaries, "")
        if not isinstance(boundaries, list):
            raise ScenarioError(where, "expected a list of solids")
        return [sh for k, so in enumerate(boundaries) for sh in solid(so, f"[{k}]")]

    def read(self) -> CityModel:
        prisms: list[Prism] = []
        prism_labels: list[str] = []
        meshes: list[MeshSolid] = []
        mesh_labels: list[str] = []
        n_fallback = 0
        no_geometry: list[str] = []
        for oid, obj in self.objects.items():
            if not isinstance(obj, dict):
                raise ScenarioError(f"{self.where}: CityObjects[{oid!r}]", "expected an object")
            if obj.get("type") not in BUILDING_TYPES:
                continue
            chosen = self._choose_geometry(oid, obj)
            if self._part_has_geometry(oid, set()):
                continue  # counted through its parts
            if chosen is None:
                no_geometry.append(oid)
                continue
            g, geom = chosen
            template = self._resolve_instance(oid, g, geom)
            if template is geom:
                vertices = self.enu
            else:
                vertices = self._instance_vertices(oid, g, geom)
            shells = self._shells(
                oid, g, template["type"], template.get("boundaries"), len(vertices)
            )
            solid = self._solid(vertices, shells, oid, g)
            if solid is not None:
                meshes.append(solid)
                mesh_labels.append(oid)
                continue
            prism = self._prism(vertices, shells, oid, g)
            if prism is None:
                no_geometry.append(oid)
                continue
            n_fallback += 1
            prisms.append(prism)
            prism_labels.append(oid)
        warnings: list[str] = []
        n_total = n_fallback + len(meshes)
        if n_fallback:
            warnings.append(
                f"{n_fallback} of {n_total} buildings are not closed solids as triangulated "
                "(open edges); each is modelled as the prism of its ground footprint from its "
                "lowest to its highest point"
            )
        if no_geometry:
            warnings.append(
                f"{len(no_geometry)} Building/BuildingPart object(s) without a surface or solid "
                f"geometry{' at LOD ' + self.lod if self.lod else ''} skipped "
                f"(first: {no_geometry[0]!r})"
            )
        return CityModel(
            prisms=tuple(prisms),
            prism_labels=tuple(prism_labels),
            meshes=tuple(meshes),
            mesh_labels=tuple(mesh_labels),
            warnings=tuple(warnings),
            n_prism_fallback=n_fallback,
        )

    def _solid(self, vertices: np.ndarray, shells, oid: str, g: int) -> MeshSolid | None:
        """A MeshSolid when every shell is closed as triangulated, else None."""
        parts: list[np.ndarray] = []
        for role, surfaces in shells:
            v, f = merge_vertices(vertices, triangulate_surfaces(vertices, surfaces))
            if len(f) < 4 or open_edge_count(f) != 0:
                return None
            if role == 0:
                # An unordered set of surfaces: orient each closed component outward.
                f, _ = orient_components(v, f)
            else:
                volume = signed_volume_m3(v, f)
                if volume == 0:
                    return None
                if (volume > 0) != (role > 0):  # outer shells outward, inner shells inward
                    f = f[:, ::-1]
            parts.append(v[f])
        corners = np.concatenate(parts).reshape(-1, 3)
        v, f = merge_vertices(corners, np.arange(len(corners)).reshape(-1, 3))
        try:
            return MeshSolid(v, f)
        except ValueError as exc:
            logger.debug(
                "%s: CityObjects[%r].geometry[%s] not a solid: %s", self.where, oid, g, exc
            )
            return None

    def _prism(self, vertices: np.ndarray, shells, oid: str, g: int) -> Prism | None:
        """The prism of the ground footprint (union of projected triangles), or None."""
        from protocol.buildings import triangles_footprint

        tri = np.concatenate(
            [triangulate_surfaces(vertices, surfaces) for _, surfaces in shells]
        ).reshape(-1, 3)
        if len(tri) == 0:
            return None
        footprint = triangles_footprint(vertices, tri)
        rings = _rings_of(footprint)
        if not rings:
            return None
        z = vertices[np.unique(tri), 2]
        zmin, zmax = float(z.min()), float(z.max())
        if not zmax > zmin:
            return None
        return Prism(tuple(rings), zmin, zmax)


def _rings_of(geom) -> list[np.ndarray]:
    """Exterior and interior rings of the polygons of a shapely geometry, as (V, 2) arrays."""
    from shapely.geometry import Polygon

    out: list[np.ndarray] = []
    polys = getattr(geom, "geoms", [geom])
    for poly in polys:
        if poly.geom_type != "Polygon" or poly.area <= SLIVER_AREA_M2:
            continue
        for k, ring in enumerate((poly.exterior, *poly.interiors)):
            xy = np.asarray(ring.coords)[:-1, :2]
            # T-junctions leave gaps of zero width (about 1e-14 m) between the projected
            # triangles: holes that thin are slivers, not courtyards.
            if len(xy) >= 3 and (k == 0 or Polygon(xy).area > SLIVER_AREA_M2):
                out.append(xy)
    return out


def _newell_normal(p: np.ndarray) -> np.ndarray:
    """Newell's normal of a (possibly non-planar) polygon: area-weighted, orientation-true."""
    q = np.roll(p, -1, axis=0)
    return np.array(
        [
            np.sum((p[:, 1] - q[:, 1]) * (p[:, 2] + q[:, 2])),
            np.sum((p[:, 2] - q[:, 2]) * (p[:, 0] + q[:, 0])),
            np.sum((p[:, 0] - q[:, 0]) * (p[:, 1] + q[:, 1])),
        ]
    )


def _triangulate_polygon(vertices: np.ndarray, surface: Surface) -> list[tuple[int, int, int]]:
    """Triangles (vertex indices) of one polygon with holes, wound like its outer ring."""
    import shapely
    from shapely.geometry import Polygon

    outer = surface[0]
    if len(outer) < 3:
        return []
    if len(surface) == 1 and len(outer) == 3:
        return [tuple(outer)]  # type: ignore[list-item]
    normal = _newell_normal(vertices[outer])
    if not np.any(normal):
        return []  # zero area: contributes neither volume nor footprint
    axis = int(np.argmax(np.abs(normal)))
    keep = [k for k in range(3) if k != axis]

    def uv(r: Ring) -> np.ndarray:
        return vertices[r][:, keep]

    lookup: dict[tuple[float, float], int] = {}
    for r in surface:
        for i, p in zip(r, uv(r), strict=True):
            lookup.setdefault((float(p[0]), float(p[1])), i)
    poly = Polygon(uv(outer), [uv(r) for r in surface[1:] if len(r) >= 3])
    tris: list[tuple[int, int, int]] = []
    if poly.is_valid and poly.area > 0:
        for t in shapely.constrained_delaunay_triangles(poly).geoms:
            xy = np.asarray(t.exterior.coords)[:3]
            ids = [lookup.get((float(a), float(b))) for a, b in xy]
            if any(i is None for i in ids):
                tris = []
                break
            tris.append(tuple(ids))  # type: ignore[arg-type]
    if not tris:
        # Not a simple polygon in its plane: a fan over the outer ring still spans the
        # same boundary, so closedness and the signed winding count are unchanged.
        tris = [(outer[0], outer[k], outer[k + 1]) for k in range(1, len(outer) - 1)]
    # Wind every triangle like the outer ring (Newell's normal).
    out = []
    for a, b, c in tris:
        n = np.cross(vertices[b] - vertices[a], vertices[c] - vertices[a])
        out.append((a, b, c) if np.dot(n, normal) >= 0 else (a, c, b))
    return out


def triangulate_surfaces(vertices: np.ndarray, surfaces: list[Surface]) -> np.ndarray:
    """(T, 3) vertex indices of the triangulated surfaces; triangles pass straight through."""
    if not surfaces:
        return np.zeros((0, 3), dtype=np.int64)
    if all(len(s) == 1 and len(s[0]) == 3 for s in surfaces):
        return np.array([s[0] for s in surfaces], dtype=np.int64)
    tris: list[tuple[int, int, int]] = []
    for s in surfaces:
        tris.extend(_triangulate_polygon(vertices, s))
    return np.array(tris, dtype=np.int64).reshape(-1, 3)


def read_cityjson(
    obj: object, origin: Origin, *, where: str = "cityjson", lod: str | None = None
) -> CityModel:
    """The buildings of a decoded CityJSON object; ``lod`` None picks the highest LOD."""
    return _Reader(obj, origin, where, lod).read()


def load_cityjson(
    path: Path | str, origin: Origin, *, where: str = "cityjson", lod: str | None = None
) -> CityModel:
    """Read a CityJSON file; see `read_cityjson`."""
    p = Path(path)
    try:
        obj = json.loads(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ScenarioError(where, f"cannot read {p}: {exc.strerror}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError(where, f"{p} is not valid JSON: {exc}") from None
    return read_cityjson(obj, origin, where=where, lod=lod)
