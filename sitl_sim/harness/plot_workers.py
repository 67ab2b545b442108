"""map.png and metrics.png drawn by worker processes, started before the mission flies.

Theory of operation. Drawing a mission's two plots inline costs about 1.3 s of one core
on the 2-core reference machine: 0.66 s to import matplotlib and load its fonts, then
0.2-0.3 s per figure. A fast-time mission holds the GIL, so it runs on one core and the
other is mostly idle. `PlotWorkers` starts its processes before the mission, forked where
they can be (`sitl_sim.harness.worker_start`: a copy of the caller, with the mission's
modules loaded), and each imports the drawing stack and renders a small figure meanwhile
(`sitl_sim.harness.plots.warm_up`).
When the mission ends, each worker draws one figure, both at the same time, with the
jobs `write_outputs` runs inline (`sitl_sim.harness.plots.figure_jobs`). So the files
are byte for byte those drawn inline (tests/sitl_sim/test_plot_workers.py).

A worker's error (a bad path, a failed draw) is raised from `PlotWorkers.draw`, as inline.
Where processes cannot be started (no semaphores, a sandbox), `start_plot_workers` returns
None and the caller draws inline.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from protocol.buildings import City
    from sitl_sim.harness.mission import MissionResult

__all__ = ["Drawing", "PlotWorkers", "start_plot_workers"]

log = logging.getLogger(__name__)

_NICENESS = 19  # the workers run on what the mission leaves of the machine


def _warm_up() -> None:
    import os

    os.nice(_NICENESS)  # the mission's threads come first
    import sitl_sim.harness.mission  # noqa: F401  (what unpickling a MissionResult imports)
    from sitl_sim.harness.plots import warm_up

    warm_up()


def _serve(conn) -> None:
    """A worker: warm up, then draw each (function, args) received and send back
    ("ok", path) or ("error", exception)."""
    from sitl_sim.harness.worker_start import child_setup, receive

    child_setup()
    _warm_up()
    while (job := receive(conn)) is not None:
        fn, args = job
        try:
            reply = ("ok", fn(*args))
        except Exception as exc:  # noqa: BLE001 - raised again by Drawing.result
            reply = ("error", exc)
        conn.send(reply)


@dataclass(frozen=True, eq=False)
class Drawing:
    """The figures being drawn: (worker pipe or None, function, args) each. `result`
    waits for them and raises a worker's error; a figure whose worker is gone (killed,
    crashed, never started) is drawn inline, with a warning."""

    jobs: tuple

    def result(self) -> tuple[Path, ...]:
        replies = [_reply(conn, args[-1]) for conn, _, args in self.jobs]  # none left over
        for kind, value in replies:
            if kind == "error":
                raise value
        return tuple(fn(*args) if kind == "gone" else value
                     for (kind, value), (_, fn, args) in zip(replies, self.jobs, strict=True))


def _reply(conn, path: Path) -> tuple[str, object]:
    """A worker's reply, or ("gone", None) if it cannot answer."""
    try:
        if conn is not None:
            return conn.recv()
    except (EOFError, OSError):
        pass
    log.warning("plot worker gone: %s drawn inline", path.name)
    return "gone", None


class PlotWorkers:
    """Two warm plotting processes (module docstring); a context manager. Each is a
    process and a pipe, with no thread in the caller."""

    def __init__(self, start_method: str | None = None) -> None:
        from sitl_sim.harness.worker_start import context

        ctx = context(start_method)
        self._conns, self._procs = [], []
        for _ in range(2):
            ours, theirs = ctx.Pipe()
            proc = ctx.Process(target=_serve, args=(theirs,), daemon=True,
                               name="relay-sim-plot")
            proc.start()
            theirs.close()
            self._conns.append(ours)
            self._procs.append(proc)

    def draw_async(self, result: MissionResult, city: City, out_dir: Path | str
                   ) -> Drawing:
        """Start drawing map.png and metrics.png of ``result`` into ``out_dir``."""
        from sitl_sim.harness.plots import figure_jobs

        jobs = []
        for conn, (fn, args) in zip(self._conns, figure_jobs(result, city, out_dir),
                                    strict=True):
            try:
                conn.send((fn, args))
            except OSError:  # the worker is gone: Drawing.result draws it inline
                conn = None
            jobs.append((conn, fn, args))
        return Drawing(tuple(jobs))

    def draw(self, result: MissionResult, city: City, out_dir: Path | str
             ) -> tuple[Path, ...]:
        """`draw_async`, waited for: the paths of map.png and metrics.png."""
        return self.draw_async(result, city, out_dir).result()

    def close(self) -> None:
        """Stop the workers at once: they hold nothing to save (a drawing waited for is
        on disk), and letting two interpreters wind down would cost more than a plot."""
        from sitl_sim.harness.worker_start import stop

        stop(self._procs)
        for conn in self._conns:
            conn.close()

    def __enter__(self) -> PlotWorkers:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def start_plot_workers() -> PlotWorkers | None:
    """`PlotWorkers`, or None (draw inline) where worker processes cannot be started."""
    try:
        return PlotWorkers()
    except (OSError, NotImplementedError) as exc:
        log.warning("plot workers unavailable (%s): the plots are drawn inline", exc)
        return None
