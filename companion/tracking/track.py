"""One vehicle's track: its filter behind an out-of-order buffer, with its counters
(Sec. 4.2.2).

Theory of operation. A fix is validated (`companion.tracking.measurement`) and run
through the pure filter step (`companion.tracking.track_filter`: create, gate, update
or re-initialise). Fixes may come late, twice or out of order, so a track keeps its
last ``buffer_len`` fixes with the filter state just before each:

* **Order.** A fix with a stamp already seen is a duplicate and changes nothing. A
  late fix newer than every fix evicted from the buffer is inserted in stamp order and
  the fixes after it are replayed from the saved state, so the result equals in-order
  processing; an older one is dropped. Counters follow the replayed outcomes.
* **Age.** `Track.track_state` is live, stale after ``stale_timeout_s`` without a fix
  entering the filter, and dead after ``dead_timeout_s`` (`companion.tracking.tracker`
  flags and removes tracks by it).

Re-initialisations are logged at INFO, at most once per 5 s (with the number held back
since): a sender can cause them at will.
"""

from __future__ import annotations

import bisect
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from enum import StrEnum

import msgspec
import numpy as np

from companion.tracking.measurement import Fix, InvalidFixError, validate_fix
from companion.tracking.motion_models import MotionModel
from companion.tracking.params import TrackerParams
from companion.tracking.track_filter import (
    FilterState,
    FixStatus,
    StepResult,
    filter_step,
    predict_positions,
)
from protocol.fields import check
from protocol.links.logs import LogLimiter

__all__ = ["TrackState", "TrackCounters", "UpdateResult", "TrackStatus", "Track"]

logger = logging.getLogger(__name__)
# Re-initialisations are logged at most once per 5 s, with the count held back: a
# sender can cause them at will (outliers).
_LOG = LogLimiter(logger, 5.0)


class TrackState(StrEnum):
    LIVE = "live"
    STALE = "stale"
    DEAD = "dead"


@dataclass
class TrackCounters:
    """Event counts of one track, or summed over a tracker."""

    fixes: int = 0  # valid fixes received
    created: int = 0
    accepted: int = 0
    outliers: int = 0
    reinits: int = 0
    duplicates: int = 0
    out_of_order_dropped: int = 0
    reprocessed: int = 0
    invalid: int = 0

    def __add__(self, other: TrackCounters) -> TrackCounters:
        return TrackCounters(
            **{f.name: getattr(self, f.name) + getattr(other, f.name) for f in fields(self)}
        )

    def copy(self) -> TrackCounters:
        return TrackCounters(**{f.name: getattr(self, f.name) for f in fields(self)})


# The counter that records each filter outcome.
_OUTCOME_COUNTER = {
    FixStatus.CREATED: "created",
    FixStatus.ACCEPTED: "accepted",
    FixStatus.REJECTED_OUTLIER: "outliers",
    FixStatus.REINITIALISED: "reinits",
}


class UpdateResult(msgspec.Struct, frozen=True):
    """The result of one fix.

    ``status`` is what happened to the fix; ``outcome`` is the filter's verdict on it
    (created / accepted / rejected / reinitialised), None when it never reached the
    filter; ``replayed`` counts later fixes re-run after a late one.
    """

    vehicle_id: str
    stamp_s: float
    status: FixStatus
    outcome: FixStatus | None = None
    nis: float = math.nan
    replayed: int = 0
    reason: str = ""

    @property
    def accepted(self) -> bool:
        """Whether the fix entered the filter (as an update or a restart)."""
        return self.outcome in _ENTERED


_ENTERED = frozenset({FixStatus.CREATED, FixStatus.ACCEPTED, FixStatus.REINITIALISED})


@dataclass(frozen=True)
class TrackStatus:
    vehicle_id: str
    state: TrackState
    last_fix_s: float  # stamp of the last fix that entered the filter
    last_received_s: float  # newest stamp of any valid fix
    age_s: float  # now_s - last_fix_s
    consecutive_rejections: int
    counters: TrackCounters


class _Entry(msgspec.Struct, frozen=True, eq=False):
    """A buffered fix, the state it was applied to, and what it produced."""

    fix: Fix
    before: FilterState | None
    before_rejected: tuple[Fix, ...]
    step: StepResult


