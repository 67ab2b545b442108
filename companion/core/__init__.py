"""The companion's pure core: no threads, sockets or clocks (`companion.core.companion`
has the theory of operation, `companion.core.control_cycle` the tick).

The daemon (`companion.daemon`) and fast time (`sitl_sim.harness.fast_time`) both wire
a `CompanionCore` into a `ControlCycle`; everything they need is importable from here.
"""

from companion.core.admission import SequenceGuard
from companion.core.commanding import TickCommand, command_at
from companion.core.companion import CompanionCore
from companion.core.control_cycle import ControlCycle, CycleOutput, InlineRunner, PlanJob
from companion.core.counters import Counters
from companion.core.link_supervisor import LinkState, LinkSupervisor
from companion.core.own_state import predict_own_state
from companion.core.peers import circle_track, extend_track
from companion.core.plan_cycle import (
    PlanOutcome,
    PlanOutput,
    PlanRequest,
    StepOutput,
    known_outcome,
    solve,
    warm_up_request,
)
from companion.core.policy import ConfigError, CorePolicy
from companion.core.recording import (
    RecordingCore,
    outcome_json,
    policy_from_json,
    policy_json,
    rng_state_json,
)

__all__ = [
    "CompanionCore", "ControlCycle", "CycleOutput", "InlineRunner", "PlanJob", "CorePolicy",
    "ConfigError", "Counters", "SequenceGuard", "LinkState", "LinkSupervisor", "TickCommand",
    "command_at", "predict_own_state", "circle_track", "extend_track", "PlanOutcome",
    "PlanOutput", "PlanRequest", "StepOutput", "solve", "warm_up_request", "known_outcome",
    "RecordingCore", "outcome_json", "policy_json", "policy_from_json", "rng_state_json",
]
