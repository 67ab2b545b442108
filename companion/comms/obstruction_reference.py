"""Slow, independent reference for the obstruction length l_b of Eq. 6 (for tests only).

Theory of operation. Each segment is tested against every building, with no spatial
index and none of the fast kernels' code:

- box: per-axis parameter intervals in plain Python floats;
- prism: shapely (GEOS) intersects the xy projection of the segment with the footprint
  region (the XOR of the rings, i.e. their even-odd interior); each piece maps back to a
  parameter interval, cut to the z interval; a vertical segment uses point-in-polygon;
- mesh: the segment is split wherever it crosses the plane of a triangle inside that
  triangle (numpy, with a small tolerance), and each piece is inside when the
  generalised winding number at its midpoint exceeds 1/2 (solid angles);
- the intervals of all buildings are merged in Python and summed.

Ties (a segment exactly along a wall) follow GEOS's closed-set semantics here, so the
tests compare with the fast kernel on inputs in general position.
"""

from __future__ import annotations

import math

import numpy as np

from protocol.buildings import City

__all__ = ["reference_lengths_m", "box_intervals", "prism_intervals", "mesh_intervals",
           "winding_numbers"]


def box_intervals(box, a, b) -> list[tuple[float, float]]:
    """The parameter interval of segment a->b inside an axis-aligned box (0 or 1 item)."""
    lo_t, hi_t = 0.0, 1.0
    for axis in range(3):
        lo, hi = float(box[axis]), float(box[axis + 3])
        p, d = float(a[axis]), float(b[axis]) - float(a[axis])
        if d == 0.0:
            if not lo < p < hi:
                return []
            continue
        t_lo, t_hi = sorted(((lo - p) / d, (hi - p) / d))
        lo_t, hi_t = max(lo_t, t_lo), min(hi_t, t_hi)
    return [(lo_t, hi_t)] if hi_t > lo_t else []


def _z_interval(zmin, zmax, az, bz) -> tuple[float, float] | None:
    d = bz - az
    if d == 0.0:
        return (0.0, 1.0) if zmin < az < zmax else None
    t0, t1 = sorted(((zmin - az) / d, (zmax - az) / d))
    t0, t1 = max(t0, 0.0), min(t1, 1.0)
    return (t0, t1) if t1 > t0 else None


def prism_intervals(region, zmin, zmax, a, b) -> list[tuple[float, float]]:
    """Parameter intervals of a->b inside a footprint region (shapely) x (zmin, zmax)."""
    from shapely.geometry import LineString, Point

    zi = _z_interval(zmin, zmax, float(a[2]), float(b[2]))
    if zi is None:
        return []
    d = np.array([b[0] - a[0], b[1] - a[1]], dtype=float)
    dd = float(d @ d)
    if dd == 0.0:
        return [zi] if region.contains(Point(a[0], a[1])) else []
    inter = region.intersection(LineString([(a[0], a[1]), (b[0], b[1])]))
    out = []
    for piece in getattr(inter, "geoms", [inter]):
        if piece.is_empty or piece.geom_type not in ("LineString", "LinearRing"):
            continue
        ts = [float((np.asarray(c) - np.asarray(a[:2], dtype=float)) @ d) / dd
              for c in piece.coords]
        lo, hi = max(min(ts), zi[0]), min(max(ts), zi[1])
        if hi > lo:
            out.append((lo, hi))
    return out


def winding_numbers(vertices, faces, points) -> np.ndarray:
    """Generalised winding numbers of a triangle mesh at points (M, 3), numpy."""
    tri = np.asarray(vertices, dtype=float)[np.asarray(faces)]  # (F, 3, 3)
    p = np.asarray(points, dtype=float)[:, None, None, :]  # (M, 1, 1, 3)
    r = tri[None] - p  # (M, F, 3, 3)
    a, b, c = r[..., 0, :], r[..., 1, :], r[..., 2, :]
    la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
    num = np.einsum("mfi,mfi->mf", a, np.cross(b, c))
    den = (la * lb * lc + np.einsum("mfi,mfi->mf", a, b) * lc
           + np.einsum("mfi,mfi->mf", b, c) * la + np.einsum("mfi,mfi->mf", c, a) * lb)
    return (2.0 * np.arctan2(num, den)).sum(axis=1) / (4.0 * math.pi)


def mesh_intervals(vertices, faces, a, b) -> list[tuple[float, float]]:
    """Parameter intervals of a->b inside a closed mesh (winding number > 1/2)."""
    tri = np.asarray(vertices, dtype=float)[np.asarray(faces)]
    a = np.asarray(a, dtype=float)
    d = np.asarray(b, dtype=float) - a
    v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    n = np.cross(e1, e2)
    den = n @ d
    ok = den != 0
    t = np.where(ok, np.einsum("fi,fi->f", n, v0 - a) / np.where(ok, den, 1.0), np.nan)
    # Barycentric coordinates of the plane hit, with a tolerance: extra splits are harmless.
    x = a + np.nan_to_num(t)[:, None] * d - v0
    g11, g12, g22 = (np.einsum("fi,fi->f", u, w) for u, w in ((e1, e1), (e1, e2), (e2, e2)))
    r1, r2 = np.einsum("fi,fi->f", x, e1), np.einsum("fi,fi->f", x, e2)
    det = g11 * g22 - g12 * g12
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (g22 * r1 - g12 * r2) / det
        q = (g11 * r2 - g12 * r1) / det
    tol = 1e-9
    hit = ok & (s >= -tol) & (q >= -tol) & (s + q <= 1 + tol) & (t > 0) & (t < 1)
    breaks = np.unique(np.concatenate([[0.0, 1.0], t[hit]]))
    mids = 0.5 * (breaks[:-1] + breaks[1:])
    inside = winding_numbers(vertices, faces, a + mids[:, None] * d) > 0.5
    return [(float(breaks[i]), float(breaks[i + 1])) for i in np.nonzero(inside)[0]]


def _union(intervals: list[tuple[float, float]]) -> float:
    total, cur = 0.0, None
    for lo, hi in sorted(intervals):
        if cur is None or lo > cur[1]:
            if cur is not None:
                total += cur[1] - cur[0]
            cur = [lo, hi]
        else:
            cur[1] = max(cur[1], hi)
    return total + (cur[1] - cur[0] if cur is not None else 0.0)


def reference_lengths_m(city: City, a_m, b_m) -> np.ndarray:
    """(K,) metres of each segment inside the union of the city's buildings, slowly."""
    a_all = np.asarray(a_m, dtype=float).reshape(-1, 3)
    b_all = np.asarray(b_m, dtype=float).reshape(-1, 3)
    regions = [p.footprint() for p in city.prisms]
    out = np.zeros(len(a_all))
    for k, (a, b) in enumerate(zip(a_all, b_all, strict=True)):
        length = float(np.linalg.norm(b - a))
        if length == 0.0:
            continue
        intervals: list[tuple[float, float]] = []
        for box in city.boxes_m:
            intervals += box_intervals(box, a, b)
        for prism, region in zip(city.prisms, regions, strict=True):
            intervals += prism_intervals(region, prism.zmin_m, prism.zmax_m, a, b)
        for mesh in city.meshes:
            intervals += mesh_intervals(mesh.vertices_m, mesh.faces, a, b)
        out[k] = _union(intervals) * length
    return out
