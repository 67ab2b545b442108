"""map.png and metrics.png drawn by a worker process, started before the mission flies.

Theory of operation. Drawing a mission's two plots inline costs about 1.3 s of one core
on the 2-core reference machine: 0.55-0.66 s to import matplotlib and load its fonts,
then 0.2-0.3 s per figure. A fast-time mission runs on one core and its plan worker on
the other, mostly. `PlotWorkers` starts one process before the mission, forked where it
can be (`sitl_sim.harness.worker_start`: a copy of the caller, with the mission's modules
loaded), and it imports the drawing stack and renders a small figure meanwhile
(`sitl_sim.harness.plots.warm_up`), at the lowest priority. When the mission ends, the
worker draws the figures at the same time: the first itself, each other one in a fork
of itself, warm at once (where it cannot fork, one after the other). So the drawing
stack is loaded once, not once per figure. The jobs are those `write_outputs` runs
inline (`sitl_sim.harness.plots.figure_jobs`), so the files are byte for byte those
drawn inline (tests/sitl_sim/test_plot_workers.py).

A drawing's error (a bad path, a failed draw) is raised from `PlotWorkers.draw`, as
inline. Figures whose worker is gone (killed, crashed) are drawn inline, with a warning.
Where processes cannot be started (no semaphores, a sandbox), `start_plot_workers`
returns None and the caller draws inline.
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

_NICENESS = 19  # the worker runs on what the mission leaves of the machine


def _warm_up() -> None:
    import os

    os.nice(_NICENESS)  # the mission's processes come first
    import sitl_sim.harness.mission  # noqa: F401  (what unpickling a MissionResult imports)
    from sitl_sim.harness.plots import warm_up

    warm_up()


def _draw(fn, args) -> tuple[str, object]:
    """("ok", path) or ("error", exception): one figure."""
    try:
        return "ok", fn(*args)
    except Exception as exc:  # noqa: BLE001 - raised again by Drawing.result
        return "error", exc


def _draw_all(jobs) -> list[tuple[str, object]]:
    """Each (function, args) of ``jobs`` drawn at once: the first here, each other one in
    a fork of this warm process; the replies in the jobs' order. (A daemonic process may
    not start multiprocessing children, so the copies are bare forks, each ending with
    ``os._exit`` once its reply is sent, as multiprocessing's own forks end.)"""
    import multiprocessing
    import os

    from sitl_sim.harness.worker_start import context

    if context().get_start_method() != "fork":  # a spawned copy would load everything again
        return [_draw(fn, args) for fn, args in jobs]
    copies = []
    for fn, args in jobs[1:]:
        ours, theirs = multiprocessing.Pipe(duplex=False)
        pid = os.fork()
        if pid == 0:  # the copy
            code = 1
            try:
                ours.close()
                theirs.send(_draw(fn, args))
                code = 0
            finally:
                os._exit(code)
        theirs.close()
        copies.append((ours, pid))
    replies = [_draw(*jobs[0])]
    for ours, pid in copies:
        try:
            replies.append(ours.recv())
        except EOFError:
            replies.append(("error", RuntimeError("a plot process ended without a figure")))
        ours.close()
        os.waitpid(pid, 0)
    return replies


def _serve(conn) -> None:
    """The worker: warm up, then draw each list of (function, args) received and send
    back their replies."""
    from sitl_sim.harness.worker_start import child_setup, receive

    child_setup()
    _warm_up()
    while (jobs := receive(conn)) is not None:
        conn.send(_draw_all(jobs))


@dataclass(frozen=True, eq=False)
class Drawing:
    """The figures being drawn: the worker's pipe (None: drawn inline) and the (function,
    args) jobs. `result` waits for them and raises a drawing's error; if the worker is
    gone (killed, crashed, never started), the figures are drawn inline, with a warning."""

    conn: object
    jobs: tuple

    def result(self) -> tuple[Path, ...]:
        replies = None
        try:
            if self.conn is not None:
                replies = self.conn.recv()
        except (EOFError, OSError):
            pass
        if replies is None:
            log.warning("plot worker gone: %s drawn inline",
                        ", ".join(args[-1].name for _, args in self.jobs))
            return tuple(fn(*args) for fn, args in self.jobs)
        for kind, value in replies:
            if kind == "error":
                raise value
        return tuple(value for _, value in replies)


class PlotWorkers:
    """The warm plotting process (module docstring); a context manager. It is a process
    and a pipe, with no thread in the caller."""

    def __init__(self, start_method: str | None = None) -> None:
        from sitl_sim.harness.worker_start import context

        ctx = context(start_method)
        self._conn, theirs = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(theirs,), daemon=True,
                                 name="relay-sim-plot")
        self._proc.start()
        theirs.close()

    def draw_async(self, result: MissionResult, city: City, out_dir: Path | str
                   ) -> Drawing:
        """Start drawing map.png and metrics.png of ``result`` into ``out_dir``."""
        from sitl_sim.harness.plots import figure_jobs

        jobs = tuple(figure_jobs(result, city, out_dir))
        conn = self._conn
        try:
            conn.send(jobs)
        except OSError:  # the worker is gone: Drawing.result draws them inline
            conn = None
        return Drawing(conn, jobs)

    def draw(self, result: MissionResult, city: City, out_dir: Path | str
             ) -> tuple[Path, ...]:
        """`draw_async`, waited for: the paths of map.png and metrics.png."""
        return self.draw_async(result, city, out_dir).result()

    def close(self) -> None:
        """Stop the worker at once: it holds nothing to save (a drawing waited for is on
        disk), and letting an interpreter wind down would cost more than a plot."""
        from sitl_sim.harness.worker_start import stop

        stop([self._proc])
        self._conn.close()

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
