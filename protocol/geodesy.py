"""WGS84 geodetic <-> local ENU (x east, y north, z up, metres) about a scenario origin.

Theory of operation. Both directions go through Earth-centred, Earth-fixed (ECEF)
coordinates with the exact ellipsoidal transforms (no flat-earth approximation), so a
GPS fix and the city model land in the same frame. With a, b the WGS84 semi-axes and
N(lat) = a^2 / hypot(a cos(lat), b sin(lat)) the prime-vertical radius of curvature:

    geodetic -> ECEF   x = (N + h) cos(lat) cos(lon),  y = (N + h) cos(lat) sin(lon),
                       z = (N b^2 / a^2 + h) sin(lat)
    ECEF -> ENU        the rotation R(lat0, lon0) of the offset from the origin's ECEF
                       point: e = -sin(lon0) dx + cos(lon0) dy,
                       n = -sin(lat0) t + cos(lat0) dz, u = cos(lat0) t + sin(lat0) dz,
                       t = cos(lon0) dx + sin(lon0) dy; ENU -> ECEF is R' plus the origin
    ECEF -> geodetic   You's closed form (You 2000, "Transformation of Cartesian to
                       Geodetic Coordinates without Iterations", J. Surv. Eng. 126(1)):
                       the reduced latitude beta of Eqs. 4a-4b with the one-step
                       correction of Eq. 13, then lat = atan(a tan(beta) / b) (Eq. 4c) and
                       the height of Eq. 7, negative inside the ellipsoid.

Arrays go through pymap3d, which implements exactly these formulas; ENU -> geodetic
arrays (a GPS epoch of every vehicle) take `_geodetic_from_enu_arrays`, pymap3d's own
sequence of numpy operations without its per-call checks and masks, so the same bits
at under half the cost; points at the centre, on the polar axis or at a pole go to
pymap3d itself. One finite point
(three scalars) takes a scalar path with the same operations in the same order on
Python floats: `math` where it rounds as numpy does (sqrt, sin, cos, unit conversions)
and numpy's scalar ufuncs for atan, tan, atan2 and hypot, whose libm and numpy
roundings can differ in the last bit. It thus reproduces pymap3d's results while
skipping its per-call array handling, which for one point costs some twenty times the
arithmetic; the origin's ECEF point and rotation are computed once per origin.
Anything else (arrays, NaN, infinities) goes to pymap3d.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np
import pymap3d

from protocol.scenario import Origin

__all__ = ["enu_from_geodetic", "enu_point", "geodetic_from_enu"]

# WGS84 semi-major and semi-minor axes, metres (pymap3d's "wgs84" ellipsoid).
_A = 6378137.0
_B = 6356752.31424518
_E = math.sqrt(_A**2 - _B**2)  # linear eccentricity, E of You (2000)
_LIM_PI2 = math.pi / 2 - float(np.finfo(np.float64).eps)  # |beta| beyond this is a pole
_ISCLOSE_ZERO = 1e-8  # numpy.isclose(x, 0)'s atol: You's singular cases


def _finite_point(a, b, c) -> tuple[float, float, float] | None:
    """(a, b, c) as floats if they are three finite scalars (the scalar path), else None."""
    if type(a) is float and type(b) is float and type(c) is float:  # the common case
        return (a, b, c) if math.isfinite(a) and math.isfinite(b) and math.isfinite(c) \
            else None
    if np.ndim(a) or np.ndim(b) or np.ndim(c):
        return None
    try:
        point = (float(a), float(b), float(c))
    except (TypeError, ValueError):
        return None
    return point if all(math.isfinite(v) for v in point) else None


def _geodetic2ecef(lat_rad: float, lon_rad: float, alt_m: float) -> tuple[float, float, float]:
    """ECEF (x, y, z) of a geodetic point (radians, metres)."""
    cos_lat, sin_lat = math.cos(lat_rad), math.sin(lat_rad)
    n_m = _A**2 / float(np.hypot(_A * cos_lat, _B * sin_lat))  # N(lat)
    return ((n_m + alt_m) * cos_lat * math.cos(lon_rad),
            (n_m + alt_m) * cos_lat * math.sin(lon_rad),
            (n_m * (_B / _A) ** 2 + alt_m) * sin_lat)


def _ecef2geodetic(x: float, y: float, z: float) -> tuple[float, float, float]:
    """(lat_deg, lon_deg, alt_m) of an ECEF point, You (2000) Eqs. 4a-4c, 7 and 13."""
    # Squares as pymap3d rounds them: x * x for its array inputs, pow() for r.
    r = math.sqrt(x * x + y * y + z * z)
    q = r**2 - _E**2
    u = math.sqrt(0.5 * q + 0.5 * float(np.hypot(q, 2 * _E * z)))  # Eq. 4a
    hxy = float(np.hypot(x, y))
    hu_e = float(np.hypot(u, _E))
    if abs(u) <= _ISCLOSE_ZERO or abs(hxy) <= _ISCLOSE_ZERO:
        # The centre or the polar axis: Eq. 4b divides by zero; beta is 0 or +-pi/2.
        beta = 0.0 if abs(z) <= _ISCLOSE_ZERO else math.copysign(math.pi / 2, z)
    else:
        beta = float(np.arctan(hu_e / u * z / hxy))  # Eq. 4b
        beta += ((_B * u - _A * hu_e + _E**2) * math.sin(beta)) / (
            _A * hu_e * 1 / math.cos(beta) - _E**2 * math.cos(beta))  # Eq. 13
    lat = float(np.arctan(_A / _B * float(np.tan(beta))))  # Eq. 4c
    cos_beta = math.cos(beta)
    if beta >= _LIM_PI2:
        lat, cos_beta = math.pi / 2, 0.0
    elif beta <= -_LIM_PI2:
        lat, cos_beta = -math.pi / 2, 0.0
    lon = float(np.arctan2(y, x))
    alt = float(np.hypot(z - _B * math.sin(beta), hxy - _A * cos_beta))  # Eq. 7
    if x * x / _A**2 + y * y / _A**2 + z * z / _B**2 < 1:
        alt = -alt  # inside the ellipsoid
    return math.degrees(lat), math.degrees(lon), alt


@lru_cache(maxsize=16)
def _frame(lat0_deg: float, lon0_deg: float, alt0_m: float):
    """The origin's ECEF point and the sines and cosines of its latitude and longitude."""
    lat0, lon0 = math.radians(lat0_deg), math.radians(lon0_deg)
    return (_geodetic2ecef(lat0, lon0, alt0_m),
            (math.sin(lat0), math.cos(lat0), math.sin(lon0), math.cos(lon0)))


