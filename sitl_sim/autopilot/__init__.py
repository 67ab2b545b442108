"""`relay-sitl`: a fixed-wing autopilot stand-in that speaks MAVLink 2 like ArduPlane.

It stands in for the hardware, so it never imports `companion`. The pieces:

    aircraft.py    pure dynamics, Eq. 18 with lag, turn-rate limit, wind, altitude hold
    guidance.py    orbit vector field for LOITER / RTL / AUTO
    parameters.py  the MAVLink parameter table (float32 values, validation)
    streams.py     telemetry message builders and per-link stream schedules
    autopilot.py   the pure MAVLink state machine: modes, commands, failsafes
    cli.py         the I/O shell: pymavlink links, checked input, signing, real-time loop,
                   --speedup, --tlog

See docs/SITL.md for how it behaves on the wire.
"""

from sitl_sim.autopilot.aircraft import (
    AircraftCommand,
    AircraftParams,
    AircraftState,
    attitude,
    step,
)
from sitl_sim.autopilot.autopilot import (
    SUPPORTED_MODES,
    Autopilot,
    AutopilotConfig,
    Counters,
    Outgoing,
)

__all__ = [
    "AircraftCommand",
    "AircraftParams",
    "AircraftState",
    "attitude",
    "step",
    "Autopilot",
    "AutopilotConfig",
    "Counters",
    "Outgoing",
    "SUPPORTED_MODES",
]
