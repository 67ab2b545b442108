"""The GPS measurement of a ground vehicle: z = H x + v (Sec. 4.2.2, Eqs. 23-25).

A GPS fix, already in local ENU metres, measures the position of the 6-state
x = (x, vx, ax, y, vy, ay) of Eq. 22: z = H x + v (Eq. 23), with H of Eq. 24 and
v ~ N(0, R), R = diag(sigma_x^2, sigma_y^2) (Eq. 25) built from the fix's stated
1-sigma accuracy, or from the default sigma when it states none. `validate_fix` turns
a raw fix into z and R, or raises `InvalidFixError` naming the field: a fix that is
non-finite, of the wrong shape or of bad accuracy never enters a filter. The height of
a 3-D fix is kept beside z, not filtered.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import lru_cache

import msgspec
import numpy as np

from companion.tracking.motion_models import POS_INDEX, STATE_DIM
from protocol.errors import ProtocolError, fmt_value

__all__ = ["H", "InvalidFixError", "Fix", "measurement_covariance", "validate_fix"]

# Eq. 24: the GPS measures x and y.
H = np.zeros((2, STATE_DIM))
H[0, POS_INDEX[0]] = 1.0
H[1, POS_INDEX[1]] = 1.0
H.flags.writeable = False


class InvalidFixError(ProtocolError):
    """A fix that must not enter a filter: non-finite, wrong shape or bad accuracy."""


class Fix(msgspec.Struct, frozen=True, eq=False):
    """A validated GPS fix: z (Eq. 23) and R (Eq. 25), with the measured height if any.

    A frozen msgspec Struct, like the tracker's other per-fix records (`FilterState`,
    `StepResult`, `UpdateResult`): immutable as a frozen dataclass, built in a quarter of
    its time, and several are built for every fix.
    """

    stamp_s: float
    z_m: np.ndarray  # (2,) east, north
    R_m2: np.ndarray  # (2, 2)
    alt_m: float | None


def measurement_covariance(
    accuracy_m: float | Sequence[float] | np.ndarray | None, default_sigma_m: float
) -> np.ndarray:
    """R = diag(sigma_x^2, sigma_y^2) (Eq. 25) from a 1-sigma accuracy.

    ``accuracy_m`` is None (use ``default_sigma_m`` on both axes), one number (both
    axes) or (sigma_x, sigma_y). Raises `InvalidFixError` naming ``accuracy_m``.
    """
    if accuracy_m is None or type(accuracy_m) is float:  # the common case, without numpy's
        s = default_sigma_m if accuracy_m is None else accuracy_m  # array handling
        if math.isfinite(s) and s > 0:
            R = np.zeros((2, 2))
            R[0, 0] = R[1, 1] = s * s
            return R
    if accuracy_m is None:
        sigma = np.array([default_sigma_m, default_sigma_m], dtype=float)
    else:
        try:
            sigma = np.asarray(accuracy_m, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidFixError("accuracy_m", f"is not numeric (got "
                                  f"{fmt_value(accuracy_m)})") from exc
        if sigma.ndim == 0:
            sigma = np.array([sigma, sigma])
        if sigma.shape != (2,):
            raise InvalidFixError("accuracy_m", "must be one sigma or (sigma_x, sigma_y) "
                                  f"(got shape {sigma.shape})")
    if not (np.all(np.isfinite(sigma)) and np.all(sigma > 0)):
        raise InvalidFixError("accuracy_m", f"must be finite and > 0 (got "
                              f"{fmt_value(sigma.tolist())})")
    return np.diag(sigma**2)


@lru_cache(maxsize=64)
def _isotropic_covariance(sigma_m: float) -> np.ndarray:
    """R = diag(sigma^2, sigma^2), read-only: fixes of one receiver share their accuracy."""
    R = np.zeros((2, 2))
    R[0, 0] = R[1, 1] = sigma_m * sigma_m
    R.flags.writeable = False
    return R


def validate_fix(
    stamp_s: float,
    pos_enu_m: Sequence[float] | np.ndarray,
    accuracy_m: float | Sequence[float] | np.ndarray | None,
    default_sigma_m: float,
) -> Fix:
    """Check a raw fix and build its z and R; raises `InvalidFixError` naming the field."""
    if type(stamp_s) is float and type(pos_enu_m) is tuple and len(pos_enu_m) == 3:
        # The common case (three floats from a decoded fix), without numpy's array handling.
        e_m, n_m, u_m = pos_enu_m
        sigma_m = default_sigma_m if accuracy_m is None else accuracy_m
        if type(e_m) is float and type(n_m) is float and type(u_m) is float and \
                type(sigma_m) is float and math.isfinite(stamp_s) and math.isfinite(e_m) and \
                math.isfinite(n_m) and math.isfinite(u_m) and math.isfinite(sigma_m) and \
                sigma_m > 0:
            z = np.array((e_m, n_m))
            z.setflags(write=False)
            return Fix(stamp_s, z, _isotropic_covariance(sigma_m), u_m)
    try:
        stamp = float(stamp_s)
    except (TypeError, ValueError) as exc:
        raise InvalidFixError("stamp_s", f"is not a number (got {fmt_value(stamp_s)})") from exc
    if not math.isfinite(stamp):
        raise InvalidFixError("stamp_s", f"must be finite (got {stamp!r})")
    try:
        pos = np.asarray(pos_enu_m, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidFixError("pos_enu_m", f"is not numeric (got {fmt_value(pos_enu_m)})") from exc
    if pos.shape not in ((2,), (3,)):
        raise InvalidFixError("pos_enu_m", f"must have shape (2,) or (3,) (got {pos.shape})")
    bad = np.flatnonzero(~np.isfinite(pos))
    if bad.size:
        i = int(bad[0])
        raise InvalidFixError(f"pos_enu_m[{i}]", f"must be finite (got {float(pos[i])!r})")
    R = measurement_covariance(accuracy_m, default_sigma_m)
    z = pos[:2].copy()
    z.flags.writeable = False
    R.flags.writeable = False
    return Fix(stamp, z, R, float(pos[2]) if pos.shape == (3,) else None)
