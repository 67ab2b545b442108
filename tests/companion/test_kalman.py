"""The tracker's compiled Kalman kernels agree with filterpy, their reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.tracking.kalman import gated_update, predict, reference_predict, reference_update
from companion.tracking.measurement import H
from companion.tracking.motion_models import ConstantAcceleration, Singer
from companion.tracking.tracker import TrackerParams


def _random_covariance(rng: np.random.Generator, n: int, scale: float) -> np.ndarray:
    A = rng.normal(size=(n, n)) * scale
    return A @ A.T + 1e-3 * np.eye(n)


@settings(max_examples=200, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), dt=st.floats(1e-3, 30.0),
       model=st.sampled_from([ConstantAcceleration(1.0), ConstantAcceleration(0.05),
                              Singer(5.0, 1.0)]))
def test_predict_and_update_agree_with_filterpy(seed, dt, model):
    rng = np.random.default_rng(seed)
    x = rng.normal(size=6) * 100.0
    P = _random_covariance(rng, 6, rng.uniform(0.1, 10.0))
    F, Q = model.transition(dt), model.process_noise(dt)
    x1, P1 = predict(x, P, F, Q)
    rx1, rP1 = reference_predict(x, P, F, Q)
    np.testing.assert_allclose(x1, rx1, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(P1, rP1, rtol=1e-12, atol=1e-9)
    sigma = rng.uniform(0.5, 10.0, size=2)
    R = np.diag(sigma**2)
    z = H @ x1 + rng.normal(size=2) * sigma * rng.uniform(0.1, 5.0)
    x2, P2, nis = gated_update(x1, P1, z, R, H)
    rx2, rP2 = reference_update(rx1, rP1, z, R, H)
    np.testing.assert_allclose(x2, rx2, rtol=1e-10, atol=1e-8)
    np.testing.assert_allclose(P2, rP2, rtol=1e-9, atol=1e-9)
    assert np.array_equal(P2, P2.T)
    y = z - H @ rx1
    S = H @ rP1 @ H.T + R
    assert nis == pytest.approx(float(y @ np.linalg.solve(S, y)), rel=1e-9)


def test_the_gate_decides_and_leaves_nothing_behind():
    x, P = np.zeros(6), np.eye(6)
    R = np.eye(2)
    far = np.array([100.0, 0.0])
    x2, P2, nis = gated_update(x, P, far, R, H, gate=9.21)
    assert x2 is None and P2 is None and nis == pytest.approx(100.0**2 / 2.0)
    x3, _, nis3 = gated_update(x, P, np.array([1.0, 1.0]), R, H, gate=9.21)
    assert x3 is not None and nis3 == pytest.approx(1.0)


def test_a_singular_innovation_is_gated_out():
    x2, _, nis = gated_update(np.zeros(6), np.zeros((6, 6)), np.zeros(2), np.zeros((2, 2)), H)
    assert x2 is None and nis == math.inf


@pytest.mark.parametrize("p", [0.5, 0.9, 0.99, 0.999, 1 - 1e-9])
def test_the_gate_threshold_is_the_chi_square_quantile(p):
    from scipy.stats import chi2

    assert TrackerParams(gate_prob=p).gate_threshold == pytest.approx(chi2.ppf(p, 2), rel=1e-9)
