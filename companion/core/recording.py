"""The core as the flight recorder sees it: every call into it, in order, with its time.

`RecordingCore` is a `CompanionCore` that hands each input to a sink just before it
takes it (`protocol.recording` names the channels): the Zenoh samples and liveliness
events, the MAVLink messages (their frames as received), every ``poll``, and the three
steps of the `companion.core.ControlCycle` that enter the core, ``begin_tick`` (and the
command it returned), ``prepare_plan`` (with the planner generator's state just
before the plan is solved) and ``accept_plan`` (with the planner's answer). Nothing
else enters the core from outside, so a fresh core fed the same calls in the same
order with the same times is the same core: `sitl_sim.harness.replay` does exactly
that. Recording before the call keeps the order exact even if the call raises.

The sink is any ``sink(topic, t_s, fields)`` callable; it must not block (the daemon's
is `companion.daemon.flight_recorder.FlightRecorder.put`, a bounded append). Bytes in
``fields`` are the raw payloads and frames; the sink encodes them.

`policy_json` and `policy_from_json` carry a `CorePolicy` through the record's meta
message, exactly.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable

from companion.core.companion import CompanionCore
from companion.core.policy import ConfigError, CorePolicy
from companion.tracking.tracker import TrackerParams
from protocol import recording as rec
from protocol.fields import params_from_mapping
from protocol.messages import Oversized

__all__ = ["Sink", "RecordingCore", "outcome_json", "rng_state_json", "policy_json",
           "policy_from_json"]

Sink = Callable[[str, float, dict], None]


def rng_state_json(rng) -> str:
    """The generator's exact state (numpy's ``bit_generator.state``) as JSON text."""
    return json.dumps(rng.bit_generator.state, separators=(",", ":"))


def outcome_json(outcome) -> dict:
    """The planner's answer of a `PlanOutcome` (or the text of its exception)."""
    if isinstance(outcome, BaseException):
        return {"error": f"{type(outcome).__name__}: {outcome}"}
    r = outcome.result
    return {"planner": r.planner, "stop_reason": r.stop_reason,
            "evaluations": int(r.evaluations), "cost": float(r.cost),
            "beta": int(outcome.beta), "wall_time_s": float(r.wall_time_s),
            "safety": r.safety, "command_rad_s": float(r.command_rad_s),
            "commands_rad_s": [float(u) for u in r.commands_rad_s]}


def _payload(payload) -> dict:
    if isinstance(payload, Oversized):
        return {"payload": None, "oversized_bytes": payload.size_bytes,
                "limit_bytes": payload.limit_bytes}
    return {"payload": bytes(payload)}


class RecordingCore(CompanionCore):
    """A `CompanionCore` whose inputs go to ``sink`` as they come (module docstring)."""

    def __init__(self, *args, sink: Sink, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._sink = sink

    # -- inputs ---------------------------------------------------------------------
    def on_fix(self, key, payload, now_s):
        self._sink(rec.ZENOH_IN, now_s, {"kind": "fix", "key": key, **_payload(payload)})
        return super().on_fix(key, payload, now_s)

    def on_peer_plan(self, key, payload, now_s):
        self._sink(rec.ZENOH_IN, now_s, {"kind": "plan", "key": key, **_payload(payload)})
        return super().on_peer_plan(key, payload, now_s)

    def on_peer_state(self, key, payload, now_s):
        self._sink(rec.ZENOH_IN, now_s, {"kind": "state", "key": key, **_payload(payload)})
        return super().on_peer_state(key, payload, now_s)

    def on_peer_liveliness(self, key, alive, now_s):
        self._sink(rec.LIVELINESS_IN, now_s, {"key": key, "alive": bool(alive)})
        return super().on_peer_liveliness(key, alive, now_s)

    def on_telemetry(self, msg, now_s):
        buf = msg.get_msgbuf()
        self._sink(rec.MAVLINK_IN, now_s, {"msg": msg.get_type(),
                                           "frame": None if buf is None else bytes(buf)})
        return super().on_telemetry(msg, now_s)

    # -- time-driven and the control cycle ----------------------------------------------
    def poll(self, now_s):
        self._sink(rec.POLL, now_s, {})
        return super().poll(now_s)

    def note_missed_ticks(self, n):
        self._sink(rec.MISSED, self.commanding.last_tick_s or 0.0, {"ticks": int(n)})
        return super().note_missed_ticks(n)

    def begin_tick(self, tick_s):
        self._sink(rec.TICK, tick_s, {})
        cmd = super().begin_tick(tick_s)
        plan = cmd.plan
        self._sink(rec.COMMAND_OUT, tick_s, {
            "command_rad_s": cmd.command_rad_s, "source": cmd.source,
            "link": cmd.link_state.value,
            "plan_for_s": None if plan is None else plan.request.plan_for_s})
        return cmd

    def prepare_plan(self, plan_for_s, now_s):
        # The generator is idle here: the ControlCycle prepares only once the previous
        # plan is collected, and the next solve starts from exactly this state.
        self._sink(rec.PREPARE, now_s, {"plan_for_s": float(plan_for_s),
                                        "rng_state": rng_state_json(self.rng)})
        return super().prepare_plan(plan_for_s, now_s)

    def accept_plan(self, request, outcome, now_s):
        self._sink(rec.ACCEPT, now_s, {"plan_for_s": request.plan_for_s,
                                       "outcome": outcome_json(outcome)})
        return super().accept_plan(request, outcome, now_s)


def policy_json(policy: CorePolicy) -> dict:
    """``policy`` as a JSON object (`policy_from_json` inverts it)."""
    return dataclasses.asdict(policy)


def policy_from_json(obj: object, path: str = "policy") -> CorePolicy:
    """The `CorePolicy` of a recorded JSON object; `ConfigError` naming a bad field."""
    if not isinstance(obj, dict):
        raise ConfigError(path, "expected an object")
    values = dict(obj)
    tracker = params_from_mapping(TrackerParams, values.pop("tracker", {}), f"{path}.tracker",
                                  ConfigError)
    known = {f.name for f in dataclasses.fields(CorePolicy)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ConfigError(f"{path}.{unknown[0]}", "unknown field (a newer recorder?)")
    policy = params_from_mapping(CorePolicy, values, path, ConfigError)
    return dataclasses.replace(policy, tracker=tracker)
