"""J_d over the candidate tree (Eqs. 26-31, 35): by hand, against brute force, bad input."""

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.comms.metrics import tree_metrics
from companion.comms.network import evaluate_network
from companion.comms.obstruction import Obstruction
from companion.comms.radio import NodeRadios
from companion.control.command_grid import CommandGrid
from companion.control.fixed_wing import propagate, reference_propagate
from companion.control.nmpc_cost import PlanningProblem, _tree_bottlenecks
from protocol.buildings import load_city
from protocol.params import FleetParams, PlannerParams, RadioParams
from sitl_sim.citygen import CityParams, generate_city

RADIO = RadioParams()
FLEET = FleetParams()


class BoxObstruction:
    """Exact in-building lengths over disjoint axis-aligned boxes (slab method).

    A plain-Python test double of the obstruction interface; counts its calls.
    """

    def __init__(self, boxes):
        self.boxes = np.asarray(boxes, dtype=float)
        self.calls = 0

    def lengths_m(self, a_m, b_m):
        self.calls += 1
        out = np.zeros(len(a_m))
        for k, (a, b) in enumerate(zip(a_m, b_m, strict=True)):
            d = b - a
            for bx in self.boxes:
                t0, t1 = 0.0, 1.0
                for ax in range(3):
                    if d[ax] == 0.0:
                        if not bx[ax] <= a[ax] <= bx[ax + 3]:
                            t0, t1 = 1.0, 0.0
                        continue
                    u0, u1 = sorted(((bx[ax] - a[ax]) / d[ax], (bx[ax + 3] - a[ax]) / d[ax]))
                    t0, t1 = max(t0, u0), min(t1, u1)
                if t1 > t0:
                    out[k] += (t1 - t0) * math.sqrt(float(d @ d))
        return out


def random_scene(rng, n_steps, n_other=2, n_ground=6, spread_m=600.0):
    """Fixed nodes (other UAVs at 100 m, ground at 1.5 m) drifting over the horizon."""
    n_f = n_other + n_ground
    start = rng.uniform(-spread_m, spread_m, (n_f, 3))
    start[:n_other, 2] = 100.0
    start[n_other:, 2] = 1.5
    vel = rng.uniform(-10, 10, (n_f, 3))
    vel[:, 2] = 0.0
    is_uav = np.arange(n_f) < n_other
    own = np.array([*rng.uniform(-200, 200, 2), rng.uniform(-math.pi, math.pi),
                    rng.choice([-0.2, -0.1, 0.0, 0.1, 0.2])])
    return own, start, vel, is_uav


def fixed_positions(start, vel, times):
    return start[None] + vel[None] * np.asarray(times)[:, None, None]


def brute_force_costs(own, prev_level, fixed, is_uav, w_d, planner, obstruction, *, sim):
    """Every feasible sequence simulated and scored from scratch (plain loops)."""
    grid = CommandGrid.from_fleet(FLEET)
    n = planner.horizon_len
    all_uav = np.concatenate([[True], is_uav])
    # beta from the current network: own at x_0, the others at t_0 (held fixed).
    pos0 = np.vstack([[own[0], own[1], 100.0], fixed[0]])
    beta = evaluate_network(pos0, all_uav, RADIO, obstruction, w_d).beta
    out = {}
    for seq in itertools.product(range(-2, 3), repeat=n):
        last, ok = prev_level, True
        for lv in seq:
            ok &= abs(lv) <= 2 and abs(lv - last) <= 1
            last = lv
        if not ok:
            continue
        u = np.array(seq) * grid.step_rad_s
        traj = sim(own, u, planner.horizon_steps_s, FLEET)
        total = 0.0
        for k in range(n + 1):
            pos = np.vstack([[traj[k, 0], traj[k, 1], 100.0], fixed[k]])
            ev = evaluate_network(pos, all_uav, RADIO, obstruction, w_d, beta=beta)
            if k < n:  # Eq. 31, the square of the sum as printed
                total += 0.5 * (planner.q_c_value * ev.mgmc
                                + planner.r_w * u[k] / FLEET.max_turn_rate_rad_s) ** 2
            else:  # Eq. 30
                j_z = {"gmc": ev.gmc, "wcc": ev.wcc, "mgmc": ev.mgmc}[planner.metric]
                total += planner.p_c * j_z
        out[seq] = total
    return out, beta


