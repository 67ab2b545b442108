"""Where an experiment's runs execute: a local process pool, or a Dask cluster.

Theory of operation. `completions(fn, items, ...)` runs ``fn`` on every item, one task
per item, and yields ``(index, result)`` as each finishes (so a progress bar can follow
them); the caller puts the results back in input order. Every run is seeded from its
item alone (run i of an experiment uses seed S + i), so the results are the same, bit
for bit, whichever executor runs them and in whatever order the tasks finish.

    local   today's pool: ``jobs`` worker processes on this machine (spawned, so a
            worker never inherits a half-initialised numba or thread state); jobs = 1
            runs in this process.
    dask    a `dask.distributed` cluster: with no scheduler address, a LocalCluster of
            ``jobs`` single-threaded worker processes started for the call and shut down
            after it; with one (``tcp://host:8786``), the workers of an existing cluster
            (`dask scheduler` and `dask worker tcp://host:8786` on other machines, each with
            relay-uav installed). Needs the ``cluster`` extra: ``pip install
            'relay-uav[cluster]'``.

``fn`` must be a module-level function and every item picklable (Dask and the process
pool both send them by pickle). A LocalCluster lives only while its call runs. The local
pool does too, unless the caller keeps a `LocalPool` for many calls (an invocation of
several experiments does): its workers then start once and keep what they loaded (the
kernels, a scene's road graph) from one call to the next. Between calls they wait on
their queue and use no CPU, so a timing experiment measured between two calls runs
beside no busy worker.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from protocol.errors import ProtocolError

__all__ = ["EXECUTORS", "CONNECT_TIMEOUT_S", "LocalPool", "check_executor", "connect",
           "completions"]

log = logging.getLogger(__name__)

EXECUTORS = ("local", "dask")
CONNECT_TIMEOUT_S = 10.0  # how long to wait for an existing Dask scheduler


def _distributed():
    try:
        import distributed
    except ImportError:
        raise ProtocolError("--executor", "dask needs the cluster extra: pip install "
                                          "'relay-uav[cluster]'") from None
    return distributed


def check_executor(executor: str, scheduler: str | None) -> None:
    """The executor's name and its scheduler address, checked (`ProtocolError`)."""
    if executor not in EXECUTORS:
        raise ProtocolError("--executor", f"must be one of {list(EXECUTORS)}, got "
                                          f"{executor!r}")
    if scheduler is not None:
        if executor != "dask":
            raise ProtocolError("--scheduler", "needs --executor dask")
        if not isinstance(scheduler, str) or not scheduler.strip():
            raise ProtocolError("--scheduler", f"expected an address such as "
                                               f"tcp://host:8786, got {scheduler!r}")
    if executor == "dask":
        _distributed()


def _check_address(scheduler: str) -> None:
    """Refuse an address Dask cannot parse, or whose host does not resolve, before a
    client is made (a client of an unknown scheme hangs on its way out)."""
    import socket

    from distributed.comm.addressing import parse_address, parse_host_port
    from distributed.comm.registry import get_backend

    try:
        scheme, location = parse_address(scheduler)
        get_backend(scheme)
        if scheme in ("tcp", "tls"):
            host, _ = parse_host_port(location)
            socket.getaddrinfo(host, None)
    except (ValueError, TypeError) as exc:
        raise ProtocolError("--scheduler", f"bad address {scheduler!r}: {exc}") from None
    except OSError as exc:
        raise ProtocolError("--scheduler", f"cannot resolve the host of {scheduler!r}: "
                                           f"{exc}") from None


@contextlib.contextmanager
def connect(scheduler: str, timeout_s: float = CONNECT_TIMEOUT_S):
    """A Dask client of the scheduler at ``scheduler``; an address that does not answer
    within ``timeout_s`` is a `ProtocolError` naming --scheduler."""
    distributed = _distributed()
    _check_address(scheduler)
    try:
        client = distributed.Client(scheduler, timeout=timeout_s, set_as_default=False)
    except (OSError, ValueError, TypeError) as exc:
        why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ProtocolError("--scheduler", f"no Dask scheduler at {scheduler!r}: "
                                           f"{why}") from None
    try:
        yield client
    finally:
        client.close()


