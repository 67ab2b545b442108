"""Inside intervals of a segment in a closed, outward-wound triangle mesh.

- Hits. Every triangle the line crosses is a hit, entering when dot(d, n) < 0 and
  exiting otherwise; the winding depth before t is the sum of these signs and the
  inside is where it is positive, so a segment may start inside and nested or
  overlapping shells are a union. The hit test is the watertight ray-triangle test of
  Woop, Benthin and Wald (2013): vertices are sheared into a frame where the line is
  the z axis, and the edge functions U, V, W, each computed from its two vertices
  alone, have exactly opposite values on the two triangles sharing an edge, so a hit
  on a shared edge belongs to exactly one of them.
- Ties. An edge function of exactly zero (a vertex on the line, the line through an
  edge) is resolved by a symbolic perturbation of the line, once to each side
  (`companion.comms.obstruction`, "Ties"); the mesh counts where it is inside for both.
- Checks. A closed mesh gives hit signs summing to zero; if rounding ever breaks that
  (a line within an ulp of a vertex), that mesh is redone by the generalised winding
  number (solid angles, van Oosterom and Strackee) at the midpoints between its
  surface crossings.

numba kernels, called by the batch kernel of `companion.comms.obstruction`.
"""

from __future__ import annotations

import math

from numba import njit

from companion.comms.obstruction_intervals import (
    _copy_list,
    _intersect_lists,
    _sort_inplace,
    _sort_pairs_inplace,
)


@njit(cache=True, nogil=True)
def _tie_sign(px, py, qx, qy, rule):
    """Sign of the edge function P x Q when it is exactly 0, under the perturbation
    origin -> rule * (eps, eps^2): (P - d) x (Q - d) = P x Q + (Q - P) x d."""
    if py != qy:
        return rule if py > qy else -rule
    if qx != px:
        return rule if qx > px else -rule
    return 0


@njit(cache=True, nogil=True)
def _edge_sign(e, px, py, qx, qy, rule):
    if e > 0.0:
        return 1
    if e < 0.0:
        return -1
    return _tie_sign(px, py, qx, qy, rule)


@njit(cache=True, nogil=True)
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


@njit(cache=True, nogil=True)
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


@njit(cache=True, nogil=True)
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


@njit(cache=True, nogil=True)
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
