"""Ground traffic: seeded vehicle motion on the road graph and GPS fixes of it.

Theory of operation (ours: the paper assumes GPS-equipped ground vehicles, Sec. 4.2.2,
but gives no traffic model).

Motion. A vehicle drives a *route*, a polyline with per-vertex speed limits and stops:
- graph vehicles pick a random destination node and drive a shortest path to it
  (`RoadGraph.path_nodes`), then pick the next one; a vehicle whose start is off the
  graph joins it at the graph's nearest point, driving there in a straight line when
  that line is clear of the buildings;
- vehicles with ``waypoints_m`` in the scenario drive those, in a loop.
Each road edge (or waypoint leg) gets a cruise speed drawn uniformly in
``[speed_min_m_s, speed_max_m_s]``. At each junction passed (degree >= 3) or waypoint
reached, the vehicle stops with probability ``stop_prob_per_node`` for a time uniform
in ``stop_duration_s``. A bend whose net turn within ``turn_arc_m`` of a vertex is
theta is driven as an arc of that length (radius L_arc / theta), so its speed is capped
where the lateral acceleration v^2 / r reaches ``lateral_accel_m_s2``:

    v_turn = sqrt(a_lat * L_arc / theta)

The speed follows its target with bounded acceleration ``accel_m_s2`` and braking
``decel_m_s2``; the target is the lowest of the cruise speed and the braking curves
``sqrt(v_j^2 + 2 b (s_j - s))`` of every speed limit v_j ahead at arc length s_j
(evaluated one integration step ahead), so the vehicle is at (or under) each limit when
it gets there and halts exactly at a stop. A route ends at U-turn speed, since the next
one may turn back, and has no stop within the braking distance from that speed.
Positions are interpolated on the route, so a vehicle is always on a centre-line (or on
its join leg, or its waypoint loop).

GPS. At each fix a vehicle reports ``truth + N(0, sigma^2)`` per horizontal axis and
``N(0, (k sigma)^2)`` vertically (k = ``vertical_ratio``, 1.5 by default: GPS is worse
vertically); with probability ``gps_outlier_prob`` the fix is also displaced by
``gps_outlier_m`` in a uniformly random horizontal direction; with probability
``gps_dropout_prob`` no fix is sent. The same number of random draws is made whatever
the probabilities, so changing one does not reshuffle the others. Fixes are converted
to WGS84 through the scenario origin (`protocol.geodesy`).

`step_vehicle(state, dt_s, driver, traffic, motion, rng)` is the pure transition; the
`Traffic` class holds the states of all vehicles with one random stream each (so a
vehicle's motion does not depend on how many others there are) and a separate GPS
stream.
"""

from __future__ import annotations

import bisect
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from protocol.errors import ScenarioError
from protocol.fields import check
from protocol.geodesy import geodetic_from_enu
from protocol.messages import GroundFix, TruthSample
from protocol.params import TrafficParams
from protocol.scenario import GroundSpec, Origin, Scenario
from sitl_sim.ground.drive import EPS_M, drive, warm_up
from sitl_sim.ground.road_graph import GraphPoint, RoadGraph
from sitl_sim.ground.roads import road_graph_for_scenario

__all__ = [
    "MotionParams",
    "Route",
    "VehicleState",
    "GraphDriver",
    "LoopDriver",
    "GpsBatch",
    "turn_speed_m_s",
    "graph_route",
    "loop_route",
    "step_vehicle",
    "sample_gps",
    "ground_fixes",
    "truth_samples",
    "Traffic",
    "VERTICAL_RATIO",
    "MIN_ACCURACY_M",
]

log = logging.getLogger(__name__)

VERTICAL_RATIO = 1.5  # vertical / horizontal GPS sigma (ours)
MIN_ACCURACY_M = 0.01  # GroundFix.accuracy_m must be > 0, even for noise-free fixes
_ON_GRAPH_M = 0.05  # a start this close to the graph is on it (file positions are in cm)


@dataclass(frozen=True)
class MotionParams:
    """Vehicle dynamics beyond TrafficParams (ours)."""

    accel_m_s2: float = 2.0  # urban acceleration
    decel_m_s2: float = 2.5  # comfortable braking
    lateral_accel_m_s2: float = 2.5  # cornering limit
    turn_arc_m: float = 15.0  # arc length over which a corner is driven
    creep_m_s: float = 0.3  # least speed while closing in on a stop
    substep_s: float = 0.1  # integration step

    def __post_init__(self) -> None:
        for name in ("accel_m_s2", "decel_m_s2", "lateral_accel_m_s2", "turn_arc_m",
                     "creep_m_s", "substep_s"):
            value = getattr(self, name)
            check(math.isfinite(value) and value > 0, name, value, "must be a finite number > 0")


