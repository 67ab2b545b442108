"""Exact obstruction lengths: how much of a line of sight lies inside buildings (Eq. 6's l_b).

Theory of operation. A segment is p(t) = a + t (b - a), t in [0, 1]. Each building
yields the parameter intervals where p(t) is inside it; the intervals of all buildings
are merged (a metre inside two overlapping buildings counts once, PAPER-NOTES) and
l_b = |b - a| * (total length of the merged intervals). Nothing is sampled.

- Box: the slab method. On each axis the open slab lo < a + t d < hi is the interval
  between (lo - a) / d and (hi - a) / d (with precomputed 1 / d); an axis with d = 0 is
  either always or never inside. The box is the intersection of the three slabs.
- Prism (footprint rings extruded over (zmin, zmax)): the segment's xy projection
  crosses the ring edges at sorted parameters c_1 < c_2 < ...; by the even-odd rule the
  line is inside on [c_1, c_2], [c_3, c_4], ... Each ring vertex is classified once as
  left or right of the line (sign of the 2-D cross product), and an edge crosses exactly
  when its ends differ, so a line through a vertex counts one crossing or a touching
  pair, never a half. These intervals are clipped to the box (bounding box, hence z)
  interval. A vertical segment is a point in xy: it is inside over its z overlap when
  the point is inside, tested the same way on a horizontal line through it.
- Mesh (closed, outward wound): every triangle the line crosses is a hit, entering when
  dot(d, n) < 0 and exiting otherwise; the winding depth before t is the sum of these
  signs and the inside is where it is positive, so a segment may start inside and
  nested or overlapping shells are a union. The hit test is the watertight ray-triangle
  test of Woop, Benthin and Wald (2013): vertices are sheared into a frame where the line
  is the z axis, and the edge functions U, V, W, each computed from its two vertices
  alone, have exactly opposite values on the two triangles sharing an edge, so a hit on
  a shared edge belongs to exactly one of them.
- Ties. A value of exactly zero (a vertex on the line, the line through an edge) is
  resolved by a symbolic perturbation of the line (simulation of simplicity), once to
  each side; a building then counts where it is inside for both perturbations. So a
  segment that only grazes a building (along a wall or roof, over an edge or a corner)
  adds zero, and one through a vertex or an edge counts its crossing once.
- Checks. A closed mesh gives hit signs summing to zero; if rounding ever breaks that
  (a line within an ulp of a vertex), that mesh is redone by the generalised winding
  number (solid angles, van Oosterom and Strackee) at the midpoints between its surface
  crossings. Results are always finite, and clipped to [0, |b - a|].

The spatial index (`companion.comms.spatial_index`) limits each segment to the buildings in
the grid cells its xy projection crosses; each is tested once per segment (a stamp per
building). Kernels are numba-compiled, single-threaded; `reference_lengths_m` in
`companion.comms.obstruction_reference` is an independent slow implementation for tests.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from companion.comms.spatial_index import UniformGrid, segment_cell_ranges
from protocol.buildings import City
from protocol.fields import check

__all__ = ["Obstruction"]

KIND_BOX, KIND_PRISM, KIND_MESH = 0, 1, 2


# ---------------------------------------------------------------------------------------
# Small kernels
# ---------------------------------------------------------------------------------------
@njit(cache=True)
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


@njit(cache=True)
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


@njit(cache=True)
def _norm3(dx, dy, dz):
    """|d| without underflow or overflow of the squares."""
    m = max(abs(dx), abs(dy), abs(dz))
    if m == 0.0:
        return 0.0
    x = dx / m
    y = dy / m
    z = dz / m
    return m * math.sqrt(x * x + y * y + z * z)


@njit(cache=True)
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


@njit(cache=True)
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


@njit(cache=True)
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


@njit(cache=True)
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


@njit(cache=True)
def _copy_list(a, na, out, n_out):
    for i in range(na):
        out[n_out, 0] = a[i, 0]
        out[n_out, 1] = a[i, 1]
        n_out += 1
    return n_out


# ---------------------------------------------------------------------------------------
# Prisms
# ---------------------------------------------------------------------------------------
@njit(cache=True)
def _ring_crossings(vx, vy, ring_start, r0, r1, x0, y0, ex, ey, s_xy, rule, cross):
    """Parameters of the line's crossings with the rings r0..r1-1 (unsorted).

    The line is (x0, y0) + u (ex, ey) with (ex, ey) a unit vector; the parameter returned
    is u / s_xy. A vertex with cross product exactly 0 is on the line; ``rule`` +1 puts
    it on the left, -1 on the right (the line shifted infinitesimally to either side).
    Returns (number of crossings, whether any vertex was exactly on the line).
    """
    n = 0
    on_line = False
    for r in range(r0, r1):
        s = ring_start[r]
        e = ring_start[r + 1]
        px = vx[e - 1]
        py = vy[e - 1]
        pc = ex * (py - y0) - ey * (px - x0)
        pl = pc > 0.0 or (pc == 0.0 and rule > 0)
        for v in range(s, e):
            qx = vx[v]
            qy = vy[v]
            qc = ex * (qy - y0) - ey * (qx - x0)
            if qc == 0.0:
                on_line = True
            ql = qc > 0.0 or (qc == 0.0 and rule > 0)
            if pl != ql:
                # pc and qc differ in sign or one is 0, so pc - qc != 0.
                w = pc / (pc - qc)
                cx = px + w * (qx - px)
                cy = py + w * (qy - py)
                cross[n] = ((cx - x0) * ex + (cy - y0) * ey) / s_xy
                n += 1
            px = qx
            py = qy
            pc = qc
            pl = ql
    return n, on_line


@njit(cache=True)
def _prism_pass(vx, vy, ring_start, r0, r1, x0, y0, ex, ey, s_xy, rule, lo, hi, vertical,
                cross, out):
    """Inside intervals of one perturbation, clipped to [lo, hi], into out; (n, on_line)."""
    nc, on_line = _ring_crossings(vx, vy, ring_start, r0, r1, x0, y0, ex, ey, s_xy, rule, cross)
    _sort_inplace(cross, nc)
    n = 0
    if vertical:
        # The xy point is at parameter 0 of the horizontal test line; merge touching
        # pairs first, so that a point on an edge shared by two rings is inside.
        k = 0
        while k + 1 < nc:
            c0 = cross[k]
            c1 = cross[k + 1]
            k += 2
            while k + 1 < nc and cross[k] <= c1:
                c1 = max(c1, cross[k + 1])
                k += 2
            if c0 < 0.0 < c1:
                out[0, 0] = lo
                out[0, 1] = hi
                return 1, on_line
        return 0, on_line
    for k in range(0, nc - 1, 2):
        c0 = max(cross[k], lo)
        c1 = min(cross[k + 1], hi)
        if c1 > c0:
            out[n, 0] = c0
            out[n, 1] = c1
            n += 1
    return n, on_line


@njit(cache=True)
def _prism_intervals(vx, vy, ring_start, r0, r1, ax, ay, dx, dy, lo, hi,
                     cross, buf_a, buf_b, iv, n_iv):
    """Append the inside intervals of one prism (already clipped to its box) to iv."""
    sxy = math.hypot(dx, dy)  # no underflow: 0 only when dx = dy = 0
    vertical = sxy == 0.0
    if vertical:
        ex = 1.0
        ey = 0.0
        sxy = 1.0
    else:
        ex = dx / sxy
        ey = dy / sxy
    na, on_line = _prism_pass(vx, vy, ring_start, r0, r1, ax, ay, ex, ey, sxy, 1, lo, hi,
                              vertical, cross, buf_a)
    if not on_line:
        return _copy_list(buf_a, na, iv, n_iv)
    nb, _ = _prism_pass(vx, vy, ring_start, r0, r1, ax, ay, ex, ey, sxy, -1, lo, hi,
                        vertical, cross, buf_b)
    return _intersect_lists(buf_a, na, buf_b, nb, iv, n_iv)


# ---------------------------------------------------------------------------------------
# Meshes
# ---------------------------------------------------------------------------------------
@njit(cache=True)
def _tie_sign(px, py, qx, qy, rule):
    """Sign of the edge function P x Q when it is exactly 0, under the perturbation
    origin -> rule * (eps, eps^2): (P - d) x (Q - d) = P x Q + (Q - P) x d."""
    if py != qy:
        return rule if py > qy else -rule
    if qx != px:
        return rule if qx > px else -rule
    return 0


@njit(cache=True)
def _edge_sign(e, px, py, qx, qy, rule):
    if e > 0.0:
        return 1
    if e < 0.0:
        return -1
    return _tie_sign(px, py, qx, qy, rule)


@njit(cache=True)
def _mesh_pass(tri, f0, f1, okx, oky, okz, kx, ky, kz, sx, sy, dk, rule, lo, hi, hit_t,
               hit_s, out):
    """Inside intervals of one mesh for one perturbation, clipped to [lo, hi].

    (okx, oky, okz) are the segment start's coordinates on the axes (kx, ky, kz). Returns
    (n intervals, any exact zero met, consistent); inconsistent means that the hit signs
    did not sum to zero or that a hit had no defined parameter.
    """
    depth0 = 0
    total = 0
    nh = 0
    zero = False
    for f in range(f0, f1):
        # Vertices relative to a, sheared so the line is the z axis (Woop et al. 2013).
        a_x = tri[f, kx] - okx
        a_y = tri[f, ky] - oky
        a_z = tri[f, kz] - okz
        b_x = tri[f, 3 + kx] - okx
        b_y = tri[f, 3 + ky] - oky
        b_z = tri[f, 3 + kz] - okz
        c_x = tri[f, 6 + kx] - okx
        c_y = tri[f, 6 + ky] - oky
        c_z = tri[f, 6 + kz] - okz
        pax = a_x - sx * a_z
        pay = a_y - sy * a_z
        pbx = b_x - sx * b_z
        pby = b_y - sy * b_z
        pcx = c_x - sx * c_z
        pcy = c_y - sy * c_z
        # Edge functions; each depends on its two vertices only.
        u = pcx * pby - pcy * pbx
        v = pax * pcy - pay * pcx
        w = pbx * pay - pby * pax
        if u == 0.0 or v == 0.0 or w == 0.0:
            zero = True
        su = _edge_sign(u, pcx, pcy, pbx, pby, rule)
        sv = _edge_sign(v, pax, pay, pcx, pcy, rule)
        sw = _edge_sign(w, pbx, pby, pax, pay, rule)
        if su == 0 or su != sv or sv != sw:
            continue
        det = u + v + w
        if det == 0.0:
            return 0, zero, False
        # t = T / det with T = U Az + V Bz + W Cz and Az = A[kz] / d[kz] (Woop et al.),
        # divided in two steps so that a subnormal d[kz] overflows to inf, never to NaN.
        t = ((u * a_z + v * b_z + w * c_z) / det) / dk
        # det > 0: the triangle is clockwise seen along the line, i.e. dot(d, n) < 0.
        sign = 1 if su > 0 else -1
        total += sign
        if t <= lo:
            depth0 += sign
        elif t < hi:
            hit_t[nh] = t
            hit_s[nh] = sign
            nh += 1
    if total != 0:
        return 0, zero, False
    _sort_pairs_inplace(hit_t, hit_s, nh)
    n = 0
    depth = depth0
    cur = lo
    for k in range(nh):
        if depth > 0 and hit_t[k] > cur:
            out[n, 0] = cur
            out[n, 1] = hit_t[k]
            n += 1
        depth += hit_s[k]
        cur = hit_t[k]
    if depth > 0 and hi > cur:
        out[n, 0] = cur
        out[n, 1] = hi
        n += 1
    return n, zero, True


@njit(cache=True)
def _winding_number(tri, f0, f1, px, py, pz):
    """Generalised winding number of the mesh at p: sum of solid angles / 4 pi.

    Solid angle of a triangle (van Oosterom and Strackee 1983):
    tan(Omega / 2) = a . (b x c) / (|a||b||c| + (a.b)|c| + (b.c)|a| + (c.a)|b|).
    """
    total = 0.0
    for f in range(f0, f1):
        a0 = tri[f, 0] - px
        a1 = tri[f, 1] - py
        a2 = tri[f, 2] - pz
        b0 = tri[f, 3] - px
        b1 = tri[f, 4] - py
        b2 = tri[f, 5] - pz
        c0 = tri[f, 6] - px
        c1 = tri[f, 7] - py
        c2 = tri[f, 8] - pz
        la = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        lb = math.sqrt(b0 * b0 + b1 * b1 + b2 * b2)
        lc = math.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
        num = a0 * (b1 * c2 - b2 * c1) + a1 * (b2 * c0 - b0 * c2) + a2 * (b0 * c1 - b1 * c0)
        den = (la * lb * lc + (a0 * b0 + a1 * b1 + a2 * b2) * lc
               + (b0 * c0 + b1 * c1 + b2 * c2) * la + (c0 * a0 + c1 * a1 + c2 * a2) * lb)
        total += 2.0 * math.atan2(num, den)
    return total / (4.0 * math.pi)


@njit(cache=True)
def _mesh_by_winding(tri, f0, f1, ax, ay, az, dx, dy, dz, lo, hi, brk, iv, n_iv):
    """Fallback: split [lo, hi] at every plane crossing of a triangle, classify midpoints."""
    nb = 0
    brk[nb] = lo
    nb += 1
    for f in range(f0, f1):
        e1x = tri[f, 3] - tri[f, 0]
        e1y = tri[f, 4] - tri[f, 1]
        e1z = tri[f, 5] - tri[f, 2]
        e2x = tri[f, 6] - tri[f, 0]
        e2y = tri[f, 7] - tri[f, 1]
        e2z = tri[f, 8] - tri[f, 2]
        nx = e1y * e2z - e1z * e2y
        ny = e1z * e2x - e1x * e2z
        nz = e1x * e2y - e1y * e2x
        den = nx * dx + ny * dy + nz * dz
        if den == 0.0:
            continue
        t = (nx * (tri[f, 0] - ax) + ny * (tri[f, 1] - ay) + nz * (tri[f, 2] - az)) / den
        if lo < t < hi:
            brk[nb] = t
            nb += 1
    brk[nb] = hi
    nb += 1
    _sort_inplace(brk, nb)
    for k in range(nb - 1):
        t0 = brk[k]
        t1 = brk[k + 1]
        if t1 <= t0:
            continue
        tm = 0.5 * (t0 + t1)
        if _winding_number(tri, f0, f1, ax + tm * dx, ay + tm * dy, az + tm * dz) > 0.5:
            iv[n_iv, 0] = t0
            iv[n_iv, 1] = t1
            n_iv += 1
    return n_iv


@njit(cache=True)
def _mesh_intervals(tri, f0, f1, ax, ay, az, dx, dy, dz, lo, hi, hit_t, hit_s,
                    buf_a, buf_b, brk, iv, n_iv):
    """Append the inside intervals of one closed mesh (clipped to [lo, hi]) to iv."""
    adx = abs(dx)
    ady = abs(dy)
    adz = abs(dz)
    # kz: the dominant axis; (kx, ky, kz) a cyclic, hence right-handed, permutation,
    # swapped when d[kz] < 0 so that the sheared frame keeps the winding.
    if adx >= ady and adx >= adz:
        kz = 0
        dk = dx
    elif ady >= adz:
        kz = 1
        dk = dy
    else:
        kz = 2
        dk = dz
    kx = (kz + 1) % 3
    ky = (kx + 1) % 3
    if dk < 0.0:
        kx, ky = ky, kx
    d_kx = dx if kx == 0 else (dy if kx == 1 else dz)
    d_ky = dx if ky == 0 else (dy if ky == 1 else dz)
    sx = d_kx / dk
    sy = d_ky / dk
    okx = ax if kx == 0 else (ay if kx == 1 else az)
    oky = ax if ky == 0 else (ay if ky == 1 else az)
    okz = ax if kz == 0 else (ay if kz == 1 else az)
    na, zero, ok = _mesh_pass(tri, f0, f1, okx, oky, okz, kx, ky, kz, sx, sy, dk, 1, lo, hi,
                              hit_t, hit_s, buf_a)
    if ok and not zero:
        return _copy_list(buf_a, na, iv, n_iv)
    if ok:
        nb, _, ok = _mesh_pass(tri, f0, f1, okx, oky, okz, kx, ky, kz, sx, sy, dk, -1, lo, hi,
                               hit_t, hit_s, buf_b)
        if ok:
            return _intersect_lists(buf_a, na, buf_b, nb, iv, n_iv)
    return _mesh_by_winding(tri, f0, f1, ax, ay, az, dx, dy, dz, lo, hi, brk, iv, n_iv)


# ---------------------------------------------------------------------------------------
# The batch kernel
# ---------------------------------------------------------------------------------------
@njit(cache=True)
def _lengths_kernel(
    a, b,
    kind, item, bb,
    prism_ring_start, ring_start, vx, vy,
    mesh_face_start, tri,
    gx0, gy0, cell, nx, ny, cell_start, cell_items,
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
        seg = _norm3(dx, dy, dz)
        out_tests[k] = 0
        if seg == 0.0 or n_build == 0:
            out_len[k] = 0.0
            continue
        ix = 1.0 / dx if dx != 0.0 else 0.0
        iy = 1.0 / dy if dy != 0.0 else 0.0
        iz = 1.0 / dz if dz != 0.0 else 0.0
        nr, by_rows = segment_cell_ranges(ax, ay, ax + dx, ay + dy, gx0, gy0, cell, nx, ny,
                                          ranges)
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
            self.max_iv, self.max_cross, self.max_hits,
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
