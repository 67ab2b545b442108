"""Replay a flight record: the same core, the same control cycle, the recorded inputs.

Theory of operation. `Replay(record)` builds a fresh `companion.core.CompanionCore` from
the record's meta message (scenario, `CorePolicy`, start time; the planner generator is
``np.random.default_rng(policy.rng_seed)``, as the daemon's) and drives it through a
`companion.core.ControlCycle` with the record's inputs, in the record's order, each at
its recorded time (`protocol.recording`):

    /relay/in/zenoh, /relay/in/liveliness   on_fix, on_peer_plan, on_peer_state, on_peer_liveliness
    /relay/in/mavlink                       the frame parsed again, on_telemetry
    /relay/cycle/poll                       poll (what it returns is sent)
    /relay/cycle/tick (+ prepare)           ControlCycle.tick, its ``now`` the recorded
                                            time of the plan's preparation
    /relay/cycle/accept                     the plan released, ControlCycle.collect
    /relay/cycle/missed                     note_missed_ticks

The runner (`_HeldRunner`) holds each submitted plan until the record says the daemon
collected it: the daemon's planner thread finished it at some moment between two inputs,
and the core must see it at that same moment. The planner runs without a deadline (its
clock stands still), so a plan that the daemon's planner finished is found again
exactly: the GA draws the same numbers from the same generator state. Before every plan
the generator's state is checked against the record's.

Where the record says a plan was cut by its deadline (``stop_reason`` deadline: its
planner stopped early, on the wall clock), the replay's full plan may differ. The
replay then names it (the full plan's command beside the recorded one) and goes on with
the recorded answer (`companion.core.known_outcome`: the recorded sequence scored on the
same problem) and the recorded generator state, so that everything after it is
compared again exactly. A plan that differs without a reason is reported ``differs``
and followed the same way.

Compared: every tick's command (value and source), every MAVLink frame sent (message id
and payload; the header's sequence number and signature are the link's), every plan
and state published, the generator's state before each plan, and at the end the core's
counters against those of the record's last CompanionReport.

``alternative`` (a planner name): every recorded plan's inputs are also solved by that
planner (its own generator, seeded as the record's, no deadline), on the same problem:
the per-period answer to "what would it have done", with the cost J_d of both (Eq. 26).
The replay itself still follows the recorded planner, since the recorded telemetry is
what the aircraft flew under the recorded commands.
"""

from __future__ import annotations

import json
from collections import deque
from concurrent.futures import Future
from dataclasses import dataclass, field, replace

import numpy as np

from protocol import recording as rec
from protocol.errors import ProtocolError
from protocol.messages import CompanionReport, Oversized, decode_as
from sitl_sim.harness.flight_record import FlightRecord

__all__ = ["PlanCheck", "TickCheck", "ReplayResult", "Replay", "frame_payload"]


def frame_payload(frame: bytes) -> tuple[int, bytes] | None:
    """(message id, payload) of one MAVLink 1 or 2 frame; None if it is not one."""
    if len(frame) >= 10 and frame[0] == 0xFD:
        n = frame[1]
        return int.from_bytes(frame[7:10], "little"), bytes(frame[10:10 + n])
    if len(frame) >= 6 and frame[0] == 0xFE:
        return frame[5], bytes(frame[6:6 + frame[1]])
    return None


@dataclass
class PlanCheck:
    """One recorded plan against the replay's own solve of the same inputs."""

    plan_for_s: float
    recorded: dict  # the recorded outcome (protocol.recording ACCEPT)
    replayed: dict | None = None  # the replay's own outcome (outcome_json)
    status: str = "open"  # identical | cut | differs
    reason: str = ""
    alternative: dict | None = None  # the alternative planner's outcome
    replayed_times_s: np.ndarray | None = None  # the horizon of the replay's own plan

    @property
    def cut(self) -> bool:
        return self.recorded.get("stop_reason") == "deadline"


@dataclass
class TickCheck:
    """One tick's command, recorded and replayed."""

    tick_s: float
    recorded_u: float | None = None
    recorded_source: str | None = None
    replayed_u: float | None = None
    replayed_source: str | None = None
    plan_for_s: float | None = None  # of the plan behind the command
    full_u: float | None = None  # the replay's own plan's command (differs from u if cut)
    status: str = "open"  # identical | cut | differs | missing
    reason: str = ""


