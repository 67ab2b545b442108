"""The control tick, written once: the daemon and fast time both drive this sequence.

At the tick t_k (`ControlCycle.tick`):

    1. the tick's ONE turn command goes to the autopilot first (`CompanionCore.begin_tick`:
       after a lapse, ArduPlane's reposition goes just before it);
    2. our UavState is published;
    3. unless the plan for t_k is still running (an overrun: it will come late), the
       inputs of the plan for t_(k+1) are frozen (`CompanionCore.prepare_plan`) and
       handed to the runner, with a deadline of ``planning_fraction`` T after t_k;
    4. a finished plan is collected (`collect`: `CompanionCore.accept_plan`, and its
       Plan is published); the daemon also collects between ticks, as soon as its
       worker thread is done;
    5. every ``diag_every_ticks`` ticks, the tick ends with a CompanionReport.

Two runners carry step 3: `InlineRunner` solves at once, in the caller (fast time,
tests); the daemon's worker thread (`companion.daemon.service.ThreadRunner`) solves
while the main loop keeps receiving, so no plan can delay a command. ``now`` is the
shell's steady UNIX clock; None freezes it at the tick, with no deadline, so a seeded
fast-time mission is exactly repeatable.
"""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass

import numpy as np

from companion.core.commanding import TickCommand
from companion.core.plan_cycle import PlanOutcome, PlanOutput, PlanRequest, solve

__all__ = ["InlineRunner", "ControlCycle", "CycleOutput", "PlanJob"]

Job = Callable[[], PlanOutcome]


@dataclass(frozen=True, eq=False)
class PlanJob:
    """One plan handed to a runner: `solve` of ``request`` with the core's generator,
    which the call advances, and the budget and clock of its tick. A runner calls it;
    one that solves elsewhere (`sitl_sim.harness.plan_pool`'s worker processes) makes the
    same call there and puts the generator's state back."""

    request: PlanRequest
    rng: np.random.Generator
    budget_s: float | None
    clock: Callable[[], float]

    def __call__(self) -> PlanOutcome:
        return solve(self.request, self.rng, budget_s=self.budget_s, clock=self.clock)


class InlineRunner:
    """Runs each plan at once, in the caller (fast time, tests)."""

    def submit(self, fn: Callable[[], object]) -> Future:
        fut: Future = Future()
        try:
            fut.set_result(fn())
        except BaseException as exc:
            fut.set_exception(exc)
        return fut

    def shutdown(self, wait: bool) -> None:
        pass


@dataclass(frozen=True, eq=False)
class CycleOutput:
    """What one tick did: its command, and the plan collected in it (if any)."""

    tick: TickCommand
    plan: PlanOutput | None


def _drop(*_args) -> None:
    return None


class ControlCycle:
    """The tick sequence of one companion (module docstring)."""

    def __init__(
        self,
        core,
        runner=None,
        *,
        send: Callable[[object], None] = _drop,
        publish: Callable[[str, bytes], None] = _drop,
        report: Callable[[int], None] | None = None,
        now: Callable[[], float] | None = None,
        planner_clock: Callable[[], float] | None = None,
        wrap_job: Callable[[Job], Job] | None = None,
        on_prepare_error: Callable[[int], None] | None = None,
    ) -> None:
        self.core = core
        self.runner = runner if runner is not None else InlineRunner()
        self.send = send
        self.publish = publish
        self.report = report
        self.now = now
        self.planner_clock = planner_clock
        self.wrap_job = wrap_job
        self.on_prepare_error = on_prepare_error
        self.overruns = 0  # ticks whose plan could not start: the one before still ran
        self._future: Future | None = None
        self._request: PlanRequest | None = None
        self._plan_tick_s = 0.0  # the tick the plan with the runner started at
        self._to_report = 1  # ticks until the next report: the first tick reports

    @property
    def planning(self) -> bool:
        """A plan is with the runner and not collected yet."""
        return self._future is not None

    def plan_age_s(self, now_s: float) -> float | None:
        """How long the plan with the runner has been running (None: no plan is)."""
        return None if self._future is None else now_s - self._plan_tick_s

    def tick(self, tick_s: float, index: int) -> CycleOutput:
        """Tick ``index`` at ``tick_s`` (UNIX seconds): steps 1-5 of the module docstring."""
        core = self.core
        cmd = core.begin_tick(tick_s)
        for msg in cmd.before:
            self.send(msg)
        if cmd.message is not None:
            self.send(cmd.message)
        payload = core.state_message(tick_s)
        if payload is not None:
            self.publish(core.state_key, payload)
        plan = None
        if self._future is not None:
            self.overruns += 1  # the previous plan is still running; it will come late
        else:
            self._start_plan(tick_s, index)
            plan = self.collect()
        self._to_report -= 1
        if self._to_report <= 0:  # the tick's command and plan are out
            self._to_report = core.policy.diag_every_ticks
            if self.report is not None:
                self.report(index)
        return CycleOutput(cmd, plan)

    def _start_plan(self, tick_s: float, index: int) -> None:
        core = self.core
        now_s = tick_s if self.now is None else self.now()
        try:
            request = core.prepare_plan(tick_s + core.period_s, now_s)
        except Exception:  # a bug in one plan's inputs must not stop the commands
            if self.on_prepare_error is None:
                raise
            self.on_prepare_error(index + 1)
            return
        if request is None:
            return
        rng = core.rng
        if self.now is None:  # frozen time: no deadline, exactly repeatable
            budget, clock = None, (lambda: tick_s)
        else:
            deadline_s = tick_s + core.policy.planning_fraction * core.period_s
            budget = max(0.0, deadline_s - self.now())
            clock = self.planner_clock or self.now

        job: Job = PlanJob(request, rng, budget, clock)
        if self.wrap_job is not None:
            job = self.wrap_job(job)
        self._request = request
        self._plan_tick_s = tick_s
        self._future = self.runner.submit(job)

    def collect(self) -> PlanOutput | None:
        """Accept the plan if the runner has finished it, and publish its Plan."""
        future = self._future
        if future is None or not future.done():
            return None
        self._future = None
        request, self._request = self._request, None
        try:
            outcome: PlanOutcome | BaseException = future.result()
        except Exception as exc:  # the planner's error goes to the core, which counts it
            outcome = exc
        now_s = request.stamp_s if self.now is None else self.now()
        out = self.core.accept_plan(request, outcome, now_s)
        if out.payload is not None:
            self.publish(out.key, out.payload)
        return out
