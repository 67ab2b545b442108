"""Uniform 2-D grid over building bounding boxes, and the cells a segment crosses.

Theory of operation. The ground plane is cut into square cells of edge ``cell_m``; each
building is listed in every cell its xy bounding box overlaps (a CSR table: the items
of cell c are ``items[cell_start[c]:cell_start[c + 1]]``). A segment then needs only the
buildings of the cells its xy projection crosses, so its cost grows with its length and
the local building density, not with the size of the city.

The cells of a segment are found by a conservative range test rather than a DDA walk:
along the segment's minor axis the grid is a stack of slabs (rows when the segment runs
mostly along x, columns otherwise). Within one slab the segment's major coordinate spans
an interval, found from the line equation at the slab's two edges, and every cell of
that interval, widened by ``SLACK_CELLS`` of a cell, is visited. Rounding can therefore
only add a cell, never skip one that the segment touches.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from protocol.fields import check

__all__ = ["SLACK_CELLS", "UniformGrid", "segment_cell_ranges", "auto_cell_size_m"]

SLACK_CELLS = 1e-9  # widening of every slab interval, in cells
MAX_CELLS = 1 << 22  # cap on nx * ny; the cell edge grows to respect it


def auto_cell_size_m(bounds_xy_m: np.ndarray) -> float:
    """A cell edge for building boxes ``(N, 4)`` [xmin, ymin, xmax, ymax].

    About the median building extent, and no finer than two cells per building on
    average over the covered area: a segment then meets few buildings per cell and few
    repeats of one building across cells (ours; measured in bench_geometry).
    """
    b = np.asarray(bounds_xy_m, dtype=float).reshape(-1, 4)
    if len(b) == 0:
        return 1.0
    extent = np.maximum(b[:, 2] - b[:, 0], b[:, 3] - b[:, 1])
    width = b[:, 2].max() - b[:, 0].min()
    height = b[:, 3].max() - b[:, 1].min()
    per_building = math.sqrt(max(width * height, 1e-6) / (2.0 * len(b)))
    return float(max(np.median(extent), per_building, 1e-3))


@dataclass(frozen=True, eq=False)
class UniformGrid:
    """CSR table of building ids per cell; cell (i, j) has id ``j * nx + i``."""

    x0_m: float
    y0_m: float
    cell_m: float
    nx: int
    ny: int
    cell_start: np.ndarray  # (nx * ny + 1,) int64
    items: np.ndarray  # (cell_start[-1],) int64 building ids

    @classmethod
    def build(cls, bounds_xy_m: np.ndarray, cell_m: float | None = None) -> UniformGrid:
        """Grid over boxes ``(N, 4)`` [xmin, ymin, xmax, ymax]; ``cell_m`` None = automatic."""
        b = np.asarray(bounds_xy_m, dtype=np.float64).reshape(-1, 4)
        if cell_m is None:
            cell_m = auto_cell_size_m(b)
        check(math.isfinite(cell_m) and cell_m > 0, "cell_size_m", cell_m,
              "must be a finite number > 0")
        if len(b) == 0:
            return cls(0.0, 0.0, float(cell_m), 1, 1, np.zeros(2, np.int64), np.zeros(0, np.int64))
        x0, y0 = float(b[:, 0].min()), float(b[:, 1].min())
        width = float(b[:, 2].max()) - x0
        height = float(b[:, 3].max()) - y0
        cell = float(cell_m)
        while (math.floor(width / cell) + 1) * (math.floor(height / cell) + 1) > MAX_CELLS:
            cell *= 2.0
        nx = math.floor(width / cell) + 1
        ny = math.floor(height / cell) + 1
        i0 = np.clip(np.floor((b[:, 0] - x0) / cell), 0, nx - 1).astype(np.int64)
        i1 = np.clip(np.floor((b[:, 2] - x0) / cell), 0, nx - 1).astype(np.int64)
        j0 = np.clip(np.floor((b[:, 1] - y0) / cell), 0, ny - 1).astype(np.int64)
        j1 = np.clip(np.floor((b[:, 3] - y0) / cell), 0, ny - 1).astype(np.int64)
        wi, wj = i1 - i0 + 1, j1 - j0 + 1
        count = wi * wj
        owner = np.repeat(np.arange(len(b)), count)
        local = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)
        ci = i0[owner] + local % wi[owner]
        cj = j0[owner] + local // wi[owner]
        cell_id = cj * nx + ci
        order = np.argsort(cell_id, kind="stable")
        cell_start = np.zeros(nx * ny + 1, dtype=np.int64)
        np.cumsum(np.bincount(cell_id, minlength=nx * ny), out=cell_start[1:])
        return cls(x0, y0, cell, nx, ny, cell_start, owner[order].astype(np.int64))

    def cells_of_segment(self, a_xy_m, b_xy_m) -> np.ndarray:
        """Ids of the cells visited for one segment (for tests and diagnostics)."""
        out = np.empty((max(self.nx, self.ny) + 1, 3), dtype=np.int64)
        n, by_rows = segment_cell_ranges(
            float(a_xy_m[0]), float(a_xy_m[1]), float(b_xy_m[0]), float(b_xy_m[1]),
            self.x0_m, self.y0_m, self.cell_m, self.nx, self.ny, out,
        )
        ids = []
        for s, lo, hi in out[:n]:
            for c in range(lo, hi + 1):
                ids.append(s * self.nx + c if by_rows else c * self.nx + s)
        return np.array(ids, dtype=np.int64)


@njit(cache=True, nogil=True)
def _cell_floor(v: float, n: int) -> int:
    """floor(v) clamped to [-1, n]; v is in cells and may be huge or negative."""
    if v < -1.0:
        return -1
    if v > n:
        return n
    return int(math.floor(v))


@njit(cache=True, nogil=True)
def segment_cell_ranges(
    x0: float, y0: float, x1: float, y1: float,
    gx0: float, gy0: float, cell: float, nx: int, ny: int, out: np.ndarray,
) -> tuple[int, bool]:
    """Slab ranges (slab, first, last) of the cells a segment's xy projection may touch.

    ``by_rows`` True: slab = row j and first..last are columns i (cell id j * nx + i);
    False: slab = column i and first..last are rows j (cell id j * nx + i, j in range).
    ``out`` needs max(nx, ny) + 1 rows. Returns (number of ranges, by_rows).
    """
    # Coordinates in cells, relative to the grid corner (by one division: a product's
    # rounding is far inside SLACK_CELLS).
    inv_cell = 1.0 / cell
    u0 = (x0 - gx0) * inv_cell
    v0 = (y0 - gy0) * inv_cell
    u1 = (x1 - gx0) * inv_cell
    v1 = (y1 - gy0) * inv_cell
    by_rows = abs(u1 - u0) >= abs(v1 - v0)
    if not by_rows:
        # Iterate columns: swap the roles of u and v.
        u0, v0 = v0, u0
        u1, v1 = v1, u1
        n_major, n_minor = ny, nx
    else:
        n_major, n_minor = nx, ny
    vlo, vhi = min(v0, v1), max(v0, v1)
    s_first = max(_cell_floor(vlo - SLACK_CELLS, n_minor), 0)
    s_last = min(_cell_floor(vhi + SLACK_CELLS, n_minor), n_minor - 1)
    n = 0
    dv = v1 - v0
    du = u1 - u0
    # The reciprocal where it is finite; a tiny dv keeps the division, which cannot
    # overflow to inf * 0.
    recip = abs(dv) > 1e-200
    inv_dv = 1.0 / dv if recip else 0.0
    for s in range(s_first, s_last + 1):
        # Part of the segment with v in [s, s + 1] (widened), as a range of u: segment
        # parameters, then clamping.
        a = max(vlo, s - SLACK_CELLS)
        b = min(vhi, s + 1.0 + SLACK_CELLS)
        if recip:
            ta = min(max((a - v0) * inv_dv, 0.0), 1.0)
            tb = min(max((b - v0) * inv_dv, 0.0), 1.0)
            ua = u0 + ta * du
            ub = u0 + tb * du
            ulo, uhi = min(ua, ub), max(ua, ub)
        elif dv != 0.0:
            ta = min(max((a - v0) / dv, 0.0), 1.0)
            tb = min(max((b - v0) / dv, 0.0), 1.0)
            ua = u0 + ta * du
            ub = u0 + tb * du
            ulo, uhi = min(ua, ub), max(ua, ub)
        else:
            ulo, uhi = min(u0, u1), max(u0, u1)
        first = max(_cell_floor(ulo - SLACK_CELLS, n_major), 0)
        last = min(_cell_floor(uhi + SLACK_CELLS, n_major), n_major - 1)
        if first > last:
            continue
        out[n, 0] = s
        out[n, 1] = first
        out[n, 2] = last
        n += 1
    return n, by_rows