def make_problem(own, prev_rad_s, fixed, is_uav, w_d, planner, obstruction=None, **kw):
    return PlanningProblem(own, prev_rad_s, fixed, is_uav, w_d, altitude_m=100.0, radio=RADIO,
                           fleet=FLEET, planner=planner, obstruction=obstruction, **kw)


def test_terms_by_hand_on_a_tiny_scene():
    # One UAV flying straight east (u = 0 held), three ground nodes, no buildings, N = 2.
    planner = PlannerParams(horizon_steps_s=(0.5, 4.5))
    ground = np.array([[0.0, 0.0, 1.5], [700.0, 0.0, 1.5], [0.0, 800.0, 1.5]])
    fixed = np.broadcast_to(ground, (3, 3, 3))
    own = np.array([300.0, 200.0, 0.0, 0.0])
    w_d = 20.0
    prob = make_problem(own, 0.0, fixed, np.zeros(3, bool), w_d, planner)
    coef = 1e-9 * 1.0 / (1.0 * 0.01)  # sigma^2 gamma / (C P), Eq. 3-4

    def weights(uav_xy):
        pts = [np.array([*uav_xy, 100.0])] + list(ground)
        return {(i, j): coef * np.linalg.norm(pts[i] - pts[j]) ** 3
                for i in range(4) for j in range(i + 1, 4)}

    def mst_edges(w):
        # The cheapest of the 16 spanning trees of K4, by enumeration.
        best = None
        for edges in itertools.combinations(w, 3):
            parent = list(range(4))

            def find(x, parent=parent):
                while parent[x] != x:
                    x = parent[x]
                return x

            joined = 0
            for i, j in edges:
                ri, rj = find(i), find(j)
                if ri != rj:
                    parent[ri] = rj
                    joined += 1
            if joined == 3:
                total = sum(w[e] for e in edges)
                if best is None or total < best[0]:
                    best = (total, [w[e] for e in edges])
        return best[1]

    # beta at x_0 (Eq. 13-14): directed tree entries above W_d.
    tree0 = mst_edges(weights(own[:2]))
    beta = 2 * sum(e > w_d for e in tree0)
    assert beta == prob.beta and beta > 0

    def j_mgmc(tree):
        entries = sorted([e for e in tree for _ in range(2)], reverse=True)
        return sum(entries[:beta])

    seq = np.array([0, 0])
    xs = [300.0, 300.0 + 20 * 0.5, 300.0 + 20 * 5.0]  # straight east at 20 m/s
    trees = [mst_edges(weights((x, 200.0))) for x in xs]
    m = [j_mgmc(t) for t in trees]
    q_c = 1000.0 / 2  # p_c / N, Table 2
    running = [0.5 * (q_c * m[0]) ** 2, 0.5 * (q_c * m[1]) ** 2]  # Eq. 31 with u = 0
    phi = 1000.0 * m[2]  # Eq. 30 with J_z = J_mGMC
    terms = prob.terms(seq)
    assert terms.mgmc == pytest.approx(m, rel=1e-12)
    assert terms.running == pytest.approx(running, rel=1e-12)
    assert terms.terminal == pytest.approx(phi, rel=1e-12)
    assert prob.cost(seq)[0] == pytest.approx(sum(running) + phi, rel=1e-12)

    # A turning sequence: the control term enters with its sign, inside the square.
    seq = np.array([1, 2])
    traj = reference_propagate(own, [0.1, 0.2], [0.5, 4.5], FLEET)
    m = [j_mgmc(mst_edges(weights(traj[k, :2]))) for k in range(3)]
    want = (0.5 * (q_c * m[0] + 1.0 * 0.1 / 0.2) ** 2 + 0.5 * (q_c * m[1] + 1.0 * 0.2 / 0.2) ** 2
            + 1000.0 * m[2])
    assert prob.cost(seq)[0] == pytest.approx(want, rel=1e-6)

    # J_z = GMC and WCC in Phi (Eq. 30).
    for metric, fn in (("gmc", lambda t: 2 * sum(t)), ("wcc", max)):
        p2 = make_problem(own, 0.0, fixed, np.zeros(3, bool), w_d,
                          PlannerParams(horizon_steps_s=(0.5, 4.5), metric=metric))
        t = p2.terms(np.array([0, 0]))
        assert t.terminal == pytest.approx(1000.0 * fn(trees[2]), rel=1e-12)


