"""Fast time's plans of one period off the main loop, released in UAV order: on a pool of
threads (`PooledRunner`) or in worker processes (`ProcessRunner`).

Theory of operation. In a control period every companion ticks, and each tick freezes
the inputs of its next plan (`companion.core.control_cycle`, step 3). No plan of the
period can see another's: the plans a companion publishes wait in its peers' inboxes
until every companion has ticked (`FastWorld.step`). So the period's plans are
independent, and they may be solved at the same time, as the daemons of a real-time
run solve theirs, each on its companion's worker thread.

`PooledRunner.submit` hands a plan to the pool and returns a future that stays pending
until `settle`, which waits for every plan of the period and completes their futures
in submission order. The world then collects them in UAV order, so what each
companion accepts and publishes, and when, does not depend on which thread finished
first: a seeded mission gives the same records with one thread or several. The
planner's compiled kernels are ``nogil``, so two threads overlap while one of them is in
a kernel; but about half of a plan is numpy glue that holds the GIL, and the rest of
the period (ticks, aircraft, fixes) holds it too. Measured on the 2-core reference
machine: the default mission's captured plans on two threads take 0.83-0.97 of their
time on one, and a whole `relay-sim fast --duration 120 --no-plots` 7.47 s against
7.65 s (medians of 5, interleaved), for 5 % more CPU time.

A tick's report (every ``diag_every_ticks``) now comes before its plan is collected,
as the daemon's does while its worker thread plans.

With a pooled runner the world collects the period's plans after the period has flown
and the next period's fixes are in, just before the next tick, when the daemon's plans,
solved on their worker threads, are in too (`FastWorld._collect`). A plan is needed
only at the next tick, so it is solved while the aircraft fly.

`ProcessRunner` solves the plans in ``workers`` processes, so they overlap with the
rest of the period, which holds the GIL. Each job is a `companion.core.PlanJob`; its
worker makes the same `solve` call on the same inputs, with the generator's state sent
along and sent back. Sending a plan's inputs and its answer costs the caller about
0.2-0.3 ms. The world starts the workers once it is built, forked where they can be
(`sitl_sim.harness.worker_start`): a copy of the world's process, with its modules, numba
and the obstruction model loaded, so a worker is ready after one warm-up plan (about
0.12 s) where a spawned one took about 1 s of a core. A plan that uses the world's
obstruction model goes without it, and its worker puts back its own copy. A worker that
is gone (killed, crashed) is replaced by solving its plans inline, with a warning, from
the generator state they were given. Measured on the 2-core reference machine,
`relay-sim fast --duration 120` with plots: 3.95 s with forked workers against 5.08 s with
spawned ones, plan and plot workers both (medians of 5 interleaved pairs; the same
timeseries.csv). Two workers are slower than one there: three busy processes share two
cores.
"""

from __future__ import annotations

import dataclasses
import logging
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor

__all__ = ["PooledRunner", "ProcessRunner"]

log = logging.getLogger(__name__)


def _complete(outer: Future, ok: bool, value: object, wall_s: float) -> float:
    """Complete a plan's future with its answer (``ok``) or its error; the plan's wall
    time as `settle` reports it (NaN for an error)."""
    if ok:
        outer.set_result(value)
        return wall_s
    outer.set_exception(value)
    return float("nan")


class _Runner:
    """What both runners share: `settle` is their `settled`, waited for."""

    def settle(self) -> list[float]:
        """Wait for every plan submitted since the last call and complete their futures
        in submission order; returns each plan's wall time (s), in that order (NaN for
        a plan that raised)."""
        return list(self.settled())


class PooledRunner(_Runner):
    """The plans of one period on ``threads`` threads (module docstring)."""

    def __init__(self, threads: int) -> None:
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 2:
            raise ValueError(f"threads: expected an integer >= 2, got {threads!r}")
        self._pool = ThreadPoolExecutor(max_workers=threads, thread_name_prefix="plan")
        self._pending: list[tuple[Future, Future]] = []

    def submit(self, fn: Callable[[], object]) -> Future:
        outer: Future = Future()

        def timed() -> tuple[object, float]:
            t0 = time.perf_counter()
            out = fn()
            return out, time.perf_counter() - t0

        self._pending.append((self._pool.submit(timed), outer))
        return outer

    def settled(self):
        """`settle`, one plan at a time: each plan's future is completed, and its wall
        time yielded, as soon as it and the plans before it are done. A plan not reached
        (the caller stopped early) stays for the next call."""
        for _ in range(len(self._pending)):
            inner, outer = self._pending.pop(0)
            exc = inner.exception()
            out, wall_s = inner.result() if exc is None else (exc, 0.0)
            yield _complete(outer, exc is None, out, wall_s)

    def shutdown(self, wait: bool = True) -> None:
        self.settle()
        self._pool.shutdown(wait=wait)


def _with_obstruction(request, obstruction):
    return dataclasses.replace(request, inputs=dataclasses.replace(
        request.inputs, obstruction=obstruction))


