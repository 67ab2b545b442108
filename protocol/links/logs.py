"""Log lines that no input can flood: rate-limited warnings, exceptions and drop counts.

A service that keeps running on bad input must not write one line per bad input: a
flood of them would fill the disk and hide everything else. `LogLimiter` gives each
kind of event at most one line per ``interval_s``; the next line says how many were
held back since (`protocol.mavlink_input.WarnLimiter` decides when).

Exceptions get the same treatment, and their traceback is logged once per distinct
site: the caller's kind, the exception's type and the innermost frame it was raised
in. A bug hit on every sample therefore costs one traceback, then one line per
interval with the exception's text and the count held back. The table of sites is
bounded (``max_sites``); past it every new site shares one entry.

Thread-safe: the bus's callback threads and the control loop share a limiter.

`DropWarner` is the bad-input warning of a link's receive loop: it is given the link's
counts of dropped input by kind and logs, for each kind that grew, one WARNING at most
per ``interval_s`` with the number dropped since the last one and the total.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping

from protocol.mavlink_input import WarnLimiter

__all__ = ["LogLimiter", "DropWarner"]

_TEXT_CHARS = 200  # longest exception text quoted in a line


def _site(kind: str, exc: BaseException) -> str:
    tb = exc.__traceback__
    while tb is not None and tb.tb_next is not None:
        tb = tb.tb_next
    where = f"{tb.tb_frame.f_code.co_filename}:{tb.tb_lineno}" if tb is not None else "?"
    return f"{kind}|{type(exc).__name__}|{where}"


class LogLimiter:
    """At most one line per kind per ``interval_s``; one traceback per exception site."""

    def __init__(self, logger: logging.Logger, interval_s: float = 5.0, *,
                 clock: Callable[[], float] = time.monotonic, max_sites: int = 256) -> None:
        self.logger = logger
        self._due = WarnLimiter(interval_s)
        self._clock = clock
        self._max_sites = int(max_sites)
        self._sites: set[str] = set()
        self._lock = threading.Lock()
        self.tracebacks = 0  # tracebacks logged
        self.lines = 0  # lines logged, tracebacks included

    def warn(self, kind: str, message: str, *args: object, level: int = logging.WARNING
             ) -> bool:
        """Log ``message % args`` unless a line of ``kind`` was logged within the
        interval; True if it was logged."""
        with self._lock:
            held = self._due.due(kind, self._clock())
            if held is None:
                return False
            self.lines += 1
        if held:
            self.logger.log(level, message + " (%d more since the last such line)", *args, held)
        else:
            self.logger.log(level, message, *args)
        return True

    def exception(self, kind: str, message: str, *args: object, exc: BaseException | None = None,
                  level: int = logging.ERROR) -> bool:
        """Inside an ``except`` block (or with ``exc``): the first time at this site,
        ``message`` with the traceback; afterwards at most one line per interval with
        the exception's text. True if a line was logged."""
        if exc is None:
            exc = sys.exc_info()[1]
        if exc is None:
            return self.warn(kind, message, *args, level=level)
        site = _site(kind, exc)
        with self._lock:
            first = site not in self._sites
            if first:
                if len(self._sites) >= self._max_sites:
                    site = "*"  # every site past the table's end shares one entry
                    first = site not in self._sites
                self._sites.add(site)
            held = self._due.due(site, self._clock())
            if held is None and not first:
                return False
            self.lines += 1
            self.tracebacks += first
        text = str(exc)
        if len(text) > _TEXT_CHARS:
            text = text[:_TEXT_CHARS - 3] + "..."
        if first:
            self.logger.log(level, message + " (%s: %s; traceback logged once for this site)",
                            *args, type(exc).__name__, text, exc_info=exc)
        else:
            self.logger.log(level, message + " (%s: %s; %d more since the last such line)",
                            *args, type(exc).__name__, text, held or 0)
        return True


class DropWarner:
    """One WARNING per kind of dropped input per ``interval_s``, with the count since."""

    def __init__(self, logger: logging.Logger, what: str, interval_s: float) -> None:
        self.logger = logger
        self.what = what  # the line's prefix, e.g. "MAVLink input"
        self._due = WarnLimiter(interval_s)
        self._warned: dict[str, int] = {}  # kind -> the total at its last warning

    def warn(self, counts: Mapping[str, int], kinds: Iterable[str], now_s: float) -> None:
        """Warn of every kind in ``kinds`` whose total in ``counts`` grew, if it is due."""
        for kind in kinds:
            total = counts[kind]
            previous = self._warned.get(kind, 0)
            if total > previous and self._due.due(kind, now_s) is not None:
                self.logger.warning("%s: %d %s frame(s) dropped since the last warning "
                                    "(%d in all)", self.what, total - previous, kind, total)
                self._warned[kind] = total
