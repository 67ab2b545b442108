"""PX4 offboard attitude setpoints from the planner's turn rate: bank, pitch and thrust.

PX4's fixed-wing offboard control takes an attitude with a thrust, or body rates with a
thrust (docs/en/flight_modes/offboard.md, "Fixed-wing"); in OFFBOARD with those, PX4's
own TECS is off, so altitude and airspeed are the companion's to hold. Pure: values in
(the turn rate, the telemetry, ``now_s``), the setpoint out; the loop state (filters,
integrators) lives in the `OffboardController` object.

Roll. A coordinated turn at ENU turn rate omega and airspeed v banks

    phi = atan(-v omega / g)        (NED / FRD roll, right wing down positive: Eq. 18's
                                     omega > 0 is a left turn, a negative roll)

Pitch and thrust: a TECS-like energy loop (Lambregts' total energy control, as PX4's
TECS), with specific energies E_pot = g h and E_kin = v^2 / 2:

    h_dot_dem = clip(k_h (h_dem - h), -sink_max, climb_max)
    v_dot_dem = clip(k_v (v_dem - v), -accel_max, accel_max)
    STE rate:  E_dot = g h_dot + v v_dot,   SEB rate: B_dot = g h_dot - v v_dot
    thrust = T_trim + (E_dot_dem + k_te (E_dot_dem - E_dot)) / (v a_T) + I_te
    pitch  = (B_dot_dem + k_seb (B_dot_dem - B_dot)) / (2 g v) + I_seb

Thrust moves the total energy (a_T = the acceleration of full thrust, estimated from the
trim thrust and a glide ratio); pitch trades height for speed (a change of the flight
path angle changes g h_dot by g v and v v_dot by -g v, hence the 2 g v). The integrators
I_te, I_seb (clamped) absorb the trim thrust error and the angle of attack; I_seb starts
at the measured pitch, so engaging is bumpless. v_dot is the airspeed's filtered
derivative, h_dot the measured climb rate.

Body rates (``--command-style body_rate``): the companion closes the attitude loop itself,
p = (phi_dem - phi) / tau_r, q = (theta_dem - theta) / tau_p, and coordinates the turn
with the yaw rate r = g sin(phi) cos(theta) / v (psi_dot = g tan(phi) / v in FRD).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from protocol.fields import check
from protocol.mavlink_commands import STANDARD_GRAVITY_M_S2, bank_angle_rad
from protocol.px4_offboard import attitude_setpoint, rates_setpoint

__all__ = ["EnergyHoldParams", "OffboardDemand", "OffboardController"]

G = STANDARD_GRAVITY_M_S2


@dataclass(frozen=True)
class EnergyHoldParams:
    k_h_1_s: float = 0.4  # height error -> climb-rate demand
    climb_max_m_s: float = 3.0
    sink_max_m_s: float = 3.0
    k_v_1_s: float = 0.5  # airspeed error -> acceleration demand
    accel_max_m_s2: float = 1.5
    k_te: float = 1.0  # total-energy-rate error gain
    ki_te_1_s: float = 0.15  # its integrator (thrust per (m^2/s^3) ... scaled, see below)
    k_seb: float = 1.0  # energy-balance-rate error gain
    ki_seb_1_s: float = 0.3
    glide_ratio: float = 10.0  # to estimate a_T = g / (L/D) / T_trim
    pitch_limit_rad: float = math.radians(25.0)
    roll_limit_rad: float = math.radians(45.0)
    vdot_tau_s: float = 0.3  # filter of the airspeed derivative
    rate_tau_s: float = 0.5  # body-rate style: attitude loop time constant

    def __post_init__(self) -> None:
        for name in ("k_h_1_s", "climb_max_m_s", "sink_max_m_s", "k_v_1_s", "accel_max_m_s2",
                     "glide_ratio", "pitch_limit_rad", "roll_limit_rad", "vdot_tau_s",
                     "rate_tau_s"):
            value = getattr(self, name)
            check(math.isfinite(value) and value > 0, name, value, "must be a finite number > 0")
        for name in ("k_te", "ki_te_1_s", "k_seb", "ki_seb_1_s"):
            value = getattr(self, name)
            check(math.isfinite(value) and value >= 0, name, value, "must be >= 0")


@dataclass(frozen=True)
class OffboardDemand:
    roll_rad: float
    pitch_rad: float
    thrust: float


class OffboardController:
    """Turn rate + telemetry -> attitude and thrust (module docstring)."""

    def __init__(self, height_m: float, airspeed_m_s: float, thrust_trim: float = 0.5,
                 params: EnergyHoldParams | None = None) -> None:
        check(math.isfinite(height_m), "height_m", height_m, "must be finite")
        check(math.isfinite(airspeed_m_s) and airspeed_m_s > 0, "airspeed_m_s", airspeed_m_s,
              "must be > 0")
        self.height_m = float(height_m)
        self.airspeed_m_s = float(airspeed_m_s)
        self.params = params or EnergyHoldParams()
        self.thrust_trim = 0.5
        self.set_thrust_trim(thrust_trim)
        self.reset()

    def set_thrust_trim(self, thrust_trim: float) -> None:
        """The autopilot's level-flight thrust (PX4's FW_THR_TRIM), when it is known."""
        check(math.isfinite(thrust_trim) and 0.0 < thrust_trim <= 1.0, "thrust_trim",
              thrust_trim, "must be in (0, 1]")
        self.thrust_trim = float(thrust_trim)

    def reset(self) -> None:
        """Forget the loop state (on (re)engaging)."""
        self._last_t: float | None = None
        self._last_v: float | None = None
        self._v_dot = 0.0
        self._i_te = 0.0
        self._i_seb: float | None = None
        self.last: OffboardDemand | None = None

    @property
    def thrust_accel_m_s2(self) -> float:
        return G / self.params.glide_ratio / self.thrust_trim

    def demand(self, turn_rate_rad_s: float, *, height_m: float, climb_m_s: float,
               airspeed_m_s: float, pitch_rad: float, now_s: float) -> OffboardDemand:
        """Bank for the turn rate, pitch and thrust for the height and the airspeed."""
        p = self.params
        v = max(float(airspeed_m_s), 5.0)
        dt = 0.0 if self._last_t is None else max(0.0, now_s - self._last_t)
        if self._last_v is not None and dt > 0.0 and airspeed_m_s != self._last_v:
            raw = (airspeed_m_s - self._last_v) / dt
            a = dt / (p.vdot_tau_s + dt)
            self._v_dot += a * (raw - self._v_dot)
        if self._last_v is None or airspeed_m_s != self._last_v or dt > 0.3:
            self._last_v, self._last_t = airspeed_m_s, now_s
        if self._i_seb is None:
            self._i_seb = float(pitch_rad)  # bumpless: start from the pitch flown
        h_dot_dem = min(p.climb_max_m_s, max(-p.sink_max_m_s,
                                             p.k_h_1_s * (self.height_m - height_m)))
        v_dot_dem = min(p.accel_max_m_s2, max(-p.accel_max_m_s2,
                                              p.k_v_1_s * (self.airspeed_m_s - v)))
        e_dot_dem = G * h_dot_dem + v * v_dot_dem
        e_dot = G * climb_m_s + v * self._v_dot
        b_dot_dem = G * h_dot_dem - v * v_dot_dem
        b_dot = G * climb_m_s - v * self._v_dot
        per_thrust = v * self.thrust_accel_m_s2  # E_dot per unit thrust
        thrust_p = (e_dot_dem + p.k_te * (e_dot_dem - e_dot)) / per_thrust
        pitch_p = (b_dot_dem + p.k_seb * (b_dot_dem - b_dot)) / (2.0 * G * v)
        if dt > 0.0:
            self._i_te += p.ki_te_1_s * (e_dot_dem - e_dot) / per_thrust * dt
            self._i_seb += p.ki_seb_1_s * (b_dot_dem - b_dot) / (2.0 * G * v) * dt
        self._i_te = min(0.5, max(-0.5, self._i_te))
        self._i_seb = min(p.pitch_limit_rad, max(-p.pitch_limit_rad, self._i_seb))
        thrust = min(1.0, max(0.0, self.thrust_trim + thrust_p + self._i_te))
        pitch = min(p.pitch_limit_rad, max(-p.pitch_limit_rad, pitch_p + self._i_seb))
        roll = bank_angle_rad(float(turn_rate_rad_s), v)
        roll = min(p.roll_limit_rad, max(-p.roll_limit_rad, roll))
        self.last = OffboardDemand(roll, pitch, thrust)
        return self.last

    def attitude_message(self, d: OffboardDemand, yaw_rad: float, *, target_system: int,
                         target_component: int, time_boot_ms: int):
        """SET_ATTITUDE_TARGET (type_mask 7) of a demand."""
        return attitude_setpoint(d.roll_rad, d.pitch_rad, yaw_rad, d.thrust,
                                 target_system=target_system,
                                 target_component=target_component, time_boot_ms=time_boot_ms)

    def rates_message(self, d: OffboardDemand, *, roll_rad: float, pitch_rad: float,
                      airspeed_m_s: float, target_system: int, target_component: int,
                      time_boot_ms: int):
        """SET_ATTITUDE_TARGET with body rates and thrust (the companion's attitude loop)."""
        tau = self.params.rate_tau_s
        v = max(float(airspeed_m_s), 5.0)
        p_rate = (d.roll_rad - roll_rad) / tau
        q_rate = (d.pitch_rad - pitch_rad) / tau
        r_rate = G * math.sin(roll_rad) * math.cos(pitch_rad) / v
        return rates_setpoint(p_rate, q_rate, r_rate, d.thrust, target_system=target_system,
                              target_component=target_component, time_boot_ms=time_boot_ms)
