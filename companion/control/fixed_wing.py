"""The relay aircraft's kinematic model, Eq. 18, integrated over unequal horizon steps.

Theory of operation. The state is x = (x, y, psi, omega): ENU position (m), heading
psi (rad, 0 = east, counter-clockwise positive) and turn rate omega (rad/s). The speed
v is constant and omega follows the commanded turn rate u through a first-order lag
(Eq. 18):

    x' = v cos psi,   y' = v sin psi,   psi' = omega,   omega' = (u - omega) / tau.

The paper discretises Eq. 18 with one Euler step per horizon step (Eq. 21); at 20 m/s
a 5 s step is then 100 m of straight line while the aircraft turns (PAPER-NOTES).
Here each horizon step of length dt, with u held constant, is split into
n = ceil(dt / substep_s) equal sub-steps h = dt / n <= substep_s. Over a sub-step the
turn-rate and heading parts of Eq. 18 are linear and are solved exactly:

    omega(s) = u + (omega_0 - u) e^{-s/tau}
    psi(s)   = psi_0 + u s + (omega_0 - u) tau (1 - e^{-s/tau}),

so the lag is exact at any step length. The position is then a pure quadrature of
v (cos psi(s), sin psi(s)), done with Simpson's rule on each sub-step (classic RK4
reduces to Simpson's rule when the right-hand side depends on time only); its error
per sub-step is h^5 / 2880 * max |d^4/ds^4 (v cos psi)|: at h = 0.1 s, v = 20 m/s and
tau = 1/3 s about 5e-7 m in the sharpest lag transient (omega jumping by 0.4 rad/s),
and below 1e-10 m in a steady turn.

The cos and sin of the heading at each sub-step's middle and end are the previous ones
rotated by the heading's increment (angle addition, with short Taylor polynomials of the
small increment), so that the sub-step loop calls no library trigonometry and runs over
all candidates at once in vector instructions (`_advance_kernel`); the integration
matches the library's cos and sin to about 1e-12 m over a 5 s step.

Wind. psi is the heading through the air mass, v the airspeed; a steady wind w (ENU,
m/s) adds its drift, so the ground track is

    x' = v cos psi + w_x,   y' = v sin psi + w_y,

exactly w h more per sub-step (issue 11: the plans are ground tracks, the positions
that will actually be flown). With w = 0 the results are bit-identical to no wind.

Heading is kept unwrapped (continuous), which is what the integration needs;
`wrap_heading_rad` maps it to [-pi, pi) for display or for messages.

`propagate` is the pure, vectorised entry point (many candidate command sequences
from one or many start states); its numba kernel is `_advance_kernel`.
`reference_propagate` integrates the full four-state Eq. 18 with classic RK4 on the
same sub-steps in plain Python; the tests compare the two.
"""

from __future__ import annotations

import logging
import math

import numpy as np
from numba import njit

from protocol.params import FleetParams

__all__ = [
    "STATE_FIELDS",
    "substep_counts",
    "advance",
    "advance_path",
    "sequence_path",
    "substep_offsets_s",
    "propagate",
    "reference_propagate",
    "wrap_heading_rad",
]

log = logging.getLogger(__name__)

# Layout of a state vector (last axis of every state array).
STATE_FIELDS = ("x_m", "y_m", "heading_rad", "turn_rate_rad_s")


def substep_counts(steps_s: np.ndarray, substep_s: float) -> np.ndarray:
    """Sub-steps per horizon step: the least n with dt / n <= substep_s (PAPER-NOTES)."""
    steps = np.asarray(steps_s, dtype=np.float64)
    # The 1e-9 keeps an exact multiple (0.5 s / 0.1 s) from rounding up to one more.
    return np.maximum(1, np.ceil(steps / substep_s - 1e-9)).astype(np.int64)


_NO_WIND = (0.0, 0.0)


# Largest heading increment per sub-step rotated by the Taylor polynomials of
# `_advance_kernel`: their truncation error, |d|^12 / 12! for the cosine, is below 1e-17
# there. The grid's increments are ten times smaller (|u| h + |omega - u| tau (1 - e^{-h/tau})
# <= 0.055 rad at 0.2 rad/s and h = 0.1 s).
ROTATION_MAX_RAD = 0.2