def _enu_from_geodetic_point(lat_deg: float, lon_deg: float, alt_m: float, origin: Origin):
    (x0, y0, z0), (sl, cl, so, co) = _frame(origin.lat_deg, origin.lon_deg, origin.alt_m)
    x1, y1, z1 = _geodetic2ecef(math.radians(lat_deg), math.radians(lon_deg), alt_m)
    dx, dy, dz = x1 - x0, y1 - y0, z1 - z0
    t = co * dx + so * dy
    return -so * dx + co * dy, -sl * t + cl * dz, cl * t + sl * dz


def _geodetic_from_enu_point(e_m: float, n_m: float, u_m: float, origin: Origin):
    (x0, y0, z0), (sl, cl, so, co) = _frame(origin.lat_deg, origin.lon_deg, origin.alt_m)
    t = cl * u_m - sl * n_m
    w = sl * u_m + cl * n_m
    return _ecef2geodetic(x0 + (co * t - so * e_m), y0 + (so * t + co * e_m), z0 + w)


@lru_cache(maxsize=16)
def _frame_np(lat0_deg: float, lon0_deg: float, alt0_m: float):
    """The origin's ECEF point and the sines and cosines of its latitude and longitude,
    as pymap3d computes them (numpy scalars)."""
    lat0, lon0 = np.radians(lat0_deg), np.radians(lon0_deg)
    return (pymap3d.geodetic2ecef(lat0_deg, lon0_deg, alt0_m),
            (np.sin(lat0), np.cos(lat0), np.sin(lon0), np.cos(lon0)))


