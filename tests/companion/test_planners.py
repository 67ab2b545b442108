"""Planners: exhaustive against brute force, GA against exhaustive, Eqs. 34-42, baselines,
anytime budgets, the registry and the one-call planning step."""

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.comms.network import evaluate_network
from companion.comms.obstruction import Obstruction
from companion.control.command_grid import CommandGrid
from companion.control.fixed_wing import propagate
from companion.control.nmpc_cost import PlanningProblem
from companion.control.planners import PLANNERS, STOP_REASONS, make_planner
from companion.control.planners.base import Budget
from companion.control.planners.ga import (
    GaPlanner,
    _breed,
    _crossover_draws,
    _generation,
    _generation_draws,
    _mutation_draws,
    _pairwise_sum,
    _roulette_draws,
    _search_draws,
    _wheel_kernel,
    crossover,
    mutate,
    roulette,
    selection_percentages,
    wheel,
)
from companion.control.planning import (
    PlanInputs,
    UavTrack,
    build_problem,
    horizon_times_s,
    plan_step,
    track_positions_m,
)
from protocol.buildings import load_city
from protocol.params import FleetParams, PlannerParams, RadioParams
from sitl_sim.citygen import CityParams, generate_city
from tests.companion.test_nmpc_cost import brute_force_costs, fixed_positions, random_scene

RADIO = RadioParams()
FLEET = FleetParams()
GRID = CommandGrid.from_fleet(FLEET)


def scene_problem(seed, planner=None, *, n_other=2, n_ground=12, w_d=10.0, spread_m=600.0,
                  prev_level=None):
    rng = np.random.default_rng(seed)
    planner = planner or PlannerParams()
    own, start, vel, is_uav = random_scene(rng, planner.horizon_len, n_other, n_ground,
                                           spread_m)
    times = np.concatenate([[0.0], np.cumsum(planner.horizon_steps_s)])
    fixed = fixed_positions(start, vel, times)
    prev = own[3] if prev_level is None else prev_level * 0.1
    prob = PlanningProblem(own, prev, fixed, is_uav, w_d, altitude_m=100.0, radio=RADIO,
                           fleet=FLEET, planner=planner)
    return prob, (own, GRID.level_of(prev), fixed, is_uav, w_d, planner)


class StepClock:
    """A fake clock advancing ``step_s`` at every reading."""

    def __init__(self, step_s):
        self.t, self.step_s, self.reads = 0.0, step_s, 0

    def __call__(self):
        self.reads += 1
        self.t += self.step_s
        return self.t


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_exhaustive_equals_brute_force_search(seed):
    planner = PlannerParams(horizon_steps_s=(0.5, 4.5, 5.0))
    prob, args = scene_problem(seed, planner, n_ground=6)
    want, _ = brute_force_costs(*args, None, sim=propagate)
    best_seq = min(want, key=want.get)
    res = make_planner("exhaustive").plan(prob)
    assert res.stop_reason == "exhausted" and res.evaluations == len(want)
    assert res.cost == pytest.approx(want[best_seq], rel=1e-12)
    assert tuple(GRID.snap(res.commands_rad_s)) == best_seq


