"""The road graph: centre-line polylines between junctions, with the queries traffic needs.

`RoadGraph` is an undirected simple graph in ENU metres (`sitl_sim.ground.roads` builds
it): each edge is a polyline between two nodes (junctions of degree >= 3, and dead
ends). It projects a point onto the nearest point of any edge (exactly, over every
straight piece), samples points uniformly over the total road length, checks that a
segment stays out of the buildings, and routes: shortest paths come from scipy's
Dijkstra on the edge lengths.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra
from shapely.geometry.base import BaseGeometry

__all__ = ["GraphPoint", "RoadGraph"]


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
