"""Triangle surfaces of the city's solids and of the airspace zones, for a 3-D viewer.

Theory of operation. A viewer draws surfaces, not solids, so every building kind of
`protocol.buildings` becomes one triangle list (vertices (P, 3), indices (3 F,)):

- a `Prism` (a footprint extruded from ``zmin_m`` to ``zmax_m``): its footprint is the
  even-odd region of its rings (`Prism.footprint`, a shapely Polygon or MultiPolygon
  with holes). Each polygon, oriented exterior counter-clockwise and holes clockwise
  (`shapely.geometry.polygon.orient`), gives a top cap and a bottom cap from its
  constrained Delaunay triangulation (every triangle lies inside the polygon and its
  edges include the rings'), and one wall quad per ring edge, split in two triangles.
  With that orientation the wall (a0, b0, b1), (a0, b1, a1) of an edge a -> b has the
  normal (b - a) x e_z, which points out of the region for the exterior and into the
  hole for a hole: every face is wound counter-clockwise seen from outside;
- a `MeshSolid` is already a closed triangle mesh with outward normals: its vertices
  and faces as they are.

Boxes stay boxes (a viewer has a cube primitive). A no-fly zone is drawn as the prism
of its polygon between two heights, with the same function.
"""

from __future__ import annotations

import numpy as np

__all__ = ["polygon_prism", "footprint_prism", "mesh_triangles"]


def _signed_area2(tri: np.ndarray) -> np.ndarray:
    """Twice the signed area of (T, 3, 2) triangles: > 0 when counter-clockwise."""
    d1, d2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    return d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]


def _polygons(geom) -> list:
    if geom.is_empty:
        return []
    if geom.geom_type == "Polygon":
        return [geom]
    return [p for g in getattr(geom, "geoms", ()) for p in _polygons(g)]


def _caps(poly, zmin_m: float, zmax_m: float) -> np.ndarray:
    """(2 T, 3, 3) triangles: the top cap counter-clockwise, the bottom one reversed."""
    import shapely

    tris = [np.asarray(t.exterior.coords)[:3, :2]
            for t in _polygons(shapely.constrained_delaunay_triangles(poly))]
    if not tris:
        return np.zeros((0, 3, 3))
    xy = np.stack(tris)
    area2 = _signed_area2(xy)
    xy = xy[np.abs(area2) > 1e-12]
    cw = _signed_area2(xy) < 0
    xy[cw] = xy[cw][:, ::-1]  # every cap triangle counter-clockwise seen from above
    top = np.concatenate([xy, np.full(xy.shape[:2] + (1,), zmax_m)], axis=2)
    bottom = np.concatenate([xy[:, ::-1], np.full(xy.shape[:2] + (1,), zmin_m)], axis=2)
    return np.concatenate([top, bottom])


def _walls(poly, zmin_m: float, zmax_m: float) -> np.ndarray:
    """(2 E, 3, 3) wall triangles of every ring edge, wound outwards."""
    out = []
    for ring in (poly.exterior, *poly.interiors):
        a = np.asarray(ring.coords)[:-1, :2]  # shapely closes its rings
        b = np.roll(a, -1, axis=0)
        lo = np.full((len(a), 1), zmin_m)
        hi = np.full((len(a), 1), zmax_m)
        a0, b0 = np.hstack([a, lo]), np.hstack([b, lo])
        a1, b1 = np.hstack([a, hi]), np.hstack([b, hi])
        out.append(np.stack([a0, b0, b1], axis=1))
        out.append(np.stack([a0, b1, a1], axis=1))
    return np.concatenate(out) if out else np.zeros((0, 3, 3))


def footprint_prism(footprint, zmin_m: float, zmax_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (3 F, 3) and indices (3 F,) of the closed surface of a shapely region
    extruded from ``zmin_m`` to ``zmax_m`` (module docstring)."""
    from shapely.geometry.polygon import orient

    parts = []
    for poly in _polygons(footprint):
        poly = orient(poly, 1.0)
        parts += [_caps(poly, zmin_m, zmax_m), _walls(poly, zmin_m, zmax_m)]
    tri = np.concatenate(parts) if parts else np.zeros((0, 3, 3))
    points = tri.reshape(-1, 3)
    return points, np.arange(len(points), dtype=np.int64)


def polygon_prism(ring_m, zmin_m: float, zmax_m: float) -> tuple[np.ndarray, np.ndarray]:
    """`footprint_prism` of one simple polygon ring [(x, y), ...] (an airspace zone)."""
    from shapely.geometry import Polygon

    return footprint_prism(Polygon(ring_m), zmin_m, zmax_m)


def mesh_triangles(vertices_m: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A closed mesh's vertices (V, 3) and its faces flattened to indices (3 F,)."""
    return np.asarray(vertices_m, dtype=np.float64), np.asarray(faces, dtype=np.int64).ravel()