def turn_speed_m_s(theta_rad: float | np.ndarray, motion: MotionParams) -> np.ndarray:
    """Corner speed cap: v_turn = sqrt(a_lat * L_arc / theta); inf for a straight line."""
    theta = np.abs(np.asarray(theta_rad, dtype=float))
    with np.errstate(divide="ignore"):
        return np.sqrt(motion.lateral_accel_m_s2 * motion.turn_arc_m / theta)


@dataclass(frozen=True, eq=False)
class Route:
    """A polyline to drive, with what happens at each vertex.

    ``limit_m_s[i]`` caps the speed at vertex i (inf: no cap), ``stop_s[i]`` is the stop
    made there (NaN: none), ``cruise_m_s[i]`` is the cruise speed of segment i -> i+1.
    ``end_node`` is the road-graph node at the end (-1 for a waypoint loop).
    """

    points_m: np.ndarray  # (M, 2), consecutive points distinct
    limit_m_s: np.ndarray  # (M,)
    stop_s: np.ndarray  # (M,)
    cruise_m_s: np.ndarray  # (M - 1,)
    end_node: int = -1
    s_m: np.ndarray = field(init=False, repr=False)  # (M,) cumulative arc length

    def __post_init__(self) -> None:
        p = np.asarray(self.points_m, dtype=float)
        if p.ndim != 2 or p.shape[1] != 2 or len(p) < 2:
            raise ValueError(f"points_m: expected (M >= 2, 2) points, got shape {p.shape}")
        seg = np.hypot(*np.diff(p, axis=0).T)
        if not (seg > 0).all():
            raise ValueError("points_m: consecutive points must differ")
        m = len(p)
        for name, n in (("limit_m_s", m), ("stop_s", m), ("cruise_m_s", m - 1)):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{name}: expected {n} values, got {len(getattr(self, name))}")
        object.__setattr__(self, "points_m", p)
        object.__setattr__(self, "s_m", np.r_[0.0, np.cumsum(seg)])
        # The same values as plain floats, for `position`: numpy's per-call cost would be
        # most of the work of reading a few of them.
        object.__setattr__(self, "_s", self.s_m.tolist())
        object.__setattr__(self, "_pts", p.tolist())
        cruise = np.asarray(self.cruise_m_s, dtype=float)
        stops = np.asarray(self.stop_s, dtype=float)
        is_stop = ~np.isnan(stops)
        # The speed each vertex must be reached at, squared (`drive`'s braking curves):
        # 0 at a stop, else its limit, and at most the next segment's cruise speed.
        v_cap = [0.0 if stop else limit for stop, limit in
                 zip(is_stop.tolist(), np.asarray(self.limit_m_s, dtype=float).tolist(),
                     strict=True)]
        v_cap = [min(v, c) for v, c in zip(v_cap, cruise.tolist(), strict=False)] + v_cap[-1:]
        object.__setattr__(self, "_drive", (self.s_m, cruise, np.array([v * v for v in v_cap]),
                                            is_stop, np.flatnonzero(is_stop), stops))

    @property
    def length_m(self) -> float:
        return float(self.s_m[-1])

    def segment(self, s: float) -> int:
        # np.searchsorted(s_m, s, side="right") - 1, clipped to a segment
        return min(max(bisect.bisect_right(self._s, s) - 1, 0), len(self._s) - 2)

    def position(self, s: float) -> tuple[float, float]:
        i = self.segment(s)
        s_m = self._s
        t = (s - s_m[i]) / (s_m[i + 1] - s_m[i])
        t = min(max(t, 0.0), 1.0)
        a, b = self._pts[i], self._pts[i + 1]
        return float(a[0] + t * (b[0] - a[0])), float(a[1] + t * (b[1] - a[1]))

    def heading_rad(self, s: float) -> float:
        i = self.segment(s)
        a, b = self._pts[i], self._pts[i + 1]
        return math.atan2(b[1] - a[1], b[0] - a[0])

    def drive(self, s: float, v: float, stop_left_s: float, t_s: float, motion: MotionParams
              ) -> tuple[float, float, float, float]:
        """`sitl_sim.ground.drive.drive` on this route: (s, v, stop_left_s, t_s left)."""
        return drive(*self._drive, s, v, stop_left_s, t_s, motion.substep_s,
                     motion.accel_m_s2, motion.decel_m_s2, motion.creep_m_s)