@contextlib.contextmanager
def _dask_client(jobs: int, scheduler: str | None):
    # Dask logs its cluster's life at INFO on its own handler: follow relay-sim's -v.
    logging.getLogger("distributed").setLevel(logging.getLogger().getEffectiveLevel())
    if scheduler is not None:
        with connect(scheduler) as client:
            yield client
        return
    distributed = _distributed()
    with distributed.LocalCluster(n_workers=jobs, threads_per_worker=1, processes=True,
                                  dashboard_address=":0", silence_logs=logging.ERROR
                                  ) as cluster, \
            distributed.Client(cluster, set_as_default=False) as client:
        yield client


def _spawned_pool(jobs: int) -> ProcessPoolExecutor:
    # Spawned, so that a worker never inherits a half-initialised numba or thread state.
    return ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context("spawn"))


class LocalPool:
    """``jobs`` worker processes kept for many `completions` calls (module docstring),
    started at the first one; `close` (or the end of a ``with`` block) stops them."""

    def __init__(self, jobs: int) -> None:
        if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
            raise ValueError(f"jobs: must be an integer >= 1, got {jobs!r}")
        self.jobs = jobs
        self._pool: ProcessPoolExecutor | None = None

    def executor(self) -> ProcessPoolExecutor:
        if self._pool is None:
            self._pool = _spawned_pool(self.jobs)
        return self._pool

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __enter__(self) -> LocalPool:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _local(fn: Callable[[Any], Any], items: Sequence[Any], jobs: int,
           pool: LocalPool | None = None) -> Iterator[tuple[int, Any]]:
    if jobs == 1:
        for i, x in enumerate(items):
            yield i, fn(x)
        return
    if pool is None:
        with _spawned_pool(jobs) as own:
            yield from _run_on(own, fn, items)
        return
    yield from _run_on(pool.executor(), fn, items)


def _run_on(pool: ProcessPoolExecutor, fn: Callable[[Any], Any], items: Sequence[Any]
            ) -> Iterator[tuple[int, Any]]:
    futures = {pool.submit(fn, x): i for i, x in enumerate(items)}
    try:
        for fut in as_completed(futures):
            yield futures[fut], fut.result()
    finally:  # an error or an interrupt: the runs not started are dropped
        for fut in futures:
            fut.cancel()


def _dask(fn: Callable[[Any], Any], items: Sequence[Any], jobs: int, scheduler: str | None
          ) -> Iterator[tuple[int, Any]]:
    distributed = _distributed()
    with _dask_client(jobs, scheduler) as client:
        # pure=False: every run is its own task, even when two items are equal.
        futures = [client.submit(fn, x, pure=False) for x in items]
        index = {f.key: i for i, f in enumerate(futures)}
        done = 0
        try:
            for fut in distributed.as_completed(futures, loop=client.loop):
                yield index[fut.key], fut.result()
                done += 1
        finally:
            if done < len(futures):  # an error or an interrupt: drop what is left
                client.cancel(futures)


def completions(fn: Callable[[Any], Any], items: Sequence[Any], *, executor: str = "local",
                jobs: int = 1, scheduler: str | None = None, pool: LocalPool | None = None
                ) -> Iterator[tuple[int, Any]]:
    """``(i, fn(items[i]))`` for every item, in the order they finish (module docstring).
    ``pool``: the local executor's kept workers (at most its ``jobs`` are used)."""
    check_executor(executor, scheduler)
    items = list(items)
    if not items:
        return iter(())
    jobs = min(jobs, len(items))
    return _dask(fn, items, jobs, scheduler) if executor == "dask" else \
        _local(fn, items, jobs, pool)
