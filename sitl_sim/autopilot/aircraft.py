"""Pure dynamics of the fixed-wing stand-in: Eq. 18 with actuator lag, wind and altitude hold.

State (x, y, z, psi, omega) in the scenario's ENU frame (psi = 0 east, CCW positive):

    x_dot = v cos(psi) + w_e,   y_dot = v sin(psi) + w_n          (Eq. 18, ground track =
    psi_dot = omega                                                  air velocity + wind)
    omega_dot = (u - omega) / tau,   u = clip(u_cmd, -omega_max, omega_max)   (Eqs. 18-19)

with constant airspeed v. `step` integrates one interval exactly for omega and psi,

    omega(s) = u + (omega_0 - u) e^(-s/tau)
    psi(s)   = psi_0 + u s + (omega_0 - u) tau (1 - e^(-s/tau)),

and for the position: in a steady turn (omega_0 = u) in closed form,
int_0^h cos(psi_0 + u s) ds = h sinc(u h / 2) cos(psi_0 + u h / 2); otherwise by
5-point Gauss-Legendre quadrature of v cos(psi(s)), v sin(psi(s)) on panels of at most
0.1 s (error O(h^10): below a micrometre per second at the physics rate). Since omega
is a convex combination of omega_0 and u, |omega| never exceeds omega_max.

Altitude hold (ours; the paper's model is 2-D): z_dot = clip((z_t - z) / tau_z,
-c_max, c_max), a rate-limited first-order approach to the target, integrated exactly
(a straight climb at c_max until |z_t - z| = c_max tau_z, then the exponential).
With the motor off (a forced disarm) the aircraft glides wings level, sinking at a
fixed rate, and stops when it reaches the ground (z = 0, the origin's altitude).

The attitude reported over MAVLink follows from the state: the coordinated-turn bank
phi = atan(-v omega / g) (NED roll, right wing down positive), the flight-path pitch
theta = asin(z_dot / v), and body rates from the Z-Y-X Euler kinematics with the
NED heading rate -omega.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import numpy as np

from protocol.fields import check
from protocol.mavlink_commands import STANDARD_GRAVITY_M_S2
from protocol.params import FleetParams
from protocol.telemetry import ned_yaw_from_enu_heading, wrap_pi

__all__ = [
    "AircraftParams",
    "AircraftState",
    "AircraftCommand",
    "Attitude",
    "step",
    "attitude",
    "ground_velocity_enu_m_s",
]

_MAX_PANEL_S = 0.1
_GL_NODES, _GL_WEIGHTS = (tuple(float(v) for v in a) for a in np.polynomial.legendre.leggauss(5))


@dataclass(frozen=True)
class AircraftParams:
    airspeed_m_s: float = 20.0  # v, Table 2
    tau_s: float = 1.0 / 3.0  # tau_omega, Table 2
    max_turn_rate_rad_s: float = 0.2  # omega_max, Table 2
    wind_enu_m_s: tuple[float, float] = (0.0, 0.0)  # steady wind (east, north), ours
    altitude_tau_s: float = 2.0  # tau_z of the altitude hold, ours
    max_climb_rate_m_s: float = 5.0  # c_max, ours
    glide_sink_rate_m_s: float = 2.0  # sink rate with the motor off, ours

    def __post_init__(self) -> None:
        for name in ("airspeed_m_s", "tau_s", "max_turn_rate_rad_s", "altitude_tau_s",
                     "max_climb_rate_m_s", "glide_sink_rate_m_s"):
            value = getattr(self, name)
            check(math.isfinite(value) and value > 0, name, value, "must be a finite number > 0")
        check(len(self.wind_enu_m_s) == 2 and all(math.isfinite(w) for w in self.wind_enu_m_s),
              "wind_enu_m_s", self.wind_enu_m_s, "must be two finite numbers (east, north)")

    @classmethod
    def from_fleet(cls, fleet: FleetParams, wind_enu_m_s=(0.0, 0.0)) -> AircraftParams:
        return cls(airspeed_m_s=fleet.speed_m_s, tau_s=fleet.tau_s,
                   max_turn_rate_rad_s=fleet.max_turn_rate_rad_s,
                   wind_enu_m_s=(float(wind_enu_m_s[0]), float(wind_enu_m_s[1])))

    @property
    def loiter_radius_m(self) -> float:
        """v / omega_max, the tightest steady circle in still air."""
        return self.airspeed_m_s / self.max_turn_rate_rad_s


# The state, the command and the attitude are immutable NamedTuples rather than frozen
# dataclasses: they are built at every physics step, and a frozen dataclass's __init__
# (one object.__setattr__ per field) costs several times a tuple's.
class AircraftState(NamedTuple):
    x_m: float
    y_m: float
    z_m: float  # ENU up, metres above the scenario origin
    heading_rad: float  # psi, ENU, wrapped to (-pi, pi]
    turn_rate_rad_s: float = 0.0  # omega, ENU (CCW positive)
    applied_turn_rate_rad_s: float = 0.0  # u after the limit, during the last step
    climb_rate_m_s: float = 0.0  # z_dot at the end of the last step
    on_ground: bool = False

    @property
    def pos_enu_m(self) -> tuple[float, float, float]:
        return (self.x_m, self.y_m, self.z_m)


class AircraftCommand(NamedTuple):
    turn_rate_rad_s: float = 0.0  # u_omega, ENU; limited to +-omega_max by `step`
    target_alt_m: float | None = None  # ENU z to hold; None holds the current altitude
    motor_on: bool = True


class Attitude(NamedTuple):
    """NED attitude and FRD body rates, as MAVLink's ATTITUDE carries them."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    roll_rate_rad_s: float
    pitch_rate_rad_s: float
    yaw_rate_rad_s: float


