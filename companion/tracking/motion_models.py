"""Ground-vehicle motion models for the tracker: exact F(dt) and Q(dt), Eq. 22.

Theory of operation
-------------------
Each horizontal axis carries (position, velocity, acceleration); the 6-state vector is
(x, vx, ax, y, vy, ay), the order of Eq. 22 and of Eq. 24's H. The two axes are
independent, so F and Q are block-diagonal in two identical 3x3 blocks, and
x_{k+1} = F(dt) x_k + eta_k with eta_k ~ N(0, Q(dt)) (Eq. 22).

Both models are continuous-time linear SDEs, dx = A x dt + b dw, discretised exactly for
any interval dt: F(dt) = exp(A dt), Q(dt) = int_0^dt F(s) b S b' F(s)' ds.

* ``ConstantAcceleration``: white-noise jerk of power spectral density q (m^2/s^5), the
  continuous Wiener-process acceleration model (Bar-Shalom, Li & Kirubarajan,
  *Estimation with Applications to Tracking and Navigation*, 2001, Sec. 6.2.3; Li &
  Jilkov, "Survey of maneuvering target tracking, Part I", IEEE TAES 39(4), 2003,
  Sec. 3, white-noise jerk model)::

      F = [[1, dt, dt^2/2], [0, 1, dt], [0, 0, 1]]
      Q = q [[dt^5/20, dt^4/8, dt^3/6], [dt^4/8, dt^3/3, dt^2/2], [dt^3/6, dt^2/2, dt]]

* ``Singer``: acceleration is a first-order Gauss-Markov process, da = -alpha a dt + dw,
  alpha = 1/tau_m, with stationary variance sigma_m^2, so the jerk intensity is
  2 alpha sigma_m^2 (Singer, "Estimating optimal tracking filter performance for manned
  maneuvering targets", IEEE TAES 6(4), 1970; Li & Jilkov 2003, Sec. 4, Singer model).
  With u = alpha dt::

      F = [[1, dt, (u - 1 + e^-u)/alpha^2], [0, 1, (1 - e^-u)/alpha], [0, 0, e^-u]]
      Q = 2 alpha sigma_m^2 [q_ij],  q_ij = g_ij(u) / (2 alpha^p_ij)
      g11 = 1 - e^-2u + 2u + 2u^3/3 - 2u^2 - 4u e^-u               (p = 5)
      g12 = e^-2u + 1 - 2e^-u + 2u e^-u - 2u + u^2                  (p = 4)
      g13 = 1 - e^-2u - 2u e^-u                                     (p = 3)
      g22 = 4e^-u - 3 - e^-2u + 2u                                  (p = 3)
      g23 = e^-2u + 1 - 2e^-u                                       (p = 2)
      g33 = 1 - e^-2u                                               (p = 1)

  For small u these closed forms cancel catastrophically (g11 is u^5/10 built from
  terms of order 1), so below ``_SERIES_BELOW_U`` each g is evaluated from its Taylor
  series, whose rational coefficients are computed exactly once at import. As
  alpha -> 0 with 2 alpha sigma_m^2 = q held fixed, Singer tends to the CA model.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from typing import Protocol

import numpy as np

from protocol.fields import check

__all__ = [
    "MotionModel",
    "ConstantAcceleration",
    "Singer",
    "per_axis",
    "ca_axis_transition",
    "ca_axis_noise",
    "singer_axis_transition",
    "singer_axis_noise",
    "STATE_DIM",
    "POS_INDEX",
]

STATE_DIM = 6
# Eq. 24: H picks x (index 0) and y (index 3) out of (x, vx, ax, y, vy, ay).
POS_INDEX = (0, 3)


class MotionModel(Protocol):
    """A linear-Gaussian motion model on the 6-state of Eq. 22.

    Implementations are immutable and hashable (frozen dataclasses): the tracker keeps
    the F and Q of recent intervals per model.
    """

    def transition(self, dt_s: float) -> np.ndarray:
        """F(dt), shape (6, 6)."""
        ...

    def process_noise(self, dt_s: float) -> np.ndarray:
        """Q(dt), shape (6, 6)."""
        ...


def _check_positive(name: str, value: float) -> None:
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    check(ok and math.isfinite(value) and value > 0, name, value,
          "must be a finite number > 0")


def _check_dt(dt_s: float) -> float:
    dt = float(dt_s)
    check(math.isfinite(dt) and dt >= 0.0, "dt_s", dt_s, "must be a finite number >= 0")
    return dt


def per_axis(block: np.ndarray) -> np.ndarray:
    """The 6x6 matrix of two independent axes sharing one 3x3 block (x block, y block)."""
    out = np.zeros((STATE_DIM, STATE_DIM))
    out[:3, :3] = block
    out[3:, 3:] = block
    return out


def ca_axis_transition(dt_s: float) -> np.ndarray:
    """F of one axis of the CA model (Bar-Shalom et al. 2001, Sec. 6.2.3)."""
    dt = _check_dt(dt_s)
    return np.array([[1.0, dt, 0.5 * dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])


def ca_axis_noise(dt_s: float, jerk_psd_m2_s5: float) -> np.ndarray:
    """Q of one axis of the CA model, white jerk of intensity q (Sec. 6.2.3)."""
    dt = _check_dt(dt_s)
    q = float(jerk_psd_m2_s5)
    dt2 = dt * dt
    dt3 = dt2 * dt
    return q * np.array(
        [
            [dt3 * dt2 / 20.0, dt2 * dt2 / 8.0, dt3 / 6.0],
            [dt2 * dt2 / 8.0, dt3 / 3.0, dt2 / 2.0],
            [dt3 / 6.0, dt2 / 2.0, dt],
        ]
    )


# Each g of the Singer model is a sum of terms c * u^m * e^(-n u), written (c, m, n).
_G_TERMS: dict[str, tuple[tuple[Fraction, int, int], ...]] = {
    "g11": (
        (Fraction(1), 0, 0), (Fraction(-1), 0, 2), (Fraction(2), 1, 0),
        (Fraction(2, 3), 3, 0), (Fraction(-2), 2, 0), (Fraction(-4), 1, 1),
    ),
    "g12": (
        (Fraction(1), 0, 2), (Fraction(1), 0, 0), (Fraction(-2), 0, 1),
        (Fraction(2), 1, 1), (Fraction(-2), 1, 0), (Fraction(1), 2, 0),
    ),
    "g13": ((Fraction(1), 0, 0), (Fraction(-1), 0, 2), (Fraction(-2), 1, 1)),
    "g22": ((Fraction(4), 0, 1), (Fraction(-3), 0, 0), (Fraction(-1), 0, 2), (Fraction(2), 1, 0)),
    "g23": ((Fraction(1), 0, 2), (Fraction(1), 0, 0), (Fraction(-2), 0, 1)),
    "g33": ((Fraction(1), 0, 0), (Fraction(-1), 0, 2)),
    # F13 * alpha^2 and F23 * alpha of the Singer transition.
    "f13": ((Fraction(1), 1, 0), (Fraction(-1), 0, 0), (Fraction(1), 0, 1)),
    "f23": ((Fraction(1), 0, 0), (Fraction(-1), 0, 1)),
}
# Below this u = alpha dt the Taylor series is used: with 30 terms the truncation error
# is below 2^30 u^30 / 30! < 1e-23, against g11(1) ~ 0.07, while the closed form at
# u = 1 loses about two digits to cancellation.
_SERIES_BELOW_U = 1.0
_SERIES_TERMS = 30


def _taylor_coefficients(terms: tuple[tuple[Fraction, int, int], ...]) -> np.ndarray:
    """Exact Taylor coefficients of sum c u^m e^(-n u): u^k gets c (-n)^(k-m) / (k-m)!."""
    coeffs = []
    for k in range(_SERIES_TERMS):
        total = Fraction(0)
        for c, m, n in terms:
            if k >= m:
                total += c * Fraction((-n) ** (k - m), math.factorial(k - m))
        coeffs.append(float(total))
    return np.array(coeffs)


_G_SERIES = {name: _taylor_coefficients(terms) for name, terms in _G_TERMS.items()}


def _g(name: str, u: float) -> float:
    if u < _SERIES_BELOW_U:
        return float(np.polynomial.polynomial.polyval(u, _G_SERIES[name]))
    return float(
        sum(float(c) * u**m * math.exp(-n * u) for c, m, n in _G_TERMS[name])
    )


def singer_axis_transition(dt_s: float, alpha_1_s: float) -> np.ndarray:
    """F of one axis of the Singer model (Singer 1970), alpha = 1/tau_m."""
    dt = _check_dt(dt_s)
    alpha = float(alpha_1_s)
    u = alpha * dt
    return np.array(
        [
            [1.0, dt, _g("f13", u) / alpha**2],
            [0.0, 1.0, _g("f23", u) / alpha],
            [0.0, 0.0, math.exp(-u)],
        ]
    )


def singer_axis_noise(dt_s: float, alpha_1_s: float, sigma_acc_m_s2: float) -> np.ndarray:
    """Q of one axis of the Singer model: 2 alpha sigma_m^2 g_ij(u) / (2 alpha^p_ij)."""
    dt = _check_dt(dt_s)
    alpha = float(alpha_1_s)
    u = alpha * dt
    # 2 alpha sigma^2 / (2 alpha^p) = sigma^2 / alpha^(p - 1)
    s2 = float(sigma_acc_m_s2) ** 2
    q11 = s2 * _g("g11", u) / alpha**4
    q12 = s2 * _g("g12", u) / alpha**3
    q13 = s2 * _g("g13", u) / alpha**2
    q22 = s2 * _g("g22", u) / alpha**2
    q23 = s2 * _g("g23", u) / alpha
    q33 = s2 * _g("g33", u)
    return np.array([[q11, q12, q13], [q12, q22, q23], [q13, q23, q33]])


@dataclass(frozen=True)
class ConstantAcceleration:
    """Per-axis CA model driven by white jerk of intensity ``jerk_psd_m2_s5``."""

    jerk_psd_m2_s5: float

    def __post_init__(self) -> None:
        _check_positive("jerk_psd_m2_s5", self.jerk_psd_m2_s5)

    def transition(self, dt_s: float) -> np.ndarray:
        return per_axis(ca_axis_transition(dt_s))

    def process_noise(self, dt_s: float) -> np.ndarray:
        return per_axis(ca_axis_noise(dt_s, self.jerk_psd_m2_s5))


@dataclass(frozen=True)
class Singer:
    """Per-axis Singer model: manoeuvre time constant tau_m, RMS acceleration sigma_m."""

    tau_s: float
    sigma_acc_m_s2: float

    def __post_init__(self) -> None:
        _check_positive("singer_tau_s", self.tau_s)
        _check_positive("singer_sigma_acc_m_s2", self.sigma_acc_m_s2)

    @property
    def alpha_1_s(self) -> float:
        """alpha = 1 / tau_m, the manoeuvre decorrelation rate."""
        return 1.0 / self.tau_s

    def transition(self, dt_s: float) -> np.ndarray:
        return per_axis(singer_axis_transition(dt_s, self.alpha_1_s))

    def process_noise(self, dt_s: float) -> np.ndarray:
        return per_axis(singer_axis_noise(dt_s, self.alpha_1_s, self.sigma_acc_m_s2))
