"""Ground-vehicle tracker: one Kalman filter per vehicle (Sec. 4.2.2, Eqs. 22-25).

Theory of operation
-------------------
Each vehicle has the 6-state x = (x, vx, ax, y, vy, ay) of Eq. 22, propagated with the
exact F(dt), Q(dt) of `companion.tracking.motion_models` (constant acceleration driven by white
jerk, or Singer), so fixes may come at any interval and predictions may be asked at any
times. A GPS fix, already in local ENU metres, is z = H x + v (Eq. 23) with H of Eq. 24
and R = diag(sigma_x^2, sigma_y^2) (Eq. 25) built from the fix's stated 1-sigma
accuracy, or from ``default_sigma_m`` when it states none. The filter steps are
filterpy's ``predict`` (x = F x, P = F P F' + Q) and ``update`` (Joseph form), run as
the compiled kernels of `companion.tracking.kalman`.

The pieces, one module each:

* `companion.tracking.params`: `TrackerParams`, every setting below;
* `companion.tracking.measurement`: z and R of a fix (Eqs. 23-25), and its validation;
* `companion.tracking.track_filter`: the pure filter step: predict, the chi-square
  **gate** on the innovation, update, and **re-initialisation** after a long gap or a
  run of rejections; and the predictions at the horizon times;
* `companion.tracking.track`: one vehicle's `Track`, whose buffer puts late fixes back
  in **order** (replaying the fixes after them) and drops duplicates;
* here, `Tracker`: every vehicle's track by id, the predictions of all of them at once
  (`Tracker.predict`), and their **ageing**: ``prune(now_s)`` flags a track stale
  after ``stale_timeout_s`` without a fix entering its filter (its predictions keep
  growing in covariance) and removes it after ``dead_timeout_s``.

Removals are logged at INFO, at most once per 5 s (with the number held back since): a
sender can cause them at will.

Ground vehicles' height is not filtered: a track keeps the last measured z (0 until a
3-D fix arrives) for the 3-D link model.

Everything is pure of I/O and clocks: time comes in as ``stamp_s`` and ``now_s``.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from companion.tracking.params import TrackerParams
from companion.tracking.track import (
    Track,
    TrackCounters,
    TrackState,
    TrackStatus,
    UpdateResult,
    _as_float,
    _check_now,
    _check_times,
)
from companion.tracking.track_filter import FixStatus, predict_positions
from protocol.errors import fmt_value
from protocol.links.logs import LogLimiter

# TrackerParams and FixStatus are the tracker's settings and its verdict on each fix:
# callers of `Tracker` take them from here.
__all__ = ["TrackerParams", "FixStatus", "Prediction", "PruneResult", "Tracker"]

logger = logging.getLogger(__name__)
# Removals are logged at most once per 5 s, with the count held back: a sender can
# cause them at will (made-up vehicle ids).
_LOG = LogLimiter(logger, 5.0)


@dataclass(frozen=True, eq=False)
class Prediction:
    """Predicted positions of every held track at ``times_s``.

    ``pos_enu_m`` (V, T, 2) and ``cov_m2`` (V, T, 2, 2) are H x and H P H' propagated
    from each track's last posterior (``cov_m2`` None when predicted without it);
    ``alt_m`` (V,) is the last measured height.
    """

    vehicle_ids: tuple[str, ...]
    times_s: np.ndarray
    pos_enu_m: np.ndarray
    cov_m2: np.ndarray | None
    alt_m: np.ndarray
    stale: np.ndarray  # (V,) bool, as flagged by the last prune()
    last_fix_s: np.ndarray  # (V,)

    def positions_by_time_m(self) -> np.ndarray:
        """(T, V, 3) ENU positions, one row per time, z = the last measured height."""
        out = np.empty((self.times_s.size, len(self.vehicle_ids), 3))
        out[:, :, :2] = self.pos_enu_m.transpose(1, 0, 2)
        out[:, :, 2] = self.alt_m
        return out


@dataclass(frozen=True)
class PruneResult:
    removed: tuple[str, ...]
    stale: tuple[str, ...]


class Tracker:
    """All ground vehicles' tracks, keyed by vehicle id."""

    def __init__(self, params: TrackerParams | None = None) -> None:
        self.params = params if params is not None else TrackerParams()
        self.model = self.params.motion()
        self._tracks: dict[str, Track] = {}
        # Counts of removed tracks and of invalid fixes that never made a track.
        self._retired = TrackCounters()
        self.tracks_removed = 0

    def __len__(self) -> int:
        return len(self._tracks)

    def __contains__(self, vehicle_id: object) -> bool:
        return vehicle_id in self._tracks

    @property
    def vehicle_ids(self) -> tuple[str, ...]:
        return tuple(sorted(self._tracks))

    def track(self, vehicle_id: str) -> Track:
        return self._tracks[vehicle_id]

    @property
    def counters(self) -> TrackCounters:
        """Counts over every track ever held, removed ones included."""
        total = self._retired.copy()
        for track in self._tracks.values():
            total = total + track.counters
        return total

    def update(
        self,
        vehicle_id: str,
        stamp_s: float,
        pos_enu_m: Sequence[float] | np.ndarray,
        accuracy_m: float | Sequence[float] | np.ndarray | None = None,
    ) -> UpdateResult:
        """Feed one fix of ``vehicle_id``; a new id starts a track."""
        if not isinstance(vehicle_id, str) or not vehicle_id:
            self._retired.invalid += 1
            return UpdateResult(str(vehicle_id), _as_float(stamp_s), FixStatus.INVALID,
                                reason=f"vehicle_id: must be a non-empty string (got "
                                       f"{fmt_value(vehicle_id)})")
        track = self._tracks.get(vehicle_id)
        if track is not None:
            return track.update(stamp_s, pos_enu_m, accuracy_m)
        track = Track(vehicle_id, self.params, self.model)
        result = track.update(stamp_s, pos_enu_m, accuracy_m)
        if track.state is None:
            self._retired = self._retired + track.counters
        else:
            self._tracks[vehicle_id] = track
        return result

    def predict(self, times_s: Sequence[float] | np.ndarray, covariance: bool = True
                ) -> Prediction:
        """Every held track at ``times_s`` (any times, e.g. now + cumsum of the horizon).

        Tracks are in sorted id order. The filters are not changed. ``covariance=False``
        skips the covariances (``cov_m2`` is None): the planner uses the positions.
        """
        times = _check_times(times_s)
        ids = self.vehicle_ids
        tracks = [self._tracks[v] for v in ids]
        pos, cov = predict_positions([t.state for t in tracks], self.model, times,
                                     covariance)
        return Prediction(
            ids,
            times,
            pos,
            cov,
            np.array([t.state.alt_m for t in tracks], dtype=float),
            np.array([t.stale for t in tracks], dtype=bool),
            np.array([t.last_fix_s for t in tracks], dtype=float),
        )

    def prune(self, now_s: float) -> PruneResult:
        """Flag stale tracks and remove dead ones at ``now_s``."""
        _check_now(now_s)
        removed, stale = [], []
        for vehicle_id in self.vehicle_ids:
            track = self._tracks[vehicle_id]
            state = track.track_state(now_s)
            track.stale = state is TrackState.STALE
            if state is TrackState.DEAD:
                del self._tracks[vehicle_id]
                self._retired = self._retired + track.counters
                self.tracks_removed += 1
                removed.append(vehicle_id)
                _LOG.warn("removed", "track %s removed: no fix since %s s", vehicle_id,
                          track.last_fix_s, level=logging.INFO)
            elif track.stale:
                stale.append(vehicle_id)
        return PruneResult(tuple(removed), tuple(stale))

    def status(self, now_s: float) -> dict[str, TrackStatus]:
        """Each held track's state at ``now_s`` (nothing is changed or removed)."""
        return {v: self._tracks[v].status(now_s) for v in self.vehicle_ids}
