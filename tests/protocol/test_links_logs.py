"""Rate-limited log lines: one per kind per interval, one traceback per exception site."""

from __future__ import annotations

import logging

from protocol.links.logs import LogLimiter


class Clock:
    def __init__(self) -> None:
        self.now_s = 0.0

    def __call__(self) -> float:
        return self.now_s


def _fail(n: int) -> None:
    raise ValueError(f"bad sample {n}")


def _fail_elsewhere(n: int) -> None:
    raise KeyError(n)


def test_warnings_once_per_interval_with_the_count_held_back(caplog):
    clock = Clock()
    limiter = LogLimiter(logging.getLogger("t.warn"), 5.0, clock=clock)
    with caplog.at_level(logging.INFO, logger="t.warn"):
        for i in range(1000):  # 1000 in 10 s
            clock.now_s = i * 0.01
            limiter.warn("flood", "bad input %d", i)
    lines = [r.getMessage() for r in caplog.records]
    assert lines == ["bad input 0", "bad input 500 (499 more since the last such line)"]


def test_a_repeated_exception_logs_one_traceback_per_site_and_a_bounded_rate(caplog):
    clock = Clock()
    limiter = LogLimiter(logging.getLogger("t.exc"), 5.0, clock=clock)
    with caplog.at_level(logging.INFO, logger="t.exc"):
        for i in range(10_000):  # 10,000 exceptions from one site in 100 s
            clock.now_s = i * 0.01
            try:
                _fail(i)
            except ValueError:
                limiter.exception("handle", "handling sample %d failed", i)
        try:
            _fail_elsewhere(1)
        except KeyError:
            limiter.exception("handle", "handling sample %d failed", -1)
    records = caplog.records
    with_tb = [r for r in records if r.exc_info]
    assert len(with_tb) == 2  # one per site: _fail, then _fail_elsewhere
    assert "traceback logged once" in with_tb[0].getMessage()
    assert len(records) == 21  # 100 s / 5 s lines for the first site, plus the second
    later = records[1].getMessage()
    assert "ValueError: bad sample 500" in later and "499 more" in later
    assert limiter.tracebacks == 2 and limiter.lines == 21


def test_the_site_table_is_bounded(caplog):
    limiter = LogLimiter(logging.getLogger("t.sites"), 5.0, clock=Clock(), max_sites=3)
    with caplog.at_level(logging.INFO, logger="t.sites"):
        for i in range(50):
            try:
                raise RuntimeError(i)
            except RuntimeError:
                limiter.exception(f"kind-{i}", "failed")
    assert limiter.tracebacks <= 4 and len(limiter._sites) <= 4