def _dedupe(points: np.ndarray, flags: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Drop points equal to their predecessor; a dropped point's flags go to the kept one."""
    keep = np.r_[True, np.hypot(*np.diff(points, axis=0).T) > EPS_M]
    idx = np.cumsum(keep) - 1
    merged = np.full((int(keep.sum()),) + flags.shape[1:], -1, dtype=flags.dtype)
    for k, f in zip(idx, flags, strict=True):
        merged[k] = np.maximum(merged[k], f)
    return points[keep], merged


def _turn_limits(points: np.ndarray, motion: MotionParams) -> np.ndarray:
    """Corner caps per vertex from the net turn within turn_arc_m around it.

    A sharp corner turns theta at one vertex; a curve drawn as many short segments turns
    a little at each. Summing the signed turns inside a window of turn_arc_m centred on
    the vertex covers both: a sharp corner gives its theta, a polyline circle of radius
    R gives theta = L_arc / R and so v_turn = sqrt(a_lat * R), its true limit.
    """
    d = np.diff(points, axis=0)
    heading = np.arctan2(d[:, 1], d[:, 0])
    turn = np.angle(np.exp(1j * np.diff(heading)))  # signed turn at inner vertices
    s = np.r_[0.0, np.cumsum(np.hypot(d[:, 0], d[:, 1]))]
    limits = np.full(len(points), np.inf)
    if len(turn):
        s_in = s[1:-1]
        cum = np.r_[0.0, np.cumsum(turn)]
        half = 0.5 * motion.turn_arc_m
        lo = np.searchsorted(s_in, s_in - half, side="left")
        hi = np.searchsorted(s_in, s_in + half, side="right")
        limits[1:-1] = turn_speed_m_s(cum[hi] - cum[lo], motion)
    # At the end of a route the next one may turn back: arrive at U-turn speed.
    limits[-1] = float(turn_speed_m_s(math.pi, motion))
    return limits


def _finish(points: np.ndarray, leg_of_point: np.ndarray, stop_point: np.ndarray,
            traffic: TrafficParams, motion: MotionParams, rng: np.random.Generator,
            end_node: int) -> Route:
    """Route from raw points: ``leg_of_point`` numbers legs (one cruise speed each);
    ``stop_point`` marks where a stop may be drawn."""
    flags = np.stack([leg_of_point, stop_point.astype(int)], axis=1)
    pts, flags = _dedupe(points, flags)
    legs, may_stop = flags[:, 0], flags[:, 1].astype(bool)
    n_legs = int(legs.max()) + 1
    speeds = rng.uniform(traffic.speed_min_m_s, traffic.speed_max_m_s, size=n_legs)
    draws = rng.random(len(pts))
    lo, hi = traffic.stop_duration_s
    durations = rng.uniform(lo, hi, size=len(pts))
    stop = np.where(may_stop & (draws < traffic.stop_prob_per_node), durations, np.nan)
    # A vehicle enters a route at up to the U-turn speed it ended the last one with: no
    # stop within its braking distance (nor at the start itself).
    v_in = float(turn_speed_m_s(math.pi, motion))
    s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(pts, axis=0).T))]
    stop[s < v_in * v_in / (2.0 * motion.decel_m_s2) + 1.0] = np.nan
    # Segment i -> i+1 belongs to the leg of its far end (leg ids rise along the route).
    cruise = speeds[np.maximum(legs[1:], 0)]
    return Route(pts, _turn_limits(pts, motion), stop, cruise, end_node)


