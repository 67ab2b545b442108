"""Exact obstruction lengths: how much of a line of sight lies inside buildings (Eq. 6's l_b).

Theory of operation. A segment is p(t) = a + t (b - a), t in [0, 1]. Each building
yields the parameter intervals where p(t) is inside it; the intervals of all buildings
are merged (a metre inside two overlapping buildings counts once, PAPER-NOTES) and
l_b = |b - a| * (total length of the merged intervals). Nothing is sampled.

- Box: the slab method, the intersection of the three axes' open slabs
  (`companion.comms.obstruction_intervals`, with the union and intersection of
  interval lists).
- Prism (footprint rings extruded over (zmin, zmax)): the even-odd rule on the
  crossings of the segment's xy projection with the ring edges, clipped to the box
  interval (`companion.comms.obstruction_prisms`).
- Mesh (closed, outward wound): the winding depth along the segment from the signed
  hits of the watertight ray-triangle test (Woop, Benthin and Wald 2013), with the
  generalised winding number as the fallback when rounding breaks the hit count
  (`companion.comms.obstruction_meshes`).
- Ties. A value of exactly zero (a vertex on the line, the line through an edge) is
  resolved by a symbolic perturbation of the line (simulation of simplicity), once to
  each side; a building then counts where it is inside for both perturbations. So a
  segment that only grazes a building (along a wall or roof, over an edge or a corner)
  adds zero, and one through a vertex or an edge counts its crossing once.
- Results are always finite, and clipped to [0, |b - a|].

The spatial index (`companion.comms.spatial_index`) limits each segment to the buildings in
the grid cells its xy projection crosses while the segment is within the buildings'
height band (lowest floor to highest roof; a link between two UAVs above the roofs
tests none); each is tested once per segment, on the whole segment (a stamp per
building). Kernels are numba-compiled, single-threaded; `reference_lengths_m` in
`companion.comms.obstruction_reference` is an independent slow implementation for tests.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from companion.comms.obstruction_intervals import _slab_open, _union_length
from companion.comms.obstruction_meshes import _mesh_intervals
from companion.comms.obstruction_prisms import _prism_intervals
from companion.comms.spatial_index import UniformGrid, segment_cell_ranges
from protocol.buildings import City
from protocol.fields import check

__all__ = ["Obstruction"]

KIND_BOX, KIND_PRISM, KIND_MESH = 0, 1, 2
# Widening of the segment's part inside the buildings' height band, in its parameter t:
# far beyond the rounding of the band's ends (1e-16), far below a metre on any link.
_BAND_PAD = 1e-9


@njit(cache=True, nogil=True)
def _norm3(dx, dy, dz):
    """|d| without underflow or overflow of the squares."""
    m = max(abs(dx), abs(dy), abs(dz))
    if m == 0.0:
        return 0.0
    x = dx / m
    y = dy / m
    z = dz / m
    return m * math.sqrt(x * x + y * y + z * z)


# ---------------------------------------------------------------------------------------
# The batch kernel
# ---------------------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def _lengths_kernel(
    a, b,
    kind, item, bb,
    prism_ring_start, ring_start, vx, vy,
    mesh_face_start, tri,
    gx0, gy0, cell, nx, ny, cell_start, cell_items, z_lo, z_hi,
    max_iv, max_cross, max_hits,
    out_len, out_tests,
):
    n_build = kind.shape[0]
    stamp = np.full(n_build, -1, dtype=np.int64)
    ranges = np.empty((max(nx, ny) + 1, 3), dtype=np.int64)
    iv = np.empty((max_iv, 2))
    buf_a = np.empty((max_iv, 2))
    buf_b = np.empty((max_iv, 2))
    cross = np.empty(max_cross)
    hit_t = np.empty(max_hits)
    hit_s = np.empty(max_hits, dtype=np.int64)
    brk = np.empty(max_hits + 2)
    for k in range(a.shape[0]):
        ax = a[k, 0]
        ay = a[k, 1]
        az = a[k, 2]
        dx = b[k, 0] - ax
        dy = b[k, 1] - ay
        dz = b[k, 2] - az
        sq = dx * dx + dy * dy + dz * dz
        # |d| directly where the squares can neither overflow nor underflow.
        seg = math.sqrt(sq) if 1e-280 < sq < 1e280 else _norm3(dx, dy, dz)
        out_tests[k] = 0
        if seg == 0.0 or n_build == 0:
            out_len[k] = 0.0
            continue
        ix = 1.0 / dx if dx != 0.0 else 0.0
        iy = 1.0 / dy if dy != 0.0 else 0.0
        iz = 1.0 / dz if dz != 0.0 else 0.0
        # Every building lies within the height band (z_lo, z_hi), so the grid is walked
        # only along the part of the segment inside it, widened by _BAND_PAD: a UAV's link
        # above the roofs tests nothing. The buildings met are tested on the whole
        # segment, so their intervals, and the length, are those of the full walk.
        if dz != 0.0:
            # The band only picks cells: _BAND_PAD covers the product's rounding, and a
            # tiny dz (an infinite 1 / dz) keeps the division.
            big = abs(dz) > 1e-200
            ta = (z_lo - az) * iz if big else (z_lo - az) / dz
            tb = (z_hi - az) * iz if big else (z_hi - az) / dz
            if ta > tb:
                ta, tb = tb, ta
            ta = max(ta - _BAND_PAD, 0.0)
            tb = min(tb + _BAND_PAD, 1.0)
            if not tb > ta:
                out_len[k] = 0.0
                continue
        elif z_lo < az < z_hi:
            ta, tb = 0.0, 1.0
        else:
            out_len[k] = 0.0
            continue
        nr, by_rows = segment_cell_ranges(ax + ta * dx, ay + ta * dy, ax + tb * dx,
                                          ay + tb * dy, gx0, gy0, cell, nx, ny, ranges)
        n_iv = 0
        n_tests = 0
        for r in range(nr):
            s = ranges[r, 0]
            for c in range(ranges[r, 1], ranges[r, 2] + 1):
                cid = s * nx + c if by_rows else c * nx + s
                for j in range(cell_start[cid], cell_start[cid + 1]):
                    bi = cell_items[j]
                    if stamp[bi] == k:
                        continue
                    stamp[bi] = k
                    n_tests += 1
                    t0, t1 = _slab_open(ax, ay, az, dx, dy, dz, ix, iy, iz,
                                        bb[0, bi], bb[1, bi], bb[2, bi],
                                        bb[3, bi], bb[4, bi], bb[5, bi])
                    if not t1 > t0:
                        continue
                    kd = kind[bi]
                    if kd == KIND_BOX:
                        iv[n_iv, 0] = t0
                        iv[n_iv, 1] = t1
                        n_iv += 1
                    elif kd == KIND_PRISM:
                        p = item[bi]
                        n_iv = _prism_intervals(vx, vy, ring_start, prism_ring_start[p],
                                                prism_ring_start[p + 1], ax, ay, dx, dy, t0,
                                                t1, cross, buf_a, buf_b, iv, n_iv)
                    else:
                        m = item[bi]
                        n_iv = _mesh_intervals(tri, mesh_face_start[m], mesh_face_start[m + 1],
                                               ax, ay, az, dx, dy, dz, t0, t1, hit_t, hit_s,
                                               buf_a, buf_b, brk, iv, n_iv)
        out_tests[k] = n_tests
        frac = _union_length(iv, n_iv)
        out_len[k] = min(max(frac, 0.0), 1.0) * seg


# ---------------------------------------------------------------------------------------
# Python API
# ---------------------------------------------------------------------------------------
def _segments(a_m, b_m) -> tuple[np.ndarray, np.ndarray]:
    a = np.ascontiguousarray(a_m, dtype=np.float64)
    b = np.ascontiguousarray(b_m, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"a_m: expected shape (K, 3), got {a.shape}")
    if b.shape != a.shape:
        raise ValueError(f"b_m: expected shape {a.shape} like a_m, got {b.shape}")
    for name, arr in (("a_m", a), ("b_m", b)):
        if not np.isfinite(arr).all():
            row = int(np.nonzero(~np.isfinite(arr).all(axis=1))[0][0])
            raise ValueError(f"{name}: row {row} is not finite: {arr[row]}")
    return a, b


class Obstruction:
    """Exact lengths of segments inside the buildings of a `City`, l_b of Eq. 6.

    ``cell_size_m`` is the edge of the spatial grid's cells; None picks one from the
    building sizes (`companion.comms.spatial_index.auto_cell_size_m`).
    """

    def __init__(self, city: City, cell_size_m: float | None = None) -> None:
        if cell_size_m is not None:
            check(math.isfinite(cell_size_m) and cell_size_m > 0, "cell_size_m", cell_size_m,
                  "must be a finite number > 0")
        self.city = city
        n_box, n_prism, n_mesh = len(city.boxes_m), len(city.prisms), len(city.meshes)
        self.kind = np.concatenate([
            np.full(n_box, KIND_BOX), np.full(n_prism, KIND_PRISM), np.full(n_mesh, KIND_MESH)
        ]).astype(np.int64)
        self.item = np.concatenate(
            [np.arange(n_box), np.arange(n_prism), np.arange(n_mesh)]
        ).astype(np.int64)
        bounds = city.building_bounds_m
        self.bb = np.ascontiguousarray(bounds.T)  # (6, N): structure of arrays

        # Prism rings, flattened: prism p owns rings prism_ring_start[p]..[p + 1] - 1,
        # ring r owns vertices ring_start[r]..ring_start[r + 1] - 1.
        rings = [r for p in city.prisms for r in p.rings_m]
        self.prism_ring_start = np.concatenate(
            [[0], np.cumsum([len(p.rings_m) for p in city.prisms])]
        ).astype(np.int64)
        self.ring_start = np.concatenate([[0], np.cumsum([len(r) for r in rings])]).astype(
            np.int64
        )
        xy = np.concatenate(rings) if rings else np.zeros((0, 2))
        self.vx = np.ascontiguousarray(xy[:, 0])
        self.vy = np.ascontiguousarray(xy[:, 1])

        # Mesh triangles as corner coordinates (F, 9).
        tris = [m.vertices_m[m.faces].reshape(-1, 9) for m in city.meshes]
        self.mesh_face_start = np.concatenate(
            [[0], np.cumsum([len(t) for t in tris])]
        ).astype(np.int64)
        self.tri = np.ascontiguousarray(np.concatenate(tris) if tris else np.zeros((0, 9)))

        self.grid = UniformGrid.build(bounds[:, [0, 1, 3, 4]], cell_size_m)
        # The height band of all buildings (the kernel walks the grid only inside it).
        self.z_lo_m = float(bounds[:, 2].min()) if len(bounds) else 0.0
        self.z_hi_m = float(bounds[:, 5].max()) if len(bounds) else 0.0

        # Scratch sizes. One segment gets at most one interval per box, one per pair of
        # crossings of a prism's edges and one per pair of hits (or, on the winding-number
        # path, per plane crossing) of a mesh; intersecting the lists of the two tie
        # perturbations at most doubles that. The bounds below cover all of it.
        edges_per_prism = [p.n_vertices for p in city.prisms]
        faces_per_mesh = [len(m.faces) for m in city.meshes]
        self.max_cross = max(edges_per_prism, default=0) + 2
        self.max_hits = max(faces_per_mesh, default=0) + 2
        self.max_iv = int(n_box + sum(edges_per_prism) + 2 * sum(faces_per_mesh)
                          + 2 * (n_prism + n_mesh) + 2)

    @property
    def n_buildings(self) -> int:
        return len(self.kind)

    @property
    def cell_size_m(self) -> float:
        return self.grid.cell_m

    def _run(self, a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        g = self.grid
        out = np.empty(len(a))
        tests = np.empty(len(a), dtype=np.int64)
        _lengths_kernel(
            a, b, self.kind, self.item, self.bb,
            self.prism_ring_start, self.ring_start, self.vx, self.vy,
            self.mesh_face_start, self.tri,
            g.x0_m, g.y0_m, g.cell_m, g.nx, g.ny, g.cell_start, g.items,
            self.z_lo_m, self.z_hi_m, self.max_iv, self.max_cross, self.max_hits,
            out, tests,
        )
        return out, tests

    def lengths_m(self, a_m, b_m) -> np.ndarray:
        """(K,) metres of each segment a_m[k] -> b_m[k] (both (K, 3) ENU) inside buildings."""
        a, b = _segments(a_m, b_m)
        return self._run(a, b)[0]

    def length_m(self, a_m, b_m) -> float:
        """Metres of the one segment a_m -> b_m (each (3,)) inside buildings."""
        a, b = _segments(np.reshape(a_m, (1, 3)), np.reshape(b_m, (1, 3)))
        return float(self._run(a, b)[0][0])

    def pairwise_lengths_m(self, points_m) -> np.ndarray:
        """(N, N) symmetric matrix of l_b between every two of N points (zero diagonal)."""
        p = np.ascontiguousarray(points_m, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise ValueError(f"points_m: expected shape (N, 3), got {p.shape}")
        i, j = np.triu_indices(len(p), k=1)
        out = np.zeros((len(p), len(p)))
        if len(i):
            a, b = _segments(p[i], p[j])
            out[i, j] = out[j, i] = self._run(a, b)[0]
        return out

    def candidate_counts(self, a_m, b_m) -> np.ndarray:
        """(K,) number of buildings the spatial index made each segment test."""
        a, b = _segments(a_m, b_m)
        return self._run(a, b)[1]