@njit(cache=True, nogil=True, inline="always")
def _cos_sin_small(d):
    """cos d and sin d for |d| <= ROTATION_MAX_RAD: Taylor polynomials through d^10, d^11."""
    d2 = d * d
    c = 1.0 + d2 * (-1.0 / 2 + d2 * (1.0 / 24 + d2 * (-1.0 / 720 + d2 * (
        1.0 / 40320 + d2 * (-1.0 / 3628800)))))
    s = d * (1.0 + d2 * (-1.0 / 6 + d2 * (1.0 / 120 + d2 * (-1.0 / 5040 + d2 * (
        1.0 / 362880 + d2 * (-1.0 / 39916800))))))
    return c, s


@njit(cache=True, nogil=True)
def _advance_one(state, u, dt_s, n_sub, speed_m_s, tau_s, wind_x, wind_y, out, path, k):
    """Row k of `_advance_kernel` with the library's cos and sin at every sub-step: the
    path of an increment beyond ROTATION_MAX_RAD (an omega or u far off the grid)."""
    record = path.shape[0] == state.shape[0]
    h = dt_s / n_sub
    decay = math.exp(-h / tau_s)
    half_decay = math.exp(-0.5 * h / tau_s)
    x, y, psi, omega = state[k, 0], state[k, 1], state[k, 2], state[k, 3]
    uk = u[k]
    cos0 = math.cos(psi)
    sin0 = math.sin(psi)
    for j in range(n_sub):
        lag = omega - uk
        psi_mid = psi + uk * 0.5 * h + lag * tau_s * (1.0 - half_decay)
        psi_end = psi + uk * h + lag * tau_s * (1.0 - decay)
        cos_mid, sin_mid = math.cos(psi_mid), math.sin(psi_mid)
        cos1, sin1 = math.cos(psi_end), math.sin(psi_end)
        x += speed_m_s * h / 6.0 * (cos0 + 4.0 * cos_mid + cos1) + wind_x * h
        y += speed_m_s * h / 6.0 * (sin0 + 4.0 * sin_mid + sin1) + wind_y * h
        if record:
            path[k, j, 0] = x
            path[k, j, 1] = y
        psi = psi_end
        omega = uk + lag * decay
        cos0, sin0 = cos1, sin1
    out[k, 0], out[k, 1], out[k, 2], out[k, 3] = x, y, psi, omega


