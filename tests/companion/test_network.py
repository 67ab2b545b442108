"""Positions -> W_t, tree and metrics; the candidate fast path against full rebuilds."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.comms.metrics import tree_metrics
from companion.comms.network import (
    candidate_weights,
    evaluate_candidates,
    evaluate_network,
    inside_lengths_m,
    link_weights,
)
from companion.comms.radio import NodeRadios, undirected_weights, weight_matrix
from protocol.params import RadioParams

RADIO = RadioParams()


def box_interval(a, b, box):
    """Parameter interval [t0, t1] of a + t (b - a), t in [0, 1], inside ``box``; or None."""
    t0, t1 = 0.0, 1.0
    for ax in range(3):
        d = b[ax] - a[ax]
        lo, hi = box[ax], box[ax + 3]
        if d == 0.0:
            if not lo <= a[ax] <= hi:
                return None
            continue
        u0, u1 = sorted(((lo - a[ax]) / d, (hi - a[ax]) / d))
        t0, t1 = max(t0, u0), min(t1, u1)
        if t0 >= t1:
            return None
    return t0, t1


class BoxObstruction:
    """Exact in-building lengths over axis-aligned boxes (slab method, union of intervals).

    A plain-Python stand-in for `companion.comms.obstruction.Obstruction`; it records every
    batch of segments it is asked for.
    """

    def __init__(self, boxes):
        self.boxes = [tuple(float(x) for x in b) for b in boxes]
        self.calls = []

    def lengths_m(self, a_m, b_m):
        self.calls.append((np.array(a_m), np.array(b_m)))
        out = np.zeros(len(a_m))
        for k, (a, b) in enumerate(zip(a_m, b_m, strict=True)):
            spans = sorted(s for s in (box_interval(a, b, bx) for bx in self.boxes) if s)
            total, end = 0.0, -1.0
            for t0, t1 in spans:  # union of the inside intervals
                if t1 > end:
                    total += t1 - max(t0, end)
                    end = t1
            out[k] = total * float(np.linalg.norm(np.asarray(b) - np.asarray(a)))
        return out

    @property
    def segments_asked(self):
        return sum(len(a) for a, _ in self.calls)


def test_box_double_is_exact():
    obs = BoxObstruction([(40, -5, 0, 50, 5, 20), (45, -5, 0, 60, 5, 20)])  # overlapping
    a = np.array([[0.0, 0.0, 1.5], [0.0, 0.0, 30.0], [55.0, 0.0, 10.0]])
    b = np.array([[100.0, 0.0, 1.5], [100.0, 0.0, 30.0], [100.0, 0.0, 10.0]])
    np.testing.assert_allclose(obs.lengths_m(a, b), [20.0, 0.0, 5.0])


def test_building_reroutes_the_tree_by_hand():
    # g0 -- g1 is blocked by 10 m of building, so W_01 = 0.1 + 10 (Eqs. 3, 6, 8) and the
    # tree goes round through g2: W_02 = 1e-7 * (100 sqrt 2)^3, W_12 = 0.1.
    obs = BoxObstruction([(40, -5, 0, 50, 5, 20)])
    pos = np.array([[0.0, 0.0, 1.5], [100.0, 0.0, 1.5], [100.0, 100.0, 1.5]])
    ev = evaluate_network(pos, np.zeros(3, bool), RADIO, obs, desired_weight=0.2)
    assert ev.inside_m[0, 1] == pytest.approx(10.0) and ev.inside_m[0, 2] == 0.0
    assert ev.weights[0, 1] == pytest.approx(10.1)
    w02 = 1e-7 * (100.0 * np.sqrt(2.0)) ** 3
    assert sorted(ev.tree_edges.tolist()) == [[0, 2], [1, 2]]
    assert ev.gmc == pytest.approx(2 * (w02 + 0.1))
    assert ev.wcc == pytest.approx(w02)
    assert ev.beta == 2 and ev.mgmc == pytest.approx(2 * w02)


def test_four_node_line_by_hand():
    # Nodes on a line at 0, 100, 300, 600 m: neighbour links 0.1, 0.8, 2.7 (1e-7 D^3).
    pos = np.array([[0.0, 0, 50], [100.0, 0, 50], [300.0, 0, 50], [600.0, 0, 50]])
    ev = evaluate_network(pos, np.ones(4, bool), RADIO, None, desired_weight=0.5)
    assert ev.tree_edges.tolist() == [[0, 1], [1, 2], [2, 3]]
    np.testing.assert_allclose(ev.tree_weights, [0.1, 0.8, 2.7])
    assert ev.gmc == pytest.approx(7.2) and ev.wcc == pytest.approx(2.7)
    assert ev.beta == 4 and ev.mgmc == pytest.approx(7.0)
    held = evaluate_network(pos, np.ones(4, bool), RADIO, None, 0.5, beta=2)
    assert held.beta == 4 and held.mgmc_beta == 2 and held.mgmc == pytest.approx(5.4)
    # A UAV dropping below the minimum altitude adds W_ph to all its links (Eq. 7).
    low = pos.copy()
    low[3, 2] = 10.0
    ev_low = evaluate_network(low, np.ones(4, bool), RADIO, None, 0.5)
    assert ev_low.wcc == pytest.approx(1e-7 * np.linalg.norm(low[3] - low[2]) ** 3 + 100.0)


def test_only_the_upper_triangle_goes_to_the_obstruction():
    rng = np.random.default_rng(3)
    pos = rng.uniform(-100, 100, (9, 3))
    obs = BoxObstruction([(-20, -20, 0, 20, 20, 200)])
    lb = inside_lengths_m(pos, obs)
    assert obs.segments_asked == 9 * 8 // 2
    a, b = obs.calls[0]
    iu, ju = np.triu_indices(9, 1)
    np.testing.assert_array_equal(a, pos[iu])
    np.testing.assert_array_equal(b, pos[ju])
    assert np.array_equal(lb, lb.T) and np.all(np.diag(lb) == 0)
    w = link_weights(pos, np.arange(9) < 3, RADIO, obs)
    np.testing.assert_array_equal(w, weight_matrix(pos, np.arange(9) < 3, lb, RADIO))


def scene(seed, n, n_uav, n_boxes=6):
    rng = np.random.default_rng(seed)
    pos = np.column_stack([rng.uniform(-250, 250, (n, 2)), np.full(n, 1.5)])
    pos[:n_uav, 2] = rng.uniform(20, 120, n_uav)  # some UAVs below 30 m
    lo = rng.uniform(-200, 180, (n_boxes, 2))
    size = rng.uniform(10, 60, (n_boxes, 2))
    h = rng.uniform(10, 60, n_boxes)
    boxes = np.column_stack([lo, np.zeros(n_boxes), lo + size, h])
    return pos, np.arange(n) < n_uav, BoxObstruction(boxes), rng


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(2, 9), k=st.integers(1, 6),
       node_pick=st.integers(0, 100), hetero=st.booleans(),
       policy=st.sampled_from(["none", "cut"]))
def test_candidates_equal_full_rebuilds(seed, n, k, node_pick, hetero, policy):
    pos, is_uav, obs, rng = scene(seed, n, n_uav=max(1, n // 3))
    radio = RadioParams(range_policy=policy)
    radios = (NodeRadios(rng.uniform(0.005, 0.05, n), rng.uniform(1e-10, 1e-8, n),
                         rng.uniform(0.5, 2.0, n)) if hetero else None)
    node = node_pick % n
    fixed = link_weights(pos, is_uav, radio, obs, radios)
    fixed[node, :] = fixed[:, node] = -7.0  # the moving node's entries are ignored
    cand = np.column_stack([rng.uniform(-250, 250, (k, 2)), rng.uniform(5, 150, k)])
    obs.calls.clear()
    w = candidate_weights(fixed, pos, is_uav, node, cand, radio, obs, radios)
    assert obs.segments_asked == k * (n - 1)  # only the moving node's links
    for c in range(k):
        moved = pos.copy()
        moved[node] = cand[c]
        np.testing.assert_array_equal(w[c], link_weights(moved, is_uav, radio, obs, radios))
    metrics = evaluate_candidates(fixed, pos, is_uav, node, cand, radio, obs, 5.0, beta=4,
                                  radios=radios)
    for c in range(k):
        moved = pos.copy()
        moved[node] = cand[c]
        ev = evaluate_network(moved, is_uav, radio, obs, 5.0, beta=4, radios=radios)
        assert metrics.gmc[c] == ev.gmc and metrics.mgmc[c] == ev.mgmc
        assert metrics.beta[c] == ev.beta and metrics.wcc[c] == ev.wcc
        np.testing.assert_array_equal(metrics.edges[c], ev.tree_edges)


def test_different_radios_use_the_weaker_direction():
    pos, is_uav, obs, rng = scene(11, 6, 2)
    radios = NodeRadios(rng.uniform(0.001, 0.1, 6), rng.uniform(1e-10, 1e-8, 6),
                        np.ones(6))
    ev = evaluate_network(pos, is_uav, RADIO, obs, 1.0, radios=radios)
    assert not np.array_equal(ev.weights, ev.weights.T)
    u = undirected_weights(ev.weights)
    np.testing.assert_array_equal(ev.link_weights, u)
    i, j = ev.tree_edges.T
    np.testing.assert_array_equal(ev.tree_weights, u[i, j])
    ref = tree_metrics(u, 1.0)
    assert ev.gmc == ref.gmc[0] and ev.beta == ref.beta[0]


def test_result_object():
    pos, is_uav, obs, _ = scene(5, 7, 2)
    ev = evaluate_network(pos, is_uav, RADIO, obs, 20.0)
    a = ev.adjacency()
    assert ev.n == 7 and a.sum() == 12 and np.array_equal(a, a.T)
    assert np.all(ev.tree_edges[:, 0] < ev.tree_edges[:, 1])
    assert ev.metrics.gmc == ev.gmc and ev.metrics.mgmc_beta == ev.beta
    assert ev.gmc == pytest.approx(float(np.sum(a * ev.weights)))  # Eq. 9 literally


class BadObstruction:
    def __init__(self, result):
        self.result = result

    def lengths_m(self, a_m, b_m):
        return self.result(len(a_m))


@pytest.mark.parametrize("result", [
    lambda k: np.full(k, np.nan),
    lambda k: -np.ones(k),
    lambda k: np.zeros(k + 1),
])
def test_bad_obstruction_output_is_an_error(result):
    pos = np.array([[0.0, 0, 0], [10.0, 0, 0], [0, 10.0, 0]])
    with pytest.raises(ValueError, match="obstruction"):
        link_weights(pos, np.zeros(3, bool), RADIO, BadObstruction(result))


def test_bad_arguments_are_named():
    pos = np.array([[0.0, 0, 0], [10.0, 0, 0], [0, 10.0, 0]])
    flags = np.zeros(3, bool)
    fixed = link_weights(pos, flags, RADIO, None)
    with pytest.raises(ValueError, match="pos_m"):
        link_weights(pos[:, :2], flags, RADIO, None)
    with pytest.raises(ValueError, match="node"):
        candidate_weights(fixed, pos, flags, 3, pos, RADIO, None)
    with pytest.raises(ValueError, match="candidates_m"):
        candidate_weights(fixed, pos, flags, 0, pos[:, :2], RADIO, None)
    with pytest.raises(ValueError, match="candidates_m"):
        candidate_weights(fixed, pos, flags, 0, np.full((1, 3), np.inf), RADIO, None)
    with pytest.raises(ValueError, match="fixed_weights"):
        candidate_weights(fixed[:2, :2], pos, flags, 0, pos, RADIO, None)
