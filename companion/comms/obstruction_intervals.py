"""Parameter intervals of a segment: the slab clip to a box, and interval-list algebra.

A segment is p(t) = a + t (b - a), t in [0, 1], and what lies inside a building is a
set of parameter intervals (`companion.comms.obstruction`). These numba kernels make
and combine such intervals:

- Box: the slab method. On each axis the open slab lo < a + t d < hi is the interval
  between (lo - a) / d and (hi - a) / d (with precomputed 1 / d); an axis with d = 0 is
  either always or never inside. The box is the intersection of the three slabs.
- The union of intervals is measured by sorting them by their low end and merging
  overlaps (a metre inside two overlapping buildings counts once); two sorted,
  disjoint lists intersect in one merge pass (used where a tie is resolved both ways,
  `companion.comms.obstruction_prisms` and `companion.comms.obstruction_meshes`).
- Short lists (24 entries or fewer) are sorted by insertion, longer ones by numpy.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _slab_axis(lo, hi, p, d, inv, t0, t1):
    """Clip (t0, t1) to the open slab lo < p + t d < hi; d != 0.

    Multiplies by the precomputed 1 / d, or divides when 1 / d overflowed (subnormal d):
    (lo - p) * inf could be 0 * inf = NaN, a division cannot.
    """
    if math.isinf(inv):
        ta = (lo - p) / d
        tb = (hi - p) / d
    else:
        ta = (lo - p) * inv
        tb = (hi - p) * inv
    if ta > tb:
        ta, tb = tb, ta
    return max(t0, ta), min(t1, tb)


@njit(cache=True, nogil=True)
def _slab_open(ax, ay, az, dx, dy, dz, ix, iy, iz, xmin, ymin, zmin, xmax, ymax, zmax):
    """(t0, t1): the segment's parameters inside the open box, within [0, 1]."""
    t0 = 0.0
    t1 = 1.0
    if dx != 0.0:
        t0, t1 = _slab_axis(xmin, xmax, ax, dx, ix, t0, t1)
    elif not (xmin < ax < xmax):
        return 1.0, 0.0
    if dy != 0.0:
        t0, t1 = _slab_axis(ymin, ymax, ay, dy, iy, t0, t1)
    elif not (ymin < ay < ymax):
        return 1.0, 0.0
    if dz != 0.0:
        t0, t1 = _slab_axis(zmin, zmax, az, dz, iz, t0, t1)
    elif not (zmin < az < zmax):
        return 1.0, 0.0
    return t0, t1


@njit(cache=True, nogil=True)
def _sort_inplace(x, n):
    """Ascending sort of x[:n]: insertion sort when short, numpy otherwise."""
    if n > 24:
        x[:n] = np.sort(x[:n])
        return
    for i in range(1, n):
        v = x[i]
        j = i - 1
        while j >= 0 and x[j] > v:
            x[j + 1] = x[j]
            j -= 1
        x[j + 1] = v


@njit(cache=True, nogil=True)
def _sort_pairs_inplace(t, s, n):
    """Sort hits (t, sign) by t."""
    if n > 24:
        order = np.argsort(t[:n])
        t[:n] = t[:n][order]
        s[:n] = s[:n][order]
        return
    for i in range(1, n):
        v = t[i]
        w = s[i]
        j = i - 1
        while j >= 0 and t[j] > v:
            t[j + 1] = t[j]
            s[j + 1] = s[j]
            j -= 1
        t[j + 1] = v
        s[j + 1] = w


@njit(cache=True, nogil=True)
def _union_length(iv, n):
    """Total length of the union of intervals iv[:n] (rows lo, hi); sorts iv[:n] by lo."""
    if n == 0:
        return 0.0
    if n > 24:
        order = np.argsort(iv[:n, 0])
        iv[:n] = iv[:n][order]
    else:
        for i in range(1, n):
            lo = iv[i, 0]
            hi = iv[i, 1]
            j = i - 1
            while j >= 0 and iv[j, 0] > lo:
                iv[j + 1, 0] = iv[j, 0]
                iv[j + 1, 1] = iv[j, 1]
                j -= 1
            iv[j + 1, 0] = lo
            iv[j + 1, 1] = hi
    total = 0.0
    cur_lo = iv[0, 0]
    cur_hi = iv[0, 1]
    for i in range(1, n):
        if iv[i, 0] > cur_hi:
            total += cur_hi - cur_lo
            cur_lo = iv[i, 0]
            cur_hi = iv[i, 1]
        elif iv[i, 1] > cur_hi:
            cur_hi = iv[i, 1]
    return total + (cur_hi - cur_lo)


@njit(cache=True, nogil=True)
def _intersect_lists(a, na, b, nb, out, n_out):
    """Append the intersection of two sorted, disjoint interval lists to out[n_out:]."""
    i = 0
    j = 0
    while i < na and j < nb:
        lo = max(a[i, 0], b[j, 0])
        hi = min(a[i, 1], b[j, 1])
        if hi > lo:
            out[n_out, 0] = lo
            out[n_out, 1] = hi
            n_out += 1
        if a[i, 1] < b[j, 1]:
            i += 1
        else:
            j += 1
    return n_out


@njit(cache=True, nogil=True)
def _copy_list(a, na, out, n_out):
    for i in range(na):
        out[n_out, 0] = a[i, 0]
        out[n_out, 1] = a[i, 1]
        n_out += 1
    return n_out