@njit(cache=True, nogil=True)
def _advance_kernel(state, u, dt_s, n_sub, speed_m_s, tau_s, wind_x, wind_y, out, path):
    """Hold command u[k] for dt_s on start state[k]; write the end state to out[k] and,
    when ``path`` has K rows, the (x, y) ground position after each sub-step to
    path[k, :n_sub].

    The heading at a sub-step's middle and end is its start's plus an increment d
    (solution of Eq. 18), so their cos and sin are the start's rotated by d
    (cos(psi + d) = cos psi cos d - sin psi sin d, and so on), with cos d and sin d from
    `_cos_sin_small`: no library trigonometry inside the loop, and the loop over the
    K rows (innermost) compiles to vector instructions. The rotation is anchored by the
    library's cos and sin of the start heading; over the <= 50 sub-steps of a horizon step
    its rounding stays below 1e-13. A row whose increments can exceed ROTATION_MAX_RAD
    (|d| <= |u| h + |omega_0 - u| tau (1 - e^{-h/tau}): the lag only decays) is
    integrated by `_advance_one` instead."""
    record = path.shape[0] == state.shape[0]
    n_rows = state.shape[0]
    h = dt_s / n_sub
    decay = math.exp(-h / tau_s)
    half_decay = math.exp(-0.5 * h / tau_s)
    lag_mid = tau_s * (1.0 - half_decay)
    lag_end = tau_s * (1.0 - decay)
    simpson = speed_m_s * h / 6.0
    drift_x, drift_y = wind_x * h, wind_y * h
    x = np.empty(n_rows)
    y = np.empty(n_rows)
    psi = np.empty(n_rows)
    omega = np.empty(n_rows)
    cos0 = np.empty(n_rows)
    sin0 = np.empty(n_rows)
    for k in range(n_rows):
        x[k], y[k], psi[k], omega[k] = state[k, 0], state[k, 1], state[k, 2], state[k, 3]
        cos0[k] = math.cos(psi[k])
        sin0[k] = math.sin(psi[k])
    for j in range(n_sub):
        for k in range(n_rows):
            uk = u[k]
            lag = omega[k] - uk
            d_mid = uk * 0.5 * h + lag * lag_mid
            d_end = uk * h + lag * lag_end
            c_mid, s_mid = _cos_sin_small(d_mid)
            c_end, s_end = _cos_sin_small(d_end)
            c, s = cos0[k], sin0[k]
            cos_mid = c * c_mid - s * s_mid
            sin_mid = s * c_mid + c * s_mid
            cos1 = c * c_end - s * s_end
            sin1 = s * c_end + c * s_end
            # Simpson's rule (= RK4 for a right-hand side in time only).
            x[k] += simpson * (c + 4.0 * cos_mid + cos1) + drift_x
            y[k] += simpson * (s + 4.0 * sin_mid + sin1) + drift_y
            psi[k] += d_end
            omega[k] = uk + lag * decay
            cos0[k] = cos1
            sin0[k] = sin1
        if record:
            for k in range(n_rows):
                path[k, j, 0] = x[k]
                path[k, j, 1] = y[k]
    for k in range(n_rows):
        out[k, 0], out[k, 1], out[k, 2], out[k, 3] = x[k], y[k], psi[k], omega[k]
        lag0 = abs(state[k, 3] - u[k])
        if abs(u[k]) * h + lag0 * lag_end > ROTATION_MAX_RAD:
            _advance_one(state, u, dt_s, n_sub, speed_m_s, tau_s, wind_x, wind_y, out, path, k)


def _check_state(state: object) -> np.ndarray:
    s = np.asarray(state, dtype=np.float64)
    if s.ndim not in (1, 2) or s.shape[-1] != 4:
        raise ValueError(f"state: expected shape (4,) or (K, 4) as {STATE_FIELDS}, "
                         f"got {s.shape}")
    if not np.all(np.isfinite(s)):
        raise ValueError("state: every component must be finite")
    return s


def _check_steps(steps_s: object) -> np.ndarray:
    steps = np.asarray(steps_s, dtype=np.float64)
    if steps.ndim != 1 or steps.size == 0:
        raise ValueError(f"steps_s: expected a non-empty 1-D array of step lengths, got "
                         f"shape {steps.shape}")
    if not np.all(np.isfinite(steps) & (steps > 0)):
        raise ValueError(f"steps_s: every step must be finite and > 0, got {steps.tolist()}")
    return steps


def _check_wind(wind_enu_m_s: object) -> tuple[float, float]:
    w = np.asarray(wind_enu_m_s, dtype=np.float64)
    if w.shape != (2,) or not np.all(np.isfinite(w)):
        raise ValueError(f"wind_enu_m_s: expected a finite (east, north) pair, got "
                         f"{np.asarray(wind_enu_m_s).tolist()}")
    return float(w[0]), float(w[1])


_NO_PATH = np.empty((0, 0, 2))


def advance(
    state: np.ndarray, command_rad_s: np.ndarray | float, dt_s: float, params: FleetParams,
    wind_enu_m_s: tuple[float, float] = _NO_WIND,
) -> np.ndarray:
    """States after holding ``command_rad_s`` for ``dt_s`` seconds, Eq. 18 (with the
    drift of a steady ``wind_enu_m_s``).

    ``state`` is (4,) or (K, 4); ``command_rad_s`` a scalar or (K,). Returns the same
    shape as ``state`` (K, 4 when either is batched).
    """
    out, _ = _advance(state, command_rad_s, dt_s, params, wind_enu_m_s, record=False)
    return out