def ground_velocity_enu_m_s(state: AircraftState, params: AircraftParams) -> tuple[float, ...]:
    """(v_e, v_n, v_u): air velocity plus wind, and the climb rate; zero on the ground."""
    if state.on_ground:
        return (0.0, 0.0, 0.0)
    v = params.airspeed_m_s
    return (v * math.cos(state.heading_rad) + params.wind_enu_m_s[0],
            v * math.sin(state.heading_rad) + params.wind_enu_m_s[1],
            state.climb_rate_m_s)


@lru_cache(maxsize=16)
def _step_constants(dt: float, tau: float, tau_z: float) -> tuple:
    """What a step of ``dt`` needs that depends only on dt and the time constants, once
    per (dt, tau, tau_z) rather than at every step: (e^(-dt/tau), expm1(-dt/tau),
    e^(-dt/tau_z), the panel width h, and the quadrature nodes ((s_j, w_j,
    expm1(-s_j/tau)), ...) of all panels in order)."""
    n = max(1, math.ceil(dt / _MAX_PANEL_S))
    h = dt / n
    nodes = []
    for k in range(n):
        mid = (k + 0.5) * h
        for node, weight in zip(_GL_NODES, _GL_WEIGHTS, strict=True):
            s = mid + 0.5 * h * node
            nodes.append((s, weight, math.expm1(-s / tau)))
    return (math.exp(-dt / tau), math.expm1(-dt / tau), math.exp(-dt / tau_z), h,
            tuple(nodes))


def _air_displacement(psi0: float, omega0: float, u: float, tau: float, v: float,
                      dt: float, h: float, nodes: tuple) -> tuple[float, float]:
    """int_0^dt v (cos psi(s), sin psi(s)) ds, on the panels (h, nodes) of
    `_step_constants`."""
    d = omega0 - u
    if d == 0.0:
        half = 0.5 * u * dt
        length = dt if half == 0.0 else dt * math.sin(half) / half  # dt sinc(u dt / 2)
        return (v * length * math.cos(psi0 + half), v * length * math.sin(psi0 + half))
    d_tau = d * tau
    cos, sin = math.cos, math.sin
    sx = sy = 0.0
    for s, weight, expm1_s in nodes:
        psi = psi0 + u * s - d_tau * expm1_s  # psi(s) = psi0 + u s - d tau expm1(-s/tau)
        sx += weight * cos(psi)
        sy += weight * sin(psi)
    return (0.5 * h * v * sx, 0.5 * h * v * sy)


