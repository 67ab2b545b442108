"""Metrics of Eqs. 9-16: the paper's Fig. 7, hand-worked trees, literal-matrix oracle."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.comms.metrics import (
    gmc,
    matrix_metrics,
    mgmc,
    tree_metrics,
    wcc,
    weak_link_count,
)
from companion.comms.spanning_tree import minimum_spanning_trees


def tree_graph(n, tree_edges, other=50.0):
    """A complete graph whose only MST is ``tree_edges``: every other link weighs more."""
    w = np.full((n, n), other)
    np.fill_diagonal(w, 0.0)
    for (i, j), x in tree_edges.items():
        w[i, j] = w[j, i] = x
    return w


def test_fig7_worked_example():
    # Fig. 7: W_d = 1, tree edges 3.0 and 1.4 above it and two below, beta = 4,
    # J_mGMC = (3.0 + 1.4) * 2 = 8.8.
    w = tree_graph(5, {(0, 1): 0.5, (1, 2): 3.0, (2, 3): 0.8, (3, 4): 1.4})
    m = tree_metrics(w, desired_weight=1.0)
    assert sorted(m.edges[0].tolist()) == [[0, 1], [1, 2], [2, 3], [3, 4]]
    assert m.beta[0] == 4
    assert m.mgmc[0] == pytest.approx(8.8)
    assert m.gmc[0] == pytest.approx(2 * (0.5 + 3.0 + 0.8 + 1.4))
    assert m.wcc[0] == 3.0
    lit = matrix_metrics(w, minimum_spanning_trees(w).adjacency()[0], 1.0)
    assert (lit.beta, lit.mgmc) == (4, pytest.approx(8.8))


def test_sec511_three_bidirectional_worst_connections():
    # Sec. 5.1.1: W_d = 20 and three tree edges above it give beta = 6, and J_mGMC
    # is the sum of those three bi-directional connections.
    edges = {(0, 1): 39.01, (1, 2): 5.0, (2, 3): 20.13, (3, 4): 16.3, (4, 5): 25.0,
             (5, 6): 20.0}  # 20.0 is not weaker than W_d (Eq. 13 is strict)
    m = tree_metrics(tree_graph(7, edges, other=100.0), 20.0)
    assert m.beta[0] == 6
    assert m.mgmc[0] == pytest.approx(2 * (39.01 + 25.0 + 20.13))
    assert m.wcc[0] == 39.01


def test_three_node_example_by_hand():
    # 0 --2-- 1 --7-- 2, 0 --9-- 2: tree {01, 12}; A' W has entries 2, 2, 7, 7.
    w = np.array([[0.0, 2.0, 9.0], [2.0, 0.0, 7.0], [9.0, 7.0, 0.0]])
    m = tree_metrics(w, desired_weight=5.0)
    assert m.gmc[0] == 18.0 and m.wcc[0] == 7.0 and m.beta[0] == 2 and m.mgmc[0] == 14.0
    fixed = tree_metrics(np.broadcast_to(w, (7, 3, 3)), desired_weight=5.0,
                         beta=np.array([0, 1, 2, 3, 4, 5, 99]))
    assert fixed.mgmc.tolist() == [0.0, 7.0, 14.0, 16.0, 18.0, 18.0, 18.0]
    assert fixed.mgmc_beta.tolist() == [0, 1, 2, 3, 4, 5, 99]
    assert np.all(fixed.beta == 2)  # each graph's own beta is still reported


def test_plain_functions_by_hand():
    t = np.array([3.0, 0.5, 1.4, 0.8])
    assert gmc(t) == pytest.approx(11.4)
    assert wcc(t) == 3.0
    assert weak_link_count(t, 1.0) == 4
    assert [mgmc(t, b) for b in range(10)] == pytest.approx(
        [0, 3, 6, 7.4, 8.8, 9.6, 10.4, 10.9, 11.4, 11.4])
    assert wcc(np.array([])) == 0.0 and gmc(np.array([])) == 0.0
    assert mgmc(np.array([]), 4) == 0.0
    batch = np.array([[1.0, 2.0], [4.0, 0.0]])
    assert mgmc(batch, np.array([1, 3])).tolist() == [2.0, 8.0]
    assert weak_link_count(batch, 1.5).tolist() == [2, 2]


def test_beta_zero_gives_zero():
    w = tree_graph(4, {(0, 1): 1.0, (1, 2): 2.0, (2, 3): 3.0})
    m = tree_metrics(w, desired_weight=10.0)
    assert m.beta[0] == 0 and m.mgmc[0] == 0.0 and m.gmc[0] == 12.0


def test_tiny_networks():
    for n in (0, 1):
        m = tree_metrics(np.zeros((2, n, n)), desired_weight=1.0)
        assert np.all(m.gmc == 0) and np.all(m.wcc == 0) and np.all(m.beta == 0)
        assert np.all(m.mgmc == 0)
    m = tree_metrics(np.array([[0.0, 4.0], [4.0, 0.0]]), 1.0)
    assert m.values().gmc == 8.0 and m.values().beta == 2 and m.values().mgmc == 8.0


def random_graphs(seed, k, n, ties):
    rng = np.random.default_rng(seed)
    a = (rng.choice([0.0, 0.5, 1.0, 2.0, 30.0], size=(k, n, n)) if ties
         else rng.exponential(10.0, (k, n, n)))
    u = np.triu(a, 1)
    return u + np.swapaxes(u, 1, 2)


@settings(max_examples=80, deadline=None)
@given(n=st.integers(1, 14), k=st.integers(1, 5), seed=st.integers(0, 2**32 - 1),
       ties=st.booleans(), w_d=st.floats(0.0, 40.0), beta=st.none() | st.integers(0, 40))
def test_fused_kernel_agrees_with_both_references(n, k, seed, ties, w_d, beta):
    w = random_graphs(seed, k, n, ties)
    m = tree_metrics(w, w_d, beta)
    trees = minimum_spanning_trees(w)
    np.testing.assert_array_equal(m.parent, trees.parent)
    np.testing.assert_array_equal(m.tree_weights, trees.weights)
    adjacency = trees.adjacency()
    for c in range(k):
        t = trees.weights[c]
        b_used = weak_link_count(t, w_d) if beta is None else beta
        assert m.beta[c] == weak_link_count(t, w_d)
        assert m.gmc[c] == pytest.approx(gmc(t), rel=1e-12, abs=1e-12)
        assert m.wcc[c] == wcc(t)
        assert m.mgmc[c] == pytest.approx(mgmc(t, b_used), rel=1e-12, abs=1e-12)
        lit = matrix_metrics(w[c], adjacency[c], w_d, beta)
        assert lit.beta == m.beta[c] and lit.mgmc_beta == m.mgmc_beta[c]
        assert lit.gmc == pytest.approx(m.gmc[c], rel=1e-12, abs=1e-12)
        assert lit.wcc == m.wcc[c]
        assert lit.mgmc == pytest.approx(m.mgmc[c], rel=1e-12, abs=1e-12)


@settings(max_examples=100, deadline=None)
@given(n=st.integers(1, 16), seed=st.integers(0, 2**32 - 1), ties=st.booleans(),
       w_d=st.floats(0.0, 40.0), beta=st.integers(0, 40))
def test_metric_invariants(n, seed, ties, w_d, beta):
    w = random_graphs(seed, 3, n, ties)
    own = tree_metrics(w, w_d)
    fixed = tree_metrics(w, w_d, beta)
    assert np.all(own.beta % 2 == 0)  # Eq. 14 counts directed entries
    assert np.all(own.beta <= 2 * max(n - 1, 0))
    for m in (own, fixed):
        assert np.all(m.mgmc <= m.gmc * (1 + 1e-12))
        assert np.all(m.wcc <= m.gmc / 2 * (1 + 1e-12))
        big = m.mgmc_beta >= 2
        assert np.all(m.wcc[big] <= m.mgmc[big])
    # mGMC is the GMC once beta covers every entry, and grows with beta.
    full = tree_metrics(w, w_d, 2 * max(n - 1, 0))
    np.testing.assert_allclose(full.mgmc, full.gmc, rtol=1e-12)
    more = tree_metrics(w, w_d, beta + 1)
    assert np.all(more.mgmc >= fixed.mgmc)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"desired_weight": np.nan}, "desired_weight"),
        ({"desired_weight": -1.0}, "desired_weight"),
        ({"desired_weight": 1.0, "beta": -2}, "beta"),
        ({"desired_weight": 1.0, "beta": 2.0}, "beta"),
        ({"desired_weight": 1.0, "beta": True}, "beta"),
        ({"desired_weight": 1.0, "beta": np.array([1, 2, 3])}, "beta"),
    ],
)
def test_bad_arguments_are_named(kwargs, message):
    w = np.ones((2, 3, 3)) - np.eye(3)
    with pytest.raises(ValueError, match=message):
        tree_metrics(w, **kwargs)


def test_negative_weights_are_rejected():
    w = -(np.ones((3, 3)) - np.eye(3))
    with pytest.raises(ValueError, match=">= 0"):
        tree_metrics(w, 1.0)
    with pytest.raises(ValueError, match="tree_weights"):
        gmc(np.array([1.0, -1.0]))
    with pytest.raises(ValueError, match="beta"):
        mgmc(np.array([1.0]), -1)


@settings(max_examples=300, deadline=None)
@given(rows=st.integers(1, 6), m=st.integers(0, 16), levels=st.sampled_from([0, 3, 50]),
       beta=st.integers(0, 40), seed=st.integers(0, 2**32 - 1))
def test_mgmc_is_the_sorted_sum_bit_for_bit(rows, m, levels, beta, seed):
    # Eq. 16 as written: vec(W_t A') sorted descending, its first beta entries summed in
    # that order (ties and zeros included, by quantising the weights).
    t = np.random.default_rng(seed).random((rows, m)) * 10.0
    if levels:
        t = np.round(t * levels / 10.0)
    want = []
    for row in t:
        desc = sorted(row.tolist(), reverse=True)
        total = 0.0
        for i in range(min(beta, 2 * m)):
            total += desc[i // 2]
        want.append(total)
    assert mgmc(t, beta).tolist() == want