def test_exhaustive_equals_brute_force_in_a_generated_city():
    # The paper's scene: 3 UAVs, 12 ground vehicles, 30 buildings, exact obstruction.
    city = generate_city(CityParams(), np.random.default_rng(5), seed=5)
    sc = city.scenario
    obs = Obstruction(load_city(sc))
    planner = PlannerParams(horizon_steps_s=(0.5, 4.5, 5.0))
    ground = np.array([g.position_m for g in sc.ground])
    others = np.array([u.position_m for u in sc.uavs[1:]])
    fixed = np.broadcast_to(np.vstack([others, ground]), (4, 14, 3)).copy()
    fixed[:, 2:, 0] += np.array([0.0, 0.5, 5.0, 10.0])[:, None] * 8.0  # ground drives east
    is_uav = np.arange(14) < 2
    me = sc.uavs[0]
    own = np.array([me.position_m[0], me.position_m[1], me.heading_rad, 0.0])
    w_d = 3.0
    prob = PlanningProblem(own, 0.0, fixed, is_uav, w_d, altitude_m=100.0, radio=sc.radio,
                           fleet=sc.fleet, planner=planner, obstruction=obs)
    want, beta = brute_force_costs(own, 0, fixed, is_uav, w_d, planner, obs, sim=propagate)
    assert prob.beta == beta > 0
    pos0 = np.vstack([[own[0], own[1], 100.0], fixed[0]])
    assert evaluate_network(pos0, np.concatenate([[True], is_uav]), sc.radio, obs,
                            w_d).inside_m.max() > 0  # buildings do block some links
    res = make_planner("exhaustive").plan(prob)
    best_seq = min(want, key=want.get)
    assert res.cost == pytest.approx(want[best_seq], rel=1e-12)
    assert tuple(GRID.snap(res.commands_rad_s)) == best_seq


def test_ga_within_two_percent_of_exhaustive_over_50_scenes():
    # The paper's dynamic setting without buildings: 3 UAVs, 12 ground vehicles, Table 2.
    # Scenes whose current network has no weak link (beta = 0) are trivial and skipped.
    ga, ex = make_planner("ga"), make_planner("exhaustive")
    gaps, spans, seed = [], [], 100
    while len(gaps) < 50:
        prob, _ = scene_problem(seed, spread_m=800.0)
        seed += 1
        if prob.beta == 0:
            continue
        best = ex.plan(prob).cost
        got = ga.plan(prob, np.random.default_rng(seed)).cost
        assert got >= best * (1 - 1e-12)
        gaps.append((got - best) / best)
        spans.append((got - best) / (prob.worst_cost - best))  # 0 optimal, 1 worst
    mean_gap = float(np.mean(gaps))
    print(f"GA vs exhaustive over 50 scenes: mean gap {100 * mean_gap:.4f} % of J_d, max "
          f"{100 * max(gaps):.4f} %; {100 * float(np.mean(spans)):.3f} % of the worst-best "
          f"span; optimum found in {sum(g < 1e-12 for g in gaps)}/50")
    assert mean_gap <= 0.02


def test_ga_repeats_bitwise_for_a_seed():
    prob, _ = scene_problem(7)
    ga = GaPlanner()
    a = ga.plan(prob, np.random.default_rng(42))
    b = ga.plan(prob, np.random.default_rng(42))
    assert np.array_equal(a.commands_rad_s, b.commands_rad_s)
    assert a.cost == b.cost and a.evaluations == b.evaluations
    assert np.array_equal(a.states, b.states)
    # Another seed draws another search (its populations differ).
    pops = []
    for seed in (1, 2):
        rng = np.random.default_rng(seed)
        pops.append(GRID.random_walk(prob.previous_level, 5, rng, size=15))
    assert not np.array_equal(*pops)


def reference_ga(problem, rng, p):
    """The GA of Sec. 4.2.5 written with the numpy operators, for `GaPlanner` to match."""
    m, prev = p.population, problem.previous_level
    pop = problem.grid.random_walk(prev, problem.n_steps, rng, size=m)
    cost = problem.penalised_cost(pop)
    i = int(np.argmin(cost))
    best, best_cost = pop[i].copy(), float(cost[i])
    for g in range(1, p.generations):
        children = crossover(pop[roulette(cost, p.fitness_exponent, rng)], rng)
        final = g >= p.generations - p.final_generations
        children = mutate(children, prev, p.final_mutation_prob if final else p.mutation_prob,
                          rng)
        if p.elitism:
            children[-1] = best
        pop, cost = children, problem.penalised_cost(children)
        i = int(np.argmin(cost))
        if cost[i] < best_cost:
            best, best_cost = pop[i].copy(), float(cost[i])
    return best, best_cost