def _generator(generators: dict, state: dict):
    """A generator in ``state`` (a bit generator's state): the worker keeps one per kind
    of bit generator and sets its state, which draws exactly as the caller's generator
    would: a state's trip through the pipe costs 5 us, a generator's 70 us."""
    import numpy as np

    kind = state["bit_generator"]
    rng = generators.get(kind)
    if rng is None:
        rng = generators[kind] = np.random.Generator(getattr(np.random, kind)())
    rng.bit_generator.state = state
    return rng


def _serve(conn, scenario, planner: str, obstruction) -> None:
    """A worker: one warm-up plan, so the planner's kernels are loaded before the first
    real one, then each (request, generator's state, budget, frozen time) received,
    answered with (kind, outcome or error, the generator's state, wall s).
    ``obstruction`` is the caller's model: inherited by a forked worker, a copy in a
    spawned one."""
    import numpy as np

    from companion.control.planners import make_planner
    from companion.core.plan_cycle import solve, warm_up_request
    from sitl_sim.harness.worker_start import child_setup, receive

    child_setup()
    # A throw-away generator, as the daemon's warm-up (companion.daemon.service).
    solve(warm_up_request(scenario, scenario.uavs[0].id, make_planner(planner), obstruction),
          np.random.default_rng(0), budget_s=None, clock=lambda: 0.0)
    generators: dict[str, np.random.Generator] = {}
    while (job := receive(conn)) is not None:
        request, shared, state, budget_s, now_s = job
        rng = _generator(generators, state)
        if shared:
            request = _with_obstruction(request, obstruction)
        t0 = time.perf_counter()
        try:
            out = ("ok", solve(request, rng, budget_s=budget_s, clock=lambda t=now_s: t))
        except Exception as exc:  # noqa: BLE001 - raised again from the plan's future
            out = ("error", exc)
        conn.send((*out, rng.bit_generator.state, time.perf_counter() - t0))


class ProcessRunner(_Runner):
    """The plans of one period in ``workers`` processes (module docstring); the
    period's k-th plan goes to worker k mod ``workers``. Only plans of frozen time: their
    clock is read once, at submission, and is constant while they are solved, as in the
    caller.

    ``obstruction`` is the caller's obstruction model: a plan that uses it goes without
    it, and its worker puts back its own copy. The workers are forked where they can be
    (`sitl_sim.harness.worker_start`; ``start_method`` names one), so a runner made once
    the world is built has workers that are ready at once."""

    def __init__(self, workers: int, scenario, planner: str, obstruction,
                 start_method: str | None = None) -> None:
        from sitl_sim.harness.worker_start import context

        if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
            raise ValueError(f"workers: expected an integer >= 1, got {workers!r}")
        ctx = context(start_method)
        self._obstruction = obstruction
        self._conns: list = []
        self._procs: list = []
        for _ in range(workers):
            ours, theirs = ctx.Pipe()
            proc = ctx.Process(target=_serve, daemon=True, name="relay-sim-plan",
                               args=(theirs, scenario, planner, obstruction))
            proc.start()
            theirs.close()
            self._conns.append(ours)
            self._procs.append(proc)
        self._pending: list[tuple[object, object, Future]] = []

    def submit(self, job) -> Future:
        from companion.core import PlanJob

        if not isinstance(job, PlanJob):
            raise TypeError(f"job: expected a PlanJob, got {type(job).__name__}")
        if job.budget_s is not None:
            raise ValueError("job: a plan in a worker process needs frozen time (no budget)")
        inputs = job.request.inputs
        shared = inputs.obstruction is not None and inputs.obstruction is self._obstruction
        request = _with_obstruction(job.request, None) if shared else job.request
        conn = self._conns[len(self._pending) % len(self._conns)]
        try:
            conn.send((request, shared, job.rng.bit_generator.state, None,
                       float(job.clock())))
        except OSError:
            conn = None  # the worker is gone: settle solves it inline
        outer: Future = Future()
        self._pending.append((conn, job, outer))
        return outer

    def settled(self):
        """`settle`, one plan at a time: each plan's future is completed, and its wall
        time yielded, as soon as its answer is in, while the later ones are solved. A plan
        not reached (the caller stopped early) stays for the next call, its answer still
        in the pipe, in order."""
        for _ in range(len(self._pending)):
            conn, job, outer = self._pending.pop(0)
            reply = None
            if conn is not None:
                try:
                    reply = conn.recv()
                except (EOFError, OSError):
                    pass
            if reply is None:
                log.warning("plan worker gone: the plan for %.2f is solved inline",
                            job.request.plan_for_s)
                t0 = time.perf_counter()
                try:
                    reply = ("ok", job(), job.rng.bit_generator.state)
                except Exception as exc:  # noqa: BLE001 - raised from the future
                    reply = ("error", exc, job.rng.bit_generator.state)
                reply = (*reply, time.perf_counter() - t0)
            kind, value, state, wall_s = reply
            job.rng.bit_generator.state = state
            yield _complete(outer, kind == "ok", value, wall_s)

    def shutdown(self, wait: bool = True) -> None:  # noqa: ARG002 - the runner API
        """Settle, then stop the workers at once: they hold nothing to save, and letting
        an interpreter wind down costs more than a period."""
        from sitl_sim.harness.worker_start import stop

        self.settle()
        stop(self._procs)
        for conn in self._conns:
            conn.close()
