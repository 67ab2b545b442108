"""`relay-sitl`: a fixed-wing autopilot stand-in that speaks MAVLink 2 like ArduPlane or PX4.

It stands in for the hardware, so it never imports `companion`. The pieces:

    aircraft.py        pure dynamics, Eq. 18 with lag, turn-rate limit, wind, altitude hold
    offboard_flight.py a point-mass model for PX4 offboard attitude / rate control
    guidance.py        orbit vector field for the loiters
    parameters.py      the MAVLink parameter table (float32 values, validation, encoding)
    param_sets.py      the profiles' parameters under ArduPlane's and PX4's names
    streams.py         telemetry message builders and per-link stream schedules
    fence.py           the geofence: mission-protocol transfers and the breach test
    config.py          AutopilotConfig: one stand-in's identity, start, profile and release
    base.py            what both profiles share: physics grid, streams, parameters, dispatch
    autopilot.py       the ArduPlane profile: modes, GUIDED, failsafes, fence action
    px4.py             the PX4 profile: custom modes, OFFBOARD, offboard loss, geofence
    cli.py             the I/O shell: pymavlink links, checked input, signing, real-time loop,
                       --profile, --speedup, --tlog

See docs/SITL.md for how it behaves on the wire.
"""

from sitl_sim.autopilot.aircraft import (
    AircraftCommand,
    AircraftParams,
    AircraftState,
    attitude,
    step,
)
from sitl_sim.autopilot.autopilot import SUPPORTED_MODES, Autopilot
from sitl_sim.autopilot.base import PROFILES, AutopilotConfig, Counters, Outgoing
from sitl_sim.autopilot.px4 import Px4Autopilot, Px4Mode

__all__ = [
    "AircraftCommand",
    "AircraftParams",
    "AircraftState",
    "attitude",
    "step",
    "Autopilot",
    "Px4Autopilot",
    "Px4Mode",
    "PROFILES",
    "AutopilotConfig",
    "Counters",
    "Outgoing",
    "SUPPORTED_MODES",
    "make_autopilot",
]


def make_autopilot(config: AutopilotConfig):
    """The stand-in of ``config.profile``: `Autopilot` (ArduPlane) or `Px4Autopilot`."""
    return Px4Autopilot(config) if config.profile == "px4" else Autopilot(config)
