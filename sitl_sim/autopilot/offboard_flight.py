"""A point-mass fixed wing for PX4 offboard attitude and body-rate control (pure).

In the modes where the autopilot's own TECS holds altitude and airspeed, the stand-in
flies Eq. 18 (`aircraft`). In PX4 OFFBOARD with attitude or body-rate setpoints TECS is
off (docs/en/flight_modes/offboard.md: only the attitude or rate controller runs), so
pitch and thrust decide the climb and the airspeed. This model makes that visible:
zero thrust sinks and slows the aircraft, as it would a real one.

State: ENU position, airspeed V, flight-path angle gamma, air-velocity course chi (ENU,
CCW), NED roll phi and pitch theta, sideslip beta (yaw minus course, NED sense). With
alpha = theta - gamma, lift per unit mass L = g (alpha / alpha_t) (V / V_t)^2 (alpha
limited to alpha_max: the stall), and

    V_dot      = a_T T - D - g sin(gamma)
    gamma_dot  = (L cos(phi) - g cos(gamma)) / V
    chi_dot    = -(L sin(phi) + k_beta beta) / (V cos(gamma))       (ENU, so a right bank
                                                                     turns clockwise)
    D          = D_t [ (V / V_t)^2 / 2 + (L / g)^2 (V_t / V)^2 / 2 + c_beta beta^2 ]

with D_t = g / (L/D) the drag at trim (parasitic and induced halves) and a_T = D_t / T_trim,
so that thrust T_trim holds level flight at V_t. Attitude setpoints are tracked by first-
order loops (PX4's FW_R_TC, FW_P_TC), roll limited to FW_R_LIM and pitch to FW_P_LIM_*;
the attitude controller coordinates the turn, so beta = 0. Body-rate setpoints drive the
Z-Y-X Euler kinematics,

    phi_dot = p + (q sin(phi) + r cos(phi)) tan(theta),  theta_dot = q cos(phi) - r sin(phi),
    yaw_dot = (q sin(phi) + r cos(phi)) / cos(theta),

and the course only follows the yaw through the side force k_beta beta: a yaw rate with
wings level is a flat skid (sideslip, drag, little turn). Integration: explicit Euler on
substeps of at most 5 ms (the fastest mode, the flight-path response, has a time constant
alpha_t V_t / g ~ 0.14 s). The ground (z = 0) stops the aircraft.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

from protocol.fields import check
from protocol.mavlink_commands import STANDARD_GRAVITY_M_S2
from protocol.telemetry import ned_yaw_from_enu_heading, wrap_pi
from sitl_sim.autopilot.aircraft import AircraftParams, AircraftState, Attitude

__all__ = ["FlightParams", "FlightState", "AttitudeDemand", "RateDemand", "step",
           "from_kinematic", "to_kinematic", "attitude", "ground_velocity_enu_m_s"]

G = STANDARD_GRAVITY_M_S2
_MAX_SUBSTEP_S = 0.005


@dataclass(frozen=True)
class FlightParams:
    trim_airspeed_m_s: float = 20.0  # V_t (PX4 FW_AIRSPD_TRIM)
    thrust_trim: float = 2.0 / 7.0  # T_trim (FW_THR_TRIM): 5 m/s climb at full thrust
    lift_drag_ratio: float = 10.0  # L/D at trim (ours)
    alpha_trim_rad: float = 0.07  # angle of attack at trim (ours)
    alpha_max_rad: float = 0.25  # stall angle of attack (ours)
    roll_tau_s: float = 0.4  # FW_R_TC
    pitch_tau_s: float = 0.4  # FW_P_TC
    roll_limit_rad: float = math.radians(50.0)  # FW_R_LIM
    pitch_max_rad: float = math.radians(30.0)  # FW_P_LIM_MAX
    pitch_min_rad: float = math.radians(-30.0)  # FW_P_LIM_MIN
    side_force_m_s2: float = 9.0  # k_beta: side force per radian of sideslip (ours)
    sideslip_drag: float = 10.0  # c_beta (ours)
    wind_enu_m_s: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("trim_airspeed_m_s", "lift_drag_ratio", "alpha_trim_rad", "roll_tau_s",
                     "pitch_tau_s", "roll_limit_rad", "pitch_max_rad", "side_force_m_s2"):
            value = getattr(self, name)
            check(math.isfinite(value) and value > 0, name, value, "must be a finite number > 0")
        check(0.0 < self.thrust_trim <= 1.0, "thrust_trim", self.thrust_trim, "must be in (0, 1]")
        check(self.alpha_max_rad > self.alpha_trim_rad, "alpha_max_rad", self.alpha_max_rad,
              "must exceed alpha_trim_rad")
        check(math.isfinite(self.pitch_min_rad) and self.pitch_min_rad < 0, "pitch_min_rad",
              self.pitch_min_rad, "must be < 0")
        check(self.sideslip_drag >= 0, "sideslip_drag", self.sideslip_drag, "must be >= 0")

    @property
    def trim_drag_m_s2(self) -> float:
        return G / self.lift_drag_ratio

    @property
    def thrust_accel_m_s2(self) -> float:
        """a_T: acceleration of full thrust."""
        return self.trim_drag_m_s2 / self.thrust_trim


# The state and the demands are NamedTuples (immutable, and cheaper to build than a
# frozen dataclass): they are built at every physics step.
class FlightState(NamedTuple):
    x_m: float
    y_m: float
    z_m: float
    airspeed_m_s: float
    gamma_rad: float  # flight-path angle (up positive)
    course_rad: float  # ENU direction of the air velocity (Eq. 18's psi)
    roll_rad: float  # NED roll, right wing down positive
    pitch_rad: float
    sideslip_rad: float = 0.0  # NED yaw minus course (beta)
    rates: tuple[float, float, float] = (0.0, 0.0, 0.0)  # FRD p, q, r of the last step
    course_rate_rad_s: float = 0.0  # ENU chi_dot of the last step (Eq. 18's omega)
    on_ground: bool = False

    @property
    def pos_enu_m(self) -> tuple[float, float, float]:
        return (self.x_m, self.y_m, self.z_m)

    @property
    def climb_rate_m_s(self) -> float:
        return 0.0 if self.on_ground else self.airspeed_m_s * math.sin(self.gamma_rad)


class AttitudeDemand(NamedTuple):
    roll_rad: float
    pitch_rad: float
    thrust: float  # 0..1


class RateDemand(NamedTuple):
    roll_rate_rad_s: float  # FRD p; NaN: hold 0
    pitch_rate_rad_s: float
    yaw_rate_rad_s: float
    thrust: float


def _alpha_for(p: FlightParams, v: float, load_g: float) -> float:
    """Angle of attack that gives lift ``load_g`` g at airspeed v."""
    return p.alpha_trim_rad * load_g * (p.trim_airspeed_m_s / v) ** 2


# Pitch and flight-path angle stay off the vertical.
_ANGLE_MAX_RAD = math.pi / 2 - 0.01
_ANGLE_MIN_RAD = -math.pi / 2 + 0.01


def _clamp(x: float, lo: float, hi: float) -> float:
    """min(max(x, lo), hi), as the builtins decide it (NaN stays NaN)."""
    x = lo if lo > x else x
    return hi if hi < x else x


def step(state: FlightState, demand: AttitudeDemand | RateDemand, dt_s: float,
         params: FlightParams) -> FlightState:
    """The state ``dt_s`` later under a constant ``demand``: explicit Euler substeps of at
    most _MAX_SUBSTEP_S (module docstring). The loop keeps the state in local floats
    and hoists what is constant over the step (the parameters, the demand, its limits);
    every expression is the one the maths gives, in the same order."""
    check(math.isfinite(dt_s) and dt_s >= 0, "dt_s", dt_s, "must be a finite number >= 0")
    if state.on_ground or dt_s == 0.0:
        return state
    n = max(1, math.ceil(dt_s / _MAX_SUBSTEP_S - 1e-9))
    h = dt_s / n
    p = params
    cos, sin, tan = math.cos, math.sin, math.tan
    v_t, alpha_t, alpha_max = p.trim_airspeed_m_s, p.alpha_trim_rad, p.alpha_max_rad
    drag_t, c_beta, k_beta = p.trim_drag_m_s2, p.sideslip_drag, p.side_force_m_s2
    wind_e, wind_n = p.wind_enu_m_s
    coordinated = isinstance(demand, AttitudeDemand)
    if coordinated:  # the attitude loops, limited to FW_R_LIM, FW_P_LIM_*
        phi_cmd = _clamp(demand.roll_rad, -p.roll_limit_rad, p.roll_limit_rad)
        theta_cmd = _clamp(demand.pitch_rad, p.pitch_min_rad, p.pitch_max_rad)
        roll_tau, pitch_tau = p.roll_tau_s, p.pitch_tau_s
    else:  # body rates (NaN: hold 0)
        pr = 0.0 if math.isnan(demand.roll_rate_rad_s) else demand.roll_rate_rad_s
        qr = 0.0 if math.isnan(demand.pitch_rate_rad_s) else demand.pitch_rate_rad_s
        rr = 0.0 if math.isnan(demand.yaw_rate_rad_s) else demand.yaw_rate_rad_s
    thrust_accel = p.thrust_accel_m_s2 * _clamp(demand.thrust, 0.0, 1.0)  # a_T T

    x, y, z = state.x_m, state.y_m, state.z_m
    airspeed, gamma, chi = state.airspeed_m_s, state.gamma_rad, state.course_rad
    phi, theta, beta = state.roll_rad, state.pitch_rad, state.sideslip_rad
    for _ in range(n):
        v = 1.0 if 1.0 > airspeed else airspeed  # max(V, 1)
        sin_phi, cos_phi = sin(phi), cos(phi)
        sin_gamma, cos_gamma = sin(gamma), cos(gamma)
        if coordinated:
            phi_dot = (phi_cmd - phi) / roll_tau
            theta_dot = (theta_cmd - theta) / pitch_tau
        else:  # Z-Y-X Euler kinematics
            phi_dot = pr + (qr * sin_phi + rr * cos_phi) * tan(theta)
            theta_dot = qr * cos_phi - rr * sin_phi
            yaw_dot = (qr * sin_phi + rr * cos_phi) / cos(theta)
        # L = g (alpha / alpha_t) (V / V_t)^2, alpha limited to +-alpha_max (the stall)
        alpha = _clamp(theta - gamma, -alpha_max, alpha_max)
        lift = G * (alpha / alpha_t) * (v / v_t) ** 2
        # D = D_t [(V / V_t)^2 / 2 + (L / g)^2 (V_t / V)^2 / 2 + c_beta beta^2]
        drag = drag_t * (0.5 * (v / v_t) ** 2 + 0.5 * (lift / G) ** 2 * (v_t / v) ** 2
                         + c_beta * beta * beta)
        v_dot = thrust_accel - drag - G * sin_gamma
        gamma_dot = (lift * cos_phi - G * cos_gamma) / v
        side = 0.0 if coordinated else k_beta * beta
        chi_dot_ned = (lift * sin_phi + side) / (v * (0.1 if 0.1 > cos_gamma else cos_gamma))
        beta_next = 0.0 if coordinated else wrap_pi(beta + (yaw_dot - chi_dot_ned) * h)
        vh = v * cos_gamma
        x_next = x + (vh * cos(chi) + wind_e) * h
        y_next = y + (vh * sin(chi) + wind_n) * h
        z_next = z + v * sin_gamma * h
        psi_dot = chi_dot_ned if coordinated else yaw_dot
        if z_next <= 0.0:  # on the ground: stopped, the attitude as it was
            return FlightState(x_next, y_next, 0.0, 0.0, 0.0, chi, phi, theta, beta,
                               (0.0, 0.0, 0.0), 0.0, True)
        theta_k = theta  # for the body rates of the last substep
        x, y, z = x_next, y_next, z_next
        airspeed = v + v_dot * h
        airspeed = 1.0 if 1.0 > airspeed else airspeed
        gamma = _clamp(gamma + gamma_dot * h, _ANGLE_MIN_RAD, _ANGLE_MAX_RAD)
        chi = wrap_pi(chi - chi_dot_ned * h)
        phi = wrap_pi(phi + phi_dot * h)
        theta = _clamp(theta + theta_dot * h, _ANGLE_MIN_RAD, _ANGLE_MAX_RAD)
        beta = beta_next
    # FRD body rates of the last substep's Euler rates (phi_dot, theta_dot, psi_dot).
    sin_theta, cos_theta = sin(theta_k), cos(theta_k)
    rates = (phi_dot - psi_dot * sin_theta,
             theta_dot * cos_phi + psi_dot * sin_phi * cos_theta,
             -theta_dot * sin_phi + psi_dot * cos_phi * cos_theta)
    return FlightState(x, y, z, airspeed, gamma, chi, phi, theta, beta, rates, -chi_dot_ned)


def from_kinematic(state: AircraftState, aircraft: AircraftParams,
                   params: FlightParams) -> FlightState:
    """The flight state of an Eq. 18 state (coordinated, at the kinematic airspeed)."""
    v = aircraft.airspeed_m_s
    phi = math.atan(-v * state.turn_rate_rad_s / G)
    gamma = math.asin(max(-1.0, min(1.0, state.climb_rate_m_s / v)))
    load = math.cos(gamma) / math.cos(phi)
    theta = gamma + _alpha_for(params, v, load)
    return FlightState(state.x_m, state.y_m, state.z_m, v, gamma, state.heading_rad, phi,
                       theta, 0.0, (0.0, 0.0, 0.0), state.turn_rate_rad_s, state.on_ground)


def to_kinematic(state: FlightState) -> AircraftState:
    """The Eq. 18 state of a flight state (its course, turn rate and climb)."""
    return AircraftState(state.x_m, state.y_m, state.z_m, state.course_rad,
                         state.course_rate_rad_s, state.course_rate_rad_s,
                         state.climb_rate_m_s, state.on_ground)


def attitude(state: FlightState) -> Attitude:
    """NED attitude (yaw = course + sideslip) and FRD body rates."""
    yaw = ned_yaw_from_enu_heading(state.course_rad) + state.sideslip_rad
    return Attitude(state.roll_rad, state.pitch_rad, wrap_pi(yaw), *state.rates)


def ground_velocity_enu_m_s(state: FlightState, params: FlightParams) -> tuple[float, ...]:
    if state.on_ground:
        return (0.0, 0.0, 0.0)
    vh = state.airspeed_m_s * math.cos(state.gamma_rad)
    return (vh * math.cos(state.course_rad) + params.wind_enu_m_s[0],
            vh * math.sin(state.course_rad) + params.wind_enu_m_s[1], state.climb_rate_m_s)
