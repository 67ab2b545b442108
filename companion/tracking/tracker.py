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
the compiled kernels of `companion.tracking.kalman` (filterpy's own functions are their
reference, checked against them in the tests).
Predictions at the horizon times (`predict_positions`) apply the same x = F x,
P = F P F' + Q to every (track, time) pair at once, as stacked matrix products.

Around the filter:

* **Gate.** The innovation y = z - H x^- and S = H P^- H' + R give the normalised
  innovation squared NIS = y' S^-1 y, chi-square with 2 degrees of freedom for a
  consistent filter. A fix with NIS above the ``gate_prob`` quantile is rejected and
  leaves the state untouched. With 2 degrees of freedom the CDF is 1 - exp(-x / 2), so
  the quantile is exactly -2 ln(1 - gate_prob).
* **Re-initialisation.** When a fix follows the last one that entered the filter by
  more than ``reinit_gap_s`` (the prediction is then worth less than the prior), the
  track restarts from it: x = (z, 0, 0), P = diag(R, init sigmas). After
  ``max_consecutive_rejections`` rejections in a row the vehicle is truly elsewhere (or
  the filter has lost it): the track restarts from the first fix of the rejected run
  and takes in the rest of the run ungated, so the new track already carries the
  velocity those fixes show instead of the zero-velocity prior.
* **Order.** Each track keeps its last ``buffer_len`` fixes with the filter state just
  before each. A fix with a stamp already seen is a duplicate and changes nothing. A
  late fix newer than every fix evicted from the buffer is inserted in stamp order and
  the fixes after it are replayed from the saved state, so the result equals in-order
  processing; an older one is dropped. Counters follow the replayed outcomes.
* **Ageing.** ``prune(now_s)`` flags a track stale after ``stale_timeout_s`` without a
  fix entering its filter (its predictions keep growing in covariance) and removes it
  after ``dead_timeout_s``.

Re-initialisations and removals are logged at INFO, at most once per 5 s each (with the
number held back since): a sender can cause them at will.

Ground vehicles' height is not filtered: a track keeps the last measured z (0 until a
3-D fix arrives) for the 3-D link model.

