"""How fast time starts its helper processes (the plan and plot workers), and what each
does first.

Theory of operation. A helper started by "spawn" is a fresh interpreter: it imports the
stack again and starts numba again before it is useful, about 1 s of one core for a plan
worker on the 2-core reference machine, spent while the mission needs that core. A
helper started by "fork" is a copy of its caller, with everything the caller has loaded
(the modules, numba's compiler, the world's obstruction model), so it is ready at once.
Forking is safe only from a process with one thread, since a lock another thread holds
would stay held in the copy; `context` forks where the platform can and the caller has
one Python thread, and spawns otherwise, with the same results either way. (Threads of
native libraries are not counted: numpy's OpenBLAS pool is stopped before a fork by the
handler OpenBLAS installs, `pthread_atfork` in its driver/others/memory.c, and the
helpers call nothing else that runs threads.)

A forked helper shares the caller's objects until it writes to them. `child_setup`
freezes them out of the cyclic collector's reach, so the helper's collections neither
copy the caller's pages nor finalize the caller's objects (an open file among them would
be flushed twice). `receive` returns None at the pipe's end of file or once the caller is
gone: a forked helper holds copies of its caller's pipe ends, so a caller killed outright
shows no end of file, and its sentinel is what ends the helper. The callers end their
helpers with a signal, as they hold nothing to save.
"""

from __future__ import annotations

import gc
import multiprocessing
import signal
import threading
from multiprocessing.connection import wait

__all__ = ["child_setup", "context", "receive", "stop"]

START_METHODS = ("fork", "spawn")


def context(method: str | None = None):
    """The multiprocessing context for a helper: ``method`` ("fork" or "spawn"), or, when
    None, fork where the platform has it and this process runs one thread, else spawn."""
    if method is None:
        forkable = "fork" in multiprocessing.get_all_start_methods()
        method = "fork" if forkable and threading.active_count() == 1 else "spawn"
    if method not in START_METHODS:
        raise ValueError(f"method: expected one of {list(START_METHODS)}, got {method!r}")
    return multiprocessing.get_context(method)


def child_setup() -> None:
    """A helper's first step: Ctrl-C is the caller's to handle, SIGTERM ends it (a forked
    helper inherits its caller's handlers, a daemon's graceful one among them), and what
    it inherited is frozen; the collector, which the caller may have paused while
    loading, runs."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    gc.freeze()
    gc.enable()


def receive(conn):
    """The next object from the caller on ``conn``, or None at the pipe's end of file or
    once the caller is gone."""
    parent = multiprocessing.parent_process()
    if parent is not None and conn not in wait([conn, parent.sentinel]):
        return None
    try:
        return conn.recv()
    except EOFError:
        return None


def stop(procs, grace_s: float = 5.0) -> None:
    """End helper processes at once (SIGTERM), and kill one that is still there after
    ``grace_s``: they hold nothing to save."""
    for proc in procs:
        proc.terminate()
    for proc in procs:
        proc.join(timeout=grace_s)
        if proc.is_alive():
            proc.kill()
            proc.join()