def graph_route(graph: RoadGraph, start: GraphPoint | int, dest: int, traffic: TrafficParams,
                motion: MotionParams, rng: np.random.Generator,
                join_from_m: Sequence[float] | None = None) -> Route:
    """Shortest route from ``start`` (a node, or a point on an edge) to node ``dest``.

    ``join_from_m``: an off-graph point the route begins at, driving straight to ``start``.
    """
    to_dest = graph.distances_to(dest)
    dist = to_dest[0]
    if isinstance(start, GraphPoint):
        e = start.edge
        u, v = (int(x) for x in graph.edge_nodes[e])
        line = graph.polylines_m[e]
        cut = np.searchsorted(np.r_[0.0, np.cumsum(np.hypot(*np.diff(line, axis=0).T))],
                              start.offset_m, side="right")
        here = np.asarray(start.point_m)[None]
        to_v = np.vstack([here, line[cut:]])
        to_u = np.vstack([here, line[:cut][::-1]])
        cost_v = graph.lengths_m[e] - start.offset_m + dist[v]
        cost_u = start.offset_m + dist[u]
        first, prefix = (v, to_v) if cost_v <= cost_u else (u, to_u)
    else:
        first, prefix = int(start), graph.nodes_m[[int(start)]]
    if join_from_m is not None:
        prefix = np.vstack([np.asarray(join_from_m, dtype=float)[None, :2], prefix])
    nodes = graph.path_nodes(first, dest, to_dest)
    pts, node_idx = graph.path_polyline(nodes)
    points = np.vstack([prefix[:-1], pts])
    shift = len(prefix) - 1
    # Leg k is the stretch that ends at path node k (leg 0: the way onto the graph);
    # each leg is one road edge and gets its own cruise speed.
    leg = np.zeros(len(points), dtype=int)
    junction = np.zeros(len(points), dtype=bool)
    for k, (node, i) in enumerate(zip(nodes, node_idx, strict=True)):
        leg[shift + i + 1:] = k + 1
        junction[shift + i] = graph.is_junction(node)
    return _finish(points, leg, junction, traffic, motion, rng, dest)


def loop_route(start_m: Sequence[float] | None, waypoints_m: np.ndarray, traffic: TrafficParams,
               motion: MotionParams, rng: np.random.Generator) -> Route:
    """From ``start_m`` (or the first waypoint) once around the waypoints, back to the first."""
    wp = np.asarray(waypoints_m, dtype=float).reshape(-1, 2)
    loop = np.vstack([wp, wp[:1]]) if len(wp) > 1 else wp
    points = loop if start_m is None else np.vstack([np.asarray(start_m, float)[None, :2], loop])
    legs = np.arange(len(points))  # one cruise speed per leg (segment)
    may_stop = np.ones(len(points), dtype=bool)
    if start_m is not None:
        may_stop[0] = False
    if len(_dedupe(points, legs[:, None])[0]) < 2:
        raise ValueError("waypoints_m: a loop needs two distinct points")
    return _finish(points, legs, may_stop, traffic, motion, rng, -1)


@dataclass(frozen=True)
class GraphDriver:
    """Random destinations on a road graph, shortest paths between them."""

    graph: RoadGraph

    def first_route(self, start_m: Sequence[float], traffic: TrafficParams,
                    motion: MotionParams, rng: np.random.Generator) -> Route:
        """From ``start_m`` onto the graph at its nearest point, then to a destination.

        An off-graph start drives straight to that point when the way is clear of every
        building; otherwise (a start inside a building, or behind one) the vehicle starts
        at the point itself.
        """
        gp = self.graph.project(start_m)
        join = None
        if gp.distance_m > _ON_GRAPH_M:
            if self.graph.is_clear(start_m, gp.point_m):
                join = start_m
            else:
                log.warning("ground start (%.1f, %.1f) has no clear way to the road graph; "
                            "starting %.1f m away at (%.1f, %.1f)", start_m[0], start_m[1],
                            gp.distance_m, *gp.point_m)
        return graph_route(self.graph, gp, self._destination(-1, gp, rng), traffic, motion, rng,
                           join_from_m=join)

    def next_route(self, route: Route, traffic: TrafficParams, motion: MotionParams,
                   rng: np.random.Generator) -> Route:
        here = route.end_node
        return graph_route(self.graph, here, self._destination(here, None, rng), traffic,
                           motion, rng)

    def _destination(self, here: int, gp: GraphPoint | None, rng: np.random.Generator) -> int:
        n = self.graph.n_nodes
        while True:
            dest = int(rng.integers(n))
            if dest == here:
                continue
            if gp is not None and math.dist(self.graph.nodes_m[dest], gp.point_m) < EPS_M:
                continue
            return dest


@dataclass(frozen=True, eq=False)
class LoopDriver:
    """The scenario's own waypoints, driven in a loop."""

    waypoints_m: np.ndarray

    def first_route(self, start_m: Sequence[float], traffic: TrafficParams,
                    motion: MotionParams, rng: np.random.Generator) -> Route:
        return loop_route(start_m, self.waypoints_m, traffic, motion, rng)

    def next_route(self, route: Route, traffic: TrafficParams, motion: MotionParams,
                   rng: np.random.Generator) -> Route | None:
        """Once more round the loop; None (park for good) for a single waypoint."""
        wp = np.asarray(self.waypoints_m, dtype=float).reshape(-1, 2)
        if len(np.unique(wp, axis=0)) < 2:
            return None
        return loop_route(None, wp, traffic, motion, rng)


