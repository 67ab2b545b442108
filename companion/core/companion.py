"""The companion's pure core: values in, values out; no sockets, no clocks, no threads.

Theory of operation. One `CompanionCore` per UAV holds everything the daemon knows:
the ground tracks (Kalman tracker, Sec. 4.2.2), the peers' latest shared plans, the
autopilot's telemetry and the state of the link to it. Its shell feeds it inputs with
the time they arrived, ``now_s`` (UNIX seconds on the shell's steady clock), and sends
what it returns:

    on_fix(key, payload, now_s)             GroundFix -> ENU (scenario origin) -> tracker
    on_peer_plan(key, payload, now_s)       a peer's Plan -> its predicted trajectory
    on_peer_state(key, payload, now_s)      a peer's UavState (its telemetry)
    on_peer_liveliness(key, alive, now_s)   a peer's token appeared / was withdrawn
    on_telemetry(msg, now_s)                MAVLink -> protocol.telemetry snapshot
    poll(now_s)                  -> MAVLink requests due (GUIDED, stream intervals)
    begin_tick(tick_s)           -> the ONE turn command of the tick at tick_s
    prepare_plan(for_s, now_s)   -> a PlanRequest: every input of the next plan, frozen
    solve(request, ...)          -> the planner's answer (pure; the daemon runs it in a
                                    worker thread so that no command is ever late)
    accept_plan(request, ...)    -> the Plan message to publish, and the pending command
    state_message(now_s)         -> our UavState payload
    report(now_s, tick, extra)   -> the CompanionReport of this tick (its counters, the
                                    peers of the latest plan request, the link state)

`companion.core.control_cycle.ControlCycle` strings the tick together, once, for both
the daemon and fast time. The concepts live one per module:

    admission        every input checked: schema, key, time window, space, identity
    peers            the peer table: plans, states, tokens, stale peers flown on
    link_supervisor  WAITING / ENGAGING / ENGAGED / YIELDED / LOST, and what to ask
    own_state        the own state at the next tick (Eq. 18 with the commands sent)
    commanding       the one command of each tick: plan, fallback, hold or withheld
    plan_cycle       the frozen plan inputs, the planner call, the Plan to share
    counters         the event counters and the rate-limited warnings
    policy           CorePolicy: what the core decides with
"""

from __future__ import annotations

import logging
from collections.abc import Mapping

import numpy as np

from companion.autopilot.setup import AutopilotSetup, CommandEncoder, profile_of
from companion.comms.network import Obstructing
from companion.control.command_grid import CommandGrid
from companion.control.planners import Planner, make_planner
from companion.control.planning import UavTrack, horizon_times_s
from companion.control.safety import OwnPlan
from companion.control.wind import WindEstimator
from companion.core.admission import GroundAdmission
from companion.core.commanding import Commanding, TickCommand
from companion.core.counters import Counters, Warnings
from companion.core.link_supervisor import LinkState, LinkSupervisor
from companion.core.own_state import predict_own_state
from companion.core.peers import PeerTable, extend_track
from companion.core.plan_cycle import (
    PlanOutcome,
    PlanOutput,
    PlanRequest,
    plan_message,
    scenario_inputs,
)
from companion.core.policy import CorePolicy
from companion.tracking.tracker import Tracker
from protocol import keys
from protocol.errors import MessageError
from protocol.mavlink_commands import PlaneMode, mavlink2, set_message_interval, set_mode
from protocol.messages import CompanionReport, Oversized, UavState, encode
from protocol.scenario import Scenario
from protocol.telemetry import AircraftTelemetry, wrap_pi

__all__ = ["CompanionCore"]

log = logging.getLogger("companion.core")  # one logger for the whole core

_OUTBOX_MAX = 64  # answers to the autopilot waiting for the next poll
_STREAM_BEFORE_MODE_S = 0.2  # px4: setpoints streamed this long before OFFBOARD is asked


