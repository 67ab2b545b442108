"""Fast time's plans of one period on a pool of threads, released in UAV order.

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
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor

__all__ = ["PooledRunner"]


class PooledRunner:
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

    def settle(self) -> list[float]:
        """Wait for every plan submitted since the last call and complete their futures
        in submission order; returns each plan's wall time (s), in that order (NaN for
        a plan that raised)."""
        pending, self._pending = self._pending, []
        walls = []
        for inner, outer in pending:
            exc = inner.exception()
            if exc is None:
                out, wall_s = inner.result()
                outer.set_result(out)
                walls.append(wall_s)
            else:
                outer.set_exception(exc)
                walls.append(float("nan"))
        return walls

    def shutdown(self, wait: bool = True) -> None:
        self.settle()
        self._pool.shutdown(wait=wait)