Driver = GraphDriver | LoopDriver


@dataclass(frozen=True, eq=False)
class VehicleState:
    """One vehicle: where it is on its route and how fast it goes."""

    id: str
    route: Route
    s_m: float = 0.0
    speed_m_s: float = 0.0
    stop_left_s: float = 0.0  # > 0 while halted at a stop
    z_m: float = 1.5
    legs_done: int = 0  # routes completed

    @property
    def position_m(self) -> tuple[float, float, float]:
        x, y = self.route.position(self.s_m)
        return x, y, self.z_m

    @property
    def heading_rad(self) -> float:
        return self.route.heading_rad(self.s_m)


def step_vehicle(state: VehicleState, dt_s: float, driver: Driver, traffic: TrafficParams,
                 motion: MotionParams, rng: np.random.Generator) -> VehicleState:
    """The state ``dt_s`` later. Draws from ``rng`` only when a new route starts."""
    if not (math.isfinite(dt_s) and dt_s >= 0):
        raise ValueError(f"dt_s: must be a finite number >= 0, got {dt_s!r}")
    route, s, v, stop_left, legs = (state.route, state.s_m, state.speed_m_s,
                                    state.stop_left_s, state.legs_done)
    t = dt_s
    while t > 1e-12:
        s, v, stop_left, t = route.drive(s, v, stop_left, t, motion)
        if t > 1e-12:  # at the end of the route, with time left: the next one
            nxt = driver.next_route(route, traffic, motion, rng)
            if nxt is None:  # nowhere left to go: parked at the end
                stop_left, v = math.inf, 0.0
                continue
            route, s, legs = nxt, 0.0, legs + 1
    return VehicleState(state.id, route, s, v, stop_left, state.z_m, legs)


# -- GPS ------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class GpsBatch:
    """One GPS epoch for N vehicles; rows of dropped fixes hold NaN."""

    enu_m: np.ndarray  # (N, 3)
    valid: np.ndarray  # (N,) bool: a fix was sent
    outlier: np.ndarray  # (N,) bool: the fix is an outlier (also set when dropped)


def sample_gps(truth_enu_m: np.ndarray, traffic: TrafficParams, rng: np.random.Generator,
               vertical_ratio: float = VERTICAL_RATIO) -> GpsBatch:
    """GPS fixes of ``truth_enu_m`` (N, 3): Gaussian noise, outliers and dropouts."""
    truth = np.asarray(truth_enu_m, dtype=float).reshape(-1, 3)
    n = len(truth)
    sigma = traffic.gps_noise_m
    # Fixed draw order and count: e, n noise; u noise; dropout; outlier; outlier angle.
    noise_xy = rng.normal(0.0, 1.0, size=(n, 2)) * sigma
    noise_z = rng.normal(0.0, 1.0, size=n) * sigma * vertical_ratio
    drop = rng.random(n) < traffic.gps_dropout_prob
    outlier = rng.random(n) < traffic.gps_outlier_prob
    angle = rng.uniform(0.0, 2.0 * math.pi, size=n)
    offset = np.empty((n, 2))  # gps_outlier_m (cos, sin), without np.stack's overhead
    offset[:, 0] = np.cos(angle)
    offset[:, 1] = np.sin(angle)
    offset *= traffic.gps_outlier_m
    offset[~outlier] = 0.0  # only the outliers are displaced
    fix = truth.copy()
    fix[:, :2] += noise_xy + offset
    fix[:, 2] += noise_z
    if drop.any():
        fix[drop] = np.nan
    return GpsBatch(fix, ~drop, outlier)


def ground_fixes(ids: Sequence[str], batch: GpsBatch, origin: Origin, accuracy_m: float,
                 seqs: Sequence[int], stamp_s: float) -> list[GroundFix | None]:
    """WGS84 `GroundFix` messages of a batch (None where a fix was dropped)."""
    lat, lon, alt = geodetic_from_enu(batch.enu_m[:, 0], batch.enu_m[:, 1], batch.enu_m[:, 2],
                                      origin)
    acc = max(float(accuracy_m), MIN_ACCURACY_M)
    stamp_s = float(stamp_s)
    # Python floats and ints, converted once per column (tolist) rather than per element.
    rows = zip(ids, batch.valid.tolist(), lat.tolist(), lon.tolist(), alt.tolist(),
               np.asarray(seqs).tolist(), strict=True)
    return [GroundFix(id=gid, lat_deg=la, lon_deg=lo, alt_m=al, accuracy_m=acc, seq=int(seq),
                      stamp_s=stamp_s) if valid else None
            for gid, valid, la, lo, al, seq in rows]


