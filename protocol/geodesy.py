"""WGS84 geodetic <-> local ENU (x east, y north, z up, metres) about a scenario origin.

Thin, vectorised wrappers over pymap3d's exact ellipsoidal transforms (no flat-earth
approximation), so a GPS fix and the city model land in the same frame.
"""

from __future__ import annotations

import numpy as np
import pymap3d

from protocol.scenario import Origin

__all__ = ["enu_from_geodetic", "geodetic_from_enu"]


def enu_from_geodetic(lat_deg, lon_deg, alt_m, origin: Origin):
    """(e_m, n_m, u_m) of WGS84 points; scalars or arrays broadcast together."""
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
    lat, lon, alt = pymap3d.enu2geodetic(
        np.asarray(e_m, dtype=float),
        np.asarray(n_m, dtype=float),
        np.asarray(u_m, dtype=float),
        origin.lat_deg,
        origin.lon_deg,
        origin.alt_m,
    )
    return np.asarray(lat), np.asarray(lon), np.asarray(alt)
