"""Inside intervals of a segment in a prism: footprint rings extruded over (zmin, zmax).

The segment's xy projection crosses the ring edges at sorted parameters c_1 < c_2 < ...;
by the even-odd rule the line is inside on [c_1, c_2], [c_3, c_4], ... Each ring vertex
is classified once as left or right of the line (sign of the 2-D cross product), and an
edge crosses exactly when its ends differ, so a line through a vertex counts one
crossing or a touching pair, never a half. These intervals are clipped to the box
(bounding box, hence z) interval. A vertical segment is a point in xy: it is inside
over its z overlap when the point is inside, tested the same way on a horizontal line
through it.

A vertex exactly on the line is a tie, resolved by a symbolic perturbation of the line
to either side (`companion.comms.obstruction`, "Ties"): the prism counts where it is
inside for both. numba kernels, called by the batch kernel of
`companion.comms.obstruction`.
"""

from __future__ import annotations

import math

from numba import njit

from companion.comms.obstruction_intervals import _copy_list, _intersect_lists, _sort_inplace


@njit(cache=True, nogil=True)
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


@njit(cache=True, nogil=True)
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


@njit(cache=True, nogil=True)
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