class Track:
    """One vehicle's filter, with gate, re-initialisation and out-of-order buffer."""

    def __init__(
        self,
        vehicle_id: str,
        params: TrackerParams | None = None,
        model: MotionModel | None = None,
    ) -> None:
        self.vehicle_id = vehicle_id
        self.params = params if params is not None else TrackerParams()
        self.model = model if model is not None else self.params.motion()
        self.counters = TrackCounters()
        self.stale = False
        self._history: list[_Entry] = []
        self._stamps_s: list[float] = []  # the stamps of _history, for bisect
        self._evicted_stamp_s: float | None = None

    @property
    def state(self) -> FilterState | None:
        """The current posterior, None before the first valid fix."""
        return self._history[-1].step.state if self._history else None

    @property
    def consecutive_rejections(self) -> int:
        return self._history[-1].step.consecutive_rejections if self._history else 0

    @property
    def last_fix_s(self) -> float:
        """Stamp of the last fix that entered the filter."""
        return self._require_state().stamp_s

    @property
    def last_received_s(self) -> float:
        return self._history[-1].fix.stamp_s if self._history else math.nan

    def _require_state(self) -> FilterState:
        state = self.state
        if state is None:
            raise LookupError(f"track {self.vehicle_id!r} has no fix yet")
        return state

    def _count(self, outcome: FixStatus, delta: int) -> None:
        name = _OUTCOME_COUNTER[outcome]
        setattr(self.counters, name, getattr(self.counters, name) + delta)

    def _result(self, fix: Fix, status: FixStatus, reason: str = "") -> UpdateResult:
        return UpdateResult(self.vehicle_id, fix.stamp_s, status, reason=reason)

    def update(
        self,
        stamp_s: float,
        pos_enu_m: Sequence[float] | np.ndarray,
        accuracy_m: float | Sequence[float] | np.ndarray | None = None,
    ) -> UpdateResult:
        """Feed one GPS fix (ENU metres, 1-sigma accuracy in metres, stamp in seconds)."""
        try:
            fix = validate_fix(stamp_s, pos_enu_m, accuracy_m, self.params.default_sigma_m)
        except InvalidFixError as exc:
            self.counters.invalid += 1
            logger.debug("track %s: invalid fix: %s", self.vehicle_id, exc)
            return UpdateResult(self.vehicle_id, _as_float(stamp_s), FixStatus.INVALID,
                                reason=str(exc))
        self.counters.fixes += 1
        stamps = self._stamps_s
        k = bisect.bisect_right(stamps, fix.stamp_s)
        if (k > 0 and stamps[k - 1] == fix.stamp_s) or fix.stamp_s == self._evicted_stamp_s:
            self.counters.duplicates += 1
            return self._result(fix, FixStatus.DUPLICATE, "stamp already processed")
        if self._evicted_stamp_s is not None and fix.stamp_s < self._evicted_stamp_s:
            self.counters.out_of_order_dropped += 1
            logger.debug("track %s: fix at %s s older than the buffer, dropped",
                         self.vehicle_id, fix.stamp_s)
            return self._result(fix, FixStatus.OUT_OF_ORDER_DROPPED, "older than the buffer")
        return self._insert(fix, k)

    def _run(self, fix: Fix, before: FilterState | None, rejected: tuple[Fix, ...]) -> _Entry:
        step = filter_step(before, fix, rejected, self.params, self.model)
        if step.outcome is FixStatus.REINITIALISED:
            _LOG.warn("reinit", "track %s re-initialised at %s s (%s)", self.vehicle_id,
                      fix.stamp_s, step.reason, level=logging.INFO)
        return _Entry(fix, before, rejected, step)

    def _insert(self, fix: Fix, k: int) -> UpdateResult:
        """Apply ``fix`` at buffer position k, replaying the buffered fixes after it."""
        history, stamps = self._history, self._stamps_s
        later = history[k:]
        if later:
            before, rejected = later[0].before, later[0].before_rejected
        else:
            last = history[-1].step if history else None
            before, rejected = (last.state, last.rejected) if last else (None, ())
        entry = self._run(fix, before, rejected)
        self._count(entry.step.outcome, +1)
        if later:  # new lists: a replay that raised would leave the buffer as it was
            history = [*history[:k], entry]
            for old in later:
                prev = history[-1].step
                replayed = self._run(old.fix, prev.state, prev.rejected)
                self._count(old.step.outcome, -1)
                self._count(replayed.step.outcome, +1)
                history.append(replayed)
            stamps = [*stamps[:k], fix.stamp_s, *stamps[k:]]  # the replayed keep theirs
            self._history, self._stamps_s = history, stamps
        else:  # in order, the common case: nothing after it to replay
            history.append(entry)
            stamps.append(fix.stamp_s)
        excess = len(history) - self.params.buffer_len
        if excess > 0:  # the oldest leave the buffer
            self._evicted_stamp_s = stamps[excess - 1]
            del history[:excess], stamps[:excess]
        if entry.step.outcome is not FixStatus.REJECTED_OUTLIER:
            # A fix entered the filter; the next prune() re-flags the track if it is old.
            self.stale = False
        status = entry.step.outcome
        if later:
            status = FixStatus.REPROCESSED
            self.counters.reprocessed += 1
        return UpdateResult(self.vehicle_id, fix.stamp_s, status, entry.step.outcome,
                            entry.step.nis, len(later), entry.step.reason)

    def predict(self, times_s: Sequence[float] | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (T, 2) and their covariances (T, 2, 2) at ``times_s``; no mutation."""
        state = self._require_state()
        pos, cov = predict_positions([state], self.model, _check_times(times_s))
        return pos[0], cov[0]

    def track_state(self, now_s: float) -> TrackState:
        age_s = float(now_s) - self.last_fix_s
        if age_s > self.params.dead_timeout_s:
            return TrackState.DEAD
        if age_s > self.params.stale_timeout_s:
            return TrackState.STALE
        return TrackState.LIVE

    def status(self, now_s: float) -> TrackStatus:
        _check_now(now_s)
        return TrackStatus(
            self.vehicle_id,
            self.track_state(now_s),
            self.last_fix_s,
            self.last_received_s,
            float(now_s) - self.last_fix_s,
            self.consecutive_rejections,
            self.counters.copy(),
        )


def _as_float(value: object) -> float:
    try:
        return float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return math.nan


def _check_times(times_s: Sequence[float] | np.ndarray) -> np.ndarray:
    times = np.asarray(times_s, dtype=float)
    check(times.ndim == 1, "times_s", times_s, "must be a 1-D array of times")
    check(bool(np.all(np.isfinite(times))), "times_s", times_s, "must be finite")
    return times


def _check_now(now_s: float) -> None:
    check(math.isfinite(_as_float(now_s)), "now_s", now_s, "must be a finite number")
