"""Tests of the ground-vehicle tracker and its motion models (Sec. 4.2.2, Eqs. 22-25).

Oracles: the exact discretisation of each model's SDE (scipy's expm for F, adaptive
quadrature of int F b b' F' for Q), filterpy's Q_continuous_white_noise and its
KalmanFilter object, in-order processing for late fixes, and the chi-square statistics
(NEES, NIS, gate rate) of Monte Carlo runs on truth drawn from the filter's own model.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pytest
from filterpy.common import Q_continuous_white_noise
from filterpy.kalman import KalmanFilter
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad_vec
from scipy.linalg import expm
from scipy.stats import chi2

from companion.tracking.measurement import H, InvalidFixError, measurement_covariance, validate_fix
from companion.tracking.motion_models import (
    ConstantAcceleration,
    Singer,
    ca_axis_noise,
    ca_axis_transition,
    singer_axis_noise,
    singer_axis_transition,
)
from companion.tracking.track import Track, TrackState
from companion.tracking.track_filter import (
    FilterState,
    _transition_and_noise,
    filter_step,
    kalman_update,
    predict_positions,
    propagate,
)
from companion.tracking.tracker import FixStatus, Tracker, TrackerParams
from protocol.errors import ProtocolError

SIGMA_M = 3.0
HORIZON_S = np.cumsum([0.5, 4.5, 5.0, 5.0, 5.0])  # Table 3, 20 s row (PAPER-NOTES)


# --------------------------------------------------------------------------- oracles


def exact_axis(alpha_1_s: float, psd: float, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """F = expm(A dt), Q = int_0^dt expm(A s) b psd b' expm(A s)' ds, one axis."""
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [0.0, 0.0, -alpha_1_s]])
    b = np.array([0.0, 0.0, 1.0])

    def integrand(s: float) -> np.ndarray:
        g = expm(A * s) @ b
        return psd * np.outer(g, g)

    Q, _ = quad_vec(integrand, 0.0, dt_s, epsabs=0.0, epsrel=1e-13)
    return expm(A * dt_s), Q


def simulate_truth(model, stamps_s: np.ndarray, x0: np.ndarray, rng) -> np.ndarray:
    """x_{k+1} = F x_k + eta_k, eta_k ~ N(0, Q) (Eq. 22), at the given stamps."""
    xs = np.empty((stamps_s.size, 6))
    xs[0] = x0
    for k in range(1, stamps_s.size):
        dt = stamps_s[k] - stamps_s[k - 1]
        L = np.linalg.cholesky(model.process_noise(dt))
        xs[k] = model.transition(dt) @ xs[k - 1] + L @ rng.standard_normal(6)
    return xs


def prior_draw(params: TrackerParams, rng) -> np.ndarray:
    """A truth start consistent with the tracker's prior about the first fix."""
    sv, sa = params.init_vel_sigma_m_s, params.init_acc_sigma_m_s2
    return np.array([0.0, sv, sa, 0.0, sv, sa]) * np.array(
        [0.0, *rng.standard_normal(2), 0.0, *rng.standard_normal(2)]
    )


def stamps_irregular(rng, n: int) -> np.ndarray:
    """GPS stamps about 2 Hz with jitter, so every step has its own dt."""
    return np.concatenate([[0.0], np.cumsum(rng.uniform(0.3, 0.7, n - 1))])


def nees(x: np.ndarray, P: np.ndarray, x_true: np.ndarray) -> float:
    e = x - x_true
    return float(e @ np.linalg.solve(P, e))


def assert_state_identical(a, b) -> None:
    assert a.stamp_s == b.stamp_s
    assert np.array_equal(a.x, b.x)
    assert np.array_equal(a.P, b.P)
    assert a.alt_m == b.alt_m


def settled_track(rng, params: TrackerParams, n: int = 20):
    """A track fed n clean fixes of a simulated CA vehicle; returns it and the truth."""
    model = params.motion()
    stamps = stamps_irregular(rng, n + 1)
    truth = simulate_truth(model, stamps, prior_draw(params, rng), rng)
    track = Track("car", params)
    for k in range(n):
        track.update(stamps[k], truth[k, [0, 3]] + SIGMA_M * rng.standard_normal(2), SIGMA_M)
    return track, stamps, truth


# ------------------------------------------------------------------- motion models


@pytest.mark.parametrize("dt_s", [1e-3, 0.5, 1.0, 4.5, 20.0])
def test_ca_matches_filterpy_white_noise_jerk(dt_s: float) -> None:
    q = 1.7
    model = ConstantAcceleration(q)
    expected = Q_continuous_white_noise(dim=3, dt=dt_s, spectral_density=q, block_size=2)
    np.testing.assert_allclose(model.process_noise(dt_s), expected, rtol=1e-14, atol=0)
    F = model.transition(dt_s)
    np.testing.assert_array_equal(F[:3, :3], [[1, dt_s, dt_s**2 / 2], [0, 1, dt_s], [0, 0, 1]])
    np.testing.assert_array_equal(F[3:, 3:], F[:3, :3])
    assert not F[:3, 3:].any() and not F[3:, :3].any()