def _altitude_hold(z: float, z_t: float, dt: float, tau_z: float,
                   c_max: float, exp_dt: float | None = None) -> tuple[float, float]:
    """(z, z_dot) after dt of z_dot = clip((z_t - z) / tau_z, -c_max, c_max);
    ``exp_dt``: e^(-dt/tau_z) if known."""
    e = z_t - z
    band = c_max * tau_z
    if abs(e) > band:
        t_sat = (abs(e) - band) / c_max  # time spent at the rate limit
        if dt <= t_sat:
            return z + math.copysign(c_max * dt, e), math.copysign(c_max, e)
        dt -= t_sat
        e = math.copysign(band, e)
        exp_dt = None  # a shorter interval
    e_end = e * (math.exp(-dt / tau_z) if exp_dt is None else exp_dt)  # e_0 e^(-t/tau_z)
    return z_t - e_end, e_end / tau_z


def step(state: AircraftState, command: AircraftCommand, dt_s: float,
         params: AircraftParams) -> AircraftState:
    """The state ``dt_s`` seconds later under a constant ``command``."""
    check(math.isfinite(dt_s) and dt_s >= 0, "dt_s", dt_s, "must be a finite number >= 0")
    if state.on_ground or dt_s == 0.0:
        return state
    w_max = params.max_turn_rate_rad_s
    u = command.turn_rate_rad_s if command.motor_on else 0.0
    check(math.isfinite(u), "command.turn_rate_rad_s", u, "must be finite")
    u = min(w_max, max(-w_max, u))
    tau, v = params.tau_s, params.airspeed_m_s
    omega0, psi0 = state.turn_rate_rad_s, state.heading_rad
    exp_tau, expm1_tau, exp_tau_z, h, nodes = _step_constants(dt_s, tau,
                                                              params.altitude_tau_s)

    omega1 = u + (omega0 - u) * exp_tau  # omega(s) = u + (omega0 - u) e^(-s/tau)
    # psi(s) = psi0 + u s + (omega0 - u) tau (1 - e^(-s/tau))
    psi1 = psi0 + u * dt_s - (omega0 - u) * tau * expm1_tau
    ax, ay = _air_displacement(psi0, omega0, u, tau, v, dt_s, h, nodes)
    wind_e, wind_n = params.wind_enu_m_s
    x1 = state.x_m + ax + wind_e * dt_s
    y1 = state.y_m + ay + wind_n * dt_s

    if command.motor_on:
        z_t = state.z_m if command.target_alt_m is None else float(command.target_alt_m)
        z1, climb = _altitude_hold(state.z_m, z_t, dt_s, params.altitude_tau_s,
                                   params.max_climb_rate_m_s, exp_tau_z)
    else:
        climb = -params.glide_sink_rate_m_s
        z1 = state.z_m + climb * dt_s
    if z1 <= 0.0:
        return AircraftState(x1, y1, 0.0, wrap_pi(psi1), 0.0, 0.0, 0.0, on_ground=True)
    return AircraftState(x1, y1, z1, wrap_pi(psi1), omega1, u, climb)


def attitude(state: AircraftState, params: AircraftParams) -> Attitude:
    """The NED attitude and body rates of a coordinated turn in state ``state``."""
    v, g = params.airspeed_m_s, STANDARD_GRAVITY_M_S2
    yaw = ned_yaw_from_enu_heading(state.heading_rad)
    if state.on_ground:
        return Attitude(0.0, 0.0, yaw, 0.0, 0.0, 0.0)
    omega = state.turn_rate_rad_s
    phi = math.atan(-v * omega / g)
    theta = math.asin(max(-1.0, min(1.0, state.climb_rate_m_s / v)))
    psi_dot = -omega  # NED heading rate
    # phi_dot = d/dt atan(-v omega / g) with omega_dot = (u - omega) / tau
    omega_dot = (state.applied_turn_rate_rad_s - omega) / params.tau_s
    k = v / g
    phi_dot = -k * omega_dot / (1.0 + (k * omega) ** 2)
    # Z-Y-X kinematics with theta_dot = 0: p = phi_dot - psi_dot sin(theta),
    # q = psi_dot sin(phi) cos(theta), r = psi_dot cos(phi) cos(theta)
    p = phi_dot - psi_dot * math.sin(theta)
    q = psi_dot * math.sin(phi) * math.cos(theta)
    r = psi_dot * math.cos(phi) * math.cos(theta)
    return Attitude(phi, theta, yaw, p, q, r)
