"""The tracker's Kalman predict and gated update as numba kernels, with filterpy as reference.

The tracker (`companion.tracking.tracker`, Sec. 4.2.2, Eqs. 22-25) runs one predict and one
update per GPS fix. filterpy's ``predict`` and ``update`` do each with a dozen numpy
calls on 6x6 matrices, about 0.2 ms a fix; here the same arithmetic runs in one
compiled call each:

    predict(x, P, F, Q)              x = F x,  P = F P F' + Q
    gated_update(x, P, z, R, H, g)   y = z - H x,  S = H P H' + R,  NIS = y' S^-1 y;
                                     if NIS <= g (the gate):  K = P H' S^-1,
                                     x = x + K y,  P = (I - K H) P (I - K H)' + K R K'
                                     (Joseph form, as filterpy), then P = (P + P') / 2
    predict_gated_update(x, P, F, Q, z, R, H, g)
                                     the two in one call, the tracker's step per fix:
                                     the same compiled arithmetic in the same order, so
                                     the same bits, without a second call's overhead

S is 2x2 (the GPS measures x and y, Eq. 24) and is inverted in closed form,
S^-1 = [[s11, -s01], [-s10, s00]] / (s00 s11 - s01 s10); filterpy inverts it with
LAPACK, so the two agree to rounding (tests/companion/test_kalman.py checks them
against each other). A singular or non-finite S gives NIS = inf: the fix is gated out.

`reference_predict` and `reference_update` are filterpy's own functions (imported on
first use: filterpy imports scipy, about 70 MB that the companion otherwise never
loads).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["predict", "gated_update", "predict_gated_update", "reference_predict",
           "reference_update", "warm_up"]


@njit(cache=True, nogil=True)
def _mul(A, B, out, transpose_b):
    """out = A B (or A B' with ``transpose_b``), by plain loops: tiny matrices."""
    n, m = out.shape
    inner = A.shape[1]
    for i in range(n):
        for j in range(m):
            acc = 0.0
            for k in range(inner):
                acc += A[i, k] * (B[j, k] if transpose_b else B[k, j])
            out[i, j] = acc


@njit(cache=True, nogil=True)
def _predict(x, P, F, Q, x_out, P_out):
    n = x.shape[0]
    for i in range(n):
        acc = 0.0
        for k in range(n):
            acc += F[i, k] * x[k]
        x_out[i] = acc
    FP = np.empty((n, n))
    _mul(F, P, FP, False)
    _mul(FP, F, P_out, True)
    P_out += Q


@njit(cache=True, nogil=True)
def _gated_update(x, P, z, R, H, gate, x_out, P_out):
    """Writes the posterior into x_out, P_out if NIS <= gate; returns (NIS, written)."""
    n = x.shape[0]
    m = z.shape[0]  # 2: the kernel inverts S in closed form
    PHt = np.empty((n, m))
    _mul(P, H, PHt, True)
    S = np.empty((m, m))
    _mul(H, PHt, S, False)
    S += R
    y = np.empty(m)
    for i in range(m):
        acc = 0.0
        for k in range(n):
            acc += H[i, k] * x[k]
        y[i] = z[i] - acc
    det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
    if not (math.isfinite(det) and det != 0.0):
        return math.inf, False
    Si = np.empty((m, m))
    Si[0, 0] = S[1, 1] / det
    Si[0, 1] = -S[0, 1] / det
    Si[1, 0] = -S[1, 0] / det
    Si[1, 1] = S[0, 0] / det
    nis = 0.0
    for i in range(m):
        for j in range(m):
            nis += y[i] * Si[i, j] * y[j]
    if not nis <= gate:
        return nis, False
    K = np.empty((n, m))
    _mul(PHt, Si, K, False)
    for i in range(n):
        acc = 0.0
        for k in range(m):
            acc += K[i, k] * y[k]
        x_out[i] = x[i] + acc
    A = np.empty((n, n))  # I - K H
    _mul(K, H, A, False)
    for i in range(n):
        for j in range(n):
            A[i, j] = (1.0 if i == j else 0.0) - A[i, j]
    AP = np.empty((n, n))
    _mul(A, P, AP, False)
    _mul(AP, A, P_out, True)
    KR = np.empty((n, m))
    _mul(K, R, KR, False)
    KRKt = np.empty((n, n))
    _mul(KR, K, KRKt, True)
    P_out += KRKt
    for i in range(n):  # Joseph form is symmetric in exact arithmetic: remove rounding
        for j in range(i + 1, n):
            s = 0.5 * (P_out[i, j] + P_out[j, i])
            P_out[i, j] = s
            P_out[j, i] = s
    return nis, True


@njit(cache=True, nogil=True)
def _predict_gated_update(x, P, F, Q, z, R, H, gate, x_out, P_out):
    """`_predict` into a prior, then `_gated_update` of it into x_out, P_out."""
    x_prior = np.empty(x.shape[0])
    P_prior = np.empty(P.shape)
    _predict(x, P, F, Q, x_prior, P_prior)
    return _gated_update(x_prior, P_prior, z, R, H, gate, x_out, P_out)


def predict(x: np.ndarray, P: np.ndarray, F: np.ndarray, Q: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray]:
    """The prior: x = F x, P = F P F' + Q (new arrays)."""
    x_out = np.empty(x.shape[0])
    P_out = np.empty(P.shape)
    _predict(x, P, F, Q, x_out, P_out)
    return x_out, P_out


def gated_update(x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray, H: np.ndarray,
                 gate: float = math.inf) -> tuple[np.ndarray | None, np.ndarray | None, float]:
    """(x, P, NIS) after the measurement z if NIS <= ``gate``, else (None, None, NIS)."""
    x_out = np.empty(x.shape[0])
    P_out = np.empty(P.shape)
    nis, written = _gated_update(x, P, z, R, H, float(gate), x_out, P_out)
    if not written:
        return None, None, nis
    return x_out, P_out, nis


def predict_gated_update(x: np.ndarray, P: np.ndarray, F: np.ndarray, Q: np.ndarray,
                         z: np.ndarray, R: np.ndarray, H: np.ndarray, gate: float = math.inf
                         ) -> tuple[np.ndarray | None, np.ndarray | None, float]:
    """`gated_update` of `predict`'s prior in one call: (x, P, NIS) of the posterior if
    NIS <= ``gate``, else (None, None, NIS)."""
    x_out = np.empty(x.shape[0])
    P_out = np.empty(P.shape)
    nis, written = _predict_gated_update(x, P, F, Q, z, R, H, float(gate), x_out, P_out)
    if not written:
        return None, None, nis
    return x_out, P_out, nis


def reference_predict(x, P, F, Q):
    """filterpy.kalman.predict (the reference of `predict`)."""
    from filterpy.kalman import predict as kf_predict

    return kf_predict(x, P, F, Q)


def reference_update(x, P, z, R, H):
    """filterpy.kalman.update, symmetrised as the tracker does (the reference of
    `gated_update` with an infinite gate)."""
    from filterpy.kalman import update as kf_update

    x, P = kf_update(x, P, z, R, H)
    return x, 0.5 * (P + P.T)


def warm_up() -> None:
    """Compile or load the kernels now (before a timed loop)."""
    x, P = predict(np.zeros(6), np.eye(6), np.eye(6), np.zeros((6, 6)))
    H = np.zeros((2, 6))
    H[0, 0] = H[1, 3] = 1.0
    gated_update(x, P, np.zeros(2), np.eye(2), H)
    predict_gated_update(x, P, np.eye(6), np.zeros((6, 6)), np.zeros(2), np.eye(2), H)