@dataclass
class ReplayResult:
    uav_id: int
    planner: str
    alternative: str | None
    ticks: list[TickCheck] = field(default_factory=list)
    plans: list[PlanCheck] = field(default_factory=list)
    frames_compared: int = 0
    frame_mismatches: list[dict] = field(default_factory=list)
    frames_unmatched: int = 0  # sent by one side only
    publications_compared: int = 0
    publication_mismatches: list[dict] = field(default_factory=list)
    rng_checked: int = 0
    rng_resynced: list[dict] = field(default_factory=list)
    counter_mismatches: dict = field(default_factory=dict)
    counters_checked: bool = False
    gaps: int = 0  # events missing from the record (seq numbers skipped)
    truncated: bool = False
    errors: list[str] = field(default_factory=list)  # handler errors while replaying
    notes: list[str] = field(default_factory=list)

    @property
    def first_tick_s(self) -> float:
        return self.ticks[0].tick_s if self.ticks else 0.0

    def index_of(self, tick_s: float, period_s: float) -> int:
        return int(round((tick_s - self.first_tick_s) / period_s))

    @property
    def exact(self) -> bool:
        """Every command, frame and publication reproduced or explained by a cut plan."""
        return not (any(t.status in ("differs", "missing") for t in self.ticks)
                    or any(p.status == "differs" for p in self.plans)
                    or self.frame_mismatches or self.frames_unmatched
                    or self.publication_mismatches or self.counter_mismatches
                    or self.errors
                    or any(r["after"] == "unexplained" for r in self.rng_resynced))


class _HeldRunner:
    """Holds each submitted plan until `release` (the record's moment of collection)."""

    def __init__(self) -> None:
        self.job = None
        self.future: Future | None = None

    def submit(self, fn) -> Future:
        self.job, self.future = fn, Future()
        return self.future

    def release(self, outcome) -> None:
        future, self.job, self.future = self.future, None, None
        if isinstance(outcome, BaseException):
            future.set_exception(outcome)
        else:
            future.set_result(outcome)

    def shutdown(self, wait: bool) -> None:
        pass


