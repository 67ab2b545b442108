"""Road graph: drivable centre-lines through the free space between buildings.

Theory of operation. `build_road_graph` finds the centre-lines of the free space
between the building footprints, grown by ``clearance_m`` (`sitl_sim.ground.medial_axis`:
the Voronoi medial axis, with ring roads and spokes where the free space is wide),
noded into one planar graph.

That graph is reduced to its largest connected component, its short dead-end spurs
(Voronoi noise where obstacles almost touch) are pruned, and its chains of degree-2
vertices are contracted into polyline edges between junctions (degree >= 3) and dead
ends, simplified (Douglas-Peucker, rejected where the simpler line would touch an
obstacle). Parallel edges and loops are split so that the graph is simple: a
`RoadGraph` (`sitl_sim.ground.road_graph`), whose shortest paths come from scipy's
Dijkstra. `RoadParams` (`sitl_sim.ground.road_params`) holds the settings.
"""

from __future__ import annotations

import hashlib
import logging
import time
from collections import OrderedDict
from collections.abc import Sequence

import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from shapely.geometry.base import BaseGeometry

from protocol.errors import ScenarioError
from protocol.scenario import Scenario
from sitl_sim.ground.medial_axis import (
    _medial_edges,
    _node_lines,
    _obstacles,
    _ring_roads,
    _spokes,
)
from sitl_sim.ground.road_graph import RoadGraph, _polyline_length
from sitl_sim.ground.road_params import RoadParams

__all__ = [
    "build_road_graph",
    "scenario_footprints",
    "scenario_area_m",
    "road_graph_for_scenario",
]

log = logging.getLogger(__name__)


