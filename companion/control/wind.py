"""The wind the planner propagates its own tree with (issue 11): the autopilot's, or ours.

Theory of operation. Eq. 18 flies through the air mass; over the ground a steady wind w
adds w t (`companion.control.fixed_wing`), 160 m over a 20 s horizon at 8 m/s. Two sources:

1. the autopilot's own estimate: ArduPilot streams WIND (`protocol.telemetry` decodes
   it into ``wind_enu_m_s``), taken as it is while it is fresher than ``timeout_s``;
2. otherwise the wind triangle from the telemetry, ground velocity minus air velocity,

       w_sample = v_ground - V_air (cos psi, sin psi),

   with v_ground from GLOBAL_POSITION_INT, V_air from VFR_HUD and psi from ATTITUDE (no
   sideslip), one sample per new position, smoothed by a first-order low-pass of time
   constant ``time_constant_s``: w <- w + (1 - exp(-dt / T)) (w_sample - w). A sample
   faster than ``max_wind_m_s`` is a sensor fault and is dropped.

Without either (no airspeed yet) the estimate is zero wind, the paper's assumption.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from protocol.fields import check
from protocol.telemetry import AircraftTelemetry

__all__ = ["WindParams", "WindEstimator"]


@dataclass(frozen=True)
class WindParams:
    time_constant_s: float = 10.0  # low-pass of the wind-triangle samples, ours
    timeout_s: float = 5.0  # the autopilot's WIND older than this is not used, ours
    max_wind_m_s: float = 30.0  # a faster sample is a sensor fault, ours

    def __post_init__(self) -> None:
        for name in ("time_constant_s", "timeout_s", "max_wind_m_s"):
            value = getattr(self, name)
            check(math.isfinite(value) and value > 0, name, value, "must be > 0")


class WindEstimator:
    """The current wind estimate (module docstring); ``observe`` each telemetry update."""

    def __init__(self, params: WindParams = WindParams()) -> None:
        self.params = params
        self._triangle = (0.0, 0.0)
        self._have_triangle = False
        self._last_stamp_s: float | None = None
        self.source = "none"  # "autopilot" | "triangle" | "none"

    def observe(self, t: AircraftTelemetry) -> None:
        """Take one wind-triangle sample from a new position (the telemetry's stamps)."""
        stamp = t.position_stamp_s
        if stamp is None or stamp == self._last_stamp_s or t.vel_enu_m_s is None \
                or t.airspeed_m_s is None or t.heading_rad is None:
            return
        sample = (t.vel_enu_m_s[0] - t.airspeed_m_s * math.cos(t.heading_rad),
                  t.vel_enu_m_s[1] - t.airspeed_m_s * math.sin(t.heading_rad))
        if not math.hypot(*sample) <= self.params.max_wind_m_s:
            return
        if not self._have_triangle:
            self._triangle, self._have_triangle = sample, True
        else:
            dt = max(0.0, stamp - (self._last_stamp_s or stamp))
            gain = 1.0 - math.exp(-dt / self.params.time_constant_s)
            self._triangle = (self._triangle[0] + gain * (sample[0] - self._triangle[0]),
                              self._triangle[1] + gain * (sample[1] - self._triangle[1]))
        self._last_stamp_s = stamp

    def wind_enu_m_s(self, t: AircraftTelemetry, now_s: float) -> tuple[float, float]:
        """The estimate at ``now_s``: the autopilot's fresh WIND, else the triangle's."""
        if t.wind_enu_m_s is not None and t.wind_stamp_s is not None \
                and now_s - t.wind_stamp_s <= self.params.timeout_s:
            self.source = "autopilot"
            return t.wind_enu_m_s
        if self._have_triangle:
            self.source = "triangle"
            return self._triangle
        self.source = "none"
        return (0.0, 0.0)