@pytest.mark.parametrize(("metric", "prune"), [("mgmc", None), ("gmc", None), ("wcc", None),
                                              ("mgmc", True)])
@pytest.mark.parametrize("with_buildings", [False, True])
def test_tree_costs_equal_brute_force(metric, prune, with_buildings, monkeypatch):
    if prune:  # few first neighbours, so that the cycle-property pass has work to do
        monkeypatch.setattr("companion.control.nmpc_cost._PRUNE_NEIGHBOURS", 2)
    rng = np.random.default_rng(11 if with_buildings else 12)
    planner = PlannerParams(horizon_steps_s=(0.5, 2.0, 3.0), metric=metric)
    own, start, vel, is_uav = random_scene(rng, 3)
    times = np.concatenate([[0.0], np.cumsum(planner.horizon_steps_s)])
    fixed = fixed_positions(start, vel, times)
    obstruction = None
    if with_buildings:
        boxes = [(x, y, 0.0, x + 60.0, y + 60.0, rng.uniform(20, 120))
                 for x in (-400.0, -100.0, 200.0) for y in (-300.0, 0.0, 300.0)]
        obstruction = BoxObstruction(boxes)
    w_d = 4.0 if with_buildings else 15.0
    prob = make_problem(own, 0.1, fixed, is_uav, w_d, planner, obstruction,
                        prune_fixed_links=prune)
    if with_buildings:
        # All the problem's segments in one batch; pruning adds one for fixed links.
        assert obstruction.calls == (1 if prune is None else 2)
        if prune:
            assert 0 < prob.fixed_links_measured < 4 * 28
        pos0 = np.vstack([[own[0], own[1], 100.0], fixed[0]])
        assert evaluate_network(pos0, np.concatenate([[True], is_uav]), RADIO, obstruction,
                                w_d).inside_m.max() > 10.0
    want, beta = brute_force_costs(own, 1, fixed, is_uav, w_d, planner, obstruction,
                                   sim=propagate)
    assert prob.beta == beta > 0
    got = dict(zip(map(tuple, prob.sequences), prob.leaf_costs, strict=True))
    assert set(got) == set(want)
    for seq, cost in want.items():
        assert got[seq] == pytest.approx(cost, rel=1e-12, abs=1e-12)
    # Against the independent RK4 aircraft model the costs agree to its accuracy.
    if not with_buildings:
        ref, _ = brute_force_costs(own, 1, fixed, is_uav, w_d, planner, None,
                                   sim=reference_propagate)
        for seq, cost in ref.items():
            assert got[seq] == pytest.approx(cost, rel=1e-6)


