"""Plan consistency: with peers, a new plan stays within `replan_levels` grid levels of the
latest shared plan wherever both hold a command, while such a plan is safe
(`companion.control.safety`, "Plan consistency").

Oracles: the consistency of a leaf is checked by brute force at the midpoint of every
interval between the two plans' breakpoints (both are piecewise constant, so that is
exact); the planners' choices against the lexicographic order written out by hand.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from companion.control.planners import make_planner
from companion.control.planning import PlanInputs, UavTrack, build_problem
from companion.control.safety import OwnPlan, consistent_leaves
from protocol.airspace import Airspace, Separation
from protocol.params import FleetParams, PlannerParams, RadioParams

FLEET = FleetParams()
PLANNER = PlannerParams(population=10, generations=6)
RADIO = RadioParams()
PLANNERS = ("ga", "exhaustive", "random", "loiter")
AIR = Airspace(((-900.0, -900.0), (900.0, -900.0), (900.0, 900.0), (-900.0, 900.0)), None, (),
               Separation(50.0, 15.0))


def _brute_consistent(own: OwnPlan, times_s, seq, levels: int) -> bool:
    old_t, old_u = own.times_s, np.rint(own.commands_rad_s / 0.1)
    cuts = np.union1d(old_t, times_s)
    cuts = cuts[(cuts >= times_s[0]) & (cuts <= times_s[-1])]
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        m = 0.5 * (a + b)
        k = int(np.searchsorted(times_s, m, side="right")) - 1
        if m < old_t[0]:
            continue  # before the old plan: nothing to keep to
        j = min(int(np.searchsorted(old_t, m, side="right")) - 1, len(old_u) - 1)
        if abs(int(seq[k]) - old_u[j]) > levels:
            return False
    return True


def test_consistency_of_every_leaf_matches_the_brute_force():
    rng = np.random.default_rng(5)
    steps = np.array(PLANNER.horizon_steps_s)
    for _ in range(40):
        t0 = 100.0 + rng.uniform(0, 1)
        times = t0 + np.concatenate([[0.0], np.cumsum(steps)])
        # The old plan: made 0.5-2 s earlier, or with other steps.
        old_steps = steps if rng.random() < 0.5 else rng.uniform(0.3, 6.0, int(rng.integers(1, 7)))
        old_t = t0 - rng.choice([0.5, 1.0, 2.0]) + np.concatenate([[0.0], np.cumsum(old_steps)])
        own = OwnPlan(old_t, 0.1 * rng.integers(-2, 3, len(old_steps)))
        seqs = rng.integers(-2, 3, (200, len(steps)))
        levels = int(rng.integers(0, 3))
        got = consistent_leaves(own, times, seqs, 0.1, levels)
        want = [_brute_consistent(own, times, s, levels) for s in seqs]
        np.testing.assert_array_equal(got, want)


def test_own_plan_rejects_bad_shapes_and_values():
    with pytest.raises(ValueError, match="OwnPlan"):
        OwnPlan(np.array([0.0, 1.0]), np.array([0.1, 0.2]))
    with pytest.raises(ValueError, match="increasing"):
        OwnPlan(np.array([0.0, 0.0, 1.0]), np.array([0.1, 0.2]))
    with pytest.raises(ValueError, match="finite"):
        OwnPlan(np.array([0.0, 1.0, 2.0]), np.array([0.1, math.nan]))


def _inputs(rng, *, own_plan, peers=True, planner=PLANNER):
    own = np.array([0.0, 0.0, rng.uniform(-math.pi, math.pi), 0.0])
    times = 100.0 + np.arange(0.0, 21.0)
    tracks, ids = [], []
    if peers:
        for _ in range(2):
            p0 = rng.uniform(-500, 500, 2)
            vel = rng.uniform(-20, 20, 2)
            pos = np.column_stack([p0 + np.outer(times - 100.0, vel), np.full(21, 100.0)])
            tracks.append(UavTrack(times, pos))
            ids.append(int(rng.integers(1, 3)))
    ground = np.repeat(rng.uniform(-300, 300, (1, 4, 3)), planner.horizon_len + 1, axis=0)
    ground[..., 2] = 1.5
    return PlanInputs(own_state_enu=own, previous_command_rad_s=0.0, altitude_m=100.0,
                      ground_enu_m=ground, peer_tracks=tuple(tracks), plan_for_s=100.0,
                      desired_weight=20.0, radio=RADIO, fleet=FLEET, planner=planner,
                      airspace=AIR, own_id=3, peer_ids=tuple(ids), own_plan=own_plan)


def _old_plan(rng):
    """A plan made one period ago, its first command the one just executed (0)."""
    t = 99.5 + np.concatenate([[0.0], np.cumsum(PLANNER.horizon_steps_s)])
    u = [0]
    for _ in range(PLANNER.horizon_len - 1):
        u.append(int(np.clip(u[-1] + rng.integers(-1, 2), -2, 2)))
    return OwnPlan(t, 0.1 * np.array(u))


def _continuation(own: OwnPlan, times_s):
    """The old plan's commands at the new steps' starts (its last one held)."""
    j = np.searchsorted(own.times_s, times_s[:-1], side="right") - 1
    return np.rint(own.commands_rad_s[np.minimum(j, len(own.commands_rad_s) - 1)] / 0.1
                   ).astype(np.int64)


@pytest.mark.parametrize("name", PLANNERS)
def test_every_planner_flies_a_safe_consistent_plan_when_there_is_one(name):
    rng = np.random.default_rng(21)
    planner = make_planner(name)
    tested = 0
    for _ in range(15):
        prob = build_problem(_inputs(rng, own_plan=_old_plan(rng)))
        good = prob.leaf_safe & prob.leaf_consistent
        if not good.any() or good.all():
            continue
        tested += 1
        result = planner.plan(prob, np.random.default_rng(0))
        leaf = prob.leaf_index(np.rint(result.commands_rad_s / 0.1).astype(int))[0]
        assert prob.leaf_safe[leaf] and prob.leaf_consistent[leaf], name
        # J_d decides among the safe consistent leaves only.
        if name == "exhaustive":
            assert prob.leaf_costs[leaf] == prob.leaf_costs[good].min()
    assert tested >= 3


def test_the_shifted_old_plan_is_always_consistent():
    rng = np.random.default_rng(3)
    for _ in range(20):
        own = _old_plan(rng)
        prob = build_problem(_inputs(rng, own_plan=own))
        cont = _continuation(own, prob.times_s)
        leaf = prob.leaf_index(cont)[0]
        assert leaf >= 0 and prob.leaf_consistent[leaf]


def test_safety_comes_before_consistency():
    # A peer right where the old plan goes: no consistent leaf is safe, a safe one is flown.
    t = 100.0 + np.arange(0.0, 21.0)
    own_t = 99.5 + np.concatenate([[0.0], np.cumsum(PLANNER.horizon_steps_s)])
    old = OwnPlan(own_t, np.zeros(PLANNER.horizon_len))  # straight on, east
    # A peer held 180 m ahead on the old plan's line: only a harder turn than the old
    # plan allows passes it.
    peer = UavTrack(t, np.column_stack([np.full(21, 180.0), np.zeros(21), np.full(21, 100.0)]))
    base = _inputs(np.random.default_rng(0), own_plan=old)
    inputs = dataclasses.replace(base, own_state_enu=np.array([0.0, 0.0, 0.0, 0.0]),
                                 peer_tracks=(peer,), peer_ids=(1,))
    prob = build_problem(inputs)
    assert prob.any_safe and not (prob.leaf_safe & prob.leaf_consistent).any()
    for name in PLANNERS:
        result = make_planner(name).plan(prob, np.random.default_rng(1))
        leaf = prob.leaf_index(np.rint(result.commands_rad_s / 0.1).astype(int))[0]
        assert prob.leaf_safe[leaf], name
        assert result.safety in ("ok", "substituted")


def test_in_conflict_consistency_only_breaks_ties_of_separation_and_area():
    own = np.array([0.0, 0.0, 0.0, 0.0])
    t = 100.0 + np.arange(0.0, 21.0)
    peer = UavTrack(t, np.column_stack([150.0 - 20.0 * (t - 100.0), np.zeros(21),
                                        np.full(21, 100.0)]))
    own_t = 99.5 + np.concatenate([[0.0], np.cumsum(PLANNER.horizon_steps_s)])
    for old_levels in ([0, 0, 0, 0, 0], [0, 1, 2, 2, 2], [0, -1, -1, 0, 1]):
        base = _inputs(np.random.default_rng(0), own_plan=OwnPlan(own_t, 0.1 * np.array(
            old_levels, dtype=float)))
        prob = build_problem(dataclasses.replace(base, own_state_enu=own, peer_tracks=(peer,),
                                                 peer_ids=(1,)))
        assert not prob.any_safe
        keys = [(-min(prob.leaf_slack_m[i], 0.0), prob.leaf_violation_m_s[i],
                 not prob.leaf_consistent[i], prob.leaf_costs[i], i)
                for i in range(len(prob.sequences))]
        want = prob.sequences[min(keys)[-1]]
        for name in PLANNERS:
            result = make_planner(name).plan(prob, np.random.default_rng(3))
            assert result.safety == "conflict"
            np.testing.assert_array_equal(np.rint(result.commands_rad_s / 0.1).astype(int), want)


def test_no_peers_or_replan_levels_off_leaves_the_problem_as_it_was():
    rng = np.random.default_rng(9)
    old = _old_plan(rng)
    alone = build_problem(_inputs(np.random.default_rng(1), own_plan=old, peers=False))
    assert alone.leaf_consistent.all()
    off = PlannerParams(population=10, generations=6, replan_levels=-1)
    a = build_problem(_inputs(np.random.default_rng(2), own_plan=old, planner=off))
    b = build_problem(_inputs(np.random.default_rng(2), own_plan=None, planner=off))
    assert a.leaf_consistent.all()
    np.testing.assert_array_equal(a.penalty_tables()[2], b.penalty_tables()[2])


@pytest.mark.parametrize("bad", [-2, 1.5, True, "1"])
def test_replan_levels_must_be_an_integer_from_minus_one(bad):
    with pytest.raises(ValueError, match="replan_levels"):
        PlannerParams(replan_levels=bad)


def test_consistency_applies_only_within_replan_range_of_a_peer():
    t = 100.0 + np.arange(0.0, 21.0)
    own_t = 99.5 + np.concatenate([[0.0], np.cumsum(PLANNER.horizon_steps_s)])
    old = OwnPlan(own_t, np.zeros(PLANNER.horizon_len))
    base = _inputs(np.random.default_rng(0), own_plan=old)
    for x_m in (600.0, 1500.0):
        peer = UavTrack(t, np.column_stack([np.full(21, x_m), np.full(21, 300.0),
                                            np.full(21, 100.0)]))
        prob = build_problem(dataclasses.replace(
            base, own_state_enu=np.array([0.0, 0.0, 0.0, 0.0]), peer_tracks=(peer,),
            peer_ids=(1,)))
        near = prob.leaf_slack_m.min() < PLANNER.replan_range_m
        assert near == (x_m == 600.0)
        assert prob.leaf_consistent.all() == (not near)


def test_a_safe_answer_off_the_shared_plan_is_realigned_an_unsafe_one_substituted():
    rng = np.random.default_rng(21)
    for _ in range(30):
        prob = build_problem(_inputs(rng, own_plan=_old_plan(rng)))
        good = prob.leaf_safe & prob.leaf_consistent
        stray = np.nonzero(prob.leaf_safe & ~prob.leaf_consistent)[0]
        unsafe = np.nonzero(~prob.leaf_safe)[0]
        if not good.any() or not stray.size or not unsafe.size:
            continue
        for leaves, state in ((stray, "realigned"), (unsafe, "substituted")):
            seq, got = prob.enforce(prob.sequences[leaves[0]])
            assert got == state
            leaf = prob.leaf_index(seq)[0]
            assert good[leaf]
        return
    pytest.fail("no scene with safe consistent, safe stray and unsafe leaves")


def test_penalised_costs_rank_consistent_then_stray_safe_then_unsafe():
    rng = np.random.default_rng(21)
    seen = 0
    for _ in range(30):
        prob = build_problem(_inputs(rng, own_plan=_old_plan(rng)))
        cost = prob.penalised_cost(prob.sequences)
        good = prob.leaf_safe & prob.leaf_consistent
        stray = prob.leaf_safe & ~prob.leaf_consistent
        if not (good.any() and stray.any() and (~prob.leaf_safe).any()):
            continue
        seen += 1
        np.testing.assert_array_equal(cost[good], prob.leaf_costs[good])  # J_d itself
        assert cost[good].max() < cost[stray].min()
        assert cost[stray].max() < cost[~prob.leaf_safe].min()
        assert cost[~prob.leaf_safe].min() == prob.infeasible_penalised_cost
    assert seen >= 2
