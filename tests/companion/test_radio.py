"""Link weights, Eqs. 1-8: hand-worked values, the -ln(P_r) oracle, invariants."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.comms import radio as radio_module
from companion.comms.radio import (
    NodeRadios,
    distances_m,
    fan_weights,
    link_constant,
    low_uav_mask,
    pair_weights,
    undirected_weights,
    weight_matrix,
    weight_rows,
)
from protocol.errors import ProtocolError
from protocol.params import RadioParams

TABLE1 = RadioParams()


def two_nodes(d_m, z_m=100.0):
    return np.array([[0.0, 0.0, z_m], [d_m, 0.0, z_m]])


def w01(pos, is_uav=(False, False), inside=0.0, radio=TABLE1, radios=None):
    lb = np.array([[0.0, inside], [inside, 0.0]])
    return weight_matrix(pos, np.array(is_uav), lb, radio, radios)


def test_table1_values_by_hand():
    # sigma^2 gamma / (C P) = 1e-9 * 1 / (1 * 0.01) = 1e-7; W_o = 1e-7 * D^3 (Eqs. 3-4).
    assert w01(two_nodes(100.0))[0, 1] == pytest.approx(0.1, rel=1e-14)
    assert w01(two_nodes(300.0))[0, 1] == pytest.approx(2.7, rel=1e-14)
    assert w01(two_nodes(1000.0))[0, 1] == pytest.approx(100.0, rel=1e-14)


def _oracle_cases():
    # Only where exp(-x) is representable: the -ln(P_r) oracle underflows past ~745.
    for d_m in (1.0, 37.5, 120.0, 250.0, 600.0, 1500.0):
        for alpha, gamma in ((3.0, 1.0), (2.0, 10.0), (3.7, 0.5)):
            if 1e-7 * gamma * d_m**alpha < 700:
                yield d_m, alpha, gamma


@pytest.mark.parametrize("d_m, alpha, gamma", list(_oracle_cases()))
def test_matches_minus_log_of_eq3_probability(d_m, alpha, gamma):
    radio = RadioParams(path_loss_exponent=alpha, snr_threshold=gamma, tx_power_w=0.02,
                        noise_power_w=3e-9, antenna_gain=1.5)
    p_r = math.exp(-3e-9 * gamma * d_m**alpha / (1.5 * 0.02))  # Eq. 3
    assert w01(two_nodes(d_m), radio=radio)[0, 1] == pytest.approx(-math.log(p_r), rel=1e-9)


def test_distance_is_three_dimensional():
    pos = np.array([[0.0, 0.0, 0.0], [30.0, 40.0, 120.0]])  # |d| = 130
    assert distances_m(pos)[0, 1] == pytest.approx(130.0)
    assert w01(pos)[0, 1] == pytest.approx(1e-7 * 130.0**3)


def test_building_penalty_is_linear_in_inside_length():
    radio = RadioParams(building_penalty_per_m=2.5)
    base = w01(two_nodes(100.0), radio=radio)[0, 1]
    assert w01(two_nodes(100.0), inside=12.0, radio=radio)[0, 1] == pytest.approx(base + 30.0)


def test_height_penalty_eq7():
    radio = RadioParams(min_uav_altitude_m=30.0, height_penalty=100.0)
    pos = np.array([[0.0, 0.0, 10.0], [100.0, 0.0, 10.0], [0.0, 100.0, 80.0],
                    [100.0, 100.0, 1.5], [50.0, 50.0, 30.0]])
    is_uav = np.array([True, True, True, False, True])
    lb = np.zeros((5, 5))
    w = weight_matrix(pos, is_uav, lb, radio)
    w_o = 1e-7 * distances_m(pos) ** 3
    np.fill_diagonal(w_o, 0.0)
    # Node 0 and 1: low UAVs. Node 2: high UAV. Node 3: ground (low but not a UAV).
    # Node 4: exactly at the limit, which is not "below".
    assert low_uav_mask(pos, is_uav, radio).tolist() == [True, True, False, False, False]
    penalty = w - w_o
    # Two low UAVs: the link gets W_ph once (Eq. 7 is one term per link).
    assert penalty[0, 1] == pytest.approx(100.0)
    assert penalty[0, 2] == pytest.approx(100.0) and penalty[1, 3] == pytest.approx(100.0)
    assert penalty[2, 3] == pytest.approx(0.0, abs=1e-12)
    assert penalty[2, 4] == pytest.approx(0.0, abs=1e-12)
    assert penalty[3, 4] == pytest.approx(0.0, abs=1e-12)
    assert np.all(np.diag(w) == 0.0)


def test_range_policies():
    cut = RadioParams(range_policy="cut", max_range_m=300.0, range_cut_weight=1e4)
    assert w01(two_nodes(299.0), radio=cut)[0, 1] == pytest.approx(1e-7 * 299.0**3)
    assert w01(two_nodes(300.0), radio=cut)[0, 1] == pytest.approx(2.7)  # not longer
    assert w01(two_nodes(301.0), radio=cut)[0, 1] == pytest.approx(1e4 + 1e-7 * 301.0**3)
    # The order among cut links is kept: a longer cut link still weighs more.
    assert w01(two_nodes(900.0), radio=cut)[0, 1] > w01(two_nodes(400.0), radio=cut)[0, 1]
    assert w01(two_nodes(301.0))[0, 1] == pytest.approx(1e-7 * 301.0**3)  # "none"


def test_coincident_nodes_have_zero_weight():
    assert w01(two_nodes(0.0))[0, 1] == 0.0


def test_different_radios_eq3_per_direction():
    radio = RadioParams(snr_threshold=2.0)
    radios = NodeRadios(tx_power_w=[0.01, 0.1], noise_power_w=[1e-9, 4e-9],
                        antenna_gain=[1.0, 2.0])
    w = w01(two_nodes(200.0), radio=radio, radios=radios)
    # W_01: transmitter 0 (P = 0.01), receiver 1 (sigma^2 = 4e-9), C = 1 * 2.
    assert w[0, 1] == pytest.approx(4e-9 * 2.0 * 200.0**3 / (2.0 * 0.01))
    assert w[1, 0] == pytest.approx(1e-9 * 2.0 * 200.0**3 / (2.0 * 0.1))
    assert w[0, 1] != w[1, 0]
    u = undirected_weights(w)
    assert u[0, 1] == u[1, 0] == max(w[0, 1], w[1, 0])


def test_uniform_radios_reproduce_the_scalar_model():
    radio = RadioParams(antenna_gain=2.0, tx_power_w=0.05)
    rng = np.random.default_rng(4)
    pos = rng.uniform(-200, 200, (6, 3))
    lb = np.zeros((6, 6))
    is_uav = np.zeros(6, dtype=bool)
    a = weight_matrix(pos, is_uav, lb, radio)
    b = weight_matrix(pos, is_uav, lb, radio, NodeRadios.uniform(radio, 6))
    np.testing.assert_allclose(a, b, rtol=1e-12)


def _configurations(rng, k, n, spread_m):
    """k random configurations of n nodes (the first 3 UAVs), symmetric l_b."""
    pos = rng.uniform(-spread_m, spread_m, (k, n, 3))
    pos[..., 2] = rng.uniform(0, 120, (k, n))
    lb = rng.uniform(0, 30, (k, n, n))
    return pos, np.arange(n) < 3, np.triu(lb, 1) + np.swapaxes(np.triu(lb, 1), 1, 2)


def test_pair_weights_agree_with_the_matrix_and_batch():
    rng = np.random.default_rng(7)
    k, n = 4, 7
    pos, is_uav, lb = _configurations(rng, k, n, 300)
    radio = RadioParams(range_policy="cut")
    radios = NodeRadios(rng.uniform(0.005, 0.05, n), rng.uniform(1e-10, 1e-8, n),
                        rng.uniform(0.5, 2, n))
    for rr in (None, radios):
        batch = weight_matrix(pos, is_uav, lb, radio, rr)
        i, j = np.nonzero(~np.eye(n, dtype=bool))
        pairs = pair_weights(pos, i, j, lb[:, i, j], is_uav, radio, rr)
        for c in range(k):
            one = weight_matrix(pos[c], is_uav, lb[c], radio, rr)
            np.testing.assert_array_equal(batch[c], one)
            np.testing.assert_array_equal(pairs[c], one[i, j])


def test_link_constant_matrix():
    radios = NodeRadios([0.01, 0.02, 0.04], [1e-9, 2e-9, 3e-9], [1.0, 2.0, 4.0])
    c = link_constant(RadioParams(snr_threshold=3.0), radios, 3)
    for i in range(3):
        for j in range(3):
            expected = radios.noise_power_w[j] * 3.0 / (
                radios.antenna_gain[i] * radios.antenna_gain[j] * radios.tx_power_w[i])
            assert c[i, j] == pytest.approx(expected)


coord = st.floats(-2000.0, 2000.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(2, 9),
    seed=st.integers(0, 2**32 - 1),
    alpha=st.floats(1.5, 4.0),
    policy=st.sampled_from(["none", "cut"]),
    w_pb=st.floats(0.0, 10.0),
)
def test_identical_radios_give_exactly_symmetric_weights(n, seed, alpha, policy, w_pb):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-1000, 1000, (n, 3))
    pos[:, 2] = rng.uniform(0, 150, n)
    lb = rng.uniform(0, 50, (n, n))
    lb = np.triu(lb, 1) + np.triu(lb, 1).T
    radio = RadioParams(path_loss_exponent=alpha, range_policy=policy,
                        building_penalty_per_m=w_pb)
    w = weight_matrix(pos, rng.random(n) < 0.5, lb, radio)
    assert np.array_equal(w, w.T)
    assert np.all(w >= 0) and np.all(np.diag(w) == 0)


@settings(max_examples=60, deadline=None)
@given(
    d_m=st.sampled_from([1e6, 1e9]) | st.floats(1e5, 1e9),
    alpha=st.floats(1.0, 4.0),
    policy=st.sampled_from(["none", "cut"]),
    inside=st.floats(0.0, 1e9),
)
def test_very_long_links_stay_finite(d_m, alpha, policy, inside):
    radio = RadioParams(path_loss_exponent=alpha, range_policy=policy)
    pos = np.array([[0.0, 0.0, 50.0], [d_m, 0.0, 50.0], [0.0, d_m, 1.5]])
    lb = np.full((3, 3), inside)
    w = weight_matrix(pos, np.array([True, False, False]), lb, radio)
    assert np.all(np.isfinite(w))
    # Eq. 3's exponent itself, never through exp: exp(-x) would be 0 and -ln(0) inf.
    expected = 1e-7 * d_m**alpha + inside + (radio.range_cut_weight if policy == "cut" else 0)
    assert w[0, 1] == pytest.approx(expected, rel=1e-12)


def test_weight_grows_with_distance():
    d = np.array([0.0, 1.0, 10.0, 100.0, 299.0, 301.0, 1e4])
    w = [w01(two_nodes(x), radio=RadioParams(range_policy="cut"))[0, 1] for x in d]
    assert np.all(np.diff(w) > 0)


def test_overflow_is_an_error_not_inf():
    pos = np.array([[0.0, 0.0, 0.0], [1e120, 0.0, 0.0]])
    with pytest.raises(ValueError, match="overflows"):
        w01(pos)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"tx_power_w": [0.01, -1.0], "noise_power_w": [1e-9, 1e-9], "antenna_gain": [1, 1]},
         "tx_power_w"),
        ({"tx_power_w": [0.01, 0.01], "noise_power_w": [1e-9, np.nan], "antenna_gain": [1, 1]},
         "noise_power_w"),
        ({"tx_power_w": [0.01, 0.01], "noise_power_w": [1e-9, 1e-9], "antenna_gain": [1]},
         "antenna_gain"),
        ({"tx_power_w": [[0.01]], "noise_power_w": [1e-9], "antenna_gain": [1]},
         "tx_power_w"),
    ],
)
def test_node_radios_validate(kwargs, field):
    with pytest.raises(ProtocolError, match=field):
        NodeRadios(**kwargs)


def test_bad_arrays_are_named():
    pos = two_nodes(10.0)
    with pytest.raises(ValueError, match="pos_m"):
        w01(np.array([[0.0, 0.0, np.nan], [1.0, 0.0, 0.0]]))
    with pytest.raises(ValueError, match="pos_m"):
        weight_matrix(pos[:, :2], np.zeros(2, bool), np.zeros((2, 2)), TABLE1)
    with pytest.raises(ValueError, match="is_uav"):
        weight_matrix(pos, np.zeros(3, bool), np.zeros((2, 2)), TABLE1)
    with pytest.raises(ValueError, match="is_uav"):
        weight_matrix(pos, np.zeros(2), np.zeros((2, 2)), TABLE1)
    with pytest.raises(ValueError, match="inside_m"):
        weight_matrix(pos, np.zeros(2, bool), -np.ones((2, 2)), TABLE1)
    with pytest.raises(ValueError, match="inside_m"):
        weight_matrix(pos, np.zeros(2, bool), np.zeros((3, 3)), TABLE1)
    with pytest.raises(ValueError, match="radios"):
        weight_matrix(pos, np.zeros(2, bool), np.zeros((2, 2)), TABLE1,
                      NodeRadios.uniform(TABLE1, 3))
    with pytest.raises(ValueError, match="i, j"):
        pair_weights(pos, [0], [2], [0.0], np.zeros(2, bool), TABLE1)


def test_weight_rows_are_the_rows_of_the_matrix():
    rng = np.random.default_rng(12)
    k, n = 5, 9
    pos, is_uav, lb = _configurations(rng, k, n, 400)
    for radio in (RadioParams(), RadioParams(range_policy="cut", max_range_m=250.0)):
        full = weight_matrix(pos, is_uav, lb, radio)
        for rows in (0, 1, 3, n):
            np.testing.assert_array_equal(
                weight_rows(pos, rows, is_uav, lb[:, :rows], radio), full[:, :rows])
    with pytest.raises(ValueError, match="n_rows"):
        weight_rows(pos, n + 1, is_uav, lb, RadioParams())


def test_distances_are_the_sum_of_squares_over_the_axis_bit_for_bit():
    rng = np.random.default_rng(13)
    pos = rng.uniform(-1000, 1000, (50, 11, 3)) * rng.choice([1e-3, 1.0, 1e3], (50, 11, 3))
    diff = pos[:, :, None, :] - pos[:, None, :, :]
    np.testing.assert_array_equal(distances_m(pos), np.sqrt(np.sum(diff * diff, axis=-1)))


def _low_configurations(rng, lead, n):
    """Positions around the 60 m floor (low UAVs draw Eq. 7), l_b with zeros."""
    pos = rng.uniform(-500, 500, lead + (n, 3))
    pos[..., 2] = rng.choice([1.5, 40.0, 59.0, 60.0, 100.0], lead + (n,))
    lb = rng.uniform(0, 40, lead + (n, n)) * (rng.random(lead + (n, n)) < 0.7)
    return pos, rng.random(n) < 0.4, lb


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**31), alpha=st.sampled_from([2.0, 3.0, 4.0, 2.5]),
       policy=st.sampled_from(["none", "cut"]), lead=st.sampled_from([(), (1,), (4,), (2, 3)]),
       n=st.integers(1, 9))
def test_compiled_weights_are_the_numpy_weights_bit_for_bit(seed, alpha, policy, lead, n):
    """The compiled one-radio passes (`_rows_kernel`, `_fan_kernel`) against the numpy
    path they stand in for, on every entry, for the exponents they take and one they
    hand back."""
    rng = np.random.default_rng(seed)
    radio = RadioParams(path_loss_exponent=alpha, range_policy=policy)
    pos, is_uav, lb = _low_configurations(rng, lead, n)
    rows = int(rng.integers(0, n + 1))
    compiled = (weight_matrix(pos, is_uav, lb, radio),
                weight_rows(pos, rows, is_uav, lb[..., :rows, :], radio))
    mp = pytest.MonkeyPatch()
    mp.setattr(radio_module, "_rows_compiled", lambda *args: None)
    try:
        reference = (weight_matrix(pos, is_uav, lb, radio),
                     weight_rows(pos, rows, is_uav, lb[..., :rows, :], radio))
    finally:
        mp.undo()
    for a, b in zip(compiled, reference, strict=True):
        assert a.shape == b.shape
        np.testing.assert_array_equal(a, b)
    k = int(rng.integers(0, 30))
    hub = rng.uniform(-500, 500, (k, 3))
    hub[:, 2] = rng.choice([50.0, 100.0], k)
    spokes, flags, _ = _low_configurations(rng, (k,), n)
    inside = lb.reshape(-1, n, n)[0, :1].repeat(k, axis=0) if k else np.zeros((0, n))
    for hub_is_uav in (True, False):
        got = fan_weights(hub, hub_is_uav, spokes, flags, inside, radio)
        want = radio_module._fan_weights_numpy(hub, hub_is_uav, spokes, flags, inside, radio)
        assert got.shape == want.shape == (k, n)
        np.testing.assert_array_equal(got, want)


def test_fan_weights_name_bad_input():
    """What the compiled pass cannot take goes to the numpy path, which names it."""
    hub = np.array([[0.0, 0.0, 100.0]])
    spokes = np.array([[[10.0, 0.0, 1.5], [20.0, 0.0, 1.5]]])
    flags = np.zeros(2, bool)
    with pytest.raises(ValueError, match="hub_m"):
        fan_weights(np.array([[np.nan, 0.0, 100.0]]), True, spokes, flags, np.zeros((1, 2)),
                    TABLE1)
    with pytest.raises(ValueError, match="spokes_m"):
        fan_weights(hub, True, spokes[..., :2], flags, np.zeros((1, 2)), TABLE1)
    with pytest.raises(ValueError, match="inside_m"):
        fan_weights(hub, True, spokes, flags, -np.ones((1, 2)), TABLE1)
    with pytest.raises(ValueError, match="inside_m"):
        fan_weights(hub, True, spokes, flags, np.zeros((1, 3)), TABLE1)
    with pytest.raises(ValueError, match="overflows"):
        fan_weights(np.array([[1e120, 0.0, 100.0]]), True, spokes, flags, np.zeros((1, 2)),
                    TABLE1)