@settings(max_examples=200, deadline=None)
@given(st.integers(2, 20), st.integers(1, 8), st.sampled_from([0.0, 0.17, 0.5, 1.0]),
       st.sampled_from([0.5, 1.0, 2.0]), st.integers(-2, 2), st.integers(0, 2**32 - 1))
def test_breed_is_roulette_crossover_and_mutation(m, n, prob, b, prev, seed):
    rng = np.random.default_rng(seed)
    pop = rng.integers(-3, 4, size=(m, n))
    cost = rng.choice([0.0, 1e-3, 1.0, 7.5, 1e9], size=m) * rng.uniform(0.5, 2.0, size=m)
    ref_rng, rng = np.random.default_rng(seed + 1), np.random.default_rng(seed + 1)
    want = mutate(crossover(pop[roulette(cost, b, ref_rng)], ref_rng), prev, prob, ref_rng)
    mu = _roulette_draws(m, rng)
    x, y, c = _crossover_draws(m, n, rng)
    hit, a = _mutation_draws(m, n, prob, rng)
    got = _breed(pop, wheel(cost, b), mu, x, y, c, hit, a, prev)
    assert np.array_equal(got, want)
    assert rng.bit_generator.state == ref_rng.bit_generator.state  # the same draws


@settings(max_examples=200, deadline=None)
@given(st.integers(2, 40), st.integers(1, 9), st.sampled_from([0.0, 0.17, 0.5, 1.0]),
       st.integers(0, 2**32 - 1))
def test_the_compiled_draws_are_numpys_bit_for_bit(m, n, prob, seed):
    rng, ref_rng = np.random.default_rng(seed), np.random.default_rng(seed)
    for _ in range(3):  # and the generator is left where numpy leaves it
        got = _generation_draws(rng, m, n, prob)
        want = (_roulette_draws(m, ref_rng), *_crossover_draws(m, n, ref_rng),
                *_mutation_draws(m, n, prob, ref_rng))
        for g, w in zip(got, want, strict=True):
            assert g.dtype == w.dtype and g.shape == w.shape
            assert np.array_equal(g, w)
    assert rng.bit_generator.state == ref_rng.bit_generator.state


@settings(max_examples=100, deadline=None)
@given(st.integers(2, 30), st.integers(1, 8), st.lists(st.sampled_from([0.0, 0.17, 0.5, 1.0]),
                                                       max_size=15),
       st.integers(0, 2**32 - 1))
def test_a_searchs_draws_are_its_generations_draws_in_turn(m, n, probs, seed):
    rng, ref_rng = np.random.default_rng(seed), np.random.default_rng(seed)
    got = _search_draws(rng, m, n, np.array(probs, dtype=np.float64))
    for g, prob in enumerate(probs):
        want = _generation_draws(ref_rng, m, n, prob)
        for all_g, w in zip(got, want, strict=True):
            assert all_g.dtype == w.dtype and all_g[g].shape == w.shape
            assert np.array_equal(all_g[g], w)
    assert all(len(d) == len(probs) for d in got)
    assert rng.bit_generator.state == ref_rng.bit_generator.state


def test_pairwise_sum_is_numpys_sum_bit_for_bit():
    rng = np.random.default_rng(5)
    for n in list(range(0, 300)) + [511, 1000, 4099]:
        a = rng.uniform(0, 1, n) * 10.0 ** rng.uniform(-6, 6, n)
        assert _pairwise_sum(a, 0, n) == np.sum(a), n


@settings(max_examples=300, deadline=None)
@given(st.integers(1, 40), st.sampled_from([0.5, 1.0, 2.0, 1.5, 3.0]),
       st.integers(0, 2**32 - 1))
