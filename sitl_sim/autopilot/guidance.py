"""Orbit guidance for LOITER, RTL and AUTO: a turn-rate command that flies a circle.

The vector field of Beard & McLain (Small Unmanned Aircraft, 2012, Sec. 10.2), in ENU:
with the aircraft at distance d and bearing theta = atan2(y - c_y, x - c_x) from the
centre c, and lambda = +1 for a counter-clockwise orbit, -1 for clockwise, the desired
ground course is

    chi_c = theta + lambda (pi/2 + atan(k_orbit (d - R) / R)),

pointing at the centre from far away and along the tangent on the circle. The turn
command is the orbit's feed-forward course rate plus a proportional course correction,

    u = lambda V_g / R + k_chi wrap(chi_c - chi),

with chi the ground course and V_g the ground speed; `aircraft.step` limits it to
+-omega_max. A loiter radius of v / omega_max makes the feed-forward alone saturate the
limit, so the circle can be flown but never tightened: from outside, the field brings
the aircraft inside the circle, from where it spirals out onto it (the tests check the
radius to a millimetre from any start). In wind the ground speed varies around the
orbit and downwind the needed rate exceeds omega_max, so the path stretches downwind.
ArduPlane loiters clockwise by default, as does the stand-in.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from protocol.fields import check
from protocol.telemetry import wrap_pi
from sitl_sim.autopilot.aircraft import AircraftParams, AircraftState, ground_velocity_enu_m_s

__all__ = ["OrbitParams", "CLOCKWISE", "COUNTER_CLOCKWISE", "orbit_turn_rate"]

CLOCKWISE = -1
COUNTER_CLOCKWISE = 1


@dataclass(frozen=True)
class OrbitParams:
    k_orbit: float = 2.0  # k_orbit, how sharply the field turns onto the circle (ours)
    k_course_1_s: float = 1.0  # k_chi, course-error gain (ours)

    def __post_init__(self) -> None:
        for name in ("k_orbit", "k_course_1_s"):
            value = getattr(self, name)
            check(math.isfinite(value) and value > 0, name, value, "must be a finite number > 0")


def orbit_turn_rate(state: AircraftState, centre_enu_m: tuple[float, float], radius_m: float,
                    direction: int, aircraft: AircraftParams,
                    params: OrbitParams = OrbitParams()) -> float:
    """The ENU turn-rate command that flies the orbit (centre, radius, direction)."""
    check(math.isfinite(radius_m) and radius_m > 0, "radius_m", radius_m, "must be > 0")
    check(direction in (CLOCKWISE, COUNTER_CLOCKWISE), "direction", direction, "must be +1 or -1")
    dx, dy = state.x_m - centre_enu_m[0], state.y_m - centre_enu_m[1]
    d = math.hypot(dx, dy)
    theta = math.atan2(dy, dx)
    ve, vn, _ = ground_velocity_enu_m_s(state, aircraft)
    v_g = math.hypot(ve, vn)
    chi = math.atan2(vn, ve) if v_g > 0 else state.heading_rad
    # chi_c = theta + lambda (pi/2 + atan(k_orbit (d - R) / R))
    chi_c = theta + direction * (math.pi / 2 + math.atan(params.k_orbit * (d / radius_m - 1.0)))
    return direction * v_g / radius_m + params.k_course_1_s * wrap_pi(chi_c - chi)
