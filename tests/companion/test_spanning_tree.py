"""Batched dense Prim: scipy and brute-force oracles, the reference, ties and zeros."""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import minimum_spanning_tree as scipy_mst

from companion.comms.spanning_tree import (
    check_weights,
    minimum_spanning_trees,
    reference_minimum_spanning_tree,
)


def sym(rng, k, n, values=None, low=0.0, high=1.0):
    a = rng.choice(values, size=(k, n, n)) if values is not None else rng.uniform(
        low, high, (k, n, n))
    u = np.triu(a, 1)
    return u + np.swapaxes(u, 1, 2)


def prufer_trees(n):
    """Every labelled tree on n nodes (Cayley: n^(n-2)), as lists of edges."""
    if n == 1:
        yield []
        return
    if n == 2:
        yield [(0, 1)]
        return
    for seq in itertools.product(range(n), repeat=n - 2):
        degree = [1] * n
        for x in seq:
            degree[x] += 1
        edges = []
        for x in seq:
            leaf = min(v for v in range(n) if degree[v] == 1)
            edges.append((leaf, x))
            degree[leaf] -= 1
            degree[x] -= 1
        u, v = [w for w in range(n) if degree[w] == 1]
        edges.append((u, v))
        yield edges


def brute_force_mst_weight(w):
    return min(sum(w[i, j] for i, j in t) for t in prufer_trees(len(w)))


def is_spanning_tree(edges, n):
    parent = list(range(n))

    def find(x):
        while parent[x] != x:
            parent[x] = parent[parent[x]]
            x = parent[x]
        return x

    for i, j in edges:
        ri, rj = find(int(i)), find(int(j))
        if ri == rj:
            return False
        parent[ri] = rj
    return len(edges) == n - 1


def test_prufer_enumeration_counts():
    assert [sum(1 for _ in prufer_trees(n)) for n in range(1, 7)] == [1, 1, 3, 16, 125, 1296]


def test_matches_scipy_on_graphs_without_zeros():
    rng = np.random.default_rng(1)
    for n in (2, 3, 5, 15, 40, 100):
        w = sym(rng, 6, n, low=0.1, high=50.0)
        trees = minimum_spanning_trees(w)
        for k in range(6):
            expected = scipy_mst(w[k]).sum()
            assert trees.total_weight[k] == pytest.approx(expected, rel=1e-12)
            assert is_spanning_tree(trees.edges[k], n)
            np.testing.assert_array_equal(trees.weights[k],
                                          w[k][trees.edges[k][:, 0], trees.edges[k][:, 1]])


@pytest.mark.parametrize("n", [1, 2, 3, 4, 5, 6])
def test_matches_brute_force_with_zeros_and_ties(n):
    rng = np.random.default_rng(100 + n)
    # Few distinct values, zero among them: many ties and many zero-weight links.
    w = sym(rng, 12, n, values=np.array([0.0, 0.0, 1.0, 1.0, 2.5]))
    trees = minimum_spanning_trees(w)
    for k in range(12):
        assert is_spanning_tree(trees.edges[k], n)
        assert trees.total_weight[k] == brute_force_mst_weight(w[k])


def test_all_zero_graph_is_a_real_tree():
    trees = minimum_spanning_trees(np.zeros((7, 7)))
    assert is_spanning_tree(trees.edges[0], 7) and trees.total_weight[0] == 0.0


def test_tie_breaking_is_deterministic_and_documented():
    # All links equal: node 0 reaches everyone first and no later key is strictly
    # smaller, so the tree is the star at node 0, nodes joining in index order.
    trees = minimum_spanning_trees(np.ones((5, 5)) - np.eye(5))
    assert trees.parent[0].tolist() == [-1, 0, 0, 0, 0]
    assert trees.order[0].tolist() == [0, 1, 2, 3, 4]
    assert trees.edges[0].tolist() == [[0, 1], [0, 2], [0, 3], [0, 4]]