def test_the_compiled_wheel_is_numpys_bit_for_bit(m, b, seed):
    rng = np.random.default_rng(seed)
    cost = rng.choice([0.0, 1e-3, 1.0, 7.5, 1e9], size=m) * rng.uniform(0.5, 2.0, size=m)
    if seed % 2:
        cost[cost == 0.0] = 0.25
    assert np.array_equal(_wheel_kernel(cost, b), wheel(cost, b))


@pytest.mark.parametrize("seed", range(4))
def test_a_compiled_generation_is_breed_elite_and_penalised_cost(seed):
    prob, _ = scene_problem(400 + seed, prev_level=seed % 5 - 2)
    rng = np.random.default_rng(seed)
    m, n, prev = 15, prob.n_steps, prob.previous_level
    pop = prob.grid.random_walk(prev, n, rng, size=m)
    cost = prob.penalised_cost(pop)
    best = pop[int(np.argmin(cost))].copy()
    mu = _roulette_draws(m, rng)
    x, y, c = _crossover_draws(m, n, rng)
    hit, a = _mutation_draws(m, n, 0.5, rng)
    for use_elite in (True, False):
        children, got, i = _generation(pop, cost, 1.0, mu, x, y, c, hit, a, prev, best,
                                       use_elite, *prob.penalty_tables())
        want = _breed(pop, wheel(cost, 1.0), mu, x, y, c, hit, a, prev)
        if use_elite:
            want[-1] = best
        assert np.array_equal(children, want)
        assert np.array_equal(got, prob.penalised_cost(want))
        assert i == int(np.argmin(got))


@pytest.mark.parametrize("seed", range(6))
def test_ga_planner_equals_the_ga_of_the_numpy_operators(seed):
    params = [PlannerParams(), PlannerParams(elitism=False, population=9, generations=7),
              PlannerParams(horizon_steps_s=(0.5, 4.5, 5.0))][seed % 3]
    prob, _ = scene_problem(300 + seed, params, prev_level=seed % 5 - 2)
    rng, ref_rng = np.random.default_rng(seed), np.random.default_rng(seed)
    res = GaPlanner().plan(prob, rng)
    best, best_cost = reference_ga(prob, ref_rng, params)
    assert np.array_equal(GRID.snap(res.commands_rad_s), best)
    assert res.cost == best_cost
    assert rng.bit_generator.state == ref_rng.bit_generator.state


def test_ga_result_is_feasible_best_ever_and_counts_evaluations():
    for seed in range(5):
        prob, _ = scene_problem(200 + seed, prev_level=2)
        for elitism in (True, False):
            params = PlannerParams(elitism=elitism)
            res = GaPlanner(params).plan(prob, np.random.default_rng(seed))
            seq = GRID.snap(res.commands_rad_s)
            assert prob.feasible(seq)[0]
            assert res.cost == prob.cost(seq)[0]
            assert res.evaluations == params.population * params.generations
            assert res.stop_reason == "generations"
            # Never worse than the best of the initial population (the same first draws).
            init = GRID.random_walk(prob.previous_level, 5, np.random.default_rng(seed), 15)
            assert res.cost <= prob.cost(init).min()


def test_ga_handles_a_one_step_horizon_and_zero_costs():
    planner = PlannerParams(horizon_steps_s=(0.5,), population=4, generations=3)
    prob = PlanningProblem(np.zeros(4), 0.0, np.zeros((2, 0, 3)), np.zeros(0, bool), 20.0,
                           altitude_m=100.0, radio=RADIO, fleet=FLEET, planner=planner)
    res = GaPlanner().plan(prob, np.random.default_rng(0))
    assert res.cost == 0.0 and res.command_rad_s == 0.0  # J_d = 0.5 (u / omega_max)^2