def truth_samples(ids: Sequence[str], truth_enu_m: np.ndarray, seqs: Sequence[int],
                  stamp_s: float) -> list[TruthSample]:
    stamp_s = float(stamp_s)
    rows = zip(ids, np.asarray(truth_enu_m, dtype=float).tolist(), np.asarray(seqs).tolist(),
               strict=True)
    return [TruthSample(id=gid, position_m=tuple(position), seq=int(seq), stamp_s=stamp_s)
            for gid, position, seq in rows]


# -- all vehicles ----------------------------------------------------------------------


class Traffic:
    """Every ground vehicle of a scenario, stepped together in simulated time.

    Randomness: ``rng`` is split into one stream per vehicle (routes, speeds, stops) and
    one GPS stream, in that order, so a run is replayed exactly from its seed.
    """

    def __init__(self, ground: Sequence[GroundSpec], traffic: TrafficParams,
                 rng: np.random.Generator, graph: RoadGraph | None = None,
                 motion: MotionParams | None = None, now_s: float = 0.0) -> None:
        warm_up()  # the compiled drive, before the first (perhaps real-time) step
        self.traffic = traffic
        self.motion = motion or MotionParams()
        self.graph = graph
        self.now_s = float(now_s)
        streams = rng.spawn(len(ground) + 1)
        self._rngs = streams[:-1]
        self.gps_rng = streams[-1]
        self.drivers: list[Driver] = []
        self.states: list[VehicleState] = []
        for spec, vrng in zip(ground, self._rngs, strict=True):
            if spec.waypoints_m:
                driver: Driver = LoopDriver(np.asarray(spec.waypoints_m, dtype=float))
                pts = np.vstack([np.asarray(spec.position_m[:2]), driver.waypoints_m])
                if len(np.unique(pts, axis=0)) < 2:
                    raise ScenarioError(f"ground {spec.id}: waypoints_m",
                                        "needs a point other than the start position")
            elif graph is None:
                raise ScenarioError(f"ground {spec.id}", "needs a road graph or waypoints_m")
            else:
                driver = GraphDriver(graph)
                gp = graph.project(spec.position_m)
                if gp.distance_m > graph.clearance_m:
                    log.info("ground %s starts %.1f m off the road graph; joins it at "
                             "(%.1f, %.1f)", spec.id, gp.distance_m, *gp.point_m)
            route = driver.first_route(spec.position_m, traffic, self.motion, vrng)
            self.drivers.append(driver)
            self.states.append(VehicleState(spec.id, route, z_m=float(spec.position_m[2])))

    @classmethod
    def from_scenario(cls, scenario: Scenario, rng: np.random.Generator,
                      traffic: TrafficParams | None = None, graph: RoadGraph | None = None,
                      motion: MotionParams | None = None) -> Traffic:
        """Build the road graph (when a vehicle needs one) and place every vehicle."""
        traffic = traffic or scenario.traffic
        if graph is None and any(not g.waypoints_m for g in scenario.ground):
            graph = road_graph_for_scenario(scenario)
        return cls(scenario.ground, traffic, rng, graph, motion)

    @property
    def ids(self) -> list[str]:
        return [s.id for s in self.states]

    def step(self, dt_s: float) -> None:
        for k, state in enumerate(self.states):
            self.states[k] = step_vehicle(state, dt_s, self.drivers[k], self.traffic,
                                          self.motion, self._rngs[k])
        self.now_s += dt_s

    def advance_to(self, now_s: float) -> None:
        """Step to simulated time ``now_s`` (never backwards)."""
        if now_s > self.now_s:
            self.step(now_s - self.now_s)

    def truth_enu_m(self) -> np.ndarray:
        return np.array([s.position_m for s in self.states], dtype=float).reshape(-1, 3)

    def speeds_m_s(self) -> np.ndarray:
        return np.array([s.speed_m_s for s in self.states], dtype=float)

    def gps(self, truth_enu_m: np.ndarray | None = None) -> GpsBatch:
        """One GPS epoch of every vehicle at the current time (``truth_enu_m``: the
        current `truth_enu_m()`, if the caller has it already)."""
        truth = self.truth_enu_m() if truth_enu_m is None else truth_enu_m
        return sample_gps(truth, self.traffic, self.gps_rng)