def advance_path(
    state: np.ndarray, command_rad_s: np.ndarray | float, dt_s: float, params: FleetParams,
    wind_enu_m_s: tuple[float, float] = _NO_WIND,
) -> tuple[np.ndarray, np.ndarray]:
    """`advance` of (K, 4) states, plus the (K, n, 2) ground positions after each of its n
    sub-steps (`substep_counts`), at times (j + 1) dt_s / n."""
    out, path = _advance(state, command_rad_s, dt_s, params, wind_enu_m_s, record=True)
    return np.atleast_2d(out), path


@njit(cache=True, nogil=True)
def _sequence_kernel(state, u, steps_s, n_sub, speed_m_s, tau_s, wind_x, wind_y, out):
    """The ground positions after every sub-step of one sequence, rows of out."""
    cur = state.reshape(1, 4).copy()
    nxt = np.empty((1, 4))
    row = 0
    for i in range(u.shape[0]):
        seg = out[row:row + n_sub[i]].reshape(1, n_sub[i], 2)
        _advance_kernel(cur, u[i:i + 1], steps_s[i], n_sub[i], speed_m_s, tau_s, wind_x,
                        wind_y, nxt, seg)
        cur[:] = nxt
        row += n_sub[i]


def substep_offsets_s(steps_s: np.ndarray, substep_s: float) -> np.ndarray:
    """(S,) time offsets of the ends of every sub-step of the horizon steps ``steps_s``."""
    steps = _check_steps(steps_s)
    n_sub = substep_counts(steps, substep_s)
    starts = np.concatenate([[0.0], np.cumsum(steps)[:-1]])
    return np.concatenate([t0 + dt * np.arange(1, n + 1) / n
                           for t0, dt, n in zip(starts, steps, n_sub, strict=True)])


def sequence_path(state: np.ndarray, commands_rad_s: np.ndarray, steps_s: np.ndarray,
                  params: FleetParams, wind_enu_m_s: tuple[float, float] = _NO_WIND
                  ) -> np.ndarray:
    """(S, 2) ground positions after every sub-step of one command sequence
    (``commands_rad_s`` (N,) held over ``steps_s`` (N,)) from ``state`` (4,), in one
    compiled call, at the offsets `substep_offsets_s`: what a shared track samples."""
    s = np.ascontiguousarray(state, dtype=np.float64).reshape(4)
    steps = np.ascontiguousarray(steps_s, dtype=np.float64)
    u = np.ascontiguousarray(commands_rad_s, dtype=np.float64)
    n_sub = substep_counts(steps, params.substep_s)
    out = np.empty((int(n_sub.sum()), 2))
    _sequence_kernel(s, u, steps, n_sub, params.speed_m_s, params.tau_s,
                     float(wind_enu_m_s[0]), float(wind_enu_m_s[1]), out)
    return out


def _advance(state, command_rad_s, dt_s, params, wind_enu_m_s, *, record: bool):
    s = _check_state(state)
    wind_x, wind_y = _check_wind(wind_enu_m_s)
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise ValueError(f"dt_s: must be finite and > 0, got {dt_s!r}")
    u = np.asarray(command_rad_s, dtype=np.float64)
    if not np.all(np.isfinite(u)):
        raise ValueError("command_rad_s: every command must be finite")
    batched = s.ndim == 2 or u.ndim == 1
    k = max(len(s) if s.ndim == 2 else 1, u.size if u.ndim == 1 else 1)
    try:
        s2 = np.ascontiguousarray(np.broadcast_to(s, (k, 4)))
        u2 = np.ascontiguousarray(np.broadcast_to(u, (k,)))
    except ValueError:
        raise ValueError(f"command_rad_s: shape {u.shape} does not match state "
                         f"{s.shape}") from None
    out = np.empty((k, 4))
    n_sub = int(substep_counts(np.array([dt_s]), params.substep_s)[0])
    path = np.empty((k, n_sub, 2)) if record else _NO_PATH
    _advance_kernel(s2, u2, float(dt_s), n_sub, params.speed_m_s, params.tau_s, wind_x,
                    wind_y, out, path)
    return (out if batched else out[0]), path