Everything is pure of I/O and clocks: time comes in as ``stamp_s`` and ``now_s``.
"""

from __future__ import annotations

import bisect
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, fields
from enum import StrEnum
from functools import cached_property, lru_cache

import numpy as np

from companion.tracking.kalman import gated_update
from companion.tracking.kalman import predict as kf_predict
from companion.tracking.motion_models import (
    POS_INDEX,
    STATE_DIM,
    ConstantAcceleration,
    MotionModel,
    Singer,
)
from protocol.errors import ProtocolError, fmt_value
from protocol.fields import check
from protocol.links.logs import LogLimiter

__all__ = [
    "MOTION_MODELS",
    "TrackerParams",
    "InvalidFixError",
    "FixStatus",
    "TrackState",
    "Fix",
    "FilterState",
    "TrackCounters",
    "UpdateResult",
    "StepResult",
    "TrackStatus",
    "Prediction",
    "PruneResult",
    "H",
    "measurement_covariance",
    "validate_fix",
    "initial_state",
    "propagate",
    "predict_positions",
    "innovation",
    "kalman_update",
    "filter_step",
    "Track",
    "Tracker",
]

logger = logging.getLogger(__name__)
# Re-initialisations and removals are logged at most once per 5 s each, with the count
# held back: a sender can cause them at will (outliers, made-up vehicle ids).
_LOG = LogLimiter(logger, 5.0)

MOTION_MODELS = ("ca", "singer")

# Eq. 24: the GPS measures x and y.
H = np.zeros((2, STATE_DIM))
H[0, POS_INDEX[0]] = 1.0
H[1, POS_INDEX[1]] = 1.0
H.flags.writeable = False
_POS = np.array(POS_INDEX)


def _finite_positive(name: str, value: float) -> None:
    ok = isinstance(value, int | float) and not isinstance(value, bool)
    check(ok and math.isfinite(value) and value > 0, name, value,
          "must be a finite number > 0")


@dataclass(frozen=True)
class TrackerParams:
    """Motion model, measurement noise, gate and track-management settings (ours).

    The paper gives none of these values (Sec. 4.2.2 refers to [19] for the model);
    each default below says why it was chosen.
    """

    motion_model: str = "ca"  # "ca" (Eq. 22, white-noise jerk) or "singer"
    # q of the CA model. The acceleration changes by about sqrt(q dt) over a fix
    # interval (Bar-Shalom et al. 2001, Sec. 6.2.3): 0.7 m/s^2 per 0.5 s at the 2 Hz GPS
    # rate, 1.4 m/s^2 per 2 s, the onset of braking or pulling away for cars moving at
    # 2-15 m/s with stop-and-go at junctions.
    jerk_psd_m2_s5: float = 1.0
    # Singer: a car's acceleration decorrelates over a pull-away or braking manoeuvre of
    # a few seconds, and its RMS value in town is about 1 m/s^2.
    singer_tau_s: float = 5.0
    singer_sigma_acc_m_s2: float = 1.0
    default_sigma_m: float = 3.0  # per-axis GPS sigma when a fix states no accuracy
    gate_prob: float = 0.99  # chi-square gate on the 2-DOF NIS
    max_consecutive_rejections: int = 5  # this many in a row re-initialise the track
    # A fix this long after the last one that entered the filter restarts the track: by
    # then the CA prediction's velocity sigma (sqrt(q dt^3 / 3) = 18 m/s at 10 s)
    # exceeds the prior's.
    reinit_gap_s: float = 10.0
    buffer_len: int = 10  # fixes kept for out-of-order replay (5 s at 2 Hz)
    stale_timeout_s: float = 3.0  # no fix for this long: flagged stale
    dead_timeout_s: float = 30.0  # no fix for this long: removed by prune()
    # Prior of a new track: a car at 2-15 m/s in an unknown direction, and at most
    # about 3 m/s^2 of acceleration or braking.
    init_vel_sigma_m_s: float = 10.0
    init_acc_sigma_m_s2: float = 2.0
    # Tracks a companion holds at once (or the scenario's vehicle count, if larger): a
    # flood of forged vehicle ids cannot grow the planning problem, whose cost grows with
    # the square of the node count. Five times the sample scenarios' 12 vehicles.
    max_tracks: int = 64

    def __post_init__(self) -> None:
        check(self.motion_model in MOTION_MODELS, "motion_model", self.motion_model,
              f"must be one of {list(MOTION_MODELS)}")
        for name in (
            "jerk_psd_m2_s5", "singer_tau_s", "singer_sigma_acc_m_s2", "default_sigma_m",
            "reinit_gap_s", "stale_timeout_s", "dead_timeout_s", "init_vel_sigma_m_s",
            "init_acc_sigma_m_s2",
        ):
            _finite_positive(name, getattr(self, name))
        check(
            isinstance(self.gate_prob, float | int) and 0.0 < self.gate_prob < 1.0,
            "gate_prob", self.gate_prob, "must be a probability in (0, 1)",
        )
        for name in ("max_consecutive_rejections", "buffer_len", "max_tracks"):
            value = getattr(self, name)
            check(isinstance(value, int) and not isinstance(value, bool) and value >= 1,
                  name, value, "must be an integer >= 1")
        check(self.dead_timeout_s > self.stale_timeout_s, "dead_timeout_s",
              self.dead_timeout_s, "must be greater than stale_timeout_s")

    @cached_property
    def gate_threshold(self) -> float:
        """The ``gate_prob`` quantile of chi-square with 2 degrees of freedom:
        -2 ln(1 - p), the inverse of its CDF 1 - exp(-x / 2)."""
        return float(-2.0 * math.log1p(-self.gate_prob))

    def motion(self) -> MotionModel:
        """The configured motion model."""
        if self.motion_model == "singer":
            return Singer(self.singer_tau_s, self.singer_sigma_acc_m_s2)
        return ConstantAcceleration(self.jerk_psd_m2_s5)


class InvalidFixError(ProtocolError):
    """A fix that must not enter a filter: non-finite, wrong shape or bad accuracy."""


class FixStatus(StrEnum):
    """What one call of ``update`` did with a fix."""

    CREATED = "created"  # first fix of a track
    ACCEPTED = "accepted"  # passed the gate and updated the filter
    REJECTED_OUTLIER = "rejected_outlier"  # failed the gate; state unchanged
    REINITIALISED = "reinitialised"  # restarted the track (rejection run or long gap)
    DUPLICATE = "duplicate"  # stamp already processed; nothing changed
    OUT_OF_ORDER_DROPPED = "out_of_order_dropped"  # older than the buffer; nothing changed
    REPROCESSED = "reprocessed"  # late fix inserted in order and later fixes replayed
    INVALID = "invalid"  # malformed fix; nothing changed


class TrackState(StrEnum):
    LIVE = "live"
    STALE = "stale"
    DEAD = "dead"


@dataclass(frozen=True, eq=False)
class Fix:
    """A validated GPS fix: z (Eq. 23) and R (Eq. 25), with the measured height if any."""

    stamp_s: float
    z_m: np.ndarray  # (2,) east, north
    R_m2: np.ndarray  # (2, 2)
    alt_m: float | None


@dataclass(frozen=True, eq=False)
class FilterState:
    """A posterior: the mean x (6,) and covariance P (6, 6) at ``stamp_s`` (read-only)."""

    stamp_s: float
    x: np.ndarray
    P: np.ndarray
    alt_m: float = 0.0

    def __post_init__(self) -> None:
        self.x.flags.writeable = False
        self.P.flags.writeable = False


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


@dataclass(frozen=True)
class UpdateResult:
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
        return self.outcome in (FixStatus.CREATED, FixStatus.ACCEPTED, FixStatus.REINITIALISED)


@dataclass(frozen=True, eq=False)
class StepResult:
    """The pure filter step's output: the new posterior and the gate's verdict.

    ``rejected`` is the run of fixes rejected in a row since the last one that entered
    the filter, oldest first.
    """

    state: FilterState
    outcome: FixStatus
    nis: float
    rejected: tuple[Fix, ...] = ()
    reason: str = ""

    @property
    def consecutive_rejections(self) -> int:
        return len(self.rejected)


@dataclass(frozen=True)
class TrackStatus:
    vehicle_id: str
    state: TrackState
    last_fix_s: float  # stamp of the last fix that entered the filter
    last_received_s: float  # newest stamp of any valid fix
    age_s: float  # now_s - last_fix_s
    consecutive_rejections: int
    counters: TrackCounters


@dataclass(frozen=True, eq=False)
class Prediction:
    """Predicted positions of every held track at ``times_s``.

    ``pos_enu_m`` (V, T, 2) and ``cov_m2`` (V, T, 2, 2) are H x and H P H' propagated
    from each track's last posterior; ``alt_m`` (V,) is the last measured height.
    """

    vehicle_ids: tuple[str, ...]
    times_s: np.ndarray
    pos_enu_m: np.ndarray
    cov_m2: np.ndarray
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


def measurement_covariance(
    accuracy_m: float | Sequence[float] | np.ndarray | None, default_sigma_m: float
) -> np.ndarray:
    """R = diag(sigma_x^2, sigma_y^2) (Eq. 25) from a 1-sigma accuracy.

    ``accuracy_m`` is None (use ``default_sigma_m`` on both axes), one number (both
    axes) or (sigma_x, sigma_y). Raises `InvalidFixError` naming ``accuracy_m``.
    """
    if accuracy_m is None or type(accuracy_m) is float:  # the common case, without numpy's
        s = default_sigma_m if accuracy_m is None else accuracy_m  # array handling
        if math.isfinite(s) and s > 0:
            R = np.zeros((2, 2))
            R[0, 0] = R[1, 1] = s * s
            return R
    if accuracy_m is None:
        sigma = np.array([default_sigma_m, default_sigma_m], dtype=float)
    else:
        try:
            sigma = np.asarray(accuracy_m, dtype=float)
        except (TypeError, ValueError) as exc:
            raise InvalidFixError("accuracy_m", f"is not numeric (got "
                                  f"{fmt_value(accuracy_m)})") from exc
        if sigma.ndim == 0:
            sigma = np.array([sigma, sigma])
        if sigma.shape != (2,):
            raise InvalidFixError("accuracy_m", "must be one sigma or (sigma_x, sigma_y) "
                                  f"(got shape {sigma.shape})")
    if not (np.all(np.isfinite(sigma)) and np.all(sigma > 0)):
        raise InvalidFixError("accuracy_m", f"must be finite and > 0 (got "
                              f"{fmt_value(sigma.tolist())})")
    return np.diag(sigma**2)


def validate_fix(
    stamp_s: float,
    pos_enu_m: Sequence[float] | np.ndarray,
    accuracy_m: float | Sequence[float] | np.ndarray | None,
    default_sigma_m: float,
) -> Fix:
    """Check a raw fix and build its z and R; raises `InvalidFixError` naming the field."""
    if type(stamp_s) is float and type(pos_enu_m) is tuple and len(pos_enu_m) == 3 and \
            all(type(v) is float and math.isfinite(v) for v in pos_enu_m) and \
            math.isfinite(stamp_s):
        # The common case (three floats from a decoded fix), without numpy's array handling.
        R = measurement_covariance(accuracy_m, default_sigma_m)
        z = np.array(pos_enu_m[:2])
        z.flags.writeable = False
        R.flags.writeable = False
        return Fix(stamp_s, z, R, pos_enu_m[2])
    try:
        stamp = float(stamp_s)
    except (TypeError, ValueError) as exc:
        raise InvalidFixError("stamp_s", f"is not a number (got {fmt_value(stamp_s)})") from exc
    if not math.isfinite(stamp):
        raise InvalidFixError("stamp_s", f"must be finite (got {stamp!r})")
    try:
        pos = np.asarray(pos_enu_m, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidFixError("pos_enu_m", f"is not numeric (got {fmt_value(pos_enu_m)})") from exc
    if pos.shape not in ((2,), (3,)):
        raise InvalidFixError("pos_enu_m", f"must have shape (2,) or (3,) (got {pos.shape})")
    bad = np.flatnonzero(~np.isfinite(pos))
    if bad.size:
        i = int(bad[0])
        raise InvalidFixError(f"pos_enu_m[{i}]", f"must be finite (got {float(pos[i])!r})")
    R = measurement_covariance(accuracy_m, default_sigma_m)
    z = pos[:2].copy()
    z.flags.writeable = False
    R.flags.writeable = False
    return Fix(stamp, z, R, float(pos[2]) if pos.shape == (3,) else None)


def initial_state(fix: Fix, params: TrackerParams, alt_m: float = 0.0) -> FilterState:
    """x = (z_x, 0, 0, z_y, 0, 0), P = diag(sigma_x^2, sv^2, sa^2, sigma_y^2, sv^2, sa^2)."""
    x = np.zeros(STATE_DIM)
    x[_POS] = fix.z_m
    sv2 = params.init_vel_sigma_m_s**2
    sa2 = params.init_acc_sigma_m_s2**2
    P = np.diag([fix.R_m2[0, 0], sv2, sa2, fix.R_m2[1, 1], sv2, sa2])
    return FilterState(fix.stamp_s, x, P, alt_m if fix.alt_m is None else fix.alt_m)


def propagate(state: FilterState, model: MotionModel, t_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The prior at ``t_s``: x = F(dt) x, P = F(dt) P F(dt)' + Q(dt) (Eq. 22).

    Times before the posterior's stamp give the posterior itself (dt is clipped to 0):
    the tracker does not retrodict.
    """
    dt = max(0.0, float(t_s) - state.stamp_s)
    if dt == 0.0:
        return np.array(state.x), np.array(state.P)
    return kf_predict(state.x, state.P, *_transition_and_noise(model, dt))