def test_one_batched_obstruction_call_and_tree_size():
    rng = np.random.default_rng(3)
    planner = PlannerParams()
    own, start, vel, is_uav = random_scene(rng, 5)
    fixed = fixed_positions(start, vel, np.concatenate([[0.0], np.cumsum(
        planner.horizon_steps_s)]))
    obs = BoxObstruction([(0, 0, 0, 50, 50, 50)])
    prob = make_problem(own, 0.0, fixed, is_uav, 20.0, planner, obs)
    assert obs.calls == 1
    # From level 0 on the 5-level grid the clipped tree is the number of feasible prefixes.
    grid = CommandGrid.from_fleet(FLEET)
    prefixes = [1] + [len(grid.all_sequences(0, d)) for d in range(1, 6)]
    assert prob.depth_sizes.tolist() == prefixes
    assert len(prob.sequences) == prefixes[-1]
    # A grid without clipping within the horizon: 1 + 3 + 9 + 27 + 81 + 243.
    wide = FleetParams(max_turn_rate_rad_s=1.0)
    p2 = PlanningProblem(own[:3].tolist() + [0.0], 0.0, fixed, is_uav, 20.0, altitude_m=100.0,
                         radio=RADIO, fleet=wide, planner=planner)
    assert p2.n_tree_nodes == 364 and len(p2.sequences) == 243


def test_tree_bottlenecks_equal_path_maxima():
    rng = np.random.default_rng(13)
    w = rng.uniform(0, 10, (12, 12))
    w = np.triu(w, 1) + np.triu(w, 1).T
    tm = tree_metrics(w, 5.0)
    b = _tree_bottlenecks(tm.order[0], tm.parent[0], tm.tree_weights[0])
    adj = {v: [] for v in range(12)}
    for (i, j), e in zip(tm.edges[0], tm.tree_weights[0], strict=True):
        adj[i].append((j, e))
        adj[j].append((i, e))
    for s0 in range(12):
        best, stack = {s0: 0.0}, [s0]
        while stack:  # depth-first walk: the path maximum to every node
            v = stack.pop()
            for u, e in adj[v]:
                if u not in best:
                    best[u] = max(best[v], e)
                    stack.append(u)
        assert [b[s0, v] for v in range(12)] == [best[v] for v in range(12)]


def test_pruned_fixed_links_give_the_full_costs_in_a_generated_city():
    # 4 UAVs, 40 ground vehicles, 400 buildings: 43 fixed nodes, pruning forced on.
    city = generate_city(CityParams(n_buildings=400, n_ground=40, n_uavs=4),
                         np.random.default_rng(17), seed=17)
    sc = city.scenario
    obs = Obstruction(load_city(sc))
    planner = PlannerParams(horizon_steps_s=(0.5, 4.5, 5.0))
    rng = np.random.default_rng(18)
    ground = np.array([g.position_m for g in sc.ground])
    vel = np.zeros_like(ground)
    vel[:, :2] = rng.uniform(-10, 10, (len(ground), 2))
    others = np.array([u.position_m for u in sc.uavs[1:]])
    start = np.vstack([others, ground])
    fixed = fixed_positions(start, np.vstack([np.zeros_like(others), vel]), [0, 0.5, 5, 10])
    is_uav = np.arange(len(start)) < len(others)
    me = sc.uavs[0]
    own = np.array([me.position_m[0], me.position_m[1], me.heading_rad, 0.0])
    kw = dict(altitude_m=me.position_m[2], radio=sc.radio, fleet=sc.fleet, planner=planner,
              obstruction=obs)
    pruned = PlanningProblem(own, 0.0, fixed, is_uav, 8.0, prune_fixed_links=True, **kw)
    full = PlanningProblem(own, 0.0, fixed, is_uav, 8.0, prune_fixed_links=False, **kw)
    pairs = 4 * len(start) * (len(start) - 1) // 2
    assert 0 < pruned.fixed_links_measured < pairs / 2
    assert pruned.beta == full.beta > 0
    np.testing.assert_allclose(pruned.leaf_costs, full.leaf_costs, rtol=1e-12, atol=0)


