"""Child processes of a mission: started as a user would start them, never left behind.

Theory of operation. Each child is a console script of this package (``relay-sitl``,
``relay-ground``, ``relay-companion``) found next to ``sys.executable``, so a mission runs
exactly what a user would type, from the same environment. Its stdout and stderr go to
one log file, ``<logs>/<name>.log``.

Children are started in their own session (process group), so a Ctrl-C at the terminal
reaches the harness only; the harness then stops them in order. On Linux each child also
asks the kernel for SIGTERM when the harness dies (``PR_SET_PDEATHSIG``), so even a
SIGKILLed harness leaves no orphan. `ProcessGroup.stop_all` stops every child that is
still running:

    SIGINT to all  -> wait up to grace_s  -> SIGTERM to the rest -> wait term_s
                   -> SIGKILL to the rest -> reap

and records each exit code (negative: killed by that signal, as `subprocess` reports).
``ProcessGroup`` is a context manager whose exit always calls `stop_all`.
"""

from __future__ import annotations

import ctypes
import logging
import os
import signal
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

__all__ = ["console_script", "ChildSpec", "Child", "ProcessGroup"]

log = logging.getLogger(__name__)

_PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def console_script(name: str) -> str:
    """Path of console script ``name`` in the running interpreter's ``bin`` directory."""
    path = Path(sys.executable).parent / name
    if not path.exists():
        raise FileNotFoundError(f"console script {name!r} not found next to {sys.executable}; "
                                "is the package installed (make venv)?")
    return str(path)


def _death_signal_hook():
    """A preexec function that makes the kernel SIGTERM the child when its parent dies."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        prctl = libc.prctl
    except (OSError, AttributeError):
        return None

    def hook() -> None:  # runs in the forked child before exec: no locks, no logging
        prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)

    return hook


@dataclass(frozen=True)
class ChildSpec:
    """What to start: a display ``name`` (also the log file's stem) and its argv."""

    name: str
    argv: tuple[str, ...]
    env: Mapping[str, str] = field(default_factory=dict)  # added to os.environ

    def __post_init__(self) -> None:
        if not self.name or "/" in self.name:
            raise ValueError(f"name: must be a non-empty file stem, got {self.name!r}")
        if not self.argv:
            raise ValueError("argv: must not be empty")


@dataclass
class Child:
    spec: ChildSpec
    popen: subprocess.Popen
    log_path: Path
    started_s: float  # time.monotonic() at start
    returncode: int | None = None
    stopped_by: str | None = None  # the last signal stop_all had to send, if any

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def pid(self) -> int:
        return self.popen.pid

    def poll(self) -> int | None:
        if self.returncode is None:
            self.returncode = self.popen.poll()
        return self.returncode

    def running(self) -> bool:
        return self.poll() is None


class ProcessGroup:
    """The children of one mission; stops them all on exit."""

    def __init__(self, log_dir: Path | str, *, grace_s: float = 5.0, term_s: float = 2.0) -> None:
        if not (grace_s >= 0 and term_s >= 0):
            raise ValueError(f"grace_s, term_s: must be >= 0, got {grace_s!r}, {term_s!r}")
        self.log_dir = Path(log_dir)
        self.grace_s = grace_s
        self.term_s = term_s
        self.children: list[Child] = []
        self._hook = _death_signal_hook()

    def __enter__(self) -> ProcessGroup:
        return self

    def __exit__(self, *exc) -> None:
        self.stop_all()

    def start(self, spec: ChildSpec) -> Child:
        if any(c.name == spec.name for c in self.children):
            raise ValueError(f"name: a child named {spec.name!r} already exists")
        self.log_dir.mkdir(parents=True, exist_ok=True)
        log_path = self.log_dir / f"{spec.name}.log"
        env = dict(os.environ)
        env.update(spec.env)
        env.setdefault("PYTHONUNBUFFERED", "1")
        with open(log_path, "wb") as out:  # the child keeps its own descriptor
            popen = subprocess.Popen(
                list(spec.argv), stdin=subprocess.DEVNULL, stdout=out, stderr=subprocess.STDOUT,
                env=env, start_new_session=True, preexec_fn=self._hook, close_fds=True,
            )
        child = Child(spec, popen, log_path, time.monotonic())
        self.children.append(child)
        log.info("started %s (pid %d): %s", spec.name, popen.pid, " ".join(spec.argv))
        return child

    def get(self, name: str) -> Child:
        for c in self.children:
            if c.name == name:
                return c
        raise KeyError(name)

    def exited(self) -> list[Child]:
        """Children that have ended on their own (or been killed) so far."""
        return [c for c in self.children if c.poll() is not None]

    def signal(self, child: Child, sig: int) -> None:
        """Send ``sig`` to ``child`` if it still runs."""
        if child.running():
            try:
                child.popen.send_signal(sig)
            except ProcessLookupError:
                pass

    def _wait(self, children: Sequence[Child], timeout_s: float) -> list[Child]:
        deadline = time.monotonic() + timeout_s
        while True:
            alive = [c for c in children if c.running()]
            if not alive or time.monotonic() >= deadline:
                return alive
            time.sleep(0.02)

    def stop(self, children: Sequence[Child] | None = None) -> dict[str, int]:
        """Stop ``children`` (default: all): SIGINT, then SIGTERM, then SIGKILL."""
        targets = list(self.children if children is None else children)
        alive = [c for c in targets if c.running()]
        for sig, wait_s in ((signal.SIGINT, self.grace_s), (signal.SIGTERM, self.term_s),
                            (signal.SIGKILL, 5.0)):
            for c in alive:
                self.signal(c, sig)
                c.stopped_by = signal.Signals(sig).name
            alive = self._wait(alive, wait_s)
            if not alive:
                break
            log.warning("%s did not stop after %s; escalating", [c.name for c in alive],
                        signal.Signals(sig).name)
        for c in targets:
            if c.popen.returncode is None:
                c.popen.wait()
            c.poll()
        return {c.name: int(c.returncode) for c in targets if c.returncode is not None}

    def stop_all(self) -> dict[str, int]:
        return self.stop(None)

    def exit_codes(self) -> dict[str, int | None]:
        return {c.name: c.poll() for c in self.children}