@lru_cache(maxsize=256)
def _transition_and_noise(model: MotionModel, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """F(dt) and Q(dt), read-only: fixes at a steady GPS rate share them."""
    F, Q = model.transition(dt_s), model.process_noise(dt_s)
    F.flags.writeable = False
    Q.flags.writeable = False
    return F, Q


def predict_positions(
    states: Sequence[FilterState], model: MotionModel, times_s: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """H x and H P H' of each posterior's prior at each time: (V, T, 2) and (V, T, 2, 2).

    The prior of posterior v at time t is `propagate`'s, x = F x and P = F P F' + Q with
    dt = t - stamp_v clipped at 0 (Eq. 22), for all (v, t) pairs as stacked products;
    each distinct dt takes its F(dt) and Q(dt) once (tracks last fixed at the same
    stamp share them). At dt = 0, F = I and Q = 0 give back the posterior exactly.
    """
    times = np.asarray(times_s, dtype=float)
    n_v, n_t = len(states), times.size
    if n_v == 0 or n_t == 0:
        return np.empty((n_v, n_t, 2)), np.empty((n_v, n_t, 2, 2))
    stamps = np.array([state.stamp_s for state in states])
    dt = np.maximum(0.0, times[None, :] - stamps[:, None])
    dts, which = np.unique(dt.ravel(), return_inverse=True)
    which = which.reshape(n_v, n_t)
    F_Q = [_transition_and_noise(model, float(d)) for d in dts]
    F = np.stack([f for f, _ in F_Q])[which]  # (V, T, 6, 6)
    Q = np.stack([q for _, q in F_Q])[which]
    x = np.stack([state.x for state in states])[:, None, :, None]  # (V, 1, 6, 1)
    P = np.stack([state.P for state in states])[:, None]  # (V, 1, 6, 6)
    x_prior = (F @ x)[..., 0]  # x = F x
    P_prior = F @ P @ np.swapaxes(F, -1, -2) + Q  # P = F P F' + Q
    return x_prior[..., _POS], P_prior[..., _POS[:, None], _POS]


def innovation(x: np.ndarray, P: np.ndarray, fix: Fix) -> tuple[np.ndarray, np.ndarray, float]:
    """y = z - H x (Eq. 23-24), S = H P H' + R (Eq. 25), NIS = y' S^-1 y."""
    y = fix.z_m - H @ x
    S = H @ P @ H.T + fix.R_m2
    nis = float(y @ np.linalg.solve(S, y))
    return y, S, nis


def kalman_update(state: FilterState, fix: Fix, model: MotionModel) -> FilterState:
    """Predict to the fix and update with it, ungated (filterpy, Joseph form)."""
    x_prior, P_prior = propagate(state, model, fix.stamp_s)
    posterior, _ = _correct(state, x_prior, P_prior, fix)
    if posterior is None:  # a singular S (never with R > 0): keep the prior's state
        return FilterState(fix.stamp_s, x_prior, P_prior, state.alt_m)
    return posterior


def _correct(state: FilterState, x_prior: np.ndarray, P_prior: np.ndarray,
             fix: Fix, gate: float = math.inf) -> tuple[FilterState | None, float]:
    """The posterior at the fix from the prior there (filterpy's update, Joseph form,
    symmetrised) and the NIS; None instead of the posterior if NIS > ``gate``."""
    x, P, nis = gated_update(x_prior, P_prior, fix.z_m, fix.R_m2, H, gate)
    if x is None:
        return None, nis
    alt_m = state.alt_m if fix.alt_m is None else fix.alt_m
    return FilterState(fix.stamp_s, x, P, alt_m), nis


def filter_step(
    state: FilterState | None,
    fix: Fix,
    rejected: tuple[Fix, ...],
    params: TrackerParams,
    model: MotionModel,
) -> StepResult:
    """One in-order fix through the filter: create, gate, update or re-initialise.

    ``rejected`` is the run of fixes rejected in a row before this one.
    """
    if state is None:
        return StepResult(initial_state(fix, params), FixStatus.CREATED, math.nan)
    if fix.stamp_s - state.stamp_s > params.reinit_gap_s:
        return StepResult(initial_state(fix, params, state.alt_m), FixStatus.REINITIALISED,
                          math.nan, reason="gap")
    x_prior, P_prior = propagate(state, model, fix.stamp_s)
    posterior, nis = _correct(state, x_prior, P_prior, fix, params.gate_threshold)
    if posterior is None:
        run = (*rejected, fix)
        if len(run) < params.max_consecutive_rejections:
            # The posterior stays where it was: predicting it again later is exact.
            return StepResult(state, FixStatus.REJECTED_OUTLIER, nis, run)
        restarted = initial_state(run[0], params, state.alt_m)
        for later in run[1:]:
            restarted = kalman_update(restarted, later, model)
        return StepResult(restarted, FixStatus.REINITIALISED, nis, reason="rejections")
    return StepResult(posterior, FixStatus.ACCEPTED, nis)


@dataclass(frozen=True, eq=False)
class _Entry:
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
        stamps = [entry.fix.stamp_s for entry in self._history]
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
        later = self._history[k:]
        if later:
            before, rejected = later[0].before, later[0].before_rejected
        else:
            before = self.state
            rejected = self._history[-1].step.rejected if self._history else ()
        entry = self._run(fix, before, rejected)
        self._count(entry.step.outcome, +1)
        entries = [*self._history[:k], entry]
        for old in later:
            prev = entries[-1].step
            replayed = self._run(old.fix, prev.state, prev.rejected)
            self._count(old.step.outcome, -1)
            self._count(replayed.step.outcome, +1)
            entries.append(replayed)
        while len(entries) > self.params.buffer_len:
            self._evicted_stamp_s = entries.pop(0).fix.stamp_s
        self._history = entries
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

    def predict(self, times_s: Sequence[float] | np.ndarray) -> Prediction:
        """Every held track at ``times_s`` (any times, e.g. now + cumsum of the horizon).

        Tracks are in sorted id order. The filters are not changed.
        """
        times = _check_times(times_s)
        ids = self.vehicle_ids
        tracks = [self._tracks[v] for v in ids]
        pos, cov = predict_positions([t.state for t in tracks], self.model, times)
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
