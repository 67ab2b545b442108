"""PSO (Eq. 17) and static relay placement (Sec. 4.1) against analytic and brute-force optima."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import brentq, minimize

from companion.comms.network import evaluate_network
from companion.comms.obstruction import Obstruction
from companion.comms.radio import NodeRadios
from companion.placement.pso import (
    PsoParams,
    PsoResult,
    apply_bounds,
    clamp_velocity,
    pso_minimize,
    velocity_update,
)
from companion.placement.static import PlacementObjective, initial_beta, place_relays
from protocol.buildings import City
from protocol.errors import ProtocolError
from protocol.params import RadioParams
from tests.companion.test_network import BoxObstruction

RADIO = RadioParams()  # alpha = 3, sigma^2 / (C P) = 1e-7, z_min = 30 m
COEF = RADIO.noise_power_w * RADIO.snr_threshold / (RADIO.antenna_gain * RADIO.tx_power_w)
Z_MIN = RADIO.min_uav_altitude_m
H_G = 1.5  # ground antenna height
FAST = PsoParams(particles=40, iterations=150)
LO = np.array([-250.0, -250.0, Z_MIN])
HI = np.array([250.0, 250.0, 300.0])


def w_o(d_m):
    """Eq. 3-4: W_o = sigma^2 gamma D^alpha / (C P)."""
    return COEF * np.asarray(d_m, dtype=float) ** RADIO.path_loss_exponent


def sphere(center):
    c = np.asarray(center, dtype=float)
    return lambda x: np.sum((x - c) ** 2, axis=1)


class Recorder:
    """Wraps a batch objective and keeps every batch of positions it was asked for."""

    def __init__(self, f):
        self.f = f
        self.batches = []

    def __call__(self, x):
        self.batches.append(np.array(x))
        return self.f(x)


# --------------------------------------------------------------------------------------
# Parameters and the pure update rules
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"particles": 1}, "particles"),
        ({"particles": 2.5}, "particles"),
        ({"iterations": 0}, "iterations"),
        ({"inertia": -0.1}, "inertia"),
        ({"inertia": math.nan}, "inertia"),
        ({"correction": 0.0}, "correction"),
        ({"velocity_clamp": 0.0}, "velocity_clamp"),
        ({"velocity_clamp": 1.5}, "velocity_clamp"),
        ({"boundary": "wrap"}, "boundary"),
        ({"r1_on_inertia": 1}, "r1_on_inertia"),
        ({"stall_iterations": 0}, "stall_iterations"),
        ({"stall_tolerance": -1.0}, "stall_tolerance"),
    ],
)
def test_params_reject_bad_values_naming_the_field(kwargs, field):
    with pytest.raises(ProtocolError) as exc:
        PsoParams(**kwargs)
    assert exc.value.path == field
    assert isinstance(exc.value, ValueError)


def test_defaults_follow_eq17_as_printed():
    p = PsoParams()
    assert p.r1_on_inertia is True
    assert p.particles >= 2 and p.iterations >= 1 and p.boundary == "clip"


@pytest.mark.parametrize("r1_on_inertia", [True, False])
def test_velocity_update_is_eq17(r1_on_inertia):
    p = PsoParams(inertia=0.8, correction=1.7, r1_on_inertia=r1_on_inertia)
    v = np.array([[1.0, -2.0], [0.5, 3.0]])
    x = np.array([[0.0, 1.0], [2.0, -1.0]])
    x_ib = np.array([[1.0, 1.5], [1.0, 0.0]])
    x_gb = np.array([3.0, -2.0])
    r1 = np.array([[0.1, 0.9], [0.5, 0.25]])
    r2 = np.array([[0.3, 0.6], [0.7, 0.2]])
    r3 = np.array([[0.4, 0.8], [0.05, 1.0]])
    got = velocity_update(v, x, x_ib, x_gb, r1, r2, r3, p)
    for k in range(2):
        for d in range(2):
            inertia = (r1[k, d] if r1_on_inertia else 1.0) * 0.8 * v[k, d]
            want = (inertia + 1.7 * r2[k, d] * (x_ib[k, d] - x[k, d])
                    + 1.7 * r3[k, d] * (x_gb[d] - x[k, d]))
            assert got[k, d] == pytest.approx(want, rel=1e-14, abs=1e-14)


def test_clamp_velocity():
    v = np.array([[5.0, -5.0, 0.5]])
    np.testing.assert_array_equal(clamp_velocity(v, np.array([1.0, 2.0, 3.0])),
                                  [[1.0, -2.0, 0.5]])


def test_bounds_clip_is_an_absorbing_wall_and_reflect_mirrors():
    lo, hi = np.array([0.0, 0.0]), np.array([10.0, 10.0])
    x = np.array([[-2.0, 5.0], [12.0, 10.0]])
    v = np.array([[-3.0, 1.0], [4.0, 2.0]])
    xc, vc = apply_bounds(x, v, lo, hi, "clip")
    np.testing.assert_array_equal(xc, [[0.0, 5.0], [10.0, 10.0]])
    np.testing.assert_array_equal(vc, [[0.0, 1.0], [0.0, 2.0]])  # on the wall, v kept
    xr, vr = apply_bounds(x, v, lo, hi, "reflect")
    np.testing.assert_array_equal(xr, [[2.0, 5.0], [8.0, 10.0]])
    np.testing.assert_array_equal(vr, [[3.0, 1.0], [-4.0, 2.0]])
    with pytest.raises(ValueError, match="mode"):
        apply_bounds(x, v, lo, hi, "bounce")


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), mode=st.sampled_from(["clip", "reflect"]))
def test_bounds_always_land_inside(seed, mode):
    rng = np.random.default_rng(seed)
    lo = rng.uniform(-100, 100, 4)
    hi = lo + rng.uniform(0, 50, 4) * (rng.random(4) > 0.2)  # some degenerate axes
    width = hi - lo
    x = lo - width + rng.random((16, 4)) * 3 * width  # up to one box width outside
    v = rng.normal(size=(16, 4))
    xb, vb = apply_bounds(x, v, lo, hi, mode)
    assert np.all((xb >= lo) & (xb <= hi))
    inside = (x >= lo) & (x <= hi)
    np.testing.assert_array_equal(xb[inside], x[inside])
    np.testing.assert_array_equal(vb[inside], v[inside])


# --------------------------------------------------------------------------------------
# The swarm on plain functions
# --------------------------------------------------------------------------------------
@pytest.mark.parametrize("r1_on_inertia, inertia", [(True, 1.4), (False, 0.7298)])
@pytest.mark.parametrize("boundary", ["clip", "reflect"])
def test_sphere_converges(r1_on_inertia, inertia, boundary):
    p = PsoParams(particles=30, iterations=200, inertia=inertia, r1_on_inertia=r1_on_inertia,
                  boundary=boundary)
    center = [1.5, -2.0, 0.25, 3.0]
    res = pso_minimize(sphere(center), [-5] * 4, [5] * 4, p, np.random.default_rng(3))
    np.testing.assert_allclose(res.best_position, center, atol=1e-3)
    assert res.best_value < 1e-6
    assert res.stop_reason == "iterations" and res.iterations == 200


def test_optimum_on_a_corner_is_reached_exactly_with_clip():
    # A linear objective falls towards the corner (lo_0, hi_1); the absorbing wall lets
    # particles sit on it.
    res = pso_minimize(lambda x: x[:, 0] - x[:, 1], [0, 0], [1, 2], PsoParams(particles=10,
                       iterations=60), np.random.default_rng(0))
    np.testing.assert_array_equal(res.best_position, [0.0, 2.0])
    assert res.best_value == -2.0


def test_rastrigin_global_minimum():
    def rastrigin(x):
        return 10 * x.shape[1] + np.sum(x * x - 10 * np.cos(2 * np.pi * x), axis=1)

    p = PsoParams(particles=60, iterations=300)
    res = pso_minimize(rastrigin, [-5.12] * 2, [5.12] * 2, p, np.random.default_rng(7))
    np.testing.assert_allclose(res.best_position, [0.0, 0.0], atol=1e-3)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), d=st.integers(1, 6), k=st.integers(2, 12),
       iters=st.integers(1, 25), mode=st.sampled_from(["clip", "reflect"]),
       r1=st.booleans(), clamp=st.floats(0.01, 1.0))
def test_every_evaluated_particle_is_inside_and_the_record_is_consistent(
        seed, d, k, iters, mode, r1, clamp):
    rng = np.random.default_rng(seed)
    lo = rng.uniform(-10, 10, d)
    hi = lo + rng.uniform(0, 5, d) * (rng.random(d) > 0.15)
    center = rng.uniform(-15, 15, d)  # may lie outside the box
    f = Recorder(sphere(center))
    p = PsoParams(particles=k, iterations=iters, boundary=mode, r1_on_inertia=r1,
                  velocity_clamp=clamp)
    res = pso_minimize(f, lo, hi, p, np.random.default_rng(seed + 1))
    assert len(f.batches) == iters + 1
    for batch in f.batches:
        assert batch.shape == (k, d)
        assert np.all((batch >= lo) & (batch <= hi))
    assert res.evaluations == k * (iters + 1)
    assert len(res.history) == iters + 1
    assert np.all(np.diff(res.history) <= 0)
    every = np.concatenate(f.batches)
    values = f.f(every)
    assert res.best_value == values.min()  # the best position ever evaluated
    assert res.best_value == f.f(res.best_position[None])[0]


def test_same_seed_same_result_and_other_seed_differs():
    p = PsoParams(particles=12, iterations=30)
    f = sphere([0.3, 0.1, -0.2])

    def run(seed):
        return pso_minimize(f, [-1] * 3, [1] * 3, p, np.random.default_rng(seed))

    a, b, c = run(5), run(5), run(6)
    np.testing.assert_array_equal(a.best_position, b.best_position)
    np.testing.assert_array_equal(a.history, b.history)
    assert a.best_value == b.best_value and a.evaluations == b.evaluations
    assert not np.array_equal(a.history, c.history)


def test_initial_particles_seed_the_swarm_and_bound_the_result():
    f = Recorder(sphere([0.0, 0.0]))
    start = np.array([[0.01, -0.02], [0.5, 0.5]])
    res = pso_minimize(f, [-1, -1], [1, 1], PsoParams(particles=4, iterations=1), np.random.
                       default_rng(0), initial=start)
    np.testing.assert_array_equal(f.batches[0][:2], start)
    assert res.best_value <= f.f(start[:1])[0]
    with pytest.raises(ValueError, match="initial: row 1"):
        pso_minimize(f, [-1, -1], [1, 1], PsoParams(particles=4, iterations=1),
                     np.random.default_rng(0), initial=[[0, 0], [2, 0]])
    with pytest.raises(ValueError, match="initial"):
        pso_minimize(f, [-1, -1], [1, 1], PsoParams(particles=2, iterations=1),
                     np.random.default_rng(0), initial=np.zeros((3, 2)))


def test_stall_and_deadline_stop_reasons_and_the_callback():
    seen = []
    res = pso_minimize(lambda x: np.zeros(len(x)), [0], [1],
                       PsoParams(particles=3, iterations=100, stall_iterations=4),
                       np.random.default_rng(0), callback=lambda i, v: seen.append((i, v)))
    assert res.stop_reason == "stall" and res.iterations == 4
    assert seen == [(1, 0.0), (2, 0.0), (3, 0.0), (4, 0.0)]

    ticks = iter(range(1000))  # a clock that advances one second per reading
    res = pso_minimize(sphere([0.0]), [-1], [1], PsoParams(particles=3, iterations=100),
                       np.random.default_rng(0), budget_s=3.0, clock=lambda: next(ticks))
    assert res.stop_reason == "deadline" and res.iterations == 2
    assert res.evaluations == 3 * 3 and res.wall_time_s == pytest.approx(4.0)
    assert isinstance(res, PsoResult)


@pytest.mark.parametrize(
    "objective, match",
    [
        (lambda x: np.zeros(len(x) + 1), "one value per particle"),
        (lambda x: np.full(len(x), np.nan), "non-finite"),
    ],
)
def test_bad_objective_output_is_an_error(objective, match):
    with pytest.raises(ValueError, match=match):
        pso_minimize(objective, [0], [1], PsoParams(particles=2, iterations=1),
                     np.random.default_rng(0))


@pytest.mark.parametrize(
    "lower, upper, match",
    [
        ([0, 0], [1], "lower, upper"),
        ([], [], "lower, upper"),
        ([0, 2], [1, 1], r"upper\[1\]"),
        ([0, -np.inf], [1, 1], "finite"),
    ],
)
def test_bad_bounds_are_errors(lower, upper, match):
    with pytest.raises(ValueError, match=match):
        pso_minimize(sphere([0.0]), lower, upper, PsoParams(particles=2, iterations=1),
                     np.random.default_rng(0))


def test_rng_must_be_a_generator():
    with pytest.raises(ValueError, match="rng"):
        pso_minimize(sphere([0.0]), [0], [1], PsoParams(particles=2, iterations=1), 42)


# --------------------------------------------------------------------------------------
# The placement objective against the network modules
# --------------------------------------------------------------------------------------
BOXES = [(-20, -40, 0, 20, 40, 45), (60, -10, 0, 90, 30, 25), (70, 0, 0, 100, 50, 35)]


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 3), m=st.integers(0, 4),
       k=st.integers(1, 4), metric=st.sampled_from(["gmc", "wcc", "mgmc"]),
       per_node=st.booleans())
def test_objective_equals_evaluate_network(seed, n, m, k, metric, per_node):
    rng = np.random.default_rng(seed)
    ground = np.c_[rng.uniform(-150, 150, (m, 2)), np.full(m, H_G)]
    uav = np.c_[rng.uniform(-150, 150, (k, n, 2)), rng.uniform(10, 120, (k, n, 1))]
    radios = None
    if per_node:
        radios = NodeRadios(rng.uniform(0.005, 0.02, n + m), rng.uniform(5e-10, 2e-9, n + m),
                            rng.uniform(0.5, 2.0, n + m))
    beta = int(rng.integers(0, 7))
    obs = BoxObstruction(BOXES)
    obj = PlacementObjective(ground, n, RADIO, obs, 2.0, metric, beta, radios)
    obs.calls.clear()  # the ground-ground lengths were asked for once, at construction
    values = obj(uav.reshape(k, -1))
    segments = k * (n * (n - 1) // 2 + n * m)
    assert len(obs.calls) == (1 if segments else 0)  # one obstruction call per batch
    assert obs.segments_asked == segments
    w = obj.weights(uav)
    is_uav = np.arange(n + m) < n
    for c in range(k):
        ref = evaluate_network(np.concatenate([uav[c], ground]), is_uav, RADIO,
                               BoxObstruction(BOXES), 2.0, beta=beta, radios=radios)
        np.testing.assert_array_equal(w[c], ref.weights)
        assert values[c] == getattr(ref, metric)
        net = obj.network(uav[c])
        assert (net.gmc, net.wcc, net.mgmc, net.mgmc_beta) == (ref.gmc, ref.wcc, ref.mgmc,
                                                                 beta)


def test_initial_beta_comes_from_the_given_network_or_the_ground_alone():
    obs = BoxObstruction(BOXES)
    ground = np.array([[-200, 0, H_G], [200, 0, H_G], [0, 300, H_G], [0, -300, H_G]])
    uav = np.array([[-100, 150, 100.0], [100, -150, 80.0]])
    own = evaluate_network(ground, np.zeros(4, bool), RADIO, obs, 2.0).beta
    assert initial_beta(np.zeros((0, 3)), ground, RADIO, obs, 2.0) == own
    both = evaluate_network(np.concatenate([uav, ground]), np.arange(6) < 2, RADIO, obs, 2.0)
    assert initial_beta(uav, ground, RADIO, obs, 2.0) == both.beta
    assert own > both.beta  # the relays help, so the two differ


def test_objective_rejects_bad_arguments():
    g = np.zeros((2, 3))
    with pytest.raises(ValueError, match="n_uavs"):
        PlacementObjective(g, 0, RADIO, None, 1.0, "gmc", 0)
    with pytest.raises(ValueError, match="metric"):
        PlacementObjective(g, 1, RADIO, None, 1.0, "best", 0)
    with pytest.raises(ValueError, match="beta"):
        PlacementObjective(g, 1, RADIO, None, 1.0, "mgmc", -2)
    obj = PlacementObjective(g, 2, RADIO, None, 1.0, "gmc", 0)
    with pytest.raises(ValueError, match=r"x: expected shape \(K, 6\)"):
        obj(np.zeros((3, 5)))
    with pytest.raises(ValueError, match="minimum UAV altitude"):
        place_relays(g, 1, [-1, -1, 10], [1, 1, 100], RADIO, None, 1.0, "gmc", FAST,
                     np.random.default_rng(0), beta=0)


# --------------------------------------------------------------------------------------
# Scenes with a known best placement
# --------------------------------------------------------------------------------------
def nearest_error_m(placed, optima):
    """Largest UAV error to the nearest optimum (optima may differ by symmetry/labels)."""
    return min(float(np.max(np.linalg.norm(placed - o, axis=1))) for o in optima)


def place(ground, n, obstruction, metric, seed, *, w_d=1.0, lo=LO, hi=HI, params=FAST):
    return place_relays(ground, n, lo, hi, RADIO, obstruction, w_d, metric, params,
                        np.random.default_rng(seed), beta=initial_beta(
                            np.zeros((0, 3)), ground, RADIO, obstruction, w_d))


@pytest.mark.parametrize("metric", ["gmc", "wcc", "mgmc"])
@pytest.mark.parametrize("seed", [0, 1])
def test_one_relay_between_two_nodes_in_open_space(metric, seed):
    # sum_i D_i^3 and max_i D_i are both minimised at the horizontal midpoint (convex,
    # symmetric), and lowest allowed: z = z_min. The tree is the two UAV links, since
    # W_o(300 m) = 8 W_o(150 m) > W_o(150 m).
    ground = np.array([[-150.0, 0, H_G], [150.0, 0, H_G]])
    d = math.hypot(150.0, Z_MIN - H_G)
    best = {"gmc": 2 * 2 * w_o(d), "wcc": w_o(d), "mgmc": 2 * w_o(d)}[metric]
    res = place(ground, 1, None, metric, seed)
    assert res.beta == 2  # W_o(300 m) = 2.7 > W_d = 1: one weak edge, two entries
    assert nearest_error_m(res.uav_positions_m, [np.array([[0.0, 0.0, Z_MIN]])]) < 5.0
    assert res.value == pytest.approx(best, rel=0.02)
    assert res.value >= best * (1 - 1e-12)


TALL = [(-15.0, -40.0, 0.0, 15.0, 40.0, 120.0)]
# The LOS from (-150, 0) to (0, y) clears the corner (-15, 40) when 0.9 y >= 40; one
# metre further in costs W_pb times a chord of several metres, far more than the D^3
# saving, and moving along x needs a larger y for one of the two links.
Y_GRAZE = 40.0 * 150.0 / 135.0


def test_tall_building_analytic_optimum_is_the_grid_optimum():
    ground = np.array([[-150.0, 0, H_G], [150.0, 0, H_G]])
    obs = Obstruction(City(boxes_m=TALL))
    obj = PlacementObjective(ground, 1, RADIO, obs, 1.0, "gmc", 0)
    star = np.array([[0.0, Y_GRAZE, Z_MIN]])
    best = obj(star)[0]
    assert best == pytest.approx(2 * 2 * w_o(math.sqrt(150**2 + Y_GRAZE**2 + (Z_MIN - H_G)**2)),
                                 rel=1e-12)
    # Coarse grid over the whole box, then a fine grid around the analytic optimum.
    axes = (np.arange(-250, 250.1, 10.0), np.arange(-250, 250.1, 10.0),
            np.arange(Z_MIN, 300.1, 10.0))
    coarse = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    assert obj(coarse).min() >= best
    fine_axes = (np.arange(-6, 6.01, 0.25), Y_GRAZE + np.arange(-6, 6.01, 0.25),
                 Z_MIN + np.arange(0, 6.01, 0.25))
    fine = np.stack(np.meshgrid(*fine_axes, indexing="ij"), -1).reshape(-1, 3)
    assert obj(fine).min() >= best * (1 - 1e-12)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_one_relay_beside_a_tall_building(seed):
    ground = np.array([[-150.0, 0, H_G], [150.0, 0, H_G]])
    obs = Obstruction(City(boxes_m=TALL))
    res = place(ground, 1, obs, "gmc", seed)
    optima = [np.array([[0.0, s * Y_GRAZE, Z_MIN]]) for s in (1, -1)]
    best = 2 * 2 * w_o(math.sqrt(150**2 + Y_GRAZE**2 + (Z_MIN - H_G)**2))
    assert nearest_error_m(res.uav_positions_m, optima) < 5.0
    assert res.value == pytest.approx(best, rel=0.02)
    assert res.network.inside_m[0, 1:].max() < 0.5  # (almost) clear line of sight


def acute_triangle():
    # Angles 50, 60, 70 degrees (all above 30): every side is longer than the
    # circumradius R, so at the circumcentre the tree is the three UAV links.
    r_m, centre = 140.0, np.array([20.0, -10.0])
    deg = np.radians([90.0, 90.0 + 100.0, 90.0 + 100.0 + 120.0])  # central angles 2x
    xy = centre + r_m * np.c_[np.cos(deg), np.sin(deg)]
    return np.c_[xy, np.full(3, H_G)], centre, r_m


@pytest.mark.parametrize("seed", [0, 1])
def test_wcc_one_relay_three_nodes_is_the_circumcentre(seed):
    # J_WCC = W_o(max_i D_i): min over p of the largest distance is the centre of the
    # smallest enclosing circle, the circumcentre for an acute triangle; z = z_min.
    ground, centre, r_m = acute_triangle()
    sides = np.linalg.norm(ground[:, None, :2] - ground[None, :, :2], axis=-1)
    assert sides[np.triu_indices(3, 1)].min() > r_m
    res = place(ground, 1, None, "wcc", seed)
    best = w_o(math.hypot(r_m, Z_MIN - H_G))
    assert nearest_error_m(res.uav_positions_m, [np.array([[*centre, Z_MIN]])]) < 5.0
    assert res.value == pytest.approx(best, rel=0.02)


def test_gmc_one_relay_three_nodes_matches_scipy():
    # With the UAV as the hub, J_GMC = 2 sum_i W_o(D_i): smooth and convex; scipy finds
    # its minimiser at z = z_min. No tree with a ground-ground edge comes close (every
    # side's W_o exceeds the whole star's).
    ground, centre, _ = acute_triangle()

    def star(p):
        d = np.linalg.norm(ground - np.array([p[0], p[1], Z_MIN]), axis=1)
        return 2 * np.sum(w_o(d))

    ref = minimize(star, centre, method="Nelder-Mead",
                   options={"xatol": 1e-6, "fatol": 1e-12, "maxiter": 4000})
    sides = np.linalg.norm(ground[:, None] - ground[None], axis=-1)
    assert w_o(sides[np.triu_indices(3, 1)].min()) > ref.fun / 2
    res = place(ground, 1, None, "gmc", 0)
    assert nearest_error_m(res.uav_positions_m, [np.array([[*ref.x, Z_MIN]])]) < 5.0
    assert res.value == pytest.approx(ref.fun, rel=0.02)


@pytest.mark.parametrize("seed", [0, 1])
def test_two_relay_chain(seed):
    # g1 - u1 - u2 - g2 on a line, both UAVs at z_min: minimise
    # 2 ((L - a)^2 + dz^2)^(3/2) + (2a)^3 over the symmetric position a (the cost is convex
    # in (x1, x2), so the minimiser is symmetric); d/da = 0 is solved by brentq.
    half, dz = 300.0, Z_MIN - H_G
    a = brentq(lambda a: -6 * (half - a) * math.hypot(half - a, dz) + 24 * a * a, 0, half)
    best = 2 * COEF * (2 * math.hypot(half - a, dz) ** 3 + (2 * a) ** 3)
    ground = np.array([[-half, 0, H_G], [half, 0, H_G]])
    lo, hi = np.array([-400.0, -250.0, Z_MIN]), np.array([400.0, 250.0, 300.0])
    res = place(ground, 2, None, "gmc", seed, lo=lo, hi=hi)
    optima = [np.array([[-a, 0, Z_MIN], [a, 0, Z_MIN]]),
              np.array([[a, 0, Z_MIN], [-a, 0, Z_MIN]])]
    assert nearest_error_m(res.uav_positions_m, optima) < 5.0
    assert res.value == pytest.approx(best, rel=0.02)
    # A single relay at the midpoint with the other UAV beside it costs far more.
    single = 2 * COEF * 2 * math.hypot(half, dz) ** 3
    assert res.value < 0.5 * single


def test_placement_respects_the_box_and_never_loses_to_the_given_positions():
    ground = np.array([[-200, 0, H_G], [200, 0, H_G], [0, 300, H_G], [0, -300, H_G]])
    obs = Obstruction(City(boxes_m=BOXES))
    given = np.array([[-100, 150, 100.0], [100, -150, 20.0]])  # the second one is too low
    lo, hi = np.array([-300.0, -400.0, Z_MIN]), np.array([300.0, 400.0, 200.0])
    beta = initial_beta(given, ground, RADIO, obs, 2.0)
    seen = []

    class Spy(PlacementObjective):
        def __call__(self, x):
            seen.append(np.array(x))
            return super().__call__(x)

    start = np.clip(given, lo, hi)
    res = place_relays(ground, 2, lo, hi, RADIO, obs, 2.0, "mgmc",
                       PsoParams(particles=10, iterations=5), np.random.default_rng(1),
                       initial_uav_m=given)
    assert res.beta == beta and res.network.mgmc_beta == beta
    start_value = PlacementObjective(ground, 2, RADIO, obs, 2.0, "mgmc", beta)(
        start.reshape(1, -1))[0]
    assert res.value <= start_value
    assert np.all((res.uav_positions_m >= lo) & (res.uav_positions_m <= hi))
    assert res.method == "pso-paper" and res.evaluations == res.search.evaluations == 10 * 6

    # Every particle the swarm evaluated lies in the box, above the minimum altitude.
    spy = Spy(ground, 2, RADIO, obs, 2.0, "gmc", beta)
    pso_minimize(spy, np.tile(lo, 2), np.tile(hi, 2), PsoParams(particles=10, iterations=20),
                 np.random.default_rng(2))
    for batch in seen:
        uav = batch.reshape(len(batch), 2, 3)
        assert np.all((uav >= lo) & (uav <= hi)) and np.all(uav[..., 2] >= Z_MIN)


def test_placement_is_reproducible():
    ground, _, _ = acute_triangle()
    obs = Obstruction(City(boxes_m=BOXES))

    def run(seed):
        return place_relays(ground, 2, LO, HI, RADIO, obs, 20.0, "wcc",
                            PsoParams(particles=8, iterations=10), np.random.default_rng(seed),
                            beta=2)

    a, b, c = run(9), run(9), run(10)
    np.testing.assert_array_equal(a.uav_positions_m, b.uav_positions_m)
    np.testing.assert_array_equal(a.search.history, b.search.history)
    assert a.value == b.value
    assert not np.array_equal(a.uav_positions_m, c.uav_positions_m)