def propagate(
    state: np.ndarray, commands_rad_s: np.ndarray, steps_s: np.ndarray, params: FleetParams,
    wind_enu_m_s: tuple[float, float] = _NO_WIND,
) -> np.ndarray:
    """The states at the horizon points t_0 = 0, t_1, ..., t_N of command sequences.

    ``state`` (4,) or (K, 4); ``commands_rad_s`` (N,) or (K, N), command k held over
    ``steps_s[k]``. Returns (K, N + 1, 4), or (N + 1, 4) when nothing is batched;
    index 0 is the start state.
    """
    s = _check_state(state)
    steps = _check_steps(steps_s)
    wind_x, wind_y = _check_wind(wind_enu_m_s)
    u = np.asarray(commands_rad_s, dtype=np.float64)
    if u.ndim not in (1, 2) or u.shape[-1] != len(steps):
        raise ValueError(f"commands_rad_s: expected shape ({len(steps)},) or (K, "
                         f"{len(steps)}) to match steps_s, got {u.shape}")
    if not np.all(np.isfinite(u)):
        raise ValueError("commands_rad_s: every command must be finite")
    batched = s.ndim == 2 or u.ndim == 2
    k = max(len(s) if s.ndim == 2 else 1, len(u) if u.ndim == 2 else 1)
    try:
        cur = np.ascontiguousarray(np.broadcast_to(s, (k, 4)))
        u2 = np.broadcast_to(u, (k, len(steps)))
    except ValueError:
        raise ValueError(f"commands_rad_s: shape {u.shape} does not match state "
                         f"{s.shape}") from None
    n_sub = substep_counts(steps, params.substep_s)
    out = np.empty((k, len(steps) + 1, 4))
    out[:, 0] = cur
    for i, dt in enumerate(steps):
        nxt = np.empty((k, 4))
        _advance_kernel(cur, np.ascontiguousarray(u2[:, i]), float(dt), int(n_sub[i]),
                        params.speed_m_s, params.tau_s, wind_x, wind_y, nxt, _NO_PATH)
        out[:, i + 1] = nxt
        cur = nxt
    return out if batched else out[0]


def _rhs(x: list[float], u: float, v: float, tau: float, w: tuple[float, float]
         ) -> list[float]:
    # Eq. 18, plus the wind's drift.
    return [v * math.cos(x[2]) + w[0], v * math.sin(x[2]) + w[1], x[3], (u - x[3]) / tau]


def reference_propagate(
    state: np.ndarray, commands_rad_s: np.ndarray, steps_s: np.ndarray, params: FleetParams,
    wind_enu_m_s: tuple[float, float] = _NO_WIND,
) -> np.ndarray:
    """Classic RK4 on all four states of Eq. 18, same sub-steps, one sequence, plain Python.

    ``state`` (4,), ``commands_rad_s`` (N,); returns (N + 1, 4).
    """
    x = [float(c) for c in _check_state(state).reshape(4)]
    steps = _check_steps(steps_s)
    v, tau = params.speed_m_s, params.tau_s
    w = _check_wind(wind_enu_m_s)
    n_sub = substep_counts(steps, params.substep_s)
    out = [list(x)]
    for dt, n, u in zip(steps, n_sub, np.asarray(commands_rad_s, dtype=float), strict=True):
        h = float(dt) / int(n)
        for _ in range(int(n)):
            k1 = _rhs(x, u, v, tau, w)
            k2 = _rhs([a + 0.5 * h * b for a, b in zip(x, k1, strict=True)], u, v, tau, w)
            k3 = _rhs([a + 0.5 * h * b for a, b in zip(x, k2, strict=True)], u, v, tau, w)
            k4 = _rhs([a + h * b for a, b in zip(x, k3, strict=True)], u, v, tau, w)
            x = [a + h / 6.0 * (p + 2.0 * q + 2.0 * r + s)
                 for a, p, q, r, s in zip(x, k1, k2, k3, k4, strict=True)]
        out.append(list(x))
    return np.array(out)


def wrap_heading_rad(heading_rad: np.ndarray | float) -> np.ndarray | float:
    """Heading mapped to [-pi, pi)."""
    return (np.asarray(heading_rad) + math.pi) % (2.0 * math.pi) - math.pi