@settings(max_examples=30, deadline=None)
@given(dt_s=st.floats(1e-3, 60.0), q=st.floats(0.01, 10.0))
def test_ca_is_the_exact_discretisation(dt_s: float, q: float) -> None:
    F, Q = exact_axis(0.0, q, dt_s)
    np.testing.assert_allclose(ca_axis_transition(dt_s), F, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(ca_axis_noise(dt_s, q), Q, rtol=1e-10, atol=0)


@settings(max_examples=60, deadline=None)
@given(dt_s=st.floats(1e-3, 60.0), tau_s=st.floats(0.2, 1e4), sigma=st.floats(0.1, 5.0))
def test_singer_is_the_exact_discretisation(dt_s: float, tau_s: float, sigma: float) -> None:
    alpha = 1.0 / tau_s
    F, Q = exact_axis(alpha, 2.0 * alpha * sigma**2, dt_s)
    iu = np.triu_indices(3)
    np.testing.assert_allclose(singer_axis_transition(dt_s, alpha)[iu], F[iu], rtol=1e-11,
                               atol=1e-14)
    np.testing.assert_allclose(singer_axis_noise(dt_s, alpha, sigma), Q, rtol=1e-9, atol=0)


@pytest.mark.parametrize("u", [1e-6, 0.3, 0.999999, 1.0, 1.000001, 3.0])
def test_singer_series_and_closed_form_agree_at_the_switch(u: float) -> None:
    alpha, sigma = 0.2, 1.3
    F, Q = exact_axis(alpha, 2.0 * alpha * sigma**2, u / alpha)
    np.testing.assert_allclose(singer_axis_noise(u / alpha, alpha, sigma), Q, rtol=1e-12)
    np.testing.assert_allclose(singer_axis_transition(u / alpha, alpha)[0, 2], F[0, 2],
                               rtol=1e-13)


def test_singer_tends_to_ca_as_the_time_constant_grows() -> None:
    q = 1.0
    tau_s = 1e7
    sigma = math.sqrt(q * tau_s / 2.0)  # 2 alpha sigma^2 = q
    singer, ca = Singer(tau_s, sigma), ConstantAcceleration(q)
    for dt_s in (0.5, 5.0, 20.0):
        np.testing.assert_allclose(singer.transition(dt_s), ca.transition(dt_s), rtol=1e-5,
                                   atol=1e-12)
        np.testing.assert_allclose(singer.process_noise(dt_s), ca.process_noise(dt_s),
                                   rtol=1e-5, atol=1e-12)


MODELS = [ConstantAcceleration(1.0), Singer(5.0, 1.0), Singer(0.5, 3.0)]


@pytest.mark.parametrize("model", MODELS, ids=["ca", "singer5", "singer0.5"])
@settings(max_examples=40, deadline=None)
@given(a_s=st.floats(0.0, 15.0), b_s=st.floats(0.0, 15.0))
def test_propagation_composes_over_split_intervals(model, a_s: float, b_s: float) -> None:
    # F(a+b) = F(b) F(a);  Q(a+b) = F(b) Q(a) F(b)' + Q(b)
    Fa, Fb, Fab = model.transition(a_s), model.transition(b_s), model.transition(a_s + b_s)
    Qa, Qb, Qab = model.process_noise(a_s), model.process_noise(b_s), model.process_noise(
        a_s + b_s)
    np.testing.assert_allclose(Fb @ Fa, Fab, rtol=1e-11, atol=1e-11)
    np.testing.assert_allclose(Fb @ Qa @ Fb.T + Qb, Qab, rtol=1e-9, atol=1e-12 * Qab.max())


@pytest.mark.parametrize("model", MODELS, ids=["ca", "singer5", "singer0.5"])
def test_process_noise_is_symmetric_positive_definite(model) -> None:
    np.testing.assert_array_equal(model.transition(0.0), np.eye(6))
    np.testing.assert_array_equal(model.process_noise(0.0), np.zeros((6, 6)))
    for dt_s in (1e-2, 0.5, 5.0, 20.0, 300.0):
        Q = model.process_noise(dt_s)
        np.testing.assert_array_equal(Q, Q.T)
        np.linalg.cholesky(Q)  # raises unless positive definite


@pytest.mark.parametrize("dt_s", [-0.1, math.nan, math.inf])
def test_bad_interval_is_rejected(dt_s: float) -> None:
    with pytest.raises(ProtocolError, match="dt_s"):
        ConstantAcceleration(1.0).transition(dt_s)
    with pytest.raises(ProtocolError, match="dt_s"):
        Singer(5.0, 1.0).process_noise(dt_s)


# ------------------------------------------------------------------------ parameters


@pytest.mark.parametrize(
    ("name", "value"),
    [
        ("motion_model", "cv"),
        ("jerk_psd_m2_s5", 0.0),
        ("jerk_psd_m2_s5", math.nan),
        ("jerk_psd_m2_s5", "1"),
        ("singer_tau_s", -1.0),
        ("singer_sigma_acc_m_s2", math.inf),
        ("default_sigma_m", 0.0),
        ("gate_prob", 1.0),
        ("gate_prob", 0.0),
        ("gate_prob", math.nan),
        ("max_consecutive_rejections", 0),
        ("max_consecutive_rejections", 2.5),
        ("buffer_len", 0),
        ("buffer_len", True),
        ("reinit_gap_s", 0.0),
        ("stale_timeout_s", -3.0),
        ("dead_timeout_s", 2.0),  # not above stale_timeout_s
        ("init_vel_sigma_m_s", 0.0),
        ("init_acc_sigma_m_s2", math.nan),
    ],
)
def test_invalid_parameters_are_rejected_naming_the_field(name: str, value: object) -> None:
    with pytest.raises(ProtocolError, match=name) as info:
        TrackerParams(**{name: value})
    assert info.value.path == name
    assert isinstance(info.value, ValueError)


def test_default_parameters_and_gate_threshold() -> None:
    params = TrackerParams()
    assert params.motion_model == "ca" and params.default_sigma_m == 3.0
    assert params.gate_threshold == pytest.approx(chi2.ppf(0.99, 2), rel=1e-12)
    assert params.gate_threshold == pytest.approx(-2.0 * math.log(0.01), rel=1e-12)
    assert isinstance(params.motion(), ConstantAcceleration)
    assert isinstance(TrackerParams(motion_model="singer").motion(), Singer)


# --------------------------------------------------------------- measurement (Eq. 25)


def test_measurement_covariance_from_stated_accuracy() -> None:
    np.testing.assert_array_equal(measurement_covariance(None, 3.0), np.diag([9.0, 9.0]))
    np.testing.assert_array_equal(measurement_covariance(2.0, 3.0), np.diag([4.0, 4.0]))
    np.testing.assert_array_equal(measurement_covariance((1.5, 4.0), 3.0),
                                  np.diag([2.25, 16.0]))
    np.testing.assert_array_equal(H, [[1, 0, 0, 0, 0, 0], [0, 0, 0, 1, 0, 0]])  # Eq. 24


@pytest.mark.parametrize(
    ("stamp_s", "pos", "accuracy", "field"),
    [
        (math.nan, [0.0, 0.0], None, "stamp_s"),
        (math.inf, [0.0, 0.0], None, "stamp_s"),
        ("soon", [0.0, 0.0], None, "stamp_s"),
        (1.0, [math.nan, 0.0], None, r"pos_enu_m\[0\]"),
        (1.0, [0.0, math.inf], None, r"pos_enu_m\[1\]"),
        (1.0, [0.0, 0.0, -math.inf], None, r"pos_enu_m\[2\]"),
        (1.0, [0.0], None, "pos_enu_m"),
        (1.0, [0.0, 1.0, 2.0, 3.0], None, "pos_enu_m"),
        (1.0, [[0.0, 1.0]], None, "pos_enu_m"),
        (1.0, ["a", "b"], None, "pos_enu_m"),
        (1.0, [0.0, 0.0], 0.0, "accuracy_m"),
        (1.0, [0.0, 0.0], -1.0, "accuracy_m"),
        (1.0, [0.0, 0.0], math.nan, "accuracy_m"),
        (1.0, [0.0, 0.0], (1.0, math.inf), "accuracy_m"),
        (1.0, [0.0, 0.0], (1.0, 2.0, 3.0), "accuracy_m"),
        (1.0, [0.0, 0.0], "good", "accuracy_m"),
    ],
)
def test_invalid_fix_never_enters_the_filter(stamp_s, pos, accuracy, field) -> None:
    with pytest.raises(InvalidFixError, match=field):
        validate_fix(stamp_s, pos, accuracy, 3.0)

    tracker = Tracker()
    result = tracker.update("car", stamp_s, pos, accuracy)
    assert result.status is FixStatus.INVALID and not result.accepted
    assert "car" not in tracker and tracker.counters.invalid == 1

    tracker.update("car", 0.5, [10.0, 20.0])
    before = tracker.track("car").state
    result = tracker.update("car", stamp_s, pos, accuracy)
    assert result.status is FixStatus.INVALID
    assert re.match(field, result.reason), result.reason
    assert tracker.track("car").state is before
    assert tracker.counters.invalid == 2 and tracker.counters.fixes == 1


def test_invalid_vehicle_id() -> None:
    tracker = Tracker()
    for vehicle_id in ("", None, 7):
        result = tracker.update(vehicle_id, 1.0, [0.0, 0.0])
        assert result.status is FixStatus.INVALID and "vehicle_id" in result.reason
    assert len(tracker) == 0 and tracker.counters.invalid == 3


# ------------------------------------------------------- consistency (Monte Carlo)


def monte_carlo(params: TrackerParams, runs: int, steps: int, seed: int) -> dict:
    """Run the tracker on truth drawn from its own model; collect NEES, NIS, verdicts."""
    rng = np.random.default_rng(seed)
    model = params.motion()
    nees_values, outcomes, horizon_nis = [], [], []
    for _ in range(runs):
        stamps = stamps_irregular(rng, steps)
        truth = simulate_truth(model, stamps, prior_draw(params, rng), rng)
        tracker = Tracker(params)
        for k in range(steps):
            z = truth[k, [0, 3]] + SIGMA_M * rng.standard_normal(2)
            result = tracker.update("car", stamps[k], z, SIGMA_M if k % 2 else None)
            outcomes.append(result.status)
            if k >= 10:
                x, P = propagate(tracker.track("car").state, model, stamps[k])
                nees_values.append(nees(x, P, truth[k]))
        # Predicted positions at the horizon's unequal times against the truth's own
        # continuation from its last state.
        prediction = tracker.predict(stamps[-1] + HORIZON_S)
        for j, d in enumerate(HORIZON_S):
            L = np.linalg.cholesky(model.process_noise(d))
            future = model.transition(d) @ truth[-1] + L @ rng.standard_normal(6)
            e = prediction.pos_enu_m[0, j] - future[[0, 3]]
            horizon_nis.append(float(e @ np.linalg.solve(prediction.cov_m2[0, j], e)))
    return {"nees": np.array(nees_values), "outcomes": outcomes,
            "horizon_nis": np.array(horizon_nis).reshape(runs, len(HORIZON_S))}


@pytest.fixture(scope="module")
def ca_runs() -> dict:
    return monte_carlo(TrackerParams(), runs=200, steps=100, seed=20240601)


def test_ca_mean_nees_is_the_state_dimension(ca_runs) -> None:
    mean_nees = ca_runs["nees"].mean()
    assert 6.0 * 0.7 <= mean_nees <= 6.0 * 1.3, mean_nees
    # Without the gate the mean is 6 within sampling error; a 99% gate now and then
    # rejects a run of good fixes and re-initialises, which lifts it a little.
    assert abs(mean_nees - 6.0) < 0.5, mean_nees


def test_gate_rejects_about_one_percent_of_clean_fixes(ca_runs) -> None:
    gated = [s for s in ca_runs["outcomes"] if s is not FixStatus.CREATED]
    rejected = sum(s is FixStatus.REJECTED_OUTLIER for s in gated) / len(gated)
    assert 0.005 <= rejected <= 0.03, rejected
    reinits = sum(s is FixStatus.REINITIALISED for s in ca_runs["outcomes"])
    assert reinits <= 0.001 * len(gated), reinits


def test_horizon_predictions_are_consistent(ca_runs) -> None:
    # Position NIS of the prediction at each horizon time: chi-square, 2 DOF.
    for j, mean_nis in enumerate(ca_runs["horizon_nis"].mean(axis=0)):
        assert 2.0 * 0.7 <= mean_nis <= 2.0 * 1.3, (HORIZON_S[j], mean_nis)


def test_singer_mean_nees_is_the_state_dimension() -> None:
    runs = monte_carlo(TrackerParams(motion_model="singer"), runs=60, steps=80, seed=7)
    assert 6.0 * 0.7 <= runs["nees"].mean() <= 6.0 * 1.3, runs["nees"].mean()
    assert 2.0 * 0.7 <= runs["horizon_nis"].mean() <= 2.0 * 1.3


def test_track_agrees_with_filterpy_kalman_filter_object() -> None:
    rng = np.random.default_rng(3)
    params = TrackerParams(gate_prob=1.0 - 1e-12)
    model = params.motion()
    stamps = stamps_irregular(rng, 60)
    truth = simulate_truth(model, stamps, prior_draw(params, rng), rng)
    sigmas = rng.uniform(1.0, 6.0, size=(60, 2))  # sigma_x != sigma_y (Eq. 25)
    track = Track("car", params)
    kf = KalmanFilter(dim_x=6, dim_z=2)
    kf.H = H.copy()
    for k in range(60):
        z = truth[k, [0, 3]] + sigmas[k] * rng.standard_normal(2)
        result = track.update(stamps[k], z, sigmas[k])
        if k == 0:
            kf.x = np.array([z[0], 0, 0, z[1], 0, 0], dtype=float)
            kf.P = np.diag([sigmas[0, 0] ** 2, 100.0, 4.0, sigmas[0, 1] ** 2, 100.0, 4.0])
            continue
        assert result.status is FixStatus.ACCEPTED
        dt = stamps[k] - stamps[k - 1]
        kf.predict(F=model.transition(dt), Q=model.process_noise(dt))
        kf.update(z, R=np.diag(sigmas[k] ** 2))
        np.testing.assert_allclose(track.state.x, kf.x, rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose(track.state.P, kf.P, rtol=1e-9, atol=1e-12)


def test_pure_filter_step_agrees_with_the_track() -> None:
    params = TrackerParams(max_consecutive_rejections=2)
    model = params.motion()
    fixes = fix_stream(np.random.default_rng(21), 40, outlier_prob=0.4)
    track = Track("car", params)
    state, rejected = None, ()
    for stamp_s, z, acc in fixes:
        result = track.update(stamp_s, z, acc)
        step = filter_step(state, validate_fix(stamp_s, z, acc, 3.0), rejected, params, model)
        state, rejected = step.state, step.rejected
        assert result.outcome is step.outcome
        assert_state_identical(track.state, state)
    assert track.counters.outliers > 0 and track.counters.reinits > 0


# ------------------------------------------------------------------------- outliers


def test_a_100_m_outlier_is_rejected_every_time() -> None:
    rng = np.random.default_rng(11)
    params = TrackerParams()
    for _ in range(300):
        track, stamps, truth = settled_track(rng, params, n=20)
        before, rejections = track.state, track.consecutive_rejections
        heading = rng.uniform(0.0, 2.0 * math.pi)
        z = truth[20, [0, 3]] + 100.0 * np.array([math.cos(heading), math.sin(heading)])
        result = track.update(stamps[20], z, SIGMA_M)
        assert result.status is FixStatus.REJECTED_OUTLIER, result
        assert result.nis > params.gate_threshold and not result.accepted
        assert_state_identical(track.state, before)
        assert track.consecutive_rejections == rejections + 1


def test_rejection_run_reinitialises_at_the_new_place() -> None:
    rng = np.random.default_rng(5)
    params = TrackerParams()
    track, stamps, truth = settled_track(rng, params, n=20)
    t0 = stamps[19]
    far = truth[19, [0, 3]] + np.array([500.0, -40.0])
    statuses = [track.update(t0 + 0.5 * (i + 1), far + rng.normal(0, 1, 2)).status
                for i in range(params.max_consecutive_rejections)]
    n = params.max_consecutive_rejections
    assert statuses == [FixStatus.REJECTED_OUTLIER] * (n - 1) + [FixStatus.REINITIALISED]
    # The new track is built from the rejected run: at the new place, nearly at rest.
    state = track.state
    assert state.stamp_s == t0 + 0.5 * n
    assert np.linalg.norm(state.x[[0, 3]] - far) < 3.0
    assert np.linalg.norm(state.x[[1, 4]]) < 3.0
    assert state.P[0, 0] < 9.0 and state.P[1, 1] < 100.0
    assert track.counters.reinits == 1 and track.counters.outliers == n - 1
    assert track.update(t0 + 0.5 * (n + 1), far + [2.0, 0.0]).status is FixStatus.ACCEPTED


def test_long_gap_reinitialises() -> None:
    params = TrackerParams()
    track = Track("car", params)
    for k in range(5):
        track.update(0.5 * k, [5.0 * 0.5 * k, 0.0, 2.0])
    result = track.update(2.0 + params.reinit_gap_s + 0.1, [400.0, 0.0])
    assert result.status is FixStatus.REINITIALISED and result.reason == "gap"
    np.testing.assert_array_equal(track.state.x, [400.0, 0, 0, 0, 0, 0])
    assert track.state.alt_m == 2.0  # the last measured height is kept


# ------------------------------------------------------------ duplicates and order


def fix_stream(rng, n: int, outlier_prob: float = 0.0):
    """(stamp_s, pos, accuracy) of a CA vehicle, with optional 100 m outliers."""
    params = TrackerParams()
    stamps = stamps_irregular(rng, n)
    truth = simulate_truth(params.motion(), stamps, prior_draw(params, rng), rng)
    out = []
    for k in range(n):
        z = truth[k, [0, 3]] + SIGMA_M * rng.standard_normal(2)
        if rng.random() < outlier_prob:
            z = z + 100.0 * rng.choice([-1.0, 1.0], 2)
        out.append((float(stamps[k]), z, float(rng.uniform(2.0, 4.0))))
    return out


def replay(fixes, params: TrackerParams | None = None) -> Track:
    track = Track("car", params)
    for stamp_s, z, acc in fixes:
        track.update(stamp_s, z, acc)
    return track


def test_duplicates_change_nothing() -> None:
    rng = np.random.default_rng(2)
    fixes = fix_stream(rng, 15)
    track = replay(fixes)
    state, counters = track.state, track.counters.copy()
    for stamp_s, z, acc in (fixes[-1], fixes[-3], fixes[-1]):
        for pos in (z, z + 50.0):  # same stamp, same or different position
            result = track.update(stamp_s, pos, acc)
            assert result.status is FixStatus.DUPLICATE and not result.accepted
            assert track.state is state
    assert_state_identical(track.state, replay(fixes).state)
    assert track.counters.duplicates == 6
    assert track.counters.accepted == counters.accepted
    assert track.counters.fixes == counters.fixes + 6


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), copies=st.lists(st.integers(0, 24), max_size=12))
def test_interleaved_duplicates_give_bit_identical_state(seed: int, copies: list[int]) -> None:
    fixes = fix_stream(np.random.default_rng(seed), 25, outlier_prob=0.1)
    params = TrackerParams(buffer_len=30)  # every copy is of a buffered stamp
    track = Track("car", params)
    for k, fix in enumerate(fixes):
        track.update(*fix)
        for i in copies:
            if i <= k:
                assert track.update(*fixes[i]).status is FixStatus.DUPLICATE
    assert_state_identical(track.state, replay(fixes, params).state)


