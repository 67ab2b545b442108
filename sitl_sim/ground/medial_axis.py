"""Drivable centre-lines through the free space between buildings: the medial axis, ring
roads and spokes.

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
lines is noded (split where they cross) into one planar graph, which
`sitl_sim.ground.roads` cleans up into the road graph.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely
from scipy.spatial import Voronoi
from shapely.geometry.base import BaseGeometry

from sitl_sim.ground.road_params import RoadParams

_MERGE_DECIMALS = 6  # Voronoi vertices closer than a micrometre are one vertex
_RING_PIECE_M = 5.0  # resolution at which ring roads are cut near centre-lines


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