def test_lookup_trajectory_and_infeasible_penalty():
    rng = np.random.default_rng(5)
    planner = PlannerParams(horizon_steps_s=(0.5, 1.5, 2.0, 2.0))
    own, start, vel, is_uav = random_scene(rng, 4)
    fixed = fixed_positions(start, vel, [0.0, 0.5, 2.0, 4.0, 6.0])
    prob = make_problem(own, -0.2, fixed, is_uav, 10.0, planner)
    seqs = prob.sequences
    assert np.array_equal(prob.cost(seqs), prob.leaf_costs)
    assert np.array_equal(prob.leaf_index(seqs), np.arange(len(seqs)))
    # Trajectories from the tree equal direct propagation of the same commands.
    for seq in seqs[:: max(1, len(seqs) // 7)]:
        direct = propagate(own, prob.grid.to_rad_s(seq), planner.horizon_steps_s, FLEET)
        assert np.array_equal(prob.trajectory(seq), direct)
    assert prob.positions_m(prob.trajectory(seqs[0]))[:, 2].tolist() == [100.0] * 5
    # Infeasible: out of range (Eq. 28), too fast (Eq. 29), first step from u_{-1}.
    bad = np.array([[-2, -3, -2, -1], [-2, 0, 0, 0], [0, 0, 0, 0], [-1, -1, -1, -3]])
    assert not prob.feasible(bad).any()
    assert np.all(prob.cost(bad) == prob.worst_cost)
    pen = prob.penalised_cost(bad)
    assert np.all(pen > prob.leaf_costs.max())
    assert np.all(pen == prob.worst_cost + planner.constraint_penalty)
    with pytest.raises(ValueError, match="breaks Eq. 28 or 29"):
        prob.trajectory(bad[0])


@settings(max_examples=60, deadline=None)
@given(st.integers(1, 5), st.integers(-2, 2), st.integers(0, 2**32 - 1))
def test_leaf_index_finds_each_sequence_in_the_tree_or_none(n_steps, prev, seed):
    # Oracle: a sequence's leaf is its row in `sequences` (every feasible one, Eqs. 28-29).
    rng = np.random.default_rng(seed)
    planner = PlannerParams(horizon_steps_s=(0.5,) * n_steps)
    own, start, vel, is_uav = random_scene(rng, n_steps, n_ground=3)
    fixed = fixed_positions(start, vel, 0.5 * np.arange(n_steps + 1))
    prob = make_problem(own, 0.1 * prev, fixed, is_uav, 10.0, planner)
    row = {tuple(seq): i for i, seq in enumerate(prob.sequences.tolist())}
    walks = prob.grid.random_walk(prev, n_steps, rng, size=20)
    noise = rng.integers(-4, 5, size=(40, n_steps))
    queries = np.concatenate([walks, walks + rng.integers(-1, 2, size=walks.shape), noise])
    want = [row.get(tuple(seq), -1) for seq in queries.tolist()]
    assert prob.leaf_index(queries).tolist() == want
    assert prob.leaf_index(np.asfortranarray(queries)).tolist() == want  # any memory layout
    assert prob.leaf_index(prob.sequences).tolist() == list(range(len(row)))


def test_infeasible_stays_worse_even_when_costs_dwarf_the_penalty():
    rng = np.random.default_rng(9)
    planner = PlannerParams(horizon_steps_s=(0.5, 1.0), constraint_penalty=1e-6)
    own, start, vel, is_uav = random_scene(rng, 2, spread_m=5000.0)  # huge weights
    fixed = fixed_positions(start, vel, [0.0, 0.5, 1.5])
    prob = make_problem(own, 0.0, fixed, is_uav, 1.0, planner)
    assert prob.worst_cost > 1e10
    assert prob.penalised_cost(np.array([[2, 2]]))[0] > prob.worst_cost


def test_beta_is_fixed_from_the_current_network_or_given():
    rng = np.random.default_rng(21)
    planner = PlannerParams(horizon_steps_s=(0.5, 4.5))
    own, start, vel, is_uav = random_scene(rng, 2, spread_m=900.0)
    fixed = fixed_positions(start, vel, [0.0, 0.5, 5.0])
    prob = make_problem(own, 0.0, fixed, is_uav, 20.0, planner)
    pos0 = np.vstack([[own[0], own[1], 100.0], fixed[0]])
    assert prob.beta == evaluate_network(pos0, np.concatenate([[True], is_uav]), RADIO, None,
                                         20.0).beta
    forced = make_problem(own, 0.0, fixed, is_uav, 20.0, planner, beta=2)
    assert forced.beta == 2 and forced.current_beta == prob.beta
    zero = make_problem(own, 0.0, fixed, is_uav, 20.0, planner, beta=0)
    # beta = 0: J_mGMC = 0, only the control terms and Phi remain (here J_z = mGMC = 0).
    u = zero.grid.to_rad_s(zero.sequences)
    assert np.allclose(zero.leaf_costs, (0.5 * (u / 0.2) ** 2).sum(axis=1), rtol=1e-15)


def test_per_node_radios_use_the_weaker_direction():
    rng = np.random.default_rng(2)
    planner = PlannerParams(horizon_steps_s=(0.5, 2.0))
    own, start, vel, is_uav = random_scene(rng, 2, n_other=1, n_ground=3)
    fixed = fixed_positions(start, vel, [0.0, 0.5, 2.5])
    radios = NodeRadios(np.array([0.01, 0.02, 0.005, 0.01, 0.03]), np.full(5, 1e-9),
                        np.ones(5))
    prob = make_problem(own, 0.0, fixed, is_uav, 5.0, planner, radios=radios)
    all_uav = np.concatenate([[True], is_uav])
    for seq in prob.sequences[::2]:
        traj = prob.trajectory(seq)
        total = 0.0
        for k in range(3):
            pos = np.vstack([[traj[k, 0], traj[k, 1], 100.0], fixed[k]])
            ev = evaluate_network(pos, all_uav, RADIO, None, 5.0, beta=prob.beta, radios=radios)
            u = prob.grid.to_rad_s(seq)
            total += (0.5 * (planner.q_c_value * ev.mgmc + u[k] / 0.2) ** 2 if k < 2
                      else planner.p_c * ev.mgmc)
        assert prob.cost(seq)[0] == pytest.approx(total, rel=1e-12)


def test_lone_uav_without_other_nodes():
    planner = PlannerParams(horizon_steps_s=(0.5, 1.0))
    prob = make_problem(np.zeros(4), 0.0, np.zeros((3, 0, 3)), np.zeros(0, bool), 20.0, planner)
    assert prob.beta == 0
    assert prob.cost(np.array([0, 0]))[0] == 0.0


@pytest.mark.parametrize(
    ("change", "match"),
    [
        ({"own": np.zeros(3)}, "own_state: expected shape"),
        ({"own": np.array([0, 0, np.nan, 0])}, "own_state: every value"),
        ({"prev": 0.15}, "previous_command_rad_s: 0.15 rad/s is not on"),
        ({"prev": 0.3}, "previous_command_rad_s: .* exceeds omega_max"),
        ({"fixed": np.zeros((2, 4, 3))}, r"fixed_pos_m: expected shape \(3, \?, 3\)"),
        ({"fixed": np.zeros((3, 4, 2))}, "fixed_pos_m: expected shape"),
        ({"fixed": np.full((3, 4, 3), np.nan)}, "fixed_pos_m: every value"),
        ({"is_uav": np.zeros(3, bool)}, "fixed_is_uav: expected a bool array"),
        ({"is_uav": np.zeros(4)}, "fixed_is_uav: expected a bool array"),
        ({"w_d": -1.0}, "desired_weight"),
        ({"beta": -2}, "beta: expected None or an integer"),
        ({"beta": 1.5}, "beta: expected None or an integer"),
        ({"altitude_m": float("nan")}, "altitude_m"),
    ],
)
def test_bad_input_is_rejected_when_built(change, match):
    args = {"own": np.zeros(4), "prev": 0.0, "fixed": np.ones((3, 4, 3)),
            "is_uav": np.zeros(4, bool), "w_d": 20.0, "beta": None, "altitude_m": 100.0}
    args.update(change)
    with pytest.raises(ValueError, match=match):
        PlanningProblem(args["own"], args["prev"], args["fixed"], args["is_uav"], args["w_d"],
                        altitude_m=args["altitude_m"], radio=RADIO, fleet=FLEET,
                        planner=PlannerParams(horizon_steps_s=(0.5, 1.0)), beta=args["beta"])


def test_bad_queries_and_too_long_horizon():
    planner = PlannerParams(horizon_steps_s=(0.5, 1.0))
    prob = make_problem(np.zeros(4), 0.0, np.ones((3, 2, 3)), np.zeros(2, bool), 20.0, planner)
    with pytest.raises(ValueError, match=r"sequences: expected shape \(K, 2\)"):
        prob.cost(np.zeros((2, 3), dtype=int))
    with pytest.raises(ValueError, match="integer grid levels"):
        prob.cost(np.zeros((2, 2)))
    long = PlannerParams(horizon_steps_s=(0.5,) * 13)
    with pytest.raises(ValueError, match="horizon_steps_s: N = 13"):
        make_problem(np.zeros(4), 0.0, np.ones((14, 2, 3)), np.zeros(2, bool), 20.0, long)
    with pytest.raises(ValueError, match="horizon_steps_s"):
        PlannerParams(horizon_steps_s=())


class CountedCity(BoxObstruction):
    """A test double that says how many buildings it holds, as `Obstruction` does."""

    def __init__(self, boxes, n_buildings):
        super().__init__(boxes)
        self.n_buildings = n_buildings


@pytest.mark.parametrize(("n_buildings", "n_fixed", "prunes"), [
    (0, 200, False),  # no buildings: queries are free, pruning never pays
    (30, 200, False), (30, 250, True),  # a few buildings: only with very many nodes
    (300, 60, False), (300, 75, True),
    (3000, 20, False), (3000, 25, True),  # a dense city: from 22 nodes on
])
def test_pruning_is_on_by_default_only_where_it_pays(n_buildings, n_fixed, prunes):
    from companion.control.nmpc_cost import _PRUNE_MIN_WORK

    assert (n_fixed * math.sqrt(n_buildings) >= _PRUNE_MIN_WORK) == prunes
    rng = np.random.default_rng(n_fixed)
    planner = PlannerParams(horizon_steps_s=(0.5,))
    start = np.c_[rng.uniform(-500, 500, (n_fixed, 2)), np.full(n_fixed, 1.5)]
    obstruction = CountedCity([(0.0, 0.0, 0.0, 20.0, 20.0, 40.0)], n_buildings)
    prob = make_problem(np.array([0.0, 0.0, 0.0, 0.0]), 0.0, np.stack([start, start]),
                        np.zeros(n_fixed, dtype=bool), 4.0, planner, obstruction)
    pairs = 2 * n_fixed * (n_fixed - 1) // 2
    if prunes:  # the nearest links, then (maybe) one more call for those still in doubt
        assert 0 < prob.fixed_links_measured < pairs and obstruction.calls in (1, 2)
    else:
        assert prob.fixed_links_measured == -1 and obstruction.calls == 1
    # A model that does not say how many buildings it holds is not pruned by default.
    plain = BoxObstruction([(0.0, 0.0, 0.0, 20.0, 20.0, 40.0)])
    make_problem(np.array([0.0, 0.0, 0.0, 0.0]), 0.0, np.stack([start, start]),
                 np.zeros(n_fixed, dtype=bool), 4.0, planner, plain)
    assert plain.calls == 1