def test_selection_percentages_are_eqs_34_and_38_to_40():
    j = np.array([4.0, 1.0, 2.0, 8.0])
    for b in (1.0, 2.0, 0.5):
        f = 1.0 / j**b  # Eq. 34
        want = f / f.sum() * 100.0  # Eqs. 38-40 (before the cumulative sum)
        assert selection_percentages(j, b) == pytest.approx(want, rel=1e-14)
    # Huge penalised costs do not underflow the wheel; zeros take all of it.
    assert selection_percentages(np.array([1e300, 1e12]), 3.0).sum() == pytest.approx(100.0)
    assert selection_percentages(np.array([0.0, 3.0, 0.0]), 1.0).tolist() == [50, 0, 50]
    with pytest.raises(ValueError, match="penalised_cost"):
        selection_percentages(np.array([1.0, np.nan]), 1.0)


def test_roulette_is_eq_41_first_index_at_or_above_mu():
    j = np.array([3.0, 1.0, 6.0, 2.0, 4.0])
    picks = roulette(j, 1.0, np.random.default_rng(9))
    mu = np.random.default_rng(9).uniform(0.0, 100.0, size=5)
    f = 1.0 / j
    fc = [sum(f[: i + 1]) / f.sum() * 100.0 for i in range(5)]  # Eq. 40
    want = [min(i for i in range(5) if fc[i] - m >= 0) for m in mu]  # Eq. 41
    assert picks.tolist() == want
    # Over many draws each chromosome is picked in proportion to its fitness.
    many = np.concatenate([roulette(j, 1.0, np.random.default_rng(s)) for s in range(4000)])
    freq = np.bincount(many, minlength=5) / len(many)
    assert freq == pytest.approx(f / f.sum(), abs=0.01)


def test_crossover_is_single_point_between_two_parents():
    rng = np.random.default_rng(3)
    breeding = np.arange(8 * 5).reshape(8, 5)  # every gene tells its parent and position
    kids = crossover(breeding, rng)
    cuts = set()
    for kid in kids:
        head, tail = kid // 5, kid % 5
        assert tail.tolist() == list(range(5))  # genes keep their position
        x, y = head[0], head[-1]
        c = int(np.argmax(head != x)) if np.any(head != x) else None
        assert c is not None and 1 <= c <= 4 and x != y  # two different slots
        assert np.all(head[:c] == x) and np.all(head[c:] == y)
        cuts.add(c)
    assert len(cuts) > 1


def test_mutation_follows_eq_42():
    rng = np.random.default_rng(4)
    pop = GRID.random_walk(0, 5, rng, size=200)
    assert np.array_equal(mutate(pop, 0, 0.0, rng), pop)
    all_hit = mutate(pop, 1, 1.0, np.random.default_rng(5))
    # Every gene is the (mutated) previous gene plus a in {-1, 0, +1}, from u_{-1} = 1.
    steps = np.diff(np.column_stack([np.ones(200, int), all_hit]), axis=1)
    assert set(np.unique(steps).tolist()) == {-1, 0, 1}
    # It may leave the grid (Eq. 28), which the penalty then catches.
    wide = mutate(np.full((500, 5), 2), 2, 1.0, np.random.default_rng(6))
    assert np.abs(wide).max() > 2


def test_mutation_rate_is_per_gene():
    # Column k holds 100 (k + 1): a mutated gene (its neighbour +- 1) always differs.
    pop = np.tile(100 * np.arange(1, 6), (20000, 1))
    for prob in (0.5, 0.17):
        out = mutate(pop, 0, prob, np.random.default_rng(8))
        assert np.mean(out != pop, axis=0) == pytest.approx([prob] * 5, abs=0.015)


