"""Road graph: drivable centre-lines through the free space between buildings.

Theory of operation. A vehicle keeps ``clearance_m`` from every wall, so the obstacles
are the building footprints grown by that clearance (a mitred buffer, which contains the
exact round one) and merged where they touch; the free space is the area box minus the
obstacles. Its centre-lines are the *medial axis*: the points with two or more nearest
obstacle points. On any street layout, gridded or not, that is the line half-way
between the facing walls, and it widens into a middle line across squares.

The medial axis is computed from a Voronoi diagram (scipy / Qhull) of points sampled
along the obstacle boundaries and the area edge, each obstacle at a step in proportion
to its gap to the nearest other obstacle. A Voronoi ridge is the bisector of two
samples; keeping only the ridges whose samples lie on two *different* obstacles (the
area edge counts as one) keeps the between-buildings axis and drops the branches that
run into a building's own corners and courtyards. Every kept ridge is checked exactly
against the obstacles with shapely (an STR-tree query), so no edge ever enters a
buffered footprint, whatever the sampling error.

Where the free space is wide (open land round a district, a large square) the medial
axis runs far from every building, so *ring roads* are added ``ring_distance_m`` from
the footprints (the boundary of the obstacles grown further), kept only where they are
at least that far from a centre-line, and linked to the centre-lines by *spokes*: from
a centre-line point p towards its nearest obstacle point q, a segment that lies in the
empty disc of radius |p - q| and so is clear by construction. The union of all these
lines is noded (split where they cross) into one planar graph.

That graph is reduced to its largest connected component, its short dead-end spurs
(Voronoi noise where obstacles almost touch) are pruned, and its chains of degree-2
vertices are contracted into polyline edges between junctions (degree >= 3) and dead
ends, simplified (Douglas-Peucker, rejected where the simpler line would touch an
obstacle). Parallel edges and loops are split so that the graph is simple; shortest
paths come from scipy's Dijkstra.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components, dijkstra
from scipy.spatial import Voronoi
from shapely.geometry.base import BaseGeometry

from protocol.errors import ScenarioError
from protocol.fields import check
from protocol.params import TrafficParams
from protocol.scenario import Scenario

__all__ = [
    "RoadParams",
    "GraphPoint",
    "RoadGraph",
    "build_road_graph",
    "scenario_footprints",
    "scenario_area_m",
    "road_graph_for_scenario",
]

log = logging.getLogger(__name__)

_MERGE_DECIMALS = 6  # Voronoi vertices closer than a micrometre are one vertex
_RING_PIECE_M = 5.0  # resolution at which ring roads are cut near centre-lines


@dataclass(frozen=True)
class RoadParams:
    """How the road graph is extracted (ours; the paper has no road model)."""

    clearance_m: float = 3.0  # distance kept from every wall (TrafficParams.street_clearance_m)
    # Boundary sampling of the Voronoi medial axis: each obstacle is sampled every
    # gap * spacing_per_gap, clipped to [min, max], where gap is its distance to the
    # nearest other obstacle (narrow streets need dense samples, wide ones do not).
    min_sample_spacing_m: float = 1.0
    max_sample_spacing_m: float = 6.0
    spacing_per_gap: float = 0.5
    simplify_tolerance_m: float = 0.5  # Douglas-Peucker tolerance of the centre-lines
    min_spur_m: float = 15.0  # dead ends shorter than this are pruned as noise
    margin_m: float = 30.0  # free border around the buildings when no area is given
    # Ring roads: where the free space is wide (a square, open land), the centre-line
    # alone runs far from the buildings, so roads are also laid ring_distance_m from
    # the footprints and joined to the centre-lines by spokes every spoke_spacing_m.
    # ring_distance_m <= clearance_m turns them off.
    ring_distance_m: float = 15.0
    spoke_spacing_m: float = 150.0

    def __post_init__(self) -> None:
        check(math.isfinite(self.clearance_m) and self.clearance_m >= 0, "clearance_m",
              self.clearance_m, "must be a finite number >= 0")
        check(math.isfinite(self.min_sample_spacing_m) and self.min_sample_spacing_m > 0,
              "min_sample_spacing_m", self.min_sample_spacing_m, "must be a finite number > 0")
        check(math.isfinite(self.max_sample_spacing_m)
              and self.max_sample_spacing_m >= self.min_sample_spacing_m,
              "max_sample_spacing_m", self.max_sample_spacing_m,
              "must be a finite number >= min_sample_spacing_m")
        check(math.isfinite(self.spacing_per_gap) and self.spacing_per_gap > 0,
              "spacing_per_gap", self.spacing_per_gap, "must be a finite number > 0")
        check(math.isfinite(self.simplify_tolerance_m) and self.simplify_tolerance_m >= 0,
              "simplify_tolerance_m", self.simplify_tolerance_m, "must be a finite number >= 0")
        check(math.isfinite(self.min_spur_m) and self.min_spur_m >= 0, "min_spur_m",
              self.min_spur_m, "must be a finite number >= 0")
        check(math.isfinite(self.margin_m) and self.margin_m >= 0, "margin_m", self.margin_m,
              "must be a finite number >= 0")
        check(math.isfinite(self.ring_distance_m) and self.ring_distance_m >= 0,
              "ring_distance_m", self.ring_distance_m, "must be a finite number >= 0")
        check(math.isfinite(self.spoke_spacing_m) and self.spoke_spacing_m > 0,
              "spoke_spacing_m", self.spoke_spacing_m, "must be a finite number > 0")

    @property
    def has_rings(self) -> bool:
        return self.ring_distance_m > self.clearance_m

    @classmethod
    def from_traffic(cls, traffic: TrafficParams, **overrides: float) -> RoadParams:
        return cls(**({"clearance_m": traffic.street_clearance_m} | overrides))


@dataclass(frozen=True)
class GraphPoint:
    """A point on the graph: ``offset_m`` along edge ``edge`` from its first node."""

    edge: int
    offset_m: float
    point_m: tuple[float, float]
    distance_m: float  # from the query point


@dataclass(frozen=True, eq=False)
class RoadGraph:
    """An undirected simple graph of centre-line polylines, ENU metres.

    Edge ``e`` runs from node ``edge_nodes[e, 0]`` to ``edge_nodes[e, 1]`` along
    ``polylines_m[e]`` (first and last points are those nodes' positions).
    """

    nodes_m: np.ndarray  # (K, 2)
    edge_nodes: np.ndarray  # (E, 2) int
    polylines_m: tuple[np.ndarray, ...]  # E arrays (P_e, 2)
    clearance_m: float
    area_m: tuple[float, float, float, float]
    # The building footprints the graph avoids (a shapely geometry), for `is_clear`.
    buildings: BaseGeometry | None = None
    lengths_m: np.ndarray = field(init=False, repr=False)  # (E,) edge lengths
    degree: np.ndarray = field(init=False, repr=False)  # (K,) node degrees

    def __post_init__(self) -> None:
        k, e = len(self.nodes_m), len(self.edge_nodes)
        lengths = np.array([_polyline_length(p) for p in self.polylines_m], dtype=float)
        degree = np.bincount(self.edge_nodes.ravel(), minlength=k) if e else np.zeros(k, int)
        u, v = (self.edge_nodes[:, 0], self.edge_nodes[:, 1]) if e else ((), ())
        # Dijkstra needs strictly positive weights: a zero entry would read as "no edge".
        w = np.maximum(lengths, 1e-9)
        adj = coo_matrix((np.r_[w, w], (np.r_[u, v], np.r_[v, u])), shape=(k, k)).tocsr()
        lookup = {}
        for i, (a, b) in enumerate(self.edge_nodes.tolist()):
            lookup[(a, b)] = (i, False)
            lookup[(b, a)] = (i, True)
        seg_a, seg_b, seg_edge, seg_s0 = [], [], [], []
        for i, p in enumerate(self.polylines_m):
            d = np.hypot(*np.diff(p, axis=0).T)
            seg_a.append(p[:-1])
            seg_b.append(p[1:])
            seg_edge.append(np.full(len(d), i))
            seg_s0.append(np.r_[0.0, np.cumsum(d)[:-1]])
        object.__setattr__(self, "lengths_m", lengths)
        object.__setattr__(self, "degree", degree)
        object.__setattr__(self, "_adj", adj)
        object.__setattr__(self, "_lookup", lookup)
        object.__setattr__(self, "_seg_a", _cat(seg_a, (0, 2)))
        object.__setattr__(self, "_seg_b", _cat(seg_b, (0, 2)))
        object.__setattr__(self, "_seg_edge", _cat(seg_edge, (0,)).astype(int))
        object.__setattr__(self, "_seg_s0", _cat(seg_s0, (0,)))

    @property
    def n_nodes(self) -> int:
        return len(self.nodes_m)

    @property
    def n_edges(self) -> int:
        return len(self.edge_nodes)

    @property
    def total_length_m(self) -> float:
        return float(self.lengths_m.sum())

    def is_junction(self, node: int) -> bool:
        return bool(self.degree[node] >= 3)

    def segments_m(self) -> np.ndarray:
        """Every straight piece of every edge, ``(S, 2, 2)``."""
        return np.stack([self._seg_a, self._seg_b], axis=1)

    def is_clear(self, a_m: Sequence[float], b_m: Sequence[float]) -> bool:
        """Whether the segment a -> b stays out of every building (not just the clearance)."""
        if self.buildings is None:
            return True
        seg = shapely.linestrings([tuple(a_m)[:2], tuple(b_m)[:2]])
        return not bool(shapely.intersects(seg, self.buildings))

    def edge(self, a: int, b: int) -> tuple[int, bool]:
        """``(edge index, reversed)`` of the edge joining nodes ``a`` and ``b``."""
        try:
            return self._lookup[(a, b)]
        except KeyError:
            raise KeyError(f"no edge between nodes {a} and {b}") from None

    def edge_polyline(self, e: int, reverse: bool = False) -> np.ndarray:
        p = self.polylines_m[e]
        return p[::-1] if reverse else p

    def point_at(self, edge: int, offset_m: float) -> tuple[float, float]:
        """The point ``offset_m`` along edge ``edge`` from its first node (clamped)."""
        p = self.polylines_m[edge]
        s = np.r_[0.0, np.cumsum(np.hypot(*np.diff(p, axis=0).T))]
        o = min(max(float(offset_m), 0.0), float(s[-1]))
        return float(np.interp(o, s, p[:, 0])), float(np.interp(o, s, p[:, 1]))

    def sample_points(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` points drawn uniformly over the total road length, ``(n, 2)``."""
        edges = rng.choice(self.n_edges, size=n, p=self.lengths_m / self.lengths_m.sum())
        offsets = rng.uniform(0.0, 1.0, size=n) * self.lengths_m[edges]
        return np.array([self.point_at(int(e), o) for e, o in zip(edges, offsets, strict=True)],
                        dtype=float).reshape(-1, 2)

    def nearest_node(self, point_m: Sequence[float]) -> int:
        d = np.hypot(*(self.nodes_m - np.asarray(point_m, dtype=float)[:2]).T)
        return int(np.argmin(d))

    def project(self, point_m: Sequence[float]) -> GraphPoint:
        """The nearest point of the graph to ``point_m`` (exact, over every segment)."""
        p = np.asarray(point_m, dtype=float)[:2]
        ab = self._seg_b - self._seg_a
        len2 = np.einsum("ij,ij->i", ab, ab)
        t = np.einsum("ij,ij->i", p - self._seg_a, ab) / np.where(len2 > 0, len2, 1.0)
        t = np.clip(t, 0.0, 1.0)
        q = self._seg_a + t[:, None] * ab
        d = np.hypot(*(q - p).T)
        i = int(np.argmin(d))
        offset = float(self._seg_s0[i] + t[i] * math.sqrt(len2[i]))
        return GraphPoint(int(self._seg_edge[i]), offset, (float(q[i, 0]), float(q[i, 1])),
                          float(d[i]))

    def distances_to(self, node: int) -> tuple[np.ndarray, np.ndarray]:
        """Shortest-path lengths to ``node`` from every node, and the next node on the way.

        On the undirected graph, Dijkstra from ``node`` gives both: its predecessor of
        ``x`` is the node after ``x`` on a shortest path from ``x`` to ``node``.
        """
        dist, pred = dijkstra(self._adj, directed=False, indices=node, return_predecessors=True)
        return dist, pred

    def path_nodes(self, src: int, dst: int,
                   to_dst: tuple[np.ndarray, np.ndarray] | None = None) -> list[int]:
        """Nodes of a shortest path ``src -> dst`` (both included).

        ``to_dst`` is ``distances_to(dst)`` when the caller already has it.
        """
        dist, nxt = self.distances_to(dst) if to_dst is None else to_dst
        if not math.isfinite(dist[src]):
            raise ValueError(f"node {dst} is not reachable from node {src}")
        path = [src]
        while path[-1] != dst:
            path.append(int(nxt[path[-1]]))
        return path

    def path_polyline(self, nodes: Sequence[int]) -> tuple[np.ndarray, list[int]]:
        """Points of the path through ``nodes`` and the point index of each node."""
        if len(nodes) == 1:
            return self.nodes_m[[nodes[0]]].copy(), [0]
        parts = [self.nodes_m[[nodes[0]]]]
        index = [0]
        count = 1
        for a, b in zip(nodes[:-1], nodes[1:], strict=True):
            e, rev = self.edge(a, b)
            pts = self.edge_polyline(e, rev)[1:]
            parts.append(pts)
            count += len(pts)
            index.append(count - 1)
        return np.concatenate(parts), index


def _cat(parts: list[np.ndarray], shape: tuple[int, ...]) -> np.ndarray:
    return np.concatenate(parts) if parts else np.zeros(shape)


def _polyline_length(p: np.ndarray) -> float:
    return float(np.hypot(*np.diff(p, axis=0).T).sum()) if len(p) > 1 else 0.0


# -- construction -------------------------------------------------------------------


def _obstacles(footprints: Sequence[BaseGeometry], clearance_m: float) -> np.ndarray:
    """Buffered footprints merged where they touch: an array of disjoint polygons."""
    if not len(footprints):
        return np.empty(0, dtype=object)
    geoms = shapely.make_valid(np.asarray(list(footprints), dtype=object))
    if clearance_m > 0:
        geoms = shapely.buffer(geoms, clearance_m, join_style="mitre", mitre_limit=4.0)
    merged = shapely.union_all(geoms)
    parts = shapely.get_parts(merged)
    return parts[shapely.area(parts) > 0]


def _spacings(obstacles: np.ndarray, box: BaseGeometry, params: RoadParams) -> np.ndarray:
    """Sampling step of each obstacle's boundary, from its gap to the nearest neighbour."""
    n = len(obstacles)
    gap = shapely.distance(obstacles, box.boundary) if n else np.zeros(0)
    if n > 1:
        pair, dist = shapely.STRtree(obstacles).query_nearest(
            obstacles, exclusive=True, return_distance=True, all_matches=False)
        np.minimum.at(gap, pair[0], dist)
    return np.clip(gap * params.spacing_per_gap, params.min_sample_spacing_m,
                   params.max_sample_spacing_m)


def _samples(obstacles: np.ndarray, box: BaseGeometry, params: RoadParams
             ) -> tuple[np.ndarray, np.ndarray]:
    """Points along every obstacle boundary and the area edge, labelled by their owner."""
    if len(obstacles):
        rings = shapely.segmentize(shapely.boundary(obstacles),
                                   _spacings(obstacles, box, params))
        pts, owner = shapely.get_coordinates(rings, return_index=True)
    else:
        pts, owner = np.zeros((0, 2)), np.zeros(0, int)
    edge = shapely.get_coordinates(shapely.segmentize(box.boundary,
                                                      params.max_sample_spacing_m))
    pts = np.vstack([pts, edge])
    owner = np.r_[owner, np.full(len(edge), len(obstacles))]
    # Closed rings repeat their first point; Qhull wants distinct sites.
    _, first = np.unique(np.round(pts, _MERGE_DECIMALS), axis=0, return_index=True)
    first.sort()
    return pts[first], owner[first]


def _medial_edges(obstacles: np.ndarray, box: BaseGeometry, params: RoadParams
                  ) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (V, 2) and edges (M, 2) of the between-obstacles Voronoi skeleton."""
    pts, owner = _samples(obstacles, box, params)
    vor = Voronoi(pts)
    rv = np.asarray(vor.ridge_vertices, dtype=int)
    rp = vor.ridge_points
    keep = (owner[rp[:, 0]] != owner[rp[:, 1]]) & (rv[:, 0] >= 0) & (rv[:, 1] >= 0)
    rv = rv[keep]
    xmin, ymin, xmax, ymax = box.bounds
    vx = vor.vertices
    inside = (vx[:, 0] >= xmin) & (vx[:, 0] <= xmax) & (vx[:, 1] >= ymin) & (vx[:, 1] <= ymax)
    rv = rv[inside[rv[:, 0]] & inside[rv[:, 1]]]
    if len(obstacles) and len(rv):
        lines = shapely.linestrings(vx[rv])
        hit = shapely.STRtree(obstacles).query(lines, predicate="intersects")[0]
        ok = np.ones(len(rv), bool)
        ok[hit] = False
        rv = rv[ok]
    # Merge coincident vertices (co-circular sites give repeated Voronoi vertices).
    used = np.unique(rv)
    _, inv = np.unique(np.round(vx[used], _MERGE_DECIMALS), axis=0, return_inverse=True)
    remap = np.full(len(vx), -1)
    remap[used] = inv.ravel()
    verts = np.zeros((inv.max() + 1 if len(inv) else 0, 2))
    verts[inv.ravel()] = vx[used]
    edges = remap[rv]
    edges = edges[edges[:, 0] != edges[:, 1]]
    edges = np.unique(np.sort(edges, axis=1), axis=0)
    return verts, edges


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


def _ring_roads(obstacles: np.ndarray, box: BaseGeometry, medial: list[np.ndarray],
                params: RoadParams) -> list[np.ndarray]:
    """Ring roads ring_distance_m from the footprints, where the free space is wide.

    The ring is the boundary of the obstacles grown by ring_distance_m - clearance_m,
    inside the area, so it clears every obstacle by that much. Only its parts at least
    ring_distance_m from the centre-lines are kept (a street narrower than about three
    ring distances has its centre-line only); each cut end is linked to the nearest
    point of the centre-lines.
    """
    if not len(obstacles) or not medial:
        return []
    grown = shapely.union_all(shapely.buffer(obstacles, params.ring_distance_m
                                             - params.clearance_m, quad_segs=4))
    rings = shapely.intersection(shapely.boundary(grown), box)
    if params.simplify_tolerance_m > 0:
        # A chord of a convex offset curve moves towards the obstacle by at most the
        # tolerance, far less than the ring's distance from it.
        rings = shapely.simplify(rings, params.simplify_tolerance_m)
    # Cut the rings into short pieces and drop those near a centre-line.
    pieces = shapely.segmentize(rings, _RING_PIECE_M)
    coords, part = shapely.get_coordinates(shapely.get_parts(pieces), return_index=True)
    same = np.flatnonzero(part[1:] == part[:-1])
    if not len(same):
        return []
    segs = shapely.linestrings(np.stack([coords[same], coords[same + 1]], axis=1))
    centre = shapely.linestrings(np.concatenate(medial),
                                 indices=np.repeat(np.arange(len(medial)),
                                                   [len(m) for m in medial]))
    tree = shapely.STRtree(centre)
    near = tree.query(segs, predicate="dwithin", distance=params.ring_distance_m)[0]
    keep = np.ones(len(segs), dtype=bool)
    keep[near] = False
    rings = shapely.line_merge(shapely.multilinestrings(segs[keep]))
    parts = [shapely.get_coordinates(g) for g in shapely.get_parts(rings)
             if shapely.get_num_coordinates(g) >= 2]
    inner = shapely.buffer(box, -1e-3)
    ends = np.array([end for line in parts if not np.array_equal(line[0], line[-1])
                     for end in (line[0], line[-1])]).reshape(-1, 2)
    ends = ends[shapely.contains_xy(inner, ends[:, 0], ends[:, 1])]  # not on the area edge
    if not len(ends):
        return parts
    points = shapely.points(ends)
    _, nearest = tree.query_nearest(points, all_matches=False)
    links = shapely.get_coordinates(shapely.shortest_line(points, centre[nearest]))
    links = links.reshape(-1, 2, 2)
    return parts + [ln for ln in links if not np.array_equal(ln[0], ln[1])]


def _spokes(lines: list[np.ndarray], obstacles: np.ndarray, params: RoadParams
            ) -> list[np.ndarray]:
    """Links from the centre-lines to the ring roads.

    From a centre-line point p whose nearest obstacle point is q, the spoke runs
    towards q and stops just past the ring (which lies ring_distance_m - clearance_m
    from q). It stays inside the empty disc of radius |p - q| around p, so it is clear.
    """
    if not len(obstacles) or not lines:
        return []
    geoms = shapely.linestrings(np.concatenate(lines),
                                indices=np.repeat(np.arange(len(lines)), [len(x) for x in lines]))
    n = (shapely.length(geoms) // params.spoke_spacing_m).astype(int)  # inner spoke points
    which = np.repeat(np.arange(len(lines)), n)
    k = np.arange(len(which)) - np.repeat(np.cumsum(n) - n, n) + 1  # 1..n_i per line
    inner = shapely.line_interpolate_point(geoms[which], k / (n[which] + 1), normalized=True)
    ends = np.concatenate([line[[0, -1]] for line in lines])
    p = np.unique(np.round(np.vstack([ends, shapely.get_coordinates(inner)]), _MERGE_DECIMALS),
                  axis=0)
    points = shapely.points(p)
    (_, nearest), dist = shapely.STRtree(obstacles).query_nearest(
        points, return_distance=True, all_matches=False)
    reach = params.ring_distance_m - params.clearance_m
    far = dist > reach + params.ring_distance_m  # where a ring road was kept
    if not far.any():
        return []
    q = shapely.get_coordinates(shapely.shortest_line(points[far], obstacles[nearest[far]]))
    q = q.reshape(-1, 2, 2)[:, 1]
    p = p[far]
    u = (p - q) / dist[far][:, None]
    end = q + u * (reach - 0.5)  # half a metre past the ring, so the two cross
    return [np.stack([a, b]) for a, b in zip(p, end, strict=True)]


def _node_lines(lines: list[np.ndarray], obstacles: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and edges of the planar graph of ``lines``, split where they cross."""
    geoms = shapely.linestrings(np.concatenate(lines),
                                indices=np.repeat(np.arange(len(lines)),
                                                  [len(x) for x in lines]))
    if len(obstacles):
        hit = np.unique(shapely.STRtree(obstacles).query(geoms, predicate="intersects")[0])
        keep = np.ones(len(geoms), dtype=bool)
        keep[hit] = False
        geoms = geoms[keep]
    noded = shapely.get_parts(shapely.union_all(geoms))
    coords, part = shapely.get_coordinates(noded, return_index=True)
    _, inv = np.unique(np.round(coords, _MERGE_DECIMALS), axis=0, return_inverse=True)
    inv = inv.ravel()
    verts = np.zeros((inv.max() + 1, 2))
    verts[inv] = coords
    same = part[1:] == part[:-1]
    edges = np.stack([inv[:-1][same], inv[1:][same]], axis=1)
    edges = edges[edges[:, 0] != edges[:, 1]]
    return verts, np.unique(np.sort(edges, axis=1), axis=0)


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


def build_road_graph(footprints: Sequence[BaseGeometry],
                     area_m: Sequence[float] | None = None,
                     params: RoadParams | None = None) -> RoadGraph:
    """The road graph of the free space between ``footprints`` inside ``area_m``.

    ``footprints`` are shapely polygons (ENU metres); ``area_m`` is
    ``[xmin, ymin, xmax, ymax]``, by default the footprints' bounds grown by
    ``params.margin_m``. Raises ValueError when no road is left.
    """
    params = params or RoadParams()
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
