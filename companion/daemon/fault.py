"""Fault injection for tests (never for flight): a planner that hangs on purpose.

`FaultInjection` makes the plans started inside its hang windows block in the planner's
worker thread, as a real hang would, so that tests can check the companion's and the
autopilot's answer to a hung planner with real processes; relay-companion's hidden
``--fault`` flag sets it (docs/COMPANION.md, "Test hooks"). The main thread, the
commands and the heartbeats are untouched. Without it nothing is injected.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

from companion.daemon.config import ConfigError

__all__ = ["FaultInjection"]

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FaultInjection:
    """Test hook: plans started in a hang window block until it ends (or forever).

    Windows start ``planner_hang_after_s`` after the main loop starts, last
    ``planner_hang_for_s`` (None: forever) and repeat every ``planner_hang_every_s``
    (None: once). A plan started inside one blocks in the worker thread, as a real
    hang would; the main thread, the commands and the heartbeats are untouched.
    """

    planner_hang_after_s: float
    planner_hang_for_s: float | None = None
    planner_hang_every_s: float | None = None

    def __post_init__(self) -> None:
        for name in ("planner_hang_after_s", "planner_hang_for_s", "planner_hang_every_s"):
            value = getattr(self, name)
            if value is None and name != "planner_hang_after_s":
                continue
            if isinstance(value, bool) or not isinstance(value, int | float) or \
                    not math.isfinite(value) or value < 0:
                raise ConfigError("--fault", f"{name}: must be a number >= 0, got {value!r}")
        every, duration = self.planner_hang_every_s, self.planner_hang_for_s
        if every is not None and (duration is None or not 0 < duration < every):
            raise ConfigError("--fault", "hang-every needs 0 < hang-for < hang-every")

    def hang_until(self, t_s: float) -> float | None:
        """End of the hang window holding ``t_s`` (seconds since the loop started):
        inf for a hang without end, None outside every window."""
        start = self.planner_hang_after_s
        if t_s < start:
            return None
        if self.planner_hang_for_s is None:
            return math.inf
        if self.planner_hang_every_s is not None:
            start += math.floor((t_s - start) / self.planner_hang_every_s) * \
                self.planner_hang_every_s
        end = start + self.planner_hang_for_s
        return end if t_s < end else None

    def wrap(self, job: Callable[[], object], clock: Callable[[], float], t0_s: float
             ) -> Callable[[], object]:
        def hanging():
            end = self.hang_until(clock() - t0_s)
            if end == math.inf:
                log.warning("fault injection: the planner hangs for good")
                threading.Event().wait()
            elif end is not None:
                log.warning("fault injection: the planner hangs for %.2f s",
                            end - (clock() - t0_s))
                time.sleep(max(0.0, end - (clock() - t0_s)))
            return job()
        return hanging