def _largest_component(verts: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = len(verts)
    if not len(edges):
        return np.zeros((0, 2)), np.zeros((0, 2), int)
    w = np.hypot(*(verts[edges[:, 0]] - verts[edges[:, 1]]).T)
    adj = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    _, labels = connected_components(adj, directed=False)
    size = np.bincount(labels[edges[:, 0]], weights=w)
    best = int(np.argmax(size))
    keep_v = labels == best
    remap = np.cumsum(keep_v) - 1
    e = edges[keep_v[edges[:, 0]]]
    return verts[keep_v], remap[e]


def _chains(n: int, edges: np.ndarray) -> list[list[int]]:
    """Maximal paths whose inner vertices have degree 2 (vertex index lists)."""
    nbrs: list[list[int]] = [[] for _ in range(n)]
    for a, b in edges.tolist():
        nbrs[a].append(b)
        nbrs[b].append(a)
    deg = np.array([len(x) for x in nbrs])
    key = deg != 2
    if n and not key.any():  # a lone cycle: cut it anywhere
        key[0] = True
    seen: set[tuple[int, int]] = set()
    out = []
    for s in np.flatnonzero(key).tolist():
        for t in nbrs[s]:
            if (s, t) in seen:
                continue
            chain = [s, t]
            seen.add((s, t))
            seen.add((t, s))
            while not key[chain[-1]]:
                a, b = nbrs[chain[-1]]
                nxt = a if a != chain[-2] else b
                if a == b:  # both neighbours equal: cannot happen in a simple graph
                    nxt = a
                seen.add((chain[-1], nxt))
                seen.add((nxt, chain[-1]))
                chain.append(nxt)
            out.append(chain)
    return out


def _prune_spurs(verts: np.ndarray, edges: np.ndarray, min_spur_m: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Drop dead-end chains shorter than ``min_spur_m``, until none is left."""
    for _ in range(8):
        n = len(verts)
        deg = np.bincount(edges.ravel(), minlength=n)
        drop: set[tuple[int, int]] = set()
        for c in _chains(n, edges):
            ends = deg[c[0]], deg[c[-1]]
            if (1 in ends) and max(ends) >= 3:
                pts = verts[c]
                if _polyline_length(pts) < min_spur_m:
                    drop.update(zip(c[:-1], c[1:], strict=True))
        if not drop:
            break
        keep = np.array([(a, b) not in drop and (b, a) not in drop for a, b in edges.tolist()])
        edges = edges[keep]
        verts, edges = _largest_component(verts, edges)
    return verts, edges


def _chain_lines(verts: np.ndarray, edges: np.ndarray, obstacles: np.ndarray,
                 params: RoadParams) -> tuple[list[list[int]], list[np.ndarray]]:
    """Chains of the graph and their polylines, simplified where that stays clear."""
    chains = _chains(len(verts), edges)
    if chains:
        flat = np.concatenate(chains)
        which = np.repeat(np.arange(len(chains)), [len(c) for c in chains])
        lines = shapely.linestrings(verts[flat], indices=which)
    else:
        lines = np.empty(0, dtype=object)
    if params.simplify_tolerance_m > 0 and len(lines):
        simple = shapely.simplify(lines, params.simplify_tolerance_m, preserve_topology=False)
        if len(obstacles):
            hit = np.unique(shapely.STRtree(obstacles).query(simple, predicate="intersects")[0])
            simple[hit] = lines[hit]
        lines = simple
    return chains, [shapely.get_coordinates(g) for g in lines]


def _assemble(verts: np.ndarray, edges: np.ndarray, obstacles: np.ndarray,
              params: RoadParams) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
    """Contract chains into simplified polylines; split loops and parallel edges."""
    chains, polylines = _chain_lines(verts, edges, obstacles, params)
    node_of: dict[int, int] = {}
    nodes: list[np.ndarray] = []

    def node(v: int) -> int:
        if v not in node_of:
            node_of[v] = len(nodes)
            nodes.append(verts[v])
        return node_of[v]

    out_edges: list[tuple[int, int]] = []
    out_lines: list[np.ndarray] = []
    seen: dict[tuple[int, int], list[np.ndarray]] = {}

    def add(a: int, b: int, pts: np.ndarray) -> None:
        out_edges.append((a, b))
        out_lines.append(pts)
        seen.setdefault((min(a, b), max(a, b)), []).append(pts if a < b else pts[::-1])

    for c, pts in zip(chains, polylines, strict=True):
        a, b = node(c[0]), node(c[-1])
        key = (min(a, b), max(a, b))
        if a != b and key not in seen:
            add(a, b, pts)
            continue
        same_way = pts if a < b else pts[::-1]
        if a != b and any(np.array_equal(same_way, q) for q in seen[key]):
            continue  # the very same line twice
        # A loop or a second edge between the same nodes: cut it at inner points so
        # every edge is identified by its two end nodes.
        pts = _densify_for_split(pts)
        cuts = [len(pts) // 3, 2 * len(pts) // 3] if a == b else [len(pts) // 2]
        prev_i, prev_n = 0, a
        for i in cuts:
            nodes.append(pts[i])
            m = len(nodes) - 1
            add(prev_n, m, pts[prev_i:i + 1])
            prev_i, prev_n = i, m
        add(prev_n, b, pts[prev_i:])
    return (np.asarray(nodes, dtype=float).reshape(-1, 2),
            np.asarray(out_edges, dtype=int).reshape(-1, 2), out_lines)


def _densify_for_split(pts: np.ndarray) -> np.ndarray:
    """Insert mid-points until a polyline has inner points to cut at (>= 4 points)."""
    while len(pts) < 4:
        mid = 0.5 * (pts[:-1] + pts[1:])
        out = np.empty((2 * len(pts) - 1, 2))
        out[0::2] = pts
        out[1::2] = mid
        pts = out
    return pts


# The last few graphs built, by their exact inputs: a generated city's graph places its
# vehicles (sitl_sim.citygen) and then drives them (Traffic), and the missions of one
# scene share it. RoadGraph is frozen and nothing writes its arrays.
_RECENT_GRAPHS: OrderedDict[tuple, RoadGraph] = OrderedDict()
_RECENT_MAX = 4


def build_road_graph(footprints: Sequence[BaseGeometry],
                     area_m: Sequence[float] | None = None,
                     params: RoadParams | None = None) -> RoadGraph:
    """The road graph of the free space between ``footprints`` inside ``area_m``.

    ``footprints`` are shapely polygons (ENU metres); ``area_m`` is
    ``[xmin, ymin, xmax, ymax]``, by default the footprints' bounds grown by
    ``params.margin_m``. Raises ValueError when no road is left. A call with the same
    footprints (to the bit), area and parameters as one of the last few returns that
    call's graph.
    """
    params = params or RoadParams()
    wkb = shapely.to_wkb(np.asarray(list(footprints), dtype=object)) if len(footprints) else []
    key = (hashlib.blake2b(b"".join(wkb), digest_size=20).digest(), len(wkb),
           None if area_m is None else tuple(float(x) for x in area_m), params)
    graph = _RECENT_GRAPHS.get(key)
    if graph is None:
        graph = _build_road_graph(footprints, area_m, params)
        for arr in (graph.nodes_m, graph.edge_nodes, *graph.polylines_m):
            arr.flags.writeable = False  # shared from now on
        _RECENT_GRAPHS[key] = graph
        while len(_RECENT_GRAPHS) > _RECENT_MAX:
            _RECENT_GRAPHS.popitem(last=False)
    else:
        _RECENT_GRAPHS.move_to_end(key)
    return graph


def _build_road_graph(footprints: Sequence[BaseGeometry], area_m: Sequence[float] | None,
                      params: RoadParams) -> RoadGraph:
    t0 = time.perf_counter()
    if area_m is None:
        if not len(footprints):
            raise ValueError("area_m: needed when there are no buildings")
        b = shapely.total_bounds(np.asarray(list(footprints), dtype=object))
        m = params.margin_m + params.clearance_m
        area = (float(b[0] - m), float(b[1] - m), float(b[2] + m), float(b[3] + m))
    else:
        area = tuple(float(x) for x in area_m)
        if len(area) != 4 or not (area[2] > area[0] and area[3] > area[1]):
            raise ValueError(f"area_m: expected [xmin, ymin, xmax, ymax], got {area_m!r}")
    box = shapely.box(*area)
    obstacles = _obstacles(footprints, params.clearance_m)
    verts, edges = _medial_edges(obstacles, box, params)
    if params.has_rings and len(edges):
        _, medial = _chain_lines(verts, edges, obstacles, params)
        extra = _ring_roads(obstacles, box, medial, params) + _spokes(medial, obstacles, params)
        verts, edges = _node_lines(medial + extra, obstacles)
    verts, edges = _largest_component(verts, edges)
    if params.min_spur_m > 0 and len(edges):
        verts, edges = _prune_spurs(verts, edges, params.min_spur_m)
    if not len(edges):
        raise ValueError(
            f"no drivable street: nothing in area {area} keeps {params.clearance_m:g} m from "
            "every building")
    nodes, edge_nodes, lines = _assemble(verts, edges, obstacles, params)
    buildings = (shapely.union_all(shapely.make_valid(np.asarray(list(footprints), dtype=object)))
                 if len(footprints) else None)
    if buildings is not None:
        shapely.prepare(buildings)
    graph = RoadGraph(nodes, edge_nodes, tuple(lines), params.clearance_m,
                      area, buildings)  # type: ignore[arg-type]
    log.info("road graph: %d buildings -> %d nodes, %d edges, %.0f m of road in %.2f s",
             len(footprints), graph.n_nodes, graph.n_edges, graph.total_length_m,
             time.perf_counter() - t0)
    return graph


# -- from a scenario ----------------------------------------------------------------


def scenario_footprints(scenario: Scenario) -> list[BaseGeometry]:
    """One 2-D footprint per building of ``scenario`` (via protocol.buildings)."""
    from protocol.buildings import load_city

    return list(load_city(scenario).footprints())


def scenario_area_m(scenario: Scenario) -> tuple[float, float, float, float] | None:
    return None if scenario.area_m is None else tuple(scenario.area_m)  # type: ignore[return-value]


def road_graph_for_scenario(scenario: Scenario, params: RoadParams | None = None) -> RoadGraph:
    """The road graph of a scenario's city, with the clearance of its traffic parameters."""
    params = params or RoadParams.from_traffic(scenario.traffic)
    try:
        return build_road_graph(scenario_footprints(scenario), scenario_area_m(scenario), params)
    except ValueError as exc:
        if isinstance(exc, ScenarioError):
            raise
        raise ScenarioError(f"{scenario.source}: buildings", str(exc)) from None