class Replay:
    """One record, replayed (module docstring)."""

    def __init__(self, record: FlightRecord, *, alternative: str | None = None) -> None:
        from companion.comms.obstruction import Obstruction
        from companion.control.planners import make_planner
        from companion.core import CompanionCore, ControlCycle
        from protocol.buildings import load_city
        from protocol.mavlink_commands import mavlink2
        from protocol.mavlink_input import FrameReader

        self.record = record
        meta = record.meta
        self.scenario = record.scenario()
        self.policy = record.policy
        city = load_city(self.scenario)
        obstruction = Obstruction(city) if city.n_buildings else None
        replay = self

        class _Core(CompanionCore):  # the core itself; it only remembers its request
            def prepare_plan(self, plan_for_s, now_s):
                replay._prepared = True
                replay._request = super().prepare_plan(plan_for_s, now_s)
                return replay._request

        self.core = _Core(self.scenario, self.policy,
                          rng=np.random.default_rng(self.policy.rng_seed),
                          obstruction=obstruction, start_s=float(meta["start_s"]))
        self.period_s = self.core.period_s
        self.runner = _HeldRunner()
        self._now_s = 0.0
        self.cycle = ControlCycle(self.core, self.runner, send=self._sent_msg,
                                  publish=self._published, now=lambda: self._now_s,
                                  planner_clock=lambda: 0.0,
                                  on_prepare_error=self._prepare_failed)
        self.alternative = None if alternative is None else make_planner(alternative)
        self._alt_rng = np.random.default_rng(self.policy.rng_seed)
        self._reader = FrameReader(None, datagrams=True)
        self._packer = mavlink2.MAVLink(None, srcSystem=self.policy.uav_id,
                                        srcComponent=self.policy.source_component)
        self.result = ReplayResult(self.policy.uav_id, self.policy.planner, alternative)
        self._request = None
        self._prepared = False
        self._plan_by_for: dict[float, PlanCheck] = {}
        self._ticks: dict[float, TickCheck] = {}
        self._pending_tick: dict | None = None
        self._after: str | None = None  # what the previous plan was, if not reproduced
        self._rec_frames: deque = deque()  # recorded frames not yet matched
        self._rep_frames: deque = deque()  # replayed frames not yet matched
        self._rec_pubs: deque = deque()
        self._rep_pubs: deque = deque()
        self._final_report: CompanionReport | None = None
        self._seq = 0

    # -- the loop ---------------------------------------------------------------------
    def run(self, progress=None) -> ReplayResult:
        """Replay the whole record; ``progress(n)`` is told of every n messages read."""
        n = 0
        for topic, msg in self.record.messages():
            seq = int(msg.get("seq", self._seq + 1))
            if seq != self._seq + 1:
                self.result.gaps += max(0, seq - self._seq - 1)
            self._seq = seq
            try:
                self._handle(topic, msg)
            except (KeyError, TypeError, ValueError) as exc:  # not what the schema says
                raise ProtocolError(str(self.record.path), f"message {seq} on {topic}: "
                                    f"missing or bad field ({type(exc).__name__}: {exc})"
                                    ) from None
            n += 1
            if progress is not None and n % 500 == 0:
                progress(500)
        if self.record.truncated:  # the record ends inside a tick: that tick is not known
            self._pending_tick = None
        self._flush_tick(None)
        self._finish()
        if progress is not None:
            progress(n % 500)
        return self.result

    def _handle(self, topic: str, msg: dict) -> None:
        if topic in rec.OUTPUT_TOPICS:
            self._recorded_output(topic, msg)
            return
        if topic not in rec.INPUT_TOPICS:
            return
        t = float(msg["t_s"])
        if self._pending_tick is not None:
            prepared = topic == rec.PREPARE
            self._flush_tick(msg if prepared else None)
            if prepared:
                return
        call = self._call(topic, msg, t)  # the record's fields read first: a bad one is
        if call is None:  # the file's fault, not the core's
            return
        try:
            call()
        except Exception as exc:  # the daemon counts and goes on; so does the replay
            self.result.errors.append(f"{topic} at {t:.3f}: {type(exc).__name__}: {exc}")

    def _call(self, topic: str, msg: dict, t: float):
        """The core call of one input message, its fields read (KeyError if one is not
        there), or None for a message that only sets something up."""
        core = self.core
        if topic == rec.ZENOH_IN:
            payload = rec.record_bytes(msg, "payload")
            if payload is None:
                payload = Oversized(int(msg["oversized_bytes"]), int(msg["limit_bytes"]))
            handler = {"fix": core.on_fix, "plan": core.on_peer_plan,
                       "state": core.on_peer_state}[msg["kind"]]
            key = str(msg["key"])
            return lambda: handler(key, payload, t)
        if topic == rec.LIVELINESS_IN:
            key, alive = str(msg["key"]), bool(msg["alive"])
            return lambda: core.on_peer_liveliness(key, alive, t)
        if topic == rec.MAVLINK_IN:
            return lambda: self._telemetry(msg, t)
        if topic == rec.POLL:
            return lambda: [self._sent_msg(out) for out in core.poll(t)]
        if topic == rec.TICK:
            self._pending_tick = msg
        elif topic == rec.ACCEPT:
            msg["plan_for_s"], msg["outcome"]  # noqa: B018 - present, or KeyError
            return lambda: self._accept(msg, t)
        elif topic == rec.MISSED:
            n = int(msg["ticks"])
            return lambda: core.note_missed_ticks(n)
        elif topic == rec.PREPARE:
            self.result.notes.append(f"a plan prepared at {t:.3f} outside a tick")
        return None

    def _telemetry(self, msg: dict, t: float) -> None:
        frame = rec.record_bytes(msg, "frame")
        if frame is None:
            self.result.notes.append(f"a {msg.get('msg')} at {t:.3f} without its bytes")
            return
        frames = self._reader.feed(frame)
        if not frames or frames[0].msg is None or not frames[0].accepted:
            self.result.errors.append(f"a recorded {msg.get('msg')} frame at {t:.3f} "
                                      "does not parse")
            return
        self.core.on_telemetry(frames[0].msg, t)

    # -- ticks and plans ----------------------------------------------------------------
    def _flush_tick(self, prepare: dict | None) -> None:
        """Run the pending tick; ``prepare``: its plan's preparation (time, generator)."""
        tick, self._pending_tick = self._pending_tick, None
        if tick is None:
            return
        tick_s = float(tick["t_s"])
        self._now_s = tick_s
        if prepare is not None:
            self._now_s = float(prepare["t_s"])
            self._check_rng(prepare)
        check = self._ticks.setdefault(tick_s, TickCheck(tick_s))
        self.result.ticks.append(check)
        index = self.result.index_of(tick_s, self.period_s)
        self._prepared = False
        try:
            out = self.cycle.tick(tick_s, index)
        except Exception as exc:
            self.result.errors.append(f"tick at {tick_s:.3f}: {type(exc).__name__}: {exc}")
            return
        if self._prepared != (prepare is not None):
            self.result.errors.append(f"tick {index}: the {'record' if prepare else 'replay'}"
                                      " prepared a plan, the other did not")
        cmd = out.tick
        check.replayed_u, check.replayed_source = cmd.command_rad_s, cmd.source
        if cmd.plan is not None:
            check.plan_for_s = cmd.plan.request.plan_for_s
        self._judge_tick(check)

    def _check_rng(self, prepare: dict) -> None:
        from companion.core import rng_state_json

        self.result.rng_checked += 1
        recorded = prepare["rng_state"]
        if rng_state_json(self.core.rng) == recorded:
            return
        self.result.rng_resynced.append({"plan_for_s": prepare["plan_for_s"],
                                         "after": self._after or "unexplained"})
        self.core.rng.bit_generator.state = json.loads(recorded)

    def _accept(self, msg: dict, t: float) -> None:
        from companion.core import PlanOutcome, outcome_json, solve

        runner = self.runner
        if runner.job is None or self._request is None:
            self.result.notes.append(f"the record collected a plan at {t:.3f} that the "
                                     "replay has not started")
            return
        request, job = self._request, runner.job
        recorded = msg["outcome"]
        check = PlanCheck(float(msg["plan_for_s"]), recorded)
        self._plan_by_for[check.plan_for_s] = check
        self.result.plans.append(check)
        try:
            own = job()
        except Exception as exc:
            own = exc
        check.replayed = outcome_json(own)
        if not isinstance(own, BaseException):
            check.replayed_times_s = own.result.times_s
        use = own
        if "error" in recorded or isinstance(own, BaseException):
            if "error" in recorded and isinstance(own, BaseException):
                check.status = "identical"
            else:
                check.status, check.reason = "differs", (
                    f"recorded: {recorded.get('error', 'a plan')}; replayed: "
                    f"{check.replayed.get('error', 'a plan')}")
                use = RuntimeError(recorded["error"]) if "error" in recorded else \
                    self._known(request, recorded)
        elif (recorded["commands_rad_s"] == check.replayed["commands_rad_s"]
              and recorded["cost"] == check.replayed["cost"]):
            check.status = "identical"
            # The same answer; its bookkeeping (a deadline counted, the time) the record's.
            use = PlanOutcome(replace(own.result, stop_reason=recorded["stop_reason"],
                                      evaluations=int(recorded["evaluations"]),
                                      wall_time_s=float(recorded["wall_time_s"])), own.beta)
        else:
            check.status = "cut" if check.cut else "differs"
            check.reason = self._why(check)
            use = self._known(request, recorded)
        # Should the generator be behind or ahead of the record's after a plan cut short
        # or followed from the record (the GA's is not when its generations fit in one
        # block of draws, ga._DRAW_BLOCK), the next plan's check sets it back.
        self._after = "cut" if check.cut else ("followed" if check.status != "identical"
                                                else None)
        if self.alternative is not None and not isinstance(own, BaseException) and \
                request.planner.name == self.policy.planner:  # not the hold planner
            alt = solve(replace(request, planner=self.alternative), self._alt_rng,
                        budget_s=None, clock=_perf_counter)
            check.alternative = outcome_json(alt)
        self._now_s = t
        runner.release(use)
        self.cycle.collect()

    def _known(self, request, recorded: dict):
        from companion.core import known_outcome

        return known_outcome(request, recorded["planner"], recorded["commands_rad_s"],
                             stop_reason=recorded["stop_reason"],
                             evaluations=int(recorded["evaluations"]),
                             safety=recorded["safety"],
                             wall_time_s=float(recorded["wall_time_s"]))

    def _why(self, check: PlanCheck) -> str:
        r, p = check.recorded, check.replayed
        if check.cut:
            return (f"cut by its deadline after {r['evaluations']} evaluations "
                    f"({1e3 * r['wall_time_s']:.0f} ms); the full plan ({p['evaluations']} "
                    f"evaluations) commands {p['command_rad_s']:+.3f} rad/s (J_d "
                    f"{p['cost']:.6g}) where the recorded one commands "
                    f"{r['command_rad_s']:+.3f} (J_d {r['cost']:.6g})")
        if self.result.rng_resynced and self.result.rng_resynced[-1]["plan_for_s"] == \
                check.plan_for_s:
            return "the planner's generator was not in the recorded state before it"
        if r["commands_rad_s"] == p["commands_rad_s"]:
            return f"the same commands at another cost ({r['cost']!r} vs {p['cost']!r}): " \
                   "its inputs differ"
        return "not explained: the same inputs gave another plan"

    def _judge_tick(self, check: TickCheck) -> None:
        if check.recorded_source is None:
            return  # its recorded command comes later in the record
        same = check.recorded_u == check.replayed_u and \
            check.recorded_source == check.replayed_source
        plan = self._plan_by_for.get(check.plan_for_s) if check.plan_for_s is not None \
            else None
        if not same:
            check.status = "differs"
            check.reason = f"replayed {check.replayed_source} {check.replayed_u}" + (
                f"; its plan: {plan.status} {plan.reason}" if plan is not None else "")
            return
        check.status = "identical"
        if plan is not None and plan.status != "identical" and \
                plan.replayed_times_s is not None:
            from companion.core import command_at

            full = command_at(plan.replayed_times_s,
                              np.asarray(plan.replayed["commands_rad_s"]), check.tick_s)
            check.full_u = full
            if full != check.recorded_u:
                check.status = plan.status
                check.reason = plan.reason

    # -- outputs ------------------------------------------------------------------------
    def _recorded_output(self, topic: str, msg: dict) -> None:
        if topic == rec.COMMAND_OUT:
            tick_s = float(msg["t_s"])
            check = self._ticks.setdefault(tick_s, TickCheck(tick_s))
            check.recorded_u, check.recorded_source = msg["command_rad_s"], msg["source"]
            if check.replayed_source is not None:
                self._judge_tick(check)
        elif topic == rec.MAVLINK_OUT:
            frame = rec.record_bytes(msg, "frame")
            self._rec_frames.append((msg.get("msg"), None if frame is None
                                     else frame_payload(frame), float(msg["t_s"])))
            self._match_frames()
        elif topic == rec.ZENOH_OUT:
            key, payload = msg["key"], rec.record_bytes(msg, "payload")
            if key == self.core.diag_key:
                try:
                    report = decode_as(CompanionReport, payload)
                except Exception:
                    return
                if report.final:
                    self._final_report = report
                return
            self._rec_pubs.append((key, payload))
            self._match_pubs()

    def _sent_msg(self, msg) -> None:
        frame = bytes(msg.pack(self._packer))
        self._rep_frames.append((msg.get_type(), frame_payload(frame)))
        self._match_frames()

    def _published(self, key: str, payload: bytes) -> None:
        self._rep_pubs.append((key, bytes(payload)))
        self._match_pubs()

    def _match_frames(self) -> None:
        while self._rec_frames and self._rep_frames:
            (name, rec_payload, t), (rep_name, rep_payload) = (self._rec_frames.popleft(),
                                                              self._rep_frames.popleft())
            self.result.frames_compared += 1
            if rec_payload != rep_payload and len(self.result.frame_mismatches) < 100:
                self.result.frame_mismatches.append(
                    {"index": self.result.frames_compared - 1, "t_s": t, "recorded": name,
                     "replayed": rep_name})

    def _match_pubs(self) -> None:
        while self._rec_pubs and self._rep_pubs:
            (key, payload), (rep_key, rep_payload) = (self._rec_pubs.popleft(),
                                                      self._rep_pubs.popleft())
            self.result.publications_compared += 1
            if (key, payload) != (rep_key, rep_payload) and \
                    len(self.result.publication_mismatches) < 100:
                self.result.publication_mismatches.append(
                    {"index": self.result.publications_compared - 1, "recorded": key,
                     "replayed": rep_key})

    def _prepare_failed(self, tick: int) -> None:
        self.result.errors.append(f"preparing the plan for tick {tick} failed")

    def _finish(self) -> None:
        r = self.result
        r.truncated = self.record.truncated
        if r.truncated:  # what the replay sent after the record's last message is not known
            self._rep_frames.clear()
        r.frames_unmatched = len(self._rec_frames) + len(self._rep_frames)
        for t in r.ticks:
            if t.status == "open":
                t.status, t.reason = "missing", "no recorded command for this tick"
        report = self._final_report
        if report is None:
            r.notes.append("the record holds no final CompanionReport: counters not compared")
            return
        r.counters_checked = True
        mine = self.core.counter_values()
        for name, value in mine.items():
            theirs = report.counters.get(name)
            if theirs != value:
                r.counter_mismatches[name] = {"recorded": theirs, "replayed": value}


def _perf_counter() -> float:
    import time

    return time.perf_counter()