def test_an_anytime_ga_draws_block_by_block_and_a_cut_leaves_the_generator_as_a_full_run(
        monkeypatch):
    import companion.control.planners.ga as ga

    blocks = []
    real = ga._search_draws
    monkeypatch.setattr(ga, "_search_draws", lambda rng, m, n, probs: (
        blocks.append(len(probs)), real(rng, m, n, probs))[1])
    # A generation count only the deadline ends: the draws come a block at a time.
    anytime, _ = scene_problem(32, PlannerParams(generations=10**9))
    res = GaPlanner().plan(anytime, np.random.default_rng(0), budget_s=100.0,
                           clock=StepClock(1.0))
    assert res.stop_reason == "deadline" and 32 < (res.evaluations // 15) - 1 < 100
    assert blocks and set(blocks) == {ga._DRAW_BLOCK}
    # The paper's 15 generations are one block: cut anywhere, the generator is left where
    # the whole search leaves it.
    prob, _ = scene_problem(33)
    blocks.clear()
    full_rng = np.random.default_rng(1)
    GaPlanner().plan(prob, full_rng)
    assert blocks == [14]
    for budget_s in (0.0, 1.0, 6.5):
        cut_rng = np.random.default_rng(1)
        cut = GaPlanner().plan(prob, cut_rng, budget_s=budget_s, clock=StepClock(1.0))
        assert cut.stop_reason == "deadline"
        assert cut_rng.bit_generator.state == full_rng.bit_generator.state


def test_budget_stops_ga_and_exhaustive_with_best_so_far():
    prob, _ = scene_problem(31)
    clock = StepClock(1.0)
    res = GaPlanner().plan(prob, np.random.default_rng(0), budget_s=4.5, clock=clock)
    assert res.stop_reason == "deadline"
    assert 15 <= res.evaluations < 15 * 15
    assert res.wall_time_s >= 4.5
    zero = GaPlanner().plan(prob, np.random.default_rng(0), budget_s=0.0, clock=StepClock(1.0))
    assert zero.stop_reason == "deadline" and zero.evaluations == 15
    init = GRID.random_walk(prob.previous_level, 5, np.random.default_rng(0), 15)
    assert zero.cost == prob.cost(init).min()
    ex = make_planner("exhaustive", chunk=10).plan(prob, budget_s=2.5, clock=StepClock(1.0))
    assert ex.stop_reason == "deadline" and 10 <= ex.evaluations < len(prob.sequences)
    assert ex.cost == prob.leaf_costs[: ex.evaluations].min()
    # A generous budget changes nothing.
    full = GaPlanner().plan(prob, np.random.default_rng(0), budget_s=1e9, clock=StepClock(1.0))
    free = GaPlanner().plan(prob, np.random.default_rng(0))
    assert full.stop_reason == "generations" and full.cost == free.cost
    with pytest.raises(ValueError, match="budget_s"):
        Budget(-1.0, clock)


def test_baselines():
    prob, _ = scene_problem(41, prev_level=-2)
    loiter = make_planner("loiter").plan(prob)
    assert loiter.commands_rad_s == pytest.approx([-0.1, 0.0, 0.1, 0.2, 0.2])
    cw = make_planner("loiter", direction=-1).plan(prob)
    assert cw.commands_rad_s == pytest.approx([-0.2] * 5)
    hold = make_planner("none").plan(prob)
    assert hold.commands_rad_s == pytest.approx([-0.2] * 5)
    r1 = make_planner("random").plan(prob, np.random.default_rng(3))
    r2 = make_planner("random").plan(prob, np.random.default_rng(3))
    assert np.array_equal(r1.commands_rad_s, r2.commands_rad_s)
    for res in (loiter, cw, hold, r1):
        assert res.stop_reason == "baseline" and res.evaluations == 1
        assert prob.feasible(GRID.snap(res.commands_rad_s))[0]
    best = make_planner("exhaustive").plan(prob).cost
    assert min(loiter.cost, hold.cost, r1.cost) >= best
    with pytest.raises(ValueError, match="direction"):
        make_planner("loiter", direction=0)


def test_loiter_settles_on_the_tightest_circle():
    planner = PlannerParams(horizon_steps_s=(0.5,) * 4)
    state, prev = np.array([0.0, 0.0, 0.0, 0.0]), 0.0
    for _ in range(120):  # 60 s of executing the first command only
        prob = PlanningProblem(state, prev, np.zeros((5, 0, 3)), np.zeros(0, bool), 20.0,
                               altitude_m=100.0, radio=RADIO, fleet=FLEET, planner=planner)
        res = make_planner("loiter").plan(prob)
        state, prev = res.states[1], res.command_rad_s
    assert prev == pytest.approx(0.2) and state[3] == pytest.approx(0.2, abs=1e-9)


def test_plan_result_contents():
    prob, _ = scene_problem(51)
    res = make_planner("ga").plan(prob, np.random.default_rng(1))
    assert res.planner == "ga" and res.stop_reason in STOP_REASONS
    assert res.command_rad_s == res.commands_rad_s[0]
    assert res.commands_rad_s.shape == (5,)
    assert res.times_s.tolist() == [0.0, 0.5, 5.0, 10.0, 15.0, 20.0]
    assert res.states.shape == (6, 4) and res.positions_m.shape == (6, 3)
    assert np.array_equal(res.states[0], prob.own_state)
    assert np.all(res.positions_m[:, 2] == 100.0) and res.wall_time_s >= 0


def test_registry_and_bad_planner_input():
    assert set(PLANNERS) == {"ga", "exhaustive", "random", "loiter", "none"}
    with pytest.raises(ValueError, match="unknown planner 'gaa'"):
        make_planner("gaa")
    prob, _ = scene_problem(61)
    with pytest.raises(ValueError, match="rng: the ga planner needs"):
        make_planner("ga").plan(prob)
    with pytest.raises(ValueError, match="rng: the random planner needs"):
        make_planner("random").plan(prob, rng=3)
    with pytest.raises(ValueError, match="params"):
        GaPlanner(params={"population": 3})
    with pytest.raises(ValueError, match="population"):
        PlannerParams(population=1)
    with pytest.raises(ValueError, match="generations"):
        PlannerParams(generations=0)
    with pytest.raises(ValueError, match="chunk"):
        make_planner("exhaustive", chunk=0)


def test_tracks_interpolate_linearly_and_hold_beyond_their_ends():
    tr = UavTrack(np.array([10.0, 12.0, 20.0]),
                  np.array([[0.0, 0.0, 100.0], [20.0, 40.0, 100.0], [100.0, 40.0, 100.0]]))
    got = track_positions_m(tr, np.array([9.0, 10.0, 11.0, 16.0, 25.0]))
    assert got.tolist() == [[0, 0, 100], [0, 0, 100], [10, 20, 100], [60, 40, 100],
                            [100, 40, 100]]
    with pytest.raises(ValueError, match="strictly increasing"):
        UavTrack(np.array([1.0, 1.0]), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="positions_m"):
        UavTrack(np.array([1.0, 2.0]), np.zeros((2, 2)))


def test_plan_step_builds_the_same_problem_as_by_hand():
    planner = PlannerParams()
    now = 100.0
    times = horizon_times_s(planner, now)
    assert times.tolist() == [100.0, 100.5, 105.0, 110.0, 115.0, 120.0]
    rng = np.random.default_rng(71)
    ground_xy = rng.uniform(-500, 500, (6, 4, 2))
    shared = [UavTrack(times - 0.5, rng.uniform(-500, 500, (6, 3))) for _ in range(2)]
    own = np.array([10.0, -30.0, 0.4, 0.1])
    inputs = dict(own_state_enu=own, previous_command_rad_s=0.1, altitude_m=120.0,
                  ground_enu_m=ground_xy, ground_height_m=1.5, peer_tracks=shared,
                  plan_for_s=now, desired_weight=15.0, radio=RADIO, fleet=FLEET, planner=planner)
    prob, res = plan_step(make_planner("exhaustive"), PlanInputs(**inputs))
    others = np.stack([track_positions_m(t, times) for t in shared], axis=1)
    ground = np.concatenate([ground_xy, np.full((6, 4, 1), 1.5)], axis=2)
    by_hand = PlanningProblem(own, 0.1, np.concatenate([others, ground], axis=1),
                              np.array([True, True, False, False, False, False]), 15.0,
                              altitude_m=120.0, radio=RADIO, fleet=FLEET, planner=planner,
                              now_s=now)
    assert np.array_equal(prob.leaf_costs, by_hand.leaf_costs)
    assert res.times_s[0] == now and res.cost == by_hand.leaf_costs.min()
    assert np.array_equal(build_problem(PlanInputs(**inputs)).leaf_costs, by_hand.leaf_costs)
    # The whole-step budget is shared: a fake clock that has run out leaves a deadline stop.
    _, late = plan_step(GaPlanner(), PlanInputs(**inputs), np.random.default_rng(0),
                        budget_s=0.5, clock=StepClock(1.0))
    assert late.stop_reason == "deadline"
    with pytest.raises(ValueError, match="ground_height_m"):
        build_problem(PlanInputs(**{**inputs, "ground_height_m": None}))
    with pytest.raises(ValueError, match=r"ground_enu_m: expected shape \(6, m, 2\)"):
        build_problem(PlanInputs(**{**inputs, "ground_enu_m": ground_xy[:5]}))
    with pytest.raises(ValueError, match="peer_tracks\\[0\\]"):
        build_problem(PlanInputs(**{**inputs, "peer_tracks": [np.zeros((6, 3))]}))


def test_exhaustive_sequences_are_every_feasible_one():
    prob, _ = scene_problem(81, PlannerParams(horizon_steps_s=(0.5, 1.0, 1.0, 2.0)),
                            prev_level=1)
    want = [s for s in itertools.product(range(-2, 3), repeat=4)
            if GRID.feasible(np.array([s]), 1)[0]]
    assert [tuple(s) for s in prob.sequences] == want


PROPERTY_PROBLEMS = {}


def property_problem(seed, prev_level):
    key = (seed, prev_level)
    if key not in PROPERTY_PROBLEMS:
        PROPERTY_PROBLEMS[key] = scene_problem(
            seed, PlannerParams(horizon_steps_s=(0.5, 2.0, 3.0, 4.0)), n_ground=5,
            prev_level=prev_level)[0]
    return PROPERTY_PROBLEMS[key]


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 7), prev_level=st.integers(-2, 2), rng_seed=st.integers(0, 2**31),
       name=st.sampled_from(sorted(PLANNERS)))
