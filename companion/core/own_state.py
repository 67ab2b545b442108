"""The UAV's own state at the next tick, from its telemetry and the commands sent.

The own state at t_{k+1} is the latest telemetry propagated through Eq. 18
(`companion.control.fixed_wing.advance`) with the commands in effect: the one sent
before the telemetry's stamp, then each later one from its tick time. Outside GUIDED
the autopilot flies its own guidance, so the measured turn rate is held instead. The
attitude (heading, turn rate) and the position come in different messages: the
heading is carried to the position's stamp by psi += omega dt first.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from companion.control.fixed_wing import advance
from protocol.params import FleetParams
from protocol.telemetry import AircraftTelemetry

__all__ = ["predict_own_state", "CommandHistory"]


def predict_own_state(
    t: AircraftTelemetry,
    to_s: float,
    commands: Sequence[tuple[float, float]],
    fleet: FleetParams,
    *,
    obeyed: bool,
    wind_enu_m_s: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """The state (x, y, psi, omega) at ``to_s`` from the latest telemetry, Eq. 18 with
    the wind's drift.

    ``commands`` are (start_s, u) of the turn commands sent, oldest first; with
    ``obeyed`` False (the autopilot is not in GUIDED) the measured turn rate is held.
    The heading is first carried from the attitude's stamp to the position's by
    psi += omega (t_pos - t_att).
    """
    if t.pos_enu_m is None or t.heading_rad is None or t.turn_rate_rad_s is None \
            or t.position_stamp_s is None:
        raise ValueError("telemetry: needs a position, a heading and a turn rate")
    t_pos = float(t.position_stamp_s)
    t_att = float(t.attitude_stamp_s) if t.attitude_stamp_s is not None else t_pos
    omega = float(t.turn_rate_rad_s)
    psi = float(t.heading_rad) + omega * (t_pos - t_att)
    state = np.array([t.pos_enu_m[0], t.pos_enu_m[1], psi, omega], dtype=np.float64)
    if not obeyed or not commands:
        segments = [(t_pos, omega)]
    else:
        before = [c for c in commands if c[0] <= t_pos]
        later = [c for c in commands if t_pos < c[0] < to_s]
        first_u = before[-1][1] if before else omega
        segments = [(t_pos, first_u)] + list(later)
    for i, (start_s, u) in enumerate(segments):
        end_s = segments[i + 1][0] if i + 1 < len(segments) else to_s
        dt = end_s - max(start_s, t_pos)
        if dt > 1e-9:
            state = advance(state, float(u), dt, fleet, wind_enu_m_s)
    return state



@dataclass
class CommandHistory:
    """The last turn commands sent, (tick_s, u), oldest first."""

    history: list[tuple[float, float]] = field(default_factory=list)  # (tick_s, u)

    def add(self, tick_s: float, u: float) -> None:
        self.history.append((tick_s, u))
        del self.history[:-8]

    @property
    def last(self) -> tuple[float, float] | None:
        return self.history[-1] if self.history else None