def test_late_fix_within_the_buffer_matches_in_order_processing() -> None:
    rng = np.random.default_rng(8)
    fixes = fix_stream(rng, 30)
    late = 24
    track = replay(fixes[:late] + fixes[late + 1:])
    result = track.update(*fixes[late])
    assert result.status is FixStatus.REPROCESSED and result.replayed == 5
    assert result.outcome is FixStatus.ACCEPTED and result.accepted
    reference = replay(fixes)
    np.testing.assert_allclose(track.state.x, reference.state.x, rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(track.state.P, reference.state.P, rtol=1e-13, atol=1e-12)
    assert track.counters.reprocessed == 1
    assert track.counters.accepted == reference.counters.accepted


def test_late_fix_beyond_the_buffer_is_dropped() -> None:
    rng = np.random.default_rng(9)
    fixes = fix_stream(rng, 30)
    params = TrackerParams()
    track = replay(fixes[:5] + fixes[6:], params)
    state, counters = track.state, track.counters.copy()
    result = track.update(*fixes[5])
    assert result.status is FixStatus.OUT_OF_ORDER_DROPPED and not result.accepted
    assert track.state is state
    assert_state_identical(track.state, replay(fixes[:5] + fixes[6:], params).state)
    assert track.counters.out_of_order_dropped == 1
    assert track.counters.accepted == counters.accepted


def test_late_fix_before_the_first_one_recreates_the_track_in_order() -> None:
    fixes = fix_stream(np.random.default_rng(4), 6)
    track = replay(fixes[1:])
    result = track.update(*fixes[0])
    assert result.status is FixStatus.REPROCESSED and result.outcome is FixStatus.CREATED
    reference = replay(fixes)
    assert_state_identical(track.state, reference.state)
    assert track.counters.created == 1 and track.counters.accepted == 5


@settings(max_examples=60, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    delays=st.lists(st.integers(0, 14), min_size=30, max_size=30),
    buffer_len=st.integers(1, 12),
)
def test_any_arrival_order_equals_in_order_processing_of_the_kept_fixes(
    seed: int, delays: list[int], buffer_len: int
) -> None:
    params = TrackerParams(buffer_len=buffer_len, max_consecutive_rejections=3)
    fixes = fix_stream(np.random.default_rng(seed), 30, outlier_prob=0.15)
    arrival = sorted(range(30), key=lambda i: (i + delays[i], i))
    track = Track("car", params)
    kept = []
    for i in arrival:
        result = track.update(*fixes[i])
        assert result.status is not FixStatus.DUPLICATE
        # The buffer holds the buffer_len newest kept fixes, so a fix is dropped exactly
        # when more than buffer_len newer ones were kept before it arrived.
        newer = sum(j > i for j in kept)
        assert (result.status is FixStatus.OUT_OF_ORDER_DROPPED) == (newer > buffer_len)
        assert (result.status is FixStatus.REPROCESSED) == (0 < newer <= buffer_len)
        if result.status is not FixStatus.OUT_OF_ORDER_DROPPED:
            kept.append(i)
    reference = replay([fixes[i] for i in sorted(kept)], params)
    assert_state_identical(track.state, reference.state)
    for name in ("created", "accepted", "outliers", "reinits"):
        assert getattr(track.counters, name) == getattr(reference.counters, name), name
    assert track.consecutive_rejections == reference.consecutive_rejections


# --------------------------------------------------------------------- prediction


def test_predictions_at_unequal_times_match_direct_propagation() -> None:
    rng = np.random.default_rng(12)
    for motion_model in ("ca", "singer"):
        params = TrackerParams(motion_model=motion_model)
        track, stamps, _ = settled_track(rng, params, n=20)
        state = track.state
        now = stamps[19] + 0.2
        times = now + HORIZON_S
        pos, cov = track.predict(times)
        alpha = 0.0 if motion_model == "ca" else 1.0 / params.singer_tau_s
        psd = params.jerk_psd_m2_s5 if motion_model == "ca" else (
            2.0 * alpha * params.singer_sigma_acc_m_s2**2)
        for j, t in enumerate(times):
            F1, Q1 = exact_axis(alpha, psd, t - state.stamp_s)
            F = np.kron(np.eye(2), F1)
            Q = np.kron(np.eye(2), Q1)
            x = F @ state.x
            P = F @ state.P @ F.T + Q
            np.testing.assert_allclose(pos[j], x[[0, 3]], rtol=1e-10, atol=1e-9)
            np.testing.assert_allclose(cov[j], P[np.ix_([0, 3], [0, 3])], rtol=1e-8)
        # Chaining the unequal steps gives the same as propagating each time directly.
        x, P = state.x, state.P
        model = params.motion()
        t_prev = state.stamp_s
        for j, t in enumerate(times):
            F, Q = model.transition(t - t_prev), model.process_noise(t - t_prev)
            x, P, t_prev = F @ x, F @ P @ F.T + Q, t
            np.testing.assert_allclose(pos[j], x[[0, 3]], rtol=1e-10, atol=1e-9)
            np.testing.assert_allclose(cov[j], P[np.ix_([0, 3], [0, 3])], rtol=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.sampled_from(["ca", "singer"]), st.integers(0, 2**32 - 1), st.integers(1, 5),
       st.integers(1, 7))
def test_batched_predictions_equal_propagate_pair_by_pair(motion_model, seed, n_states,
                                                          n_times) -> None:
    # Posteriors at different stamps, some shared; times before a stamp, at it, after it.
    rng = np.random.default_rng(seed)
    model = TrackerParams(motion_model=motion_model).motion()
    stamps = rng.choice([0.0, 0.5, 1.25, 3.0], size=n_states)
    states = []
    for stamp in stamps:
        A = rng.normal(size=(6, 6)) * rng.uniform(0.1, 20.0)
        states.append(FilterState(float(stamp), rng.normal(size=6) * 100.0,
                                  A @ A.T + 1e-3 * np.eye(6)))
    times = np.sort(rng.uniform(-1.0, 25.0, size=n_times))
    times[0] = stamps[0]
    pos, cov = predict_positions(states, model, times)
    assert pos.shape == (n_states, n_times, 2) and cov.shape == (n_states, n_times, 2, 2)
    for v, state in enumerate(states):
        for j, t in enumerate(times):
            x, P = propagate(state, model, t)
            np.testing.assert_allclose(pos[v, j], x[[0, 3]], rtol=1e-12, atol=1e-9)
            np.testing.assert_allclose(cov[v, j], P[np.ix_([0, 3], [0, 3])], rtol=1e-12,
                                       atol=1e-12)
            if t <= state.stamp_s:  # no retrodiction: the posterior itself, exactly
                assert np.array_equal(pos[v, j], state.x[[0, 3]])
                assert np.array_equal(cov[v, j], state.P[np.ix_([0, 3], [0, 3])])
    empty = predict_positions([], model, times)
    assert empty[0].shape == (0, n_times, 2) and empty[1].shape == (0, n_times, 2, 2)
    only, none = predict_positions(states, model, times, covariance=False)
    assert none is None and np.array_equal(only, pos)  # the same positions, to the bit


def test_shared_transition_and_noise_are_the_models_and_read_only() -> None:
    for params in (TrackerParams(), TrackerParams(motion_model="singer")):
        model = params.motion()
        for dt in (0.5, 0.5, 4.5, 1e-3):
            F, Q = _transition_and_noise(params.motion(), dt)  # an equal model shares them
            assert np.array_equal(F, model.transition(dt))
            assert np.array_equal(Q, model.process_noise(dt))
            assert not F.flags.writeable and not Q.flags.writeable
    with pytest.raises(ProtocolError, match="dt_s"):
        _transition_and_noise(ConstantAcceleration(1.0), -1.0)


def test_accepted_step_is_kalman_update_from_the_gated_prior() -> None:
    params = TrackerParams()
    model = params.motion()
    state, rejected, accepted = None, (), 0
    for stamp_s, z, acc in fix_stream(np.random.default_rng(31), 30):
        fix = validate_fix(stamp_s, z, acc, params.default_sigma_m)
        step = filter_step(state, fix, rejected, params, model)
        if step.outcome is FixStatus.ACCEPTED:
            assert_state_identical(step.state, kalman_update(state, fix, model))
            accepted += 1
        state, rejected = step.state, step.rejected
    assert accepted >= 25


def test_predict_does_not_change_the_filter() -> None:
    fixes = fix_stream(np.random.default_rng(13), 12)
    tracker, twin = Tracker(), Tracker()
    for stamp_s, z, acc in fixes[:10]:
        tracker.update("car", stamp_s, z, acc)
        twin.update("car", stamp_s, z, acc)
    state = tracker.track("car").state
    x, P = state.x.copy(), state.P.copy()
    first = tracker.predict(fixes[9][0] + HORIZON_S)
    again = tracker.predict(fixes[9][0] + HORIZON_S)
    assert tracker.track("car").state is state
    np.testing.assert_array_equal(state.x, x)
    np.testing.assert_array_equal(state.P, P)
    np.testing.assert_array_equal(first.pos_enu_m, again.pos_enu_m)
    for stamp_s, z, acc in fixes[10:]:
        tracker.update("car", stamp_s, z, acc)
        twin.update("car", stamp_s, z, acc)
    assert_state_identical(tracker.track("car").state, twin.track("car").state)


def test_predict_many_vehicles_shapes_and_order() -> None:
    tracker = Tracker()
    assert tracker.predict(HORIZON_S).pos_enu_m.shape == (0, 5, 2)
    for i, vehicle_id in enumerate(("van", "bus", "car")):
        for k in range(4):
            tracker.update(vehicle_id, 0.5 * k, [100.0 * i + 5.0 * 0.5 * k, 10.0 * i, 1.0 + i])
    prediction = tracker.predict(2.0 + HORIZON_S)
    assert prediction.vehicle_ids == ("bus", "car", "van")
    assert prediction.pos_enu_m.shape == (3, 5, 2)
    assert prediction.cov_m2.shape == (3, 5, 2, 2)
    np.testing.assert_array_equal(prediction.alt_m, [2.0, 3.0, 1.0])
    np.testing.assert_array_equal(prediction.last_fix_s, [1.5, 1.5, 1.5])
    by_time = prediction.positions_by_time_m()
    assert by_time.shape == (5, 3, 3)
    np.testing.assert_array_equal(by_time[:, 1, :2], prediction.pos_enu_m[1])
    np.testing.assert_array_equal(by_time[2, :, 2], prediction.alt_m)
    for v in range(3):
        for j in range(5):
            np.linalg.cholesky(prediction.cov_m2[v, j])
        pos, cov = tracker.track(prediction.vehicle_ids[v]).predict(2.0 + HORIZON_S)
        np.testing.assert_array_equal(prediction.pos_enu_m[v], pos)
    # Before the last fix there is no retrodiction: the posterior itself.
    pos, cov = tracker.track("car").predict([0.0, 1.5])
    state = tracker.track("car").state
    np.testing.assert_array_equal(pos, [state.x[[0, 3]]] * 2)
    with pytest.raises(ProtocolError, match="times_s"):
        tracker.predict([[1.0, 2.0]])
    with pytest.raises(ProtocolError, match="times_s"):
        tracker.predict([1.0, math.nan])


def test_height_is_the_last_measured_z() -> None:
    track = Track("car")
    track.update(0.0, [0.0, 0.0])
    assert track.state.alt_m == 0.0
    track.update(0.5, [1.0, 0.0, 4.0])
    track.update(1.0, [2.0, 0.0])
    assert track.state.alt_m == 4.0
    track.update(1.5, [300.0, 0.0, 99.0])  # rejected: its height is not taken
    assert track.state.alt_m == 4.0
    track.update(2.0, [4.0, 0.0, 5.0])
    assert track.state.alt_m == 5.0


# ------------------------------------------------------------------------ ageing


def test_stale_tracks_grow_in_covariance_and_dead_tracks_are_removed() -> None:
    params = TrackerParams()
    tracker = Tracker(params)
    for k in range(10):
        tracker.update("car", 0.5 * k, [5.0 * 0.5 * k, 0.0])
        tracker.update("bus", 0.5 * k, [0.0, 3.0 * 0.5 * k])
    last = 4.5
    tracker.update("bus", last + 10.5, [0.0, 45.0])  # "bus" stays fresh, via a restart

    assert tracker.prune(last + 1.0).stale == ()
    assert tracker.status(last + 1.0)["car"].state is TrackState.LIVE

    pruned = tracker.prune(last + params.stale_timeout_s + 0.5)
    assert pruned.stale == ("car",) and pruned.removed == ()
    status = tracker.status(last + params.stale_timeout_s + 0.5)["car"]
    assert status.state is TrackState.STALE and status.last_fix_s == last
    assert status.age_s == pytest.approx(params.stale_timeout_s + 0.5)
    prediction = tracker.predict(last + np.array([1.0, 3.5, 10.0, 20.0, 29.0]))
    assert list(prediction.stale) == [False, True]
    traces = np.trace(prediction.cov_m2[1], axis1=1, axis2=2)
    assert np.all(np.diff(traces) > 0)
    dets = np.linalg.det(prediction.cov_m2[1])
    assert np.all(np.diff(dets) > 0)

    assert tracker.status(last + params.dead_timeout_s + 1.0)["car"].state is TrackState.DEAD
    assert "car" in tracker  # status() removes nothing
    counted = tracker.counters
    pruned = tracker.prune(last + params.dead_timeout_s + 1.0)
    assert pruned.removed == ("car",) and "car" not in tracker
    assert tracker.tracks_removed == 1
    assert tracker.predict([40.0]).vehicle_ids == ("bus",)
    assert tracker.counters == counted  # a removed track's counts are kept

    result = tracker.update("car", 50.0, [0.0, 0.0])
    assert result.status is FixStatus.CREATED
    assert tracker.counters.created == counted.created + 1


def test_a_fix_clears_the_stale_flag() -> None:
    tracker = Tracker()
    tracker.update("car", 0.0, [0.0, 0.0])
    tracker.prune(5.0)
    assert tracker.track("car").stale
    tracker.update("car", 5.5, [1.0, 0.0])
    assert not tracker.track("car").stale
    with pytest.raises(ProtocolError, match="now_s"):
        tracker.prune(math.nan)