class CompanionCore:
    """One UAV's companion state and decisions (module docstring)."""

    def __init__(
        self,
        scenario: Scenario,
        policy: CorePolicy,
        *,
        rng: np.random.Generator,
        obstruction: Obstructing | None = None,
        planner: Planner | None = None,
        start_s: float = 0.0,
    ) -> None:
        self.scenario = scenario
        self.policy = policy
        self.uav_id = policy.uav_id
        scenario.uav(self.uav_id)  # ScenarioError naming the id if it is not there
        self.fleet_name = policy.fleet
        self.rng = rng
        self.obstruction = obstruction
        self.planner = planner if planner is not None else make_planner(policy.planner)
        self._hold_planner = make_planner("none")
        self.period_s = float(scenario.planner.control_period_s)
        self.grid = CommandGrid.from_fleet(scenario.fleet)
        self.start_s = float(start_s)
        self.tracker = Tracker(policy.tracker)
        self.telemetry = AircraftTelemetry(scenario.origin, self.uav_id,
                                           policy.target_component or 1)
        self.wind = WindEstimator()
        self.profile = profile_of(policy.autopilot)
        self.supervisor = LinkSupervisor(
            guided_mode=policy.guided_mode,
            heartbeat_timeout_s=policy.heartbeat_timeout_s,
            guided_retry_s=policy.guided_retry_s, stream_retry_s=policy.stream_retry_s,
            telemetry_timeout_s=policy.telemetry_timeout_s, own_silence_s=1.5 * self.period_s,
            mode_name=self.profile.mode_name, guided_name=self.profile.guided_name)
        self.setup = AutopilotSetup(scenario, self.uav_id, policy.autopilot,
                                    target_component=policy.target_component,
                                    fence_upload=policy.fence_upload,
                                    guided_timeout_s=policy.guided_timeout_s)
        self.counters = Counters()
        self._warn = Warnings(policy.invalid_log_interval_s)
        self.commanding = Commanding(
            policy, self.period_s, self.grid, self.supervisor, self.setup,
            CommandEncoder(scenario, self.uav_id, policy.autopilot, policy.style,
                           target_component=policy.target_component),
            self.profile, self.counters, self._warn, self.start_s)
        self.ground = GroundAdmission(self.tracker, scenario.origin, self.max_tracks,
                                      self.counters, self._warn)
        self.peers = PeerTable(self.uav_id, frozenset(u.id for u in scenario.uavs),
                               policy.peer_timeout_s, self.counters, self._warn)
        self._outbox: list = []  # answers to the autopilot's messages, sent by poll
        self._plan_seq_out = 0
        self._state_seq_out = 0
        self._diag_seq_out = 0
        self._peers_used: tuple[int, ...] = ()  # the peers of the latest plan request
        self.plan_key = keys.uav_plan(self.fleet_name, self.uav_id)
        self.state_key = keys.uav_state(self.fleet_name, self.uav_id)
        self.diag_key = keys.uav_diag(self.fleet_name, self.uav_id)

    # -- keys the shell subscribes to -----------------------------------------------
    @property
    def subscriptions(self) -> dict[str, str]:
        f = self.fleet_name
        return {"fix": keys.ground_gps_all(f), "plan": keys.uav_plan_all(f),
                "state": keys.uav_state_all(f), "alive": keys.alive_uav_all(f)}

    @property
    def token_key(self) -> str:
        return keys.alive_uav(self.fleet_name, self.uav_id)

    @property
    def link_state(self) -> LinkState:
        return self.supervisor.state

    # -- inputs ---------------------------------------------------------------------
    @property
    def max_tracks(self) -> int:
        """Tracks held at once: the tracker's ``max_tracks``, or the scenario's count."""
        return max(self.tracker.params.max_tracks, len(self.scenario.ground))

    def on_fix(self, key: str, payload: bytes | Oversized, now_s: float) -> str:
        """Feed one GroundFix (`companion.core.admission.GroundAdmission.on_fix`)."""
        return self.ground.on_fix(key, payload, now_s)

    def on_peer_plan(self, key: str, payload: bytes | Oversized, now_s: float) -> str:
        """Feed one Plan (`companion.core.peers.PeerTable.on_plan`)."""
        return self.peers.on_plan(key, payload, now_s)

    def on_peer_state(self, key: str, payload: bytes | Oversized, now_s: float) -> str:
        """Feed one peer's UavState (`companion.core.peers.PeerTable.on_state`)."""
        return self.peers.on_state(key, payload, now_s)

    def on_peer_liveliness(self, key: str, alive: bool, now_s: float) -> None:
        """A peer's liveliness token appeared (``alive``) or was withdrawn."""
        self.peers.on_liveliness(key, alive, now_s)

    def on_telemetry(self, msg, now_s: float) -> None:
        """Apply one MAVLink message from the autopilot (others are ignored)."""
        try:
            self.telemetry = self.telemetry.apply(msg, now_s)
            self.wind.observe(self.telemetry)
        except MessageError as exc:
            self.counters.telemetry_invalid += 1
            self._warn.warn("telemetry", now_s, "bad autopilot telemetry dropped: %s", exc)
        replies = self.setup.on_message(msg, now_s)
        if replies and len(self._outbox) < _OUTBOX_MAX:
            self._outbox += replies


    def active_peers(self, now_s: float, until_s: float | None = None
                     ) -> dict[int, UavTrack]:
        """The peers planned around at ``now_s`` (`companion.core.peers.PeerTable.active`)."""
        return self.peers.active(now_s, until_s)

    # -- time-driven ----------------------------------------------------------------
    def poll(self, now_s: float) -> list:
        """MAVLink messages due at ``now_s``: GUIDED / OFFBOARD and stream requests, the
        autopilot setup (fence, parameters, the reposition after a lapse), answers to
        the autopilot's messages, and (px4) the setpoints between ticks."""
        self.peers.expire(now_s)
        last = self.commanding.sent.last
        t = self.telemetry
        lapse = self.setup.guided_timeout_s if self.profile.name == "ardupilot" else None
        # PX4 takes OFFBOARD only from a vehicle already receiving setpoints (offboard.md):
        # ask once they have streamed for _STREAM_BEFORE_MODE_S.
        streamed_s = self.commanding.streamed_for_s(now_s)
        can_request = not self.profile.streams or (
            streamed_s is not None and streamed_s >= _STREAM_BEFORE_MODE_S)
        actions = self.supervisor.update(t, now_s, None if last is None else last[0],
                                         self.can_command(now_s), ready=self.setup.ready,
                                         lapse_s=lapse, can_request=can_request)
        out, self._outbox = self._outbox, []
        cfg = self.policy
        target = dict(target_system=self.uav_id, target_component=cfg.target_component)
        for action in actions:
            if action == LinkSupervisor.REQUEST_GUIDED:
                self.counters.mode_requests += 1
                out.append(self._mode_request(cfg.guided_mode))
            elif action == LinkSupervisor.REQUEST_STREAMS:
                self.counters.stream_requests += 1
                vfr_hz = max(cfg.vfr_hud_rate_hz, 10.0) if self.profile.streams else \
                    cfg.vfr_hud_rate_hz  # the energy loop differentiates the airspeed
                for mid, rate in ((mavlink2.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
                                   cfg.position_rate_hz),
                                  (mavlink2.MAVLINK_MSG_ID_ATTITUDE, cfg.attitude_rate_hz),
                                  (mavlink2.MAVLINK_MSG_ID_VFR_HUD, vfr_hz)):
                    out.append(set_message_interval(mid, rate, **target))
            elif action == LinkSupervisor.REQUEST_SETUP:
                out += self.setup.restart(now_s)
        out += self.setup.poll(t, now_s)
        for line in self.setup.take_events():
            log.info("%s", line)
        out += self.commanding.stream_setpoint(now_s, self.telemetry)
        return out

    @property
    def next_setpoint_s(self) -> float:
        """When `poll` next streams a setpoint (inf when it does not stream)."""
        return self.commanding.next_setpoint_s

    def _mode_request(self, mode: int):
        try:
            if self.profile.name == "ardupilot":
                return set_mode(PlaneMode(mode), target_system=self.uav_id)
        except ValueError:  # not an ArduPlane mode number
            pass
        return mavlink2.MAVLink_set_mode_message(
            self.uav_id, mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)

    def can_command(self, now_s: float) -> bool:
        """Whether the next tick after ``now_s`` would have a command to send."""
        return self.commanding.can_command(now_s)

    def note_missed_ticks(self, n: int) -> None:
        self.counters.missed_ticks += int(n)

    def _telemetry_fresh(self, now_s: float) -> bool:
        t = self.telemetry
        if not t.ready or t.turn_rate_rad_s is None or t.position_stamp_s is None:
            return False
        return now_s - t.position_stamp_s <= self.policy.telemetry_timeout_s

    def begin_tick(self, tick_s: float) -> TickCommand:
        """The one command of the tick at ``tick_s`` (send it at once)."""
        return self.commanding.begin_tick(tick_s, self.telemetry)

    def prepare_plan(self, plan_for_s: float, now_s: float) -> PlanRequest | None:
        """The inputs of the plan for the tick at ``plan_for_s``; None without telemetry."""
        if not self._telemetry_fresh(now_s):
            return None
        t = self.telemetry
        obeyed = self.supervisor.state is LinkState.ENGAGED
        commands = self.commanding.sent.history if obeyed else []
        wind = self.wind.wind_enu_m_s(t, now_s)
        own = predict_own_state(t, plan_for_s, commands, self.scenario.fleet, obeyed=obeyed,
                                wind_enu_m_s=wind)
        last = self.commanding.sent.last
        if obeyed and last is not None:
            previous = last[1]
        else:
            previous = float(self.grid.to_rad_s(self.grid.snap(float(t.turn_rate_rad_s))))
        times = horizon_times_s(self.scenario.planner, plan_for_s)
        self.tracker.prune(now_s)
        prediction = self.tracker.predict(times, covariance=False)
        ground = prediction.positions_by_time_m()
        peers = self.peers.active(now_s, float(times[-1]))
        self._peers_used = tuple(peers)
        tracks = tuple(extend_track(tr, float(times[-1])) for tr in peers.values())
        planner = self.planner if self.supervisor.commanding else self._hold_planner
        inputs = scenario_inputs(
            self.scenario, self.uav_id, own_state_enu=own, previous_command_rad_s=previous,
            altitude_m=float(t.pos_enu_m[2]), ground_enu_m=ground, peer_tracks=tracks,
            peer_ids=tuple(peers), plan_for_s=float(plan_for_s),
            obstruction=self.obstruction, wind_enu_m_s=wind,
            own_plan=self._shared_plan(plan_for_s) if obeyed else None)
        return PlanRequest(planner, inputs, float(now_s), prediction.vehicle_ids)

    def _shared_plan(self, plan_for_s: float) -> OwnPlan | None:
        """Our latest published plan while peers may still hold it (``peer_timeout_s``)
        and it covers ``plan_for_s``: what the next plan keeps consistent with."""
        latest = self.commanding.latest
        if latest is None or latest.result is None or latest.plan is None:
            return None
        r = latest.result
        if plan_for_s - latest.request.plan_for_s > self.policy.peer_timeout_s or \
                r.times_s[-1] <= plan_for_s:
            return None
        return OwnPlan(r.times_s, r.commands_rad_s)

    def accept_plan(self, request: PlanRequest, outcome: PlanOutcome | BaseException,
                    now_s: float) -> PlanOutput:
        """Take a solved plan: it becomes the pending command and a Plan to publish."""
        if isinstance(outcome, BaseException):
            self.counters.plan_errors += 1
            self._warn.warn("plan-error", now_s, "planning failed: %s", outcome)
            return PlanOutput(request, None, None, None, None, self.plan_key, "error",
                              str(outcome))
        result = outcome.result
        if result.stop_reason == "deadline":
            self.counters.plans_deadline += 1
        if result.safety == "conflict":
            self.counters.plan_conflicts += 1
            self._warn.warn("conflict", now_s, "airspace conflict: no safe sequence for "
                            "%.2f; flying the least unsafe one (separation slack %.1f m, "
                            "area margin %.1f m)", request.plan_for_s,
                            result.separation_slack_m, result.area_margin_m)
        elif result.safety == "substituted":
            self.counters.plans_substituted += 1
        elif result.safety == "realigned":
            self.counters.plans_realigned += 1
        last_tick_s = self.commanding.last_tick_s
        if last_tick_s is not None and request.plan_for_s <= last_tick_s + 0.25 * self.period_s:
            self.counters.plans_late += 1
            self._warn.warn("plan-late", now_s, "plan for %.2f finished after its tick: "
                            "discarded", request.plan_for_s)
            return PlanOutput(request, result, outcome.beta, None, None, self.plan_key, "late")
        self._plan_seq_out += 1
        plan = plan_message(self.uav_id, result, outcome.beta, self.scenario.planner.metric,
                            self._plan_seq_out, now_s)
        try:
            payload = encode(plan)
        except MessageError as exc:
            self.counters.plan_errors += 1
            self._warn.warn("plan-encode", now_s, "own plan not publishable: %s", exc)
            plan, payload = None, None
        out = PlanOutput(request, result, outcome.beta, plan, payload, self.plan_key, "ok")
        self.counters.plans_made += 1
        self.commanding.pending = out
        self.commanding.latest = out
        return out

    def state_message(self, now_s: float) -> bytes | None:
        """Our UavState payload (None before the telemetry has a position and heading)."""
        t = self.telemetry
        if t.pos_enu_m is None or t.heading_rad is None:
            return None
        self._state_seq_out += 1
        speed = t.ground_speed_m_s if t.ground_speed_m_s is not None else \
            self.scenario.fleet.speed_m_s
        msg = UavState(uav_id=self.uav_id, position_m=tuple(float(c) for c in t.pos_enu_m),
                       heading_rad=wrap_pi(float(t.heading_rad)),
                       turn_rate_rad_s=float(t.turn_rate_rad_s or 0.0),
                       speed_m_s=float(speed),
                       mode=self.profile.mode_name(t.mode_number).upper().replace(" ", "_"),
                       seq=self._state_seq_out, stamp_s=float(now_s))
        try:
            return encode(msg)
        except MessageError as exc:
            self._warn.warn("state-encode", now_s, "own state not publishable: %s", exc)
            return None

    def counter_values(self, extra: Mapping[str, int] | None = None) -> dict[str, int]:
        """Every counter (`Counters`), then ``extra`` (the service's own), then the track
        gauges: the ``counters:`` log line and a CompanionReport's ``counters``."""
        values = self.counters.as_dict()
        if extra:
            values.update(extra)
        # Gauges: the tracks held now (stale: no fix for stale_timeout_s, as of the last
        # tick).
        tracker = self.tracker
        stale = sum(tracker.track(v).stale for v in tracker.vehicle_ids)
        values.update(tracks_live=len(tracker) - stale, tracks_stale=stale)
        return values

    def report(self, now_s: float, tick: int, extra: Mapping[str, int] | None = None, *,
               final: bool = False) -> CompanionReport:
        """The CompanionReport of tick ``tick`` at ``now_s``: `counter_values` (with the
        service's ``extra``), the link state and the peers of the latest plan request;
        ``final`` on the last one."""
        self._diag_seq_out += 1
        return CompanionReport(
            uav_id=self.uav_id, tick=int(tick), link=self.supervisor.state.value,
            peers_used=self._peers_used, plan_seq=self._plan_seq_out,
            counters=self.counter_values(extra), final=bool(final), seq=self._diag_seq_out,
            stamp_s=float(now_s))
