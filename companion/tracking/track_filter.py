"""One track's Kalman filter as pure functions: predict, gate, update and re-initialise
(Sec. 4.2.2, Eqs. 22-25).

Theory of operation
-------------------
A posterior is the mean x and covariance P of the 6-state x = (x, vx, ax, y, vy, ay) of
Eq. 22, propagated with the exact F(dt), Q(dt) of `companion.tracking.motion_models`
(constant acceleration driven by white jerk, or Singer), so fixes may come at any
interval and predictions may be asked at any times. A fix brings z and R (Eqs. 23-25,
`companion.tracking.measurement`). The filter steps are filterpy's ``predict``
(x = F x, P = F P F' + Q) and ``update`` (Joseph form), run as the compiled kernels of
`companion.tracking.kalman` (filterpy's own functions are their reference, checked
against them in the tests). Predictions at the horizon times (`predict_positions`)
apply the same x = F x, P = F P F' + Q to every (track, time) pair at once, as stacked
matrix products.

Around the filter (`filter_step`):

* **Gate.** The innovation y = z - H x^- and S = H P^- H' + R give the normalised
  innovation squared NIS = y' S^-1 y, chi-square with 2 degrees of freedom for a
  consistent filter. A fix with NIS above the ``gate_prob`` quantile
  (`TrackerParams.gate_threshold`) is rejected and leaves the state untouched.
* **Re-initialisation.** When a fix follows the last one that entered the filter by
  more than ``reinit_gap_s`` (the prediction is then worth less than the prior), the
  track restarts from it: x = (z, 0, 0), P = diag(R, init sigmas). After
  ``max_consecutive_rejections`` rejections in a row the vehicle is truly elsewhere (or
  the filter has lost it): the track restarts from the first fix of the rejected run
  and takes in the rest of the run ungated, so the new track already carries the
  velocity those fixes show instead of the zero-velocity prior.

Ground vehicles' height is not filtered: a posterior keeps the last measured z (0 until
a 3-D fix arrives) for the 3-D link model.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from enum import StrEnum
from functools import lru_cache

import msgspec
import numpy as np

from companion.tracking.kalman import gated_update, predict_gated_update
from companion.tracking.kalman import predict as kf_predict
from companion.tracking.measurement import Fix, H
from companion.tracking.motion_models import POS_INDEX, STATE_DIM, MotionModel
from companion.tracking.params import TrackerParams

__all__ = [
    "FixStatus",
    "FilterState",
    "StepResult",
    "initial_state",
    "propagate",
    "predict_positions",
    "innovation",
    "kalman_update",
    "filter_step",
]

_POS = np.array(POS_INDEX)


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


class FilterState(msgspec.Struct, frozen=True, eq=False):
    """A posterior: the mean x (6,) and covariance P (6, 6) at ``stamp_s`` (read-only;
    a frozen Struct, as `companion.tracking.measurement.Fix` says why)."""

    stamp_s: float
    x: np.ndarray
    P: np.ndarray
    alt_m: float = 0.0

    def __post_init__(self) -> None:
        self.x.setflags(write=False)  # setflags: half the cost of .flags.writeable
        self.P.setflags(write=False)


class StepResult(msgspec.Struct, frozen=True, eq=False):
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
    states: Sequence[FilterState], model: MotionModel, times_s: np.ndarray,
    covariance: bool = True,
) -> tuple[np.ndarray, np.ndarray | None]:
    """H x and H P H' of each posterior's prior at each time: (V, T, 2) and (V, T, 2, 2);
    None for the second with ``covariance=False`` (the planner needs positions only).

    The prior of posterior v at time t is `propagate`'s, x = F x and P = F P F' + Q with
    dt = t - stamp_v clipped at 0 (Eq. 22), for all (v, t) pairs as stacked products;
    each distinct dt takes its F(dt) and Q(dt) once (tracks last fixed at the same
    stamp share them). At dt = 0, F = I and Q = 0 give back the posterior exactly.
    """
    times = np.asarray(times_s, dtype=float)
    n_v, n_t = len(states), times.size
    if n_v == 0 or n_t == 0:
        return np.empty((n_v, n_t, 2)), np.empty((n_v, n_t, 2, 2)) if covariance else None
    stamps = np.array([state.stamp_s for state in states])
    dt = np.maximum(0.0, times[None, :] - stamps[:, None])
    # Distinct dt in first-seen order: a dict, at half np.unique's cost for a plan's few
    # dozen values (the lookup, not the order, decides each F).
    index: dict[float, int] = {}
    which = np.array([index.setdefault(d, len(index)) for d in dt.ravel().tolist()],
                     dtype=np.intp).reshape(n_v, n_t)
    F_Q = [_transition_and_noise(model, d) for d in index]
    F = np.stack([f for f, _ in F_Q])[which]  # (V, T, 6, 6)
    x = np.stack([state.x for state in states])[:, None, :, None]  # (V, 1, 6, 1)
    x_prior = (F @ x)[..., 0]  # x = F x
    if not covariance:
        return x_prior[..., _POS], None
    Q = np.stack([q for _, q in F_Q])[which]
    P = np.stack([state.P for state in states])[:, None]  # (V, 1, 6, 6)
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
    posterior, _ = _predict_and_correct(state, fix, model)
    if posterior is None:  # a singular S (never with R > 0): keep the prior's state
        x_prior, P_prior = propagate(state, model, fix.stamp_s)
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


def _predict_and_correct(state: FilterState, fix: Fix, model: MotionModel,
                         gate: float = math.inf) -> tuple[FilterState | None, float]:
    """`_correct` of `propagate`'s prior at the fix. A fix after the posterior (every
    fix the filter takes) runs both as one compiled call, which computes the same."""
    dt_s = fix.stamp_s - state.stamp_s
    if not dt_s > 0.0:  # propagate's prior is the posterior itself
        return _correct(state, *propagate(state, model, fix.stamp_s), fix, gate)
    x, P, nis = predict_gated_update(state.x, state.P, *_transition_and_noise(model, dt_s),
                                     fix.z_m, fix.R_m2, H, gate)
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
    posterior, nis = _predict_and_correct(state, fix, model, params.gate_threshold)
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
