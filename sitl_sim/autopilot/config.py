"""`AutopilotConfig`: what one stand-in is (system id, start, fleet and SITL parameters,
links, profile and release), validated, and how a scenario's UAV makes one."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from protocol.fields import check
from protocol.mavlink_commands import mavlink2
from protocol.params import FleetParams, SitlParams
from protocol.px4_offboard import PX4_MODES
from protocol.scenario import Origin, Scenario
from sitl_sim.autopilot.guidance import OrbitParams
from sitl_sim.autopilot.param_sets import ARDUPILOT_RELEASES, PROFILES, PX4_RELEASES

__all__ = ["PROFILES", "AutopilotConfig"]

M = mavlink2
_RELEASES = {"ardupilot": ARDUPILOT_RELEASES, "px4": PX4_RELEASES}
# The modes each profile can start in (ArduPlane: the flown ones; PX4: Hold and RTL).
_INITIAL_MODES = {"ardupilot": frozenset({0, 2, 5, 6, 7, 10, 11, 12, 15}),
                  "px4": frozenset({PX4_MODES["AUTO_LOITER"], PX4_MODES["AUTO_RTL"]})}


@dataclass(frozen=True)
class AutopilotConfig:
    system_id: int
    origin: Origin
    start_enu_m: tuple[float, float, float]
    start_heading_rad: float  # ENU, Eq. 18's psi
    fleet: FleetParams = field(default_factory=FleetParams)
    sitl: SitlParams = field(default_factory=SitlParams)
    component_id: int = M.MAV_COMP_ID_AUTOPILOT1
    n_links: int = 1
    initial_mode: object = None  # the profile's mode; None: ArduPlane LOITER, PX4 AUTO_LOITER
    orbit: OrbitParams = field(default_factory=OrbitParams)
    profile: str = "ardupilot"  # "ardupilot" or "px4"
    release: str | None = None  # None: the newest (ArduPilot master, PX4 main)

    def __post_init__(self) -> None:
        check(isinstance(self.system_id, int) and 1 <= self.system_id <= 255, "system_id",
              self.system_id, "must be an integer in 1..255")
        check(isinstance(self.component_id, int) and 1 <= self.component_id <= 255,
              "component_id", self.component_id, "must be an integer in 1..255")
        check(isinstance(self.n_links, int) and self.n_links >= 1, "n_links", self.n_links,
              "must be an integer >= 1")
        check(len(self.start_enu_m) == 3 and all(math.isfinite(c) for c in self.start_enu_m),
              "start_enu_m", self.start_enu_m, "must be three finite numbers")
        check(self.start_enu_m[2] > 0, "start_enu_m", self.start_enu_m,
              "must start airborne (z > 0)")
        check(math.isfinite(self.start_heading_rad), "start_heading_rad",
              self.start_heading_rad, "must be finite")
        check(self.profile in PROFILES, "profile", self.profile, f"must be one of {PROFILES}")
        if self.release is not None:
            check(self.release in _RELEASES[self.profile], "release", self.release,
                  f"must be one of {_RELEASES[self.profile]} for {self.profile}")
        if self.initial_mode is not None:
            check(int(self.initial_mode) in _INITIAL_MODES[self.profile], "initial_mode",
                  self.initial_mode, f"is not a mode the {self.profile} profile starts in")

    @property
    def release_name(self) -> str:
        return self.release or _RELEASES[self.profile][0]

    @classmethod
    def from_scenario(cls, scenario: Scenario, uav_id: int, *, n_links: int = 1,
                      wind_enu_m_s: tuple[float, float] | None = None,
                      profile: str = "ardupilot", release: str | None = None
                      ) -> AutopilotConfig:
        """The stand-in for UAV ``uav_id`` of ``scenario`` (system id = UAV id)."""
        uav = scenario.uav(uav_id)
        sitl = scenario.sitl
        if wind_enu_m_s is not None:
            sitl = replace(sitl, wind_enu_m_s=tuple(float(w) for w in wind_enu_m_s))
        return cls(system_id=uav.id, origin=scenario.origin,
                   start_enu_m=tuple(float(c) for c in uav.position_m),
                   start_heading_rad=float(uav.heading_rad), fleet=scenario.fleet, sitl=sitl,
                   n_links=n_links, profile=profile, release=release)