def test_hand_worked_example():
    #   0 --1-- 1 --2-- 2,  0 --5-- 2,  3 hangs off 1 at 0.5 and off 2 at 0.5.
    w = np.array([
        [0.0, 1.0, 5.0, 9.0],
        [1.0, 0.0, 2.0, 0.5],
        [5.0, 2.0, 0.0, 0.5],
        [9.0, 0.5, 0.5, 0.0],
    ])
    t = minimum_spanning_trees(w)
    # 0 -> 1 (1.0), then 3 (0.5 via 1), then 2 (0.5 via 3).
    assert t.edges[0].tolist() == [[0, 1], [1, 3], [2, 3]]
    assert t.weights[0].tolist() == [1.0, 0.5, 0.5]
    a = t.adjacency()[0]
    assert np.array_equal(a, a.T) and a.sum() == 6 and not a[0, 2]


def test_empty_and_single_node_graphs():
    for n in (0, 1):
        t = minimum_spanning_trees(np.zeros((3, n, n)))
        assert t.edges.shape == (3, 0, 2) and t.weights.shape == (3, 0)
        assert np.all(t.total_weight == 0.0)


@settings(max_examples=80, deadline=None)
@given(n=st.integers(1, 12), k=st.integers(1, 4), seed=st.integers(0, 2**32 - 1),
       ties=st.booleans())
def test_kernel_agrees_with_reference(n, k, seed, ties):
    rng = np.random.default_rng(seed)
    w = sym(rng, k, n, values=np.array([0.0, 1.0, 2.0, 3.0])) if ties else sym(rng, k, n)
    trees = minimum_spanning_trees(w)
    for c in range(k):
        ref = reference_minimum_spanning_tree(w[c])
        np.testing.assert_array_equal(trees.parent[c], ref.parent[0])
        np.testing.assert_array_equal(trees.order[c], ref.order[0])
        np.testing.assert_array_equal(trees.weights[c], ref.weights[0])
        np.testing.assert_array_equal(trees.edges[c], ref.edges[0])


@settings(max_examples=40, deadline=None)
@given(n=st.integers(2, 9), seed=st.integers(0, 2**32 - 1))
def test_cut_property_no_cheaper_swap(n, seed):
    # Swapping any tree edge for any non-tree edge across the same cut never
    # lowers the total: the optimality condition of an MST.
    rng = np.random.default_rng(seed)
    w = sym(rng, 1, n, values=np.array([0.0, 1.0, 1.5, 4.0]))[0]
    t = minimum_spanning_trees(w)
    edges = [tuple(e) for e in t.edges[0].tolist()]
    for drop in edges:
        kept = [e for e in edges if e != drop]
        for i in range(n):
            for j in range(i + 1, n):
                if (i, j) in edges:
                    continue
                if is_spanning_tree(kept + [(i, j)], n):
                    assert w[i, j] >= w[drop]


def test_input_validation():
    w = np.ones((3, 3))
    bad = w.copy()
    bad[0, 2] = 2.0
    with pytest.raises(ValueError, match=r"weights\[0, 0, 2\].*symmetric"):
        minimum_spanning_trees(bad)
    bad = w.copy()
    bad[1, 2] = bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        minimum_spanning_trees(bad)
    bad[1, 2] = bad[2, 1] = np.inf
    with pytest.raises(ValueError, match="finite"):
        minimum_spanning_trees(bad)
    with pytest.raises(ValueError, match="shape"):
        minimum_spanning_trees(np.ones((2, 3)))
    with pytest.raises(ValueError, match=">= 0"):
        check_weights(-w, allow_negative=False)
    # Negative weights are fine for the tree itself (an MST is defined for any reals).
    neg = np.array([[0.0, -4.0, -8.0], [-4.0, 0.0, -12.0], [-8.0, -12.0, 0.0]])
    t = minimum_spanning_trees(neg)
    assert t.total_weight[0] == -20.0 and t.edges[0].tolist() == [[0, 2], [1, 2]]
