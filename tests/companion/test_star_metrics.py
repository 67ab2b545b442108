"""Star-extended trees (companion.comms.star_metrics) against the dense kernel, to the bit."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.comms.metrics import tree_metrics
from companion.comms.spanning_tree import minimum_spanning_trees
from companion.comms.star_metrics import _strict, star_tree_metrics

FIELDS = ("parent", "order", "tree_weights", "gmc", "wcc", "beta", "mgmc", "mgmc_beta")


def assemble(fixed, depth, star):
    """The (K, m + 1, m + 1) matrices W_k = [[0, s_k], [s_k, F_depth[k]]]."""
    k, m = star.shape
    w = np.zeros((k, m + 1, m + 1))
    w[:, 1:, 1:] = fixed[depth]
    w[:, 0, 1:] = star
    w[:, 1:, 0] = star
    return w


def symmetric(a):
    a = np.triu(a, 1)
    return a + np.swapaxes(a, -1, -2)


def assert_same(a, b):
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype and np.array_equal(x, y), name


@settings(max_examples=300, deadline=None)
@given(m=st.integers(0, 9), n_depth=st.integers(1, 4), k=st.integers(1, 12),
       levels=st.sampled_from([0, 2, 4, 50]), seed=st.integers(0, 2**32 - 1),
       beta=st.one_of(st.none(), st.integers(0, 20)))
def test_equals_the_dense_kernel_bit_for_bit(m, n_depth, k, levels, seed, beta):
    # levels > 0 quantises the weights, so ties (and non-strict fixed trees, scored by
    # the dense fallback) are common; 0 keeps them continuous.
    rng = np.random.default_rng(seed)
    fixed = symmetric(rng.random((n_depth, m, m)) * 10.0)
    star = rng.random((k, m)) * 10.0
    if levels:
        fixed, star = np.round(fixed * levels / 10.0), np.round(star * levels / 10.0)
    depth = rng.integers(0, n_depth, k)
    assert_same(star_tree_metrics(fixed, depth, star, 3.0, beta),
                tree_metrics(assemble(fixed, depth, star), 3.0, beta))


def test_a_planning_sized_batch_with_real_distances():
    # 14 fixed nodes at six horizon points and 364 candidate positions, weights from
    # distances as Eq. 8's leading term: the shape of a default plan.
    rng = np.random.default_rng(7)
    pos = rng.uniform(0, 1000, (6, 14, 2))
    fixed = np.linalg.norm(pos[:, :, None] - pos[:, None, :], axis=-1) ** 2 / 1e4
    depth = np.repeat(np.arange(6), [1, 3, 9, 27, 81, 243])
    own = rng.uniform(0, 1000, (364, 2))
    star = np.linalg.norm(own[:, None] - pos[depth], axis=-1) ** 2 / 1e4
    assert all(_strict(fixed[d], *_tree(fixed[d])) for d in range(6))
    assert_same(star_tree_metrics(fixed, depth, star, 20.0),
                tree_metrics(assemble(fixed, depth, star), 20.0))


def _tree(f):
    t = minimum_spanning_trees(f)
    return t.parent[0], t.order[0]


def test_strictness():
    # A path 0-1-2 with the chord (0, 2) heavier than both links: strict; equal to the
    # heavier link: a second tree exists, so not strict.
    f = np.array([[0.0, 1.0, 5.0], [1.0, 0.0, 2.0], [5.0, 2.0, 0.0]])
    assert _strict(f, *_tree(f))
    f[0, 2] = f[2, 0] = 2.0
    assert not _strict(f, *_tree(f))


def test_tiny_graphs():
    for m in (0, 1):
        fixed = np.zeros((1, m, m))
        star = np.full((2, m), 4.0)
        assert_same(star_tree_metrics(fixed, np.zeros(2, dtype=int), star, 1.0),
                    tree_metrics(assemble(fixed, np.zeros(2, dtype=int), star), 1.0))


@pytest.mark.parametrize("change, message", [
    (lambda f, d, s: (f[:, :2], d, s), r"fixed_weights: expected shape"),
    (lambda f, d, s: (f * np.array([1, -1, 1])[:, None], d, s), r"fixed_weights\[0, 0, 1\]"),
    (lambda f, d, s: (f, d + 1, s), r"depth: every entry must be in 0\.\.0"),
    (lambda f, d, s: (f, d.astype(float), s), r"depth: expected a 1-D integer array"),
    (lambda f, d, s: (f, d, s[:, :2]), r"star_weights: expected shape \(2, 3\)"),
    (lambda f, d, s: (f, d, np.where(s == s[1, 2], np.nan, s)),
     r"star_weights\[1, 2\] = nan: every weight must be finite and >= 0"),
])
def test_bad_input_names_what_is_wrong(change, message):
    fixed = symmetric(np.arange(9.0).reshape(1, 3, 3) + 1.0)
    star = np.array([[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]])
    with pytest.raises(ValueError, match=message):
        star_tree_metrics(*change(fixed, np.zeros(2, dtype=int), star), 1.0)
