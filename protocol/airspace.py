"""The operating area of a relay fleet: keep-in polygon, altitude band, no-fly zones, separation.

Theory of operation. A scenario may carry an ``airspace`` object (docs/SCENARIO.md):

    keep_in_m         a simple polygon (local ENU metres) the relays must stay inside;
    altitude_band_m   [min, max] ENU altitudes the relays must fly between;
    no_fly_m          polygons the relays must stay out of (a hospital, a stadium);
    separation        two relays are separated when they are at least ``horizontal_m``
                      apart horizontally OR at least ``vertical_m`` apart vertically.

These are hard constraints: every planner keeps them (companion/control/safety.py), the
autopilot enforces the area with its own geofence, and the harness scores them from
the true positions. This module holds the format and the plain geometry that every
side needs (the SITL's fence breach test, the recorder's scoring): the signed
distance of points to a polygon's boundary, positive inside. It is vectorised numpy;
the planner's hot loop has its own numba kernel, tested against this one.

Signed distance. For a simple polygon P with edges e_i = [a_i, b_i] and a point q,

    d(q) = min_i |q - proj_{e_i}(q)|,    proj onto the segment: a + clip(t, 0, 1)(b - a),
                                          t = (q - a).(b - a) / |b - a|^2
    s(q) = +d(q) if q is inside P (even-odd crossing test), -d(q) otherwise,

so s >= m means "inside P and at least m from its boundary" (P shrunk by m), and
-s >= m means "outside P by at least m" (P grown by m).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from protocol.errors import ProtocolError, fmt_value

__all__ = [
    "Separation",
    "Airspace",
    "polygon_error",
    "signed_distance_m",
    "inside",
    "inside_point",
    "separated",
]

Ring = tuple[tuple[float, float], ...]


@dataclass(frozen=True)
class Separation:
    """Two relays are separated when ``horizontal_m`` apart horizontally, or ``vertical_m``
    vertically (issue defaults: 50 m / 15 m)."""

    horizontal_m: float = 50.0
    vertical_m: float = 15.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.horizontal_m) and self.horizontal_m > 0):
            raise ProtocolError("horizontal_m", f"must be > 0, got {fmt_value(self.horizontal_m)}")
        if not (np.isfinite(self.vertical_m) and self.vertical_m >= 0):
            raise ProtocolError("vertical_m", f"must be >= 0, got {fmt_value(self.vertical_m)}")


@dataclass(frozen=True)
class Airspace:
    """The operating area (module docstring). ``None`` parts are not constrained."""

    keep_in_m: Ring | None = None
    altitude_band_m: tuple[float, float] | None = None
    no_fly_m: tuple[Ring, ...] = ()
    separation: Separation = Separation()

    def __post_init__(self) -> None:
        if self.keep_in_m is not None:
            why = polygon_error(self.keep_in_m)
            if why:
                raise ProtocolError("keep_in_m", why)
        for i, ring in enumerate(self.no_fly_m):
            why = polygon_error(ring)
            if why:
                raise ProtocolError(f"no_fly_m[{i}]", why)
        band = self.altitude_band_m
        if band is not None:
            lo, hi = band
            if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
                raise ProtocolError("altitude_band_m",
                                    f"expected [min, max] with min < max, got [{lo:g}, {hi:g}]")

    def area_violation(self, pos_m: tuple[float, float, float] | np.ndarray) -> str:
        """Why a position breaks the area ("" when it does not): outside the keep-in,
        inside a no-fly zone, or outside the altitude band."""
        p = np.asarray(pos_m, dtype=np.float64).reshape(3)
        xy = p[None, :2]
        if self.keep_in_m is not None and not inside(self.keep_in_m, xy)[0]:
            return "outside airspace.keep_in_m"
        for i, ring in enumerate(self.no_fly_m):
            if inside(ring, xy)[0]:
                return f"inside airspace.no_fly_m[{i}]"
        if self.altitude_band_m is not None:
            lo, hi = self.altitude_band_m
            if not lo <= p[2] <= hi:
                return f"altitude {p[2]:g} m outside airspace.altitude_band_m [{lo:g}, {hi:g}]"
        return ""


def polygon_error(ring: Ring) -> str:
    """Why ``ring`` is not a simple polygon of positive area ("" when it is one)."""
    from shapely.geometry import Polygon
    from shapely.validation import explain_validity

    if len(ring) < 3:
        return f"needs at least 3 distinct vertices, got {len(ring)}"
    poly = Polygon(ring)
    if not poly.is_valid:
        return f"not a simple polygon: {explain_validity(poly)}"
    if poly.area <= 0:
        return "not a simple polygon: zero area"
    return ""


def _edges(ring: Ring | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(ring, dtype=np.float64).reshape(-1, 2)
    return a, np.roll(a, -1, axis=0)


def inside(ring: Ring | np.ndarray, points_m: np.ndarray) -> np.ndarray:
    """(P,) even-odd test of (P, 2) points against a polygon ring (points on an edge may
    fall either way)."""
    q = np.asarray(points_m, dtype=np.float64).reshape(-1, 2)
    a, b = _edges(ring)
    qx, qy = q[:, :1], q[:, 1:]
    straddles = (a[:, 1] > qy) != (b[:, 1] > qy)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_cross = a[:, 0] + (qy - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return (np.count_nonzero(straddles & (qx < x_cross), axis=1) % 2) == 1


def inside_point(ring: Ring, x_m: float, y_m: float) -> bool:
    """`inside` of one point, in plain floats: the same arithmetic in the same order, so
    the same answer, without numpy's per-call cost (the SITL tests its fence at every
    physics step)."""
    odd = False
    n = len(ring)
    for i in range(n):
        ax, ay = ring[i]
        bx, by = ring[i + 1 - n]  # the next vertex: np.roll(a, -1) of `inside`
        if (ay > y_m) != (by > y_m) and x_m < ax + (y_m - ay) * (bx - ax) / (by - ay):
            odd = not odd
    return odd


def signed_distance_m(ring: Ring | np.ndarray, points_m: np.ndarray) -> np.ndarray:
    """(P,) signed distance of (P, 2) points to the ring's boundary: + inside, - outside."""
    q = np.asarray(points_m, dtype=np.float64).reshape(-1, 2)
    a, b = _edges(ring)
    ab = b - a
    len2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
    t = np.clip(((q[:, None, :] - a[None]) * ab[None]).sum(-1) / len2, 0.0, 1.0)
    nearest = a[None] + t[..., None] * ab[None]
    d = np.sqrt(((q[:, None, :] - nearest) ** 2).sum(-1)).min(axis=1)
    return np.where(inside(ring, q), d, -d)


def separated(a_m: np.ndarray, b_m: np.ndarray, sep: Separation) -> np.ndarray:
    """(...,) whether positions (..., 3) a and b are separated (horizontally or vertically)."""
    a = np.asarray(a_m, dtype=np.float64)
    b = np.asarray(b_m, dtype=np.float64)
    horizontal = np.hypot(a[..., 0] - b[..., 0], a[..., 1] - b[..., 1])
    vertical = np.abs(a[..., 2] - b[..., 2])
    return (horizontal >= sep.horizontal_m) | (vertical >= sep.vertical_m)
