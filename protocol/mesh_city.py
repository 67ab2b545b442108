"""Closed triangle meshes as buildings: mesh files (trimesh) and triangulated city solids.

Theory of operation. A mesh is a valid building when its triangles form a closed,
consistently oriented surface (`protocol.buildings.open_edge_count` is 0): its winding
number is then defined everywhere off the surface, and the obstruction kernel pairs a
line's surface hits into entries and exits by the sign of dot(direction, face normal).
Coincident vertices are merged first, since a file that repeats a vertex per face is
closed in space but not in its indices; faces that collapse onto an edge are dropped.
Every connected component is a solid: a component wound inward is turned outward (its
signed volume, Gauss's theorem, is negative), so cavities are not modelled for mesh files.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from protocol.buildings import MeshSolid, open_edge_count
from protocol.errors import ScenarioError

__all__ = ["merge_vertices", "orient_components", "solid_from_triangles", "load_mesh_solid"]

logger = logging.getLogger(__name__)


def merge_vertices(vertices_m: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Merge exactly coincident vertices and drop faces that repeat a vertex."""
    v = np.asarray(vertices_m, dtype=np.float64).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    used = np.unique(f)
    unique_v, inverse = np.unique(v[used], axis=0, return_inverse=True)
    remap = np.full(len(v), -1, dtype=np.int64)
    remap[used] = inverse.ravel()
    f = remap[f]
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 2] != f[:, 0])
    return unique_v, f[keep]


def _component_of_faces(n_vertices: int, faces: np.ndarray) -> np.ndarray:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
    graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n_vertices, n_vertices))
    _, label = connected_components(graph, directed=False)
    return label[faces[:, 0]]


def orient_components(vertices_m: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, int]:
    """Flip every connected component of a closed mesh whose signed volume is negative.

    Returns the faces and the number of components flipped.
    """
    comp = _component_of_faces(len(vertices_m), faces)
    v = vertices_m - vertices_m.mean(axis=0)
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    det = np.einsum("ij,ij->i", a, np.cross(b, c))  # 6 x signed volume of each tetrahedron
    volume = np.bincount(comp, weights=det)
    flip = volume[comp] < 0
    out = faces.copy()
    out[flip] = out[flip][:, ::-1]
    return out, int((volume < 0).sum())


def solid_from_triangles(
    vertices_m: np.ndarray, faces: np.ndarray, where: str, *, orient: bool = True
) -> MeshSolid:
    """A `MeshSolid` from a triangle soup, or `ScenarioError` at ``where`` if not closed."""
    v, f = merge_vertices(vertices_m, faces)
    if len(f) < 4:
        raise ScenarioError(where, f"mesh has {len(f)} non-degenerate faces; not a solid")
    n_open = open_edge_count(f)
    if n_open:
        raise ScenarioError(where, f"mesh is not watertight ({n_open} open edges)")
    if orient:
        f, flipped = orient_components(v, f)
        if flipped:
            logger.info("%s: %s inward-wound component(s) turned outward", where, flipped)
    try:
        return MeshSolid(v, f)
    except ValueError as exc:
        raise ScenarioError(where, str(exc)) from None


def load_mesh_solid(path: Path | str, where: str) -> MeshSolid:
    """Load a mesh file with trimesh (every geometry of a scene, concatenated)."""
    import trimesh

    p = Path(path)
    try:
        mesh = trimesh.load(str(p), force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types for unreadable files
        raise ScenarioError(where, f"cannot load mesh {p}: {exc}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ScenarioError(where, f"{p} holds no triangles")
    try:
        return solid_from_triangles(np.asarray(mesh.vertices), np.asarray(mesh.faces), where)
    except ScenarioError as exc:
        raise ScenarioError(where, f"{p}: {exc.message}") from None
