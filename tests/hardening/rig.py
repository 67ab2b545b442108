"""An in-process companion for the hardening tests: core, buses and an ideal autopilot.

`CoreRig` wires a `CompanionCore` to an `InMemoryNetwork` the way the service does (the
core's handlers subscribed on its own bus) and flies an `IdealAutopilot` (Eq. 18
exactly) for it, on exact times. `tick(t)` runs one control period in the service's
order (telemetry, poll, the tick's command, the plan for the next tick) and keeps every
`PlanRequest`, so a test can check each planning problem's inputs.
"""

from __future__ import annotations

import numpy as np

from companion.core import CompanionCore, CorePolicy, PlanRequest, solve
from protocol.links.bus import InMemoryNetwork
from tests.companion.daemon.fakes import IdealAutopilot, scenario, wire

T0 = 1.7e9  # UNIX time of the rig's start

__all__ = ["T0", "CoreRig", "request_inputs_finite"]


class CoreRig:
    """One companion (UAV 1 of the daemon tests' scenario) on an in-memory network."""

    def __init__(self, planner: str = "ga", **config) -> None:
        s = scenario()
        self.config = CorePolicy(uav_id=1,
                                      planner=planner, **config)
        self.core = CompanionCore(s, self.config, rng=np.random.default_rng(1), start_s=T0)
        self.autopilot = IdealAutopilot(s.origin, s.fleet)
        self.network = InMemoryNetwork()
        self.bus = self.network.bus()  # the companion's
        self.ground = self.network.bus()  # the world's publisher
        self.now_s = T0
        subs = self.core.subscriptions
        self.bus.subscribe(subs["fix"], lambda k, p: self.core.on_fix(k, p, self.now_s))
        self.bus.subscribe(subs["plan"], lambda k, p: self.core.on_peer_plan(k, p, self.now_s))
        self.bus.subscribe_liveliness(
            subs["alive"], lambda k, a: self.core.on_peer_liveliness(k, a, self.now_s))
        self.requests: list[PlanRequest] = []
        self.outputs: list = []
        self.tokens: dict = {}  # liveliness tokens the world holds, by key

    def at(self, t_s: float) -> None:
        """Set the receive time of what is published next."""
        self.now_s = t_s

    def publish(self, key: str, payload: bytes, t_s: float) -> None:
        self.at(t_s)
        self.ground.publish(key, payload)

    def tick(self, t_s: float) -> None:
        """One control period at ``t_s``, in the service's order of work."""
        core, ap = self.core, self.autopilot
        self.at(t_s)
        ap.advance_to(t_s - T0)
        for sample_s, msg in ap.take():
            core.on_telemetry(msg, T0 + sample_s)
        for msg in core.poll(t_s):
            ap.handle(wire(msg, 1, 191))
        cmd = core.begin_tick(t_s)
        if cmd.message is not None:
            ap.handle(wire(cmd.message, 1, 191))
        request = core.prepare_plan(t_s + core.period_s, t_s)
        if request is None:
            return
        self.requests.append(request)
        outcome = solve(request, core.rng, budget_s=None, clock=lambda: t_s)
        self.outputs.append(core.accept_plan(request, outcome, t_s))


def request_inputs_finite(request: PlanRequest) -> bool:
    """Whether every number the planner is given is finite."""
    i = request.inputs
    arrays = [i.own_state_enu, i.ground_enu_m,
              np.array([i.previous_command_rad_s, i.altitude_m])]
    for track in i.peer_tracks:
        arrays += [track.times_s, track.positions_m]
    return all(bool(np.all(np.isfinite(np.asarray(a, dtype=float)))) for a in arrays)