def _geodetic_from_enu_arrays(e_m: np.ndarray, n_m: np.ndarray, u_m: np.ndarray,
                              origin: Origin):
    """pymap3d.enu2geodetic of float arrays (at least one of them 1-D or more): its
    enu2ecef, then its ecef2geodetic, operation by operation (You 2000, module
    docstring); None where pymap3d would take a special case (|u| or hypot(x, y) within
    1e-8 of 0, or |beta| within an ulp of pi/2), which the caller leaves to pymap3d."""
    (x0, y0, z0), (sl, cl, so, co) = _frame_np(origin.lat_deg, origin.lon_deg, origin.alt_m)
    # enu2uvw, then the origin added (enu2ecef)
    t = cl * u_m - sl * n_m
    w = sl * u_m + cl * n_m
    x = x0 + (co * t - so * e_m)
    y = y0 + (so * t + co * e_m)
    z = z0 + w
    # ecef2geodetic, in pymap3d's order and types (a term it computes twice, once here)
    a, b = _A, _B
    x2, y2, z2 = x**2, y**2, z**2
    r = np.sqrt(x2 + y2 + z2)
    E = np.sqrt(a**2 - b**2)
    E2 = E**2
    q = r**2 - E2
    u = np.sqrt(0.5 * q + 0.5 * np.hypot(q, 2 * E * z))  # Eq. 4a
    hxy = np.hypot(x, y)
    huE = np.hypot(u, E)
    if (np.abs(u) <= _ISCLOSE_ZERO).any() or (np.abs(hxy) <= _ISCLOSE_ZERO).any():
        return None  # the centre or the polar axis
    beta = np.arctan(huE / u * z / hxy)  # Eq. 4b
    cos_beta = np.cos(beta)
    beta += ((b * u - a * huE + E2) * np.sin(beta)) / (
        a * huE * 1 / cos_beta - E2 * cos_beta)  # Eq. 13
    if (np.abs(beta) >= _LIM_PI2).any():
        return None  # a pole
    lat = np.arctan(a / b * np.tan(beta))  # Eq. 4c
    lon = np.arctan2(y, x)
    alt = np.hypot(z - b * np.sin(beta), hxy - a * np.cos(beta))  # Eq. 7
    inside = x2 / a**2 + y2 / a**2 + z2 / b**2 < 1
    if inside.any():
        alt[inside] = -alt[inside]
    return np.degrees(lat), np.degrees(lon), alt


def enu_point(lat_deg: float, lon_deg: float, alt_m: float, origin: Origin
              ) -> tuple[float, float, float] | None:
    """(e_m, n_m, u_m) of one finite WGS84 point as floats, exactly as
    `enu_from_geodetic` computes them; None if the three are not finite scalars."""
    point = _finite_point(lat_deg, lon_deg, alt_m)
    return None if point is None else _enu_from_geodetic_point(*point, origin)


def enu_from_geodetic(lat_deg, lon_deg, alt_m, origin: Origin):
    """(e_m, n_m, u_m) of WGS84 points; scalars or arrays broadcast together."""
    point = _finite_point(lat_deg, lon_deg, alt_m)
    if point is not None:
        e, n, u = _enu_from_geodetic_point(*point, origin)
        return np.asarray(e), np.asarray(n), np.asarray(u)
    e, n, u = pymap3d.geodetic2enu(
        np.asarray(lat_deg, dtype=float),
        np.asarray(lon_deg, dtype=float),
        np.asarray(alt_m, dtype=float),
        origin.lat_deg,
        origin.lon_deg,
        origin.alt_m,
    )
    return np.asarray(e), np.asarray(n), np.asarray(u)


def geodetic_from_enu(e_m, n_m, u_m, origin: Origin):
    """(lat_deg, lon_deg, alt_m) of local ENU points; inverse of enu_from_geodetic."""
    point = _finite_point(e_m, n_m, u_m)
    if point is not None:
        lat, lon, alt = _geodetic_from_enu_point(*point, origin)
        return np.asarray(lat), np.asarray(lon), np.asarray(alt)
    e, n, u = (np.asarray(v, dtype=float) for v in (e_m, n_m, u_m))
    out = None
    if max(e.ndim, n.ndim, u.ndim) > 0:
        out = _geodetic_from_enu_arrays(e, n, u, origin)
    lat, lon, alt = out if out is not None else pymap3d.enu2geodetic(
        e, n, u, origin.lat_deg, origin.lon_deg, origin.alt_m)
    return np.asarray(lat), np.asarray(lon), np.asarray(alt)
