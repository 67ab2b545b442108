"""The NMPC's airspace constraints (companion/control/safety.py) against independent oracles.

Oracles: shapely for the polygon distances, a plain-Python RK4 of Eq. 18 (with the
wind's drift) at the same sub-steps for the paths, np.interp for the peers, and a
brute-force lexicographic choice over every leaf for the conflict rule.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import Point, Polygon

from companion.control.fixed_wing import substep_counts
from companion.control.planners import make_planner
from companion.control.planning import PlanInputs, UavTrack, build_problem
from companion.control.safety import _signed_distance, required_separation_m, turn_back_margin_m
from protocol.airspace import Airspace, Separation, signed_distance_m
from protocol.params import FleetParams, PlannerParams, RadioParams

FLEET = FleetParams()
PLANNER = PlannerParams(min_beta=2)
RADIO = RadioParams()
PLANNERS = ("ga", "exhaustive", "random", "loiter", "none")


def _random_polygon(rng, centre, radius, n):
    """A star-shaped (possibly concave) simple polygon around ``centre``."""
    ang = np.sort(rng.uniform(0, 2 * math.pi, n))
    r = radius * rng.uniform(0.5, 1.0, n)
    return tuple((float(centre[0] + a * math.cos(t)), float(centre[1] + a * math.sin(t)))
                 for a, t in zip(r, ang, strict=True))


def _shapely_sd(ring, p):
    poly = Polygon(ring)
    d = poly.exterior.distance(Point(p))
    return d if poly.contains(Point(p)) else -d


def test_signed_distance_kernel_and_numpy_agree_with_shapely():
    rng = np.random.default_rng(1)
    for _ in range(40):
        ring = _random_polygon(rng, rng.uniform(-100, 100, 2), rng.uniform(50, 400),
                               int(rng.integers(3, 12)))
        pts = rng.uniform(-600, 600, (50, 2))
        xs = np.array([p[0] for p in ring])
        ys = np.array([p[1] for p in ring])
        want = np.array([_shapely_sd(ring, p) for p in pts])
        got_np = signed_distance_m(ring, pts)
        got_nb = np.array([_signed_distance(p[0], p[1], xs, ys, 0, len(xs)) for p in pts])
        np.testing.assert_allclose(got_np, want, atol=1e-7)
        np.testing.assert_allclose(got_nb, want, atol=1e-7)


def _rk4_path(state, commands, steps, fleet, wind):
    """Positions after every sub-step: classic RK4 on Eq. 18 plus the wind, plain Python."""
    x = list(state)
    v, tau = fleet.speed_m_s, fleet.tau_s

    def f(s, u):
        return [v * math.cos(s[2]) + wind[0], v * math.sin(s[2]) + wind[1], s[3],
                (u - s[3]) / tau]

    out, times, t = [], [], 0.0
    for dt, n, u in zip(steps, substep_counts(np.asarray(steps), fleet.substep_s), commands,
                        strict=True):
        h = dt / int(n)
        for _ in range(int(n)):
            k1 = f(x, u)
            k2 = f([a + 0.5 * h * b for a, b in zip(x, k1, strict=True)], u)
            k3 = f([a + 0.5 * h * b for a, b in zip(x, k2, strict=True)], u)
            k4 = f([a + h * b for a, b in zip(x, k3, strict=True)], u)
            x = [a + h / 6 * (p + 2 * q + 2 * r + s)
                 for a, p, q, r, s in zip(x, k1, k2, k3, k4, strict=True)]
            t += h
            out.append((x[0], x[1]))
            times.append(t)
    return np.array(times), np.array(out)


def _scene(rng, *, n_peers=2, wind=(0.0, 0.0), airspace=None):
    own = np.array([rng.uniform(-150, 150), rng.uniform(-150, 150), rng.uniform(-math.pi, math.pi),
                    0.1 * int(rng.integers(-2, 3))])
    if airspace is None:
        keep = _random_polygon(rng, (0, 0), rng.uniform(600, 900), int(rng.integers(4, 9)))
        zones = tuple(_random_polygon(rng, rng.uniform(-400, 400, 2), rng.uniform(40, 150), 5)
                      for _ in range(int(rng.integers(0, 3))))
        airspace = Airspace(keep, (50.0, 150.0), zones, Separation(50.0, 15.0))
    times = 100.0 + np.arange(0.0, 21.0, 1.0)
    tracks, ids = [], []
    for k in range(n_peers):
        p0 = own[:2] + rng.uniform(-400, 400, 2)
        vel = rng.uniform(-20, 20, 2)
        z = 100.0 + (0.0 if k == 0 else rng.choice([0.0, 30.0]))
        pos = np.column_stack([p0 + np.outer(times - times[0], vel), np.full(len(times), z)])
        tracks.append(UavTrack(times, pos))
        ids.append(int(rng.integers(1, 6)))
    ground = np.repeat(rng.uniform(-300, 300, (1, 4, 3)), 6, axis=0)
    ground[..., 2] = 1.5
    return dict(own_state_enu=own, previous_command_rad_s=float(own[3]), altitude_m=100.0,
                ground_enu_m=ground, peer_tracks=tuple(tracks), plan_for_s=100.0,
                desired_weight=20.0, radio=RADIO, fleet=FLEET, planner=PLANNER,
                airspace=airspace, own_id=3, peer_ids=tuple(ids), wind_enu_m_s=wind)


def _brute_leaf(inputs, seq, margin):
    a = inputs["airspace"]
    t, path = _rk4_path(inputs["own_state_enu"], [0.1 * s for s in seq],
                        PLANNER.horizon_steps_s, FLEET, inputs["wind_enu_m_s"])
    area = []
    for p in path:
        vals = [_shapely_sd(a.keep_in_m, p)] + [-_shapely_sd(z, p) for z in a.no_fly_m]
        area.append(min(vals) - margin)
    slack = [math.inf]
    for tr, pid in zip(inputs["peer_tracks"], inputs["peer_ids"], strict=True):
        req = required_separation_m(a, PLANNER, inputs["own_id"], pid)
        for tk, p in zip(t, path, strict=True):
            q = [np.interp(inputs["plan_for_s"] + tk, tr.times_s, tr.positions_m[:, i])
                 for i in range(3)]
            if abs(q[2] - inputs["altitude_m"]) < a.separation.vertical_m:
                slack.append(math.hypot(p[0] - q[0], p[1] - q[1]) - req)
    return min(area), min(slack)


@pytest.mark.parametrize("wind", [(0.0, 0.0), (8.0, -3.0)])
def test_every_leaf_is_checked_at_every_sub_step_like_the_brute_force(wind):
    rng = np.random.default_rng(7)
    for _ in range(3):
        inputs = _scene(rng, wind=wind)
        prob = build_problem(PlanInputs(**inputs))
        margin = turn_back_margin_m(FLEET, wind)
        assert prob.constraints.margin_m == pytest.approx(margin)
        for i in rng.choice(len(prob.sequences), 25, replace=False):
            area, slack = _brute_leaf(inputs, prob.sequences[i], margin)
            assert prob.leaf_area_m[i] == pytest.approx(area, abs=1e-5)
            assert prob.leaf_slack_m[i] == pytest.approx(slack, abs=1e-5)
            assert prob.leaf_safe[i] == (area >= 0 and slack >= 0)


def test_margin_is_a_turn_radius_plus_lag_plus_the_winds_half_turn_drift():
    assert turn_back_margin_m(FLEET) == pytest.approx(20 / 0.2 + 20 / 3)
    assert turn_back_margin_m(FLEET, (6.0, 8.0)) == pytest.approx(20 / 0.2 + 20 / 3
                                                                  + 10 * math.pi / 0.2)


def test_the_give_way_uav_keeps_the_wider_separation():
    a = Airspace(separation=Separation(50.0, 15.0))
    assert required_separation_m(a, PLANNER, own_id=1, peer_id=2) == 50 + 20
    assert required_separation_m(a, PLANNER, own_id=2, peer_id=1) == 50 + 20 + 15


@pytest.mark.parametrize("name", PLANNERS)
def test_every_planner_flies_a_safe_sequence_whenever_one_exists(name):
    rng = np.random.default_rng(11)
    planner = make_planner(name)
    tested = 0
    for _ in range(12):
        prob = build_problem(PlanInputs(**_scene(rng)))
        if not prob.any_safe or prob.leaf_safe.all():
            continue
        tested += 1
        result = planner.plan(prob, np.random.default_rng(0))
        leaf = prob.leaf_index(np.round(result.commands_rad_s / 0.1).astype(int))[0]
        assert prob.leaf_safe[leaf], name
        assert result.safety in ("ok", "substituted")
        assert result.area_margin_m >= 0 and result.separation_slack_m >= 0
    assert tested >= 3


def test_when_nothing_is_safe_the_largest_separation_wins_then_area_then_cost():
    # A peer flying straight at us from 150 m, at our altitude: every sequence loses
    # separation. The plan must be the brute-force lexicographic optimum.
    own = np.array([0.0, 0.0, 0.0, 0.0])
    times = 100.0 + np.arange(0.0, 21.0)
    peer = UavTrack(times, np.column_stack([150.0 - 20.0 * (times - 100.0),
                                            np.zeros(21), np.full(21, 100.0)]))
    air = Airspace(((-800.0, -800.0), (800.0, -800.0), (800.0, 800.0), (-800.0, 800.0)),
                   None, (), Separation(50.0, 15.0))
    ground = np.zeros((6, 3, 3))
    ground[:, :, 0] = [-200.0, 0.0, 200.0]
    prob = build_problem(PlanInputs(own_state_enu=own, previous_command_rad_s=0.0, altitude_m=100.0,
                         ground_enu_m=ground, peer_tracks=(peer,), plan_for_s=100.0,
                         desired_weight=20.0, radio=RADIO, fleet=FLEET, planner=PLANNER,
                         airspace=air, own_id=2, peer_ids=(1,)))
    assert not prob.any_safe
    keys = [(-min(prob.leaf_slack_m[i], 0.0), prob.leaf_violation_m_s[i], prob.leaf_costs[i], i)
            for i in range(len(prob.sequences))]
    want = prob.sequences[min(keys)[3]]
    for name in PLANNERS:
        result = make_planner(name).plan(prob, np.random.default_rng(3))
        assert result.safety == "conflict"
        np.testing.assert_array_equal(np.round(result.commands_rad_s / 0.1).astype(int), want)
    # It turns away from the peer, as far as the grid allows.
    assert abs(want[-1]) == 2


def test_an_unconstrained_problem_is_unchanged():
    rng = np.random.default_rng(5)
    inputs = _scene(rng)
    inputs.pop("airspace")
    prob = build_problem(PlanInputs(**inputs))
    assert prob.constraints is None and prob.leaf_safe.all()
    result = make_planner("exhaustive").plan(prob, None)
    assert result.safety == "unconstrained"
    assert result.cost == pytest.approx(prob.leaf_costs.min())


def test_the_shared_ground_track_follows_the_flown_path_with_wind():
    rng = np.random.default_rng(2)
    inputs = _scene(rng, wind=(6.0, 2.0))
    prob = build_problem(PlanInputs(**inputs))
    result = make_planner("ga").plan(prob, np.random.default_rng(0))
    seq = [float(u) for u in result.commands_rad_s]
    t, path = _rk4_path(inputs["own_state_enu"], seq, PLANNER.horizon_steps_s, FLEET, (6.0, 2.0))
    assert np.all(np.diff(result.track_times_s) <= 1.0 + 1e-9)
    # Every shared point lies on the flown path; between points, a peer's linear
    # interpolation of a turn is within half a metre of it.
    rel = result.track_times_s - 100.0
    for tk, p in zip(rel[1:], result.track_positions_m[1:], strict=True):
        k = int(np.argmin(np.abs(t - tk)))
        assert np.hypot(*(path[k] - p[:2])) < 1e-4  # RK4 against the exact heading
    lin = np.column_stack([np.interp(t, rel, result.track_positions_m[:, i]) for i in range(2)])
    assert np.hypot(*(lin - path).T).max() < 0.5


def test_peers_out_of_the_vertical_band_do_not_count():
    rng = np.random.default_rng(4)
    inputs = _scene(rng, n_peers=1)
    tr = inputs["peer_tracks"][0]
    own_xy = inputs["own_state_enu"][:2]
    # The peer sits right on top of us, but 30 m higher (vertical separation 15 m).
    pos = np.column_stack([np.repeat(own_xy[None], len(tr.times_s), 0),
                           np.full(len(tr.times_s), 130.0)])
    inputs["peer_tracks"] = (UavTrack(tr.times_s, pos),)
    prob = build_problem(PlanInputs(**inputs))
    assert np.all(np.isinf(prob.leaf_slack_m))


def test_keep_in_violations_are_integrated_over_time():
    # Starting outside the shrunk keep-in, every sequence violates it; the chosen one
    # returns soonest (smallest integrated violation), as the rule says.
    air = Airspace(((-300.0, -300.0), (300.0, -300.0), (300.0, 300.0), (-300.0, 300.0)),
                   None, (), Separation())
    ground = np.zeros((6, 2, 3))
    prob = build_problem(PlanInputs(own_state_enu=np.array([250.0, 0.0, 0.0, 0.0]),
                         previous_command_rad_s=0.0, altitude_m=100.0, ground_enu_m=ground,
                         desired_weight=20.0, radio=RADIO, fleet=FLEET, planner=PLANNER,
                         airspace=air))
    assert not prob.any_safe
    result = make_planner("none").plan(prob, None)
    assert result.safety == "conflict"
    leaf = prob.leaf_index(np.round(result.commands_rad_s / 0.1).astype(int))[0]
    assert prob.leaf_violation_m_s[leaf] == prob.leaf_violation_m_s.min()
    assert math.isfinite(prob.leaf_violation_m_s[leaf])



def _convex_ring(rng, n):
    from scipy.spatial import ConvexHull

    pts = rng.uniform(-500, 500, (n, 2))
    return pts[ConvexHull(pts).vertices]


def test_the_convex_keep_in_shortcut_is_the_signed_distance_inside():
    from companion.control.safety import _keep_in_distance, convex_lines

    rng = np.random.default_rng(5)
    rings = [np.array([(-700.0, -600.0), (800.0, -600.0), (800.0, 650.0), (-700.0, 650.0)])]
    rings += [_convex_ring(rng, int(rng.integers(3, 20))) for _ in range(30)]
    for ring in rings:
        for oriented in (ring, ring[::-1]):
            lines = convex_lines(oriented)
            assert lines is not None
            xs, ys = np.ascontiguousarray(oriented[:, 0]), np.ascontiguousarray(oriented[:, 1])
            for p in rng.uniform(-900, 900, (80, 2)):
                want = _signed_distance(p[0], p[1], xs, ys, 0, len(xs))
                got = _keep_in_distance(p[0], p[1], xs, ys, lines)
                assert got == pytest.approx(want, abs=1e-9)


def test_a_concave_or_degenerate_ring_has_no_convex_shortcut():
    from companion.control.safety import convex_lines

    l_shape = np.array([(0.0, 0.0), (200.0, 0.0), (200.0, 100.0), (100.0, 100.0),
                        (100.0, 200.0), (0.0, 200.0)])
    assert convex_lines(l_shape) is None
    assert convex_lines(np.array([(0.0, 0.0), (1.0, 1.0), (2.0, 2.0)])) is None
    assert convex_lines(np.array([(0.0, 0.0), (1.0, 0.0)])) is None


def test_skipped_sub_steps_never_change_the_path_minimum_or_the_violation():
    """`_edge_kernel` with a floor skips sub-steps by the Lipschitz bound; the path's
    smallest margin min(floor, edge) and the violation are those of computing them all."""
    from companion.control.safety import Constraints

    rng = np.random.default_rng(9)
    keep = ((-600.0, -500.0), (650.0, -500.0), (650.0, 550.0), (-600.0, 550.0))
    zone = ((50.0, 40.0), (220.0, 60.0), (180.0, 230.0), (30.0, 170.0))
    airspace = Airspace(keep_in_m=keep, no_fly_m=(zone,))
    c = Constraints(airspace, margin_m=107.0, altitude_m=100.0)
    k, n = 400, 40
    start = rng.uniform(-700, 700, (k, 1, 2))
    heading = rng.uniform(0, 2 * math.pi, (k, 1))
    turn = rng.uniform(-0.04, 0.04, (k, 1))
    psi = heading + turn * np.arange(n)
    path = start + np.cumsum(2.0 * np.stack([np.cos(psi), np.sin(psi)], axis=-1), axis=1)
    path = np.ascontiguousarray(path)
    floors = np.concatenate([rng.uniform(-150, 500, k - 40), np.full(20, np.inf),
                             np.full(20, -np.inf)])
    args = (path, 0.1, *c.area_arrays(), np.zeros((n, 0, 2)), np.zeros((n, 0), np.bool_),
            np.zeros(0))
    from companion.control.safety import _edge_kernel

    full = [np.empty(k) for _ in range(3)]
    skip = [np.empty(k) for _ in range(3)]
    _edge_kernel(*args, np.full(k, np.inf), *full)
    _edge_kernel(*args, floors, *skip)
    assert np.array_equal(np.minimum(floors, full[0]), np.minimum(floors, skip[0]))
    assert np.array_equal(full[1], skip[1])
    assert np.array_equal(full[2], skip[2])
    assert np.any(full[1] > 0) and np.any(full[0] < 0)  # the paths do cross the area