def test_every_plan_is_on_the_grid_feasible_and_no_better_than_the_optimum(seed, prev_level,
                                                                           rng_seed, name):
    prob = property_problem(seed, prev_level)
    res = make_planner(name).plan(prob, np.random.default_rng(rng_seed))
    levels = np.rint(res.commands_rad_s / GRID.step_rad_s)
    assert np.allclose(levels * GRID.step_rad_s, res.commands_rad_s, atol=1e-12)  # on the grid
    assert np.all(np.abs(res.commands_rad_s) <= FLEET.max_turn_rate_rad_s + 1e-12)  # Eq. 28
    assert prob.feasible(levels.astype(np.int64))[0]  # Eq. 29 from u_{-1}
    assert res.cost >= prob.leaf_costs.min()
    again = make_planner(name).plan(prob, np.random.default_rng(rng_seed))
    assert np.array_equal(again.commands_rad_s, res.commands_rad_s)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 7), prev_level=st.integers(-2, 2),
       seqs=st.lists(st.lists(st.integers(-4, 4), min_size=4, max_size=4), min_size=1,
                     max_size=12))
def test_penalised_cost_ranks_every_infeasible_sequence_last(seed, prev_level, seqs):
    prob = property_problem(seed, prev_level)
    seqs = np.array(seqs, dtype=np.int64)
    ok = GRID.feasible(seqs, prob.previous_level)
    assert np.array_equal(prob.feasible(seqs), ok)
    pen = prob.penalised_cost(seqs)
    assert np.all(pen[~ok] > prob.leaf_costs.max())
    assert np.all(pen[ok] == prob.cost(seqs)[ok])
