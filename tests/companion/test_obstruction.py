"""Exact obstruction lengths l_b (Eq. 6): oracles, tie cases, properties, a real city."""

import math

import numpy as np
import pytest
import shapely
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.comms.obstruction import Obstruction
from companion.comms.obstruction_reference import reference_lengths_m, winding_numbers
from companion.comms.spatial_index import UniformGrid
from protocol.buildings import City, MeshSolid, Prism, load_city
from protocol.errors import ProtocolError
from protocol.scenario import load_scenario
from sitl_sim.scenarios import DELFT_SCENARIO


def star(rng, center, r_max, n=9):
    """A random simple, usually concave polygon, star-shaped about its centre."""
    ang = np.sort(rng.uniform(0, 2 * np.pi, n))
    rad = rng.uniform(0.35, 1.0, n) * r_max
    return np.asarray(center) + np.column_stack([rad * np.cos(ang), rad * np.sin(ang)])


def square(c, h):
    return np.array([[c[0] - h, c[1] - h], [c[0] + h, c[1] - h], [c[0] + h, c[1] + h],
                     [c[0] - h, c[1] + h]])


def mesh_solid(mesh, offset):
    return MeshSolid(np.asarray(mesh.vertices) + offset, np.asarray(mesh.faces))


def random_city(seed: int) -> City:
    """Overlapping boxes, concave / holed / multi-ring / self-overlapping-ring prisms, and
    meshes (boxes, icospheres, a torus, two overlapping spheres as one mesh)."""
    rng = np.random.default_rng(seed)
    lo = rng.uniform(-40, 30, (8, 3)) * [1, 1, 0.2]
    boxes = np.concatenate([lo, lo + rng.uniform(3, 15, (8, 3))], axis=1)
    boxes[1, :3] = boxes[0, :3] + 2  # a guaranteed overlap
    boxes[1, 3:] = boxes[0, 3:] + 2
    prisms = (
        Prism((star(rng, (10, 10), 8),), 0.0, 12.0),
        Prism((square((-20, 15), 7), star(rng, (-20, 15), 3.5)), 2.0, 9.0),  # holed
        Prism((square((25, -20), 3), square((33, -20), 2)), 0.0, 20.0),  # two parts
        Prism((square((0, -25), 4), square((3, -25), 4)), 1.0, 6.0),  # XOR of overlapping
    )
    meshes = (
        mesh_solid(trimesh.creation.box(extents=(6, 4, 9)), (-5, 30, 4.5)),
        mesh_solid(trimesh.creation.icosphere(subdivisions=2, radius=5), (20, 20, 6)),
        mesh_solid(trimesh.creation.torus(major_radius=6, minor_radius=2), (-25, -20, 5)),
        MeshSolid(
            np.concatenate([trimesh.creation.icosphere(2, 4).vertices + (5, -5, 5),
                            trimesh.creation.icosphere(2, 4).vertices + (8, -5, 6)]),
            np.concatenate([trimesh.creation.icosphere(2, 4).faces,
                            trimesh.creation.icosphere(2, 4).faces + 162]),
        ),
    )
    return City(boxes_m=boxes, prisms=prisms, meshes=meshes)


def random_segments(rng, k, lo=(-50, -50, -2), hi=(50, 50, 30)):
    a = rng.uniform(lo, hi, (k, 3))
    b = rng.uniform(lo, hi, (k, 3))
    return a, b


CITY = random_city(7)
OBS = Obstruction(CITY)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_matches_reference_on_random_scenes(seed):
    city = random_city(seed)
    obs = Obstruction(city, cell_size_m=[5.0, 11.0, 40.0][seed - 1])
    rng = np.random.default_rng(100 + seed)
    a, b = random_segments(rng, 150)
    # Some start inside buildings: at box centres, prism interiors, mesh centres.
    box_c = 0.5 * (city.boxes_m[:, :3] + city.boxes_m[:, 3:])
    a[:8] = box_c
    a[8] = (10.0, 10.0, 6.0)
    a[9] = (20.0, 20.0, 6.0)
    a[10] = (-25.0 + 6.0, -20.0, 5.0)  # inside the torus tube
    b[11] = a[11] + (0.0, 0.0, 17.0)  # vertical
    got = obs.lengths_m(a, b)
    want = reference_lengths_m(city, a, b)
    seg = np.linalg.norm(b - a, axis=1)
    assert np.all(np.isfinite(got))
    np.testing.assert_allclose(got, want, atol=1e-9 * (1.0 + seg.max()), rtol=0)
    assert (want > 0).sum() > 40  # the scenes are not trivially empty


def _full_walk(city, **kw):
    """The same model walking the grid along the whole segment: an unbounded band."""
    obs = Obstruction(city, **kw)
    obs.z_lo_m, obs.z_hi_m = -math.inf, math.inf
    return obs


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_height_band_walk_equals_the_full_walk_to_the_bit(seed):
    # Segments from below the lowest floor to above the highest roof, shallow ones that
    # enter the band near an end, level ones at the band's edges, and links above it.
    city = random_city(seed)
    band, full = Obstruction(city, cell_size_m=5.0), _full_walk(city, cell_size_m=5.0)
    z_lo, z_hi = band.z_lo_m, band.z_hi_m
    rng = np.random.default_rng(200 + seed)
    a, b = random_segments(rng, 600, lo=(-60, -60, z_lo - 5), hi=(60, 60, z_hi + 40))
    a[:50, 2], b[:50, 2] = z_hi + 30.0, z_hi - rng.uniform(0, 3, 50)  # shallow dips
    a[50:60, 2] = b[50:60, 2] = z_hi  # level with the highest roof
    a[60:70, 2] = b[60:70, 2] = z_lo  # level with the lowest floor
    a[70:80, 2], b[70:80, 2] = z_hi + 1.0, z_hi + 50.0  # above every roof
    got, want = band.lengths_m(a, b), full.lengths_m(a, b)
    assert np.array_equal(got, want)
    assert (want > 0).sum() > 50
    tests, all_tests = band.candidate_counts(a, b), full.candidate_counts(a, b)
    assert np.all(tests <= all_tests) and tests.sum() < all_tests.sum()
    assert np.all(tests[70:80] == 0) and np.all(tests[50:60] == 0)


def test_the_height_band_walk_on_the_delft_district():
    city = load_city(load_scenario(DELFT_SCENARIO))
    band, full = Obstruction(city), _full_walk(city)
    rng = np.random.default_rng(11)
    bounds = city.building_bounds_m
    lo, hi = bounds[:, :3].min(axis=0), bounds[:, 3:].max(axis=0)
    a = rng.uniform(lo, hi, (400, 3))
    b = rng.uniform(lo, hi, (400, 3))
    a[:, 2], b[:200, 2], b[200:, 2] = 100.0, 1.5, 100.0  # UAV to ground, UAV to UAV
    got, want = band.lengths_m(a, b), full.lengths_m(a, b)
    assert np.array_equal(got, want) and (want[:200] > 0).sum() > 20
    assert np.all(band.candidate_counts(a[200:], b[200:]) == 0)


def test_axis_parallel_vertical_and_zero_length_segments():
    rng = np.random.default_rng(5)
    a = rng.uniform((-45, -45, -1), (45, 45, 25), (120, 3))
    b = a.copy()
    axis = np.arange(120) % 3
    b[np.arange(120), axis] += rng.uniform(-60, 60, 120)  # parallel to x, y or z
    b[:5] = a[:5]  # zero length
    # Vertical ones through the middle of every building.
    mid = CITY.building_bounds_m[:, :2] + 0.5 * np.diff(CITY.building_bounds_m[:, [0, 3, 1, 4]],
                                                         axis=1)[:, [0, 2]]
    up = np.column_stack([mid + rng.uniform(-1, 1, mid.shape), np.full(len(mid), -3.0)])
    a = np.concatenate([a, up])
    b = np.concatenate([b, up + (0.0, 0.0, 40.0)])
    axis = np.concatenate([axis, np.full(len(mid), 2)])
    got = OBS.lengths_m(a, b)
    want = reference_lengths_m(CITY, a, b)
    np.testing.assert_allclose(got, want, atol=1e-8)
    assert np.all(got[:5] == 0)
    assert (want[axis == 2] > 0).sum() > 10  # vertical segments do cross buildings


def test_overlapping_boxes_count_once():
    city = City(boxes_m=np.array([[0, 0, 0, 10, 10, 10], [5, 0, 0, 15, 10, 10.0]]))
    obs = Obstruction(city)
    assert obs.length_m((-5, 5, 5), (20, 5, 5)) == pytest.approx(15.0)
    # A segment inside both: its whole length.
    assert obs.length_m((6, 2, 2), (9, 8, 8)) == pytest.approx(math.sqrt(9 + 36 + 36))


def test_partial_segments_from_inside():
    city = City(boxes_m=np.array([[0, 0, 0, 10, 10, 10.0]]),
                prisms=(Prism((square((30, 5), 5),), 0, 10),),
                meshes=(mesh_solid(trimesh.creation.box(extents=(10, 10, 10)), (55, 5, 5)),))
    obs = Obstruction(city)
    a = np.array([[5, 5, 5], [30, 5, 5], [55, 5, 5], [5, 5, 5]], dtype=float)
    b = np.array([[5, 5, 50], [30, 5, -50], [55, -50, 5], [60, 5, 5]], dtype=float)
    np.testing.assert_allclose(obs.lengths_m(a, b), [5, 5, 5, 5 + 10 + 10], atol=1e-12)


def grazing_segments(x0):
    """Segments in each face plane of the cube [x0, x0 + 10] x [0, 10] x [0, 10], along
    its edges, and one touching a vertical edge only."""
    a, b = [], []
    for z in (0.0, 10.0):
        a += [(x0 - 5, 5, z), (x0 - 5, -5, z)]
        b += [(x0 + 15, 5, z), (x0 + 15, 15, z)]
    for y in (0.0, 10.0):
        a += [(x0 - 5, y, 5), (x0 - 5, y, -5)]
        b += [(x0 + 15, y, 5), (x0 + 15, y, 15)]
    for x in (x0, x0 + 10.0):
        a += [(x, -5, 5), (x, 5, -5)]
        b += [(x, 15, 5), (x, 5, 15)]
    a += [(x0 - 5, 0, 10), (x0, 0, -5), (x0 - 5, 5, 5)]
    b += [(x0 + 15, 0, 10), (x0, 0, 15), (x0 + 5, -5, 5)]
    return np.array(a, dtype=float), np.array(b, dtype=float)


def test_grazing_contacts_add_zero():
    """Segments along a wall, a roof or a floor, an edge, or over a corner touch a
    building but do not enter it: for boxes, prisms and meshes alike."""
    box = np.array([[0, 0, 0, 10, 10, 10.0]])
    cube = mesh_solid(trimesh.creation.box(extents=(10, 10, 10)), (25, 5, 5))
    city = City(boxes_m=box, prisms=(Prism((square((45, 5), 5),), 0, 10),), meshes=(cube,))
    obs = Obstruction(city)
    for x0 in (0.0, 20.0, 40.0):
        a, b = grazing_segments(x0)
        np.testing.assert_array_equal(obs.lengths_m(a, b), 0.0)
        np.testing.assert_array_equal(obs.lengths_m(b, a), 0.0)


def tri_prism_mesh(tri_xy, z0, z1):
    """Closed mesh of a triangle extruded from z0 to z1 (exact input coordinates)."""
    t = np.asarray(tri_xy, dtype=float)
    v = np.vstack([np.column_stack([t, np.full(3, z0)]), np.column_stack([t, np.full(3, z1)])])
    f = np.array([[0, 2, 1], [3, 4, 5], [0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4],
                  [2, 0, 3], [2, 3, 5]])
    e1, e2 = t[1] - t[0], t[2] - t[0]
    if e1[0] * e2[1] - e1[1] * e2[0] < 0:
        f = f[:, ::-1]
    return MeshSolid(v, f)


def test_grazing_a_diagonal_wall_adds_zero():
    """Walls along x = y on both sides of the line: whichever way a tie were broken, one
    of the two buildings would count; resolving it both ways counts neither."""
    below = [(0, 0), (10, 0), (10, 10)]
    above = [(0, 0), (10, 10), (0, 10)]
    a = np.array([[-5, -5, 5], [-5, -5, 2], [5, 5, -3]], dtype=float)
    b = np.array([[15, 15, 5], [15, 15, 9], [5, 5, 13]], dtype=float)
    for city in (City(meshes=(tri_prism_mesh(below, 0, 10), tri_prism_mesh(above, 0, 10))),
                 City(prisms=(Prism((np.array(below),), 0, 10),
                              Prism((np.array(above),), 0, 10)))):
        np.testing.assert_array_equal(Obstruction(city).lengths_m(a, b), 0.0)


def test_subnormal_directions_stay_exact():
    """Direction components near 1e-310 (1 / d overflows): no NaN, exact partial lengths.
    Each building has a wall at x = 0, where such a segment can cross it."""
    tiny = 2e-310
    a = np.array([[-tiny, 2, 2], [tiny, 5, 5], [-tiny, -tiny, -tiny]])
    b = np.array([[tiny, 8, 2], [3 * tiny, 5, 5], [tiny, tiny, tiny]])
    for city in (City(boxes_m=np.array([[0, 0, 0, 10, 10, 10.0]])),
                 City(prisms=(Prism((square((5, 5), 5),), 0, 10),)),
                 City(meshes=(mesh_solid(trimesh.creation.box(extents=(10, 10, 10)),
                                         (5, 5, 5)),))):
        got = Obstruction(city).lengths_m(a, b)
        assert np.all(np.isfinite(got))
        assert got[0] == pytest.approx(3.0, rel=1e-12)  # half of the 6 m segment is inside
        # Lengths of order 1e-310 (subnormal: about 45 significant bits).
        assert got[1] / tiny == pytest.approx(2.0, rel=1e-12)
        assert got[2] / tiny == pytest.approx(math.sqrt(3), rel=1e-9)  # from the corner on


def test_lines_through_shared_edges_and_vertices_count_once():
    """Through a face diagonal (an edge shared by two triangles), a box edge and a corner."""
    cube = mesh_solid(trimesh.creation.box(extents=(2, 2, 2)), (0, 0, 0))
    obs = Obstruction(City(meshes=(cube,)))
    a = np.array([[-3, -3, 0.5], [-3, 0.0, 0.0], [-2, -2, -2], [-3, 0.5, 0.5], [0, 0, -5]])
    b = np.array([[3, 3, 0.5], [3, 0.0, 0.0], [2, 2, 2], [3, 0.5, 0.5], [0, 0, 5]])
    want = [2 * math.sqrt(2), 2.0, 2 * math.sqrt(3), 2.0, 2.0]
    np.testing.assert_allclose(obs.lengths_m(a, b), want, atol=1e-12)
    # Through the exact vertices of an icosphere, towards its centre and beyond.
    sphere = trimesh.creation.icosphere(subdivisions=1, radius=3.0)
    obs = Obstruction(City(meshes=(MeshSolid(sphere.vertices, sphere.faces),)))
    v = np.asarray(sphere.vertices)
    got = obs.lengths_m(2 * v, -2 * v)
    np.testing.assert_allclose(got, 6.0, atol=1e-9)


def test_prism_lines_through_vertices_and_along_edges():
    # An L-shaped footprint: lines through its reflex vertex and along its edges.
    ring = np.array([[0, 0], [10, 0], [10, 4], [4, 4], [4, 10], [0, 10.0]])
    obs = Obstruction(City(prisms=(Prism((ring,), 0.0, 5.0),)))
    a = np.array([[-2, -2, 1], [-2, 4, 1], [4, -3, 1], [12, 12, 1], [-2, 2, 1], [2, 2, -1]])
    b = np.array([[12, 12, 1], [12, 4, 1], [4, 13, 1], [-2, -2, 1], [12, 2, 1], [2, 2, 9]])
    want = [4 * math.sqrt(2), 4.0, 4.0, 4 * math.sqrt(2), 10.0, 5.0]
    np.testing.assert_allclose(obs.lengths_m(a, b), want, atol=1e-12)


def test_mesh_fallback_agrees_when_forced():
    """The winding-number path (used if hit signs ever fail to balance) is exact too."""
    from companion.comms.obstruction_meshes import _mesh_by_winding

    torus = trimesh.creation.torus(major_radius=6, minor_radius=2)
    tri = np.ascontiguousarray(np.asarray(torus.vertices)[torus.faces].reshape(-1, 9))
    rng = np.random.default_rng(3)
    for _ in range(20):
        a, b = rng.uniform(-10, 10, 3), rng.uniform(-10, 10, 3)
        iv = np.empty((len(tri) + 2, 2))
        n = _mesh_by_winding(tri, 0, len(tri), *a, *(b - a), 0.0, 1.0, np.empty(len(tri) + 2),
                             iv, 0)
        got = sum(hi - lo for lo, hi in iv[:n]) * np.linalg.norm(b - a)
        want = reference_lengths_m(City(meshes=(MeshSolid(torus.vertices, torus.faces),)),
                                   a[None], b[None])[0]
        assert got == pytest.approx(want, abs=1e-9)


def test_unbalanced_hits_fall_back_to_the_winding_number():
    """Hit signs that do not sum to zero send the mesh to the winding-number path."""
    from companion.comms.obstruction_meshes import _mesh_by_winding, _mesh_intervals

    box = trimesh.creation.box(extents=(2, 2, 2))
    # Without its floor, a line up through the box has one hit (an exit) only.
    floor = np.nonzero(np.all(np.asarray(box.vertices)[box.faces][:, :, 2] < 0, axis=1))[0]
    faces = np.delete(np.asarray(box.faces), floor, axis=0)
    tri = np.ascontiguousarray(np.asarray(box.vertices)[faces].reshape(-1, 9))
    a, d = np.array([0.1, 0.2, -1.5]), np.array([0.05, 0.0, 4.5])  # z from -1.5 to 3
    n = len(tri)

    def run(fn, *extra):
        iv = np.empty((2 * n + 4, 2))
        k = fn(tri, 0, n, *a, *d, 0.0, 1.0, *extra, iv, 0)
        return iv[:k].copy()

    scratch = (np.empty(n + 2), np.empty(n + 2, np.int64), np.empty((n + 2, 2)),
               np.empty((n + 2, 2)), np.empty(n + 4))
    got = run(_mesh_intervals, *scratch)
    np.testing.assert_array_equal(got, run(_mesh_by_winding, np.empty(n + 4)))
    # Split only at the roof (t = 2.5 / 4.5); below it the midpoint (z = -0.25) sees the
    # open box wind about 0.75 times around it. Counting hits alone would give nothing.
    np.testing.assert_allclose(got, [[0.0, 2.5 / 4.5]], atol=1e-12)


def test_winding_number_reference_is_one_inside():
    sphere = trimesh.creation.icosphere(2, 1.0)
    w = winding_numbers(sphere.vertices, sphere.faces, [[0, 0, 0], [0.5, 0.2, 0], [3, 0, 0]])
    np.testing.assert_allclose(w, [1, 1, 0], atol=1e-9)


def test_disjoint_boxes_through_the_index_equal_the_reference():
    rng = np.random.default_rng(11)
    centers = np.array([(i * 20.0, j * 20.0, 0.0) for i in range(6) for j in range(6)])
    half = rng.uniform(2, 8, (36, 3))
    boxes = np.concatenate([centers - half, centers + half], axis=1)
    a, b = random_segments(rng, 300, (-10, -10, -10), (110, 110, 10))
    b[:20, 0] = a[:20, 0]  # some with a zero direction component
    city = City(boxes_m=boxes)
    np.testing.assert_allclose(Obstruction(city).lengths_m(a, b),
                               reference_lengths_m(city, a, b), atol=1e-9)


def test_pairwise_matrix_is_symmetric_and_matches_batch():
    rng = np.random.default_rng(4)
    p = rng.uniform((-45, -45, 0), (45, 45, 25), (9, 3))
    m = OBS.pairwise_lengths_m(p)
    assert m.shape == (9, 9)
    np.testing.assert_array_equal(np.diag(m), 0.0)
    np.testing.assert_allclose(m, m.T, atol=0)
    i, j = np.triu_indices(9, 1)
    np.testing.assert_allclose(m[i, j], OBS.lengths_m(p[i], p[j]), atol=0)
    assert OBS.length_m(p[0], p[1]) == m[0, 1]


def test_empty_city_and_bad_input():
    obs = Obstruction(City())
    assert obs.lengths_m(np.zeros((3, 3)), np.ones((3, 3))).tolist() == [0, 0, 0]
    with pytest.raises(ValueError, match="a_m"):
        OBS.lengths_m(np.zeros((3, 2)), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="b_m"):
        OBS.lengths_m(np.zeros((3, 3)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="b_m: row 1"):
        OBS.lengths_m(np.zeros((2, 3)), np.array([[0, 0, 0], [np.nan, 0, 0]]))
    with pytest.raises(ProtocolError, match="cell_size_m"):
        Obstruction(CITY, cell_size_m=0.0)
    with pytest.raises(ProtocolError, match="not closed"):
        box = trimesh.creation.box()
        MeshSolid(box.vertices, box.faces[:-1])
    with pytest.raises(ProtocolError, match="volume"):
        box = trimesh.creation.box()
        MeshSolid(box.vertices, box.faces[:, ::-1])


def test_huge_and_far_segments_stay_finite():
    a = np.array([[-1e7, -1e7, -1e6], [1e-300, 0, 5], [0, 0, 0]])
    b = np.array([[1e7, 1e7, 1e6], [2e-300, 1e-300, 5], [1e9, 3e8, 2e8]])
    got = OBS.lengths_m(a, b)
    assert np.all(np.isfinite(got)) and np.all(got >= 0)
    np.testing.assert_allclose(got, reference_lengths_m(CITY, a, b), rtol=1e-6, atol=1e-6)


# -- properties --------------------------------------------------------------------------
coord = st.floats(-60, 60, allow_nan=False, allow_infinity=False)
height = st.floats(-5, 35, allow_nan=False, allow_infinity=False)
point = st.tuples(coord, coord, height)


@settings(max_examples=300, deadline=None)
@given(point, point)
def test_length_is_bounded_and_symmetric(a, b):
    a, b = np.array(a), np.array(b)
    ab = OBS.length_m(a, b)
    ba = OBS.length_m(b, a)
    seg = float(np.linalg.norm(b - a))
    assert 0.0 <= ab <= seg
    assert abs(ab - ba) <= 1e-9 * max(seg, 1.0)


@settings(max_examples=300, deadline=None)
@given(point, point, st.floats(0.0, 1.0))
def test_split_segment_halves_add_up(a, b, s):
    a, b = np.array(a), np.array(b)
    m = a + s * (b - a)
    whole, first, second = OBS.lengths_m(np.array([a, a, m]), np.array([b, m, b]))
    assert abs(first + second - whole) <= 1e-9 * max(float(np.linalg.norm(b - a)), 1.0)


# -- spatial index -----------------------------------------------------------------------
def street_grid(n_side, pitch=50.0, seed=0):
    rng = np.random.default_rng(seed)
    c = np.array([(i * pitch, j * pitch) for i in range(n_side) for j in range(n_side)])
    half = rng.uniform(8, 20, (len(c), 2))
    h = rng.uniform(10, 60, len(c))
    return City(boxes_m=np.column_stack([c - half, np.zeros(len(c)), c + half, h]))


@settings(max_examples=200, deadline=None)
@given(st.tuples(st.floats(-30, 330), st.floats(-30, 330)),
       st.tuples(st.floats(-30, 330), st.floats(-30, 330)))
def test_grid_visits_every_cell_the_segment_touches(p, q):
    grid = UniformGrid.build(np.array([[0, 0, 300, 300.0]]), cell_m=30.0)
    visited = set(grid.cells_of_segment(p, q).tolist())
    line = shapely.LineString([p, q]) if p != q else shapely.Point(p)
    for j in range(grid.ny):
        for i in range(grid.nx):
            cell = shapely.box(i * 30.0, j * 30.0, (i + 1) * 30.0, (j + 1) * 30.0)
            if cell.intersects(line):
                assert j * grid.nx + i in visited


def test_cost_per_segment_does_not_grow_with_the_city():
    """Same density, 100x the buildings: segments of one length test as many buildings."""
    rng = np.random.default_rng(8)
    counts = []
    for n_side in (6, 55):  # 36 and 3,025 buildings
        obs = Obstruction(street_grid(n_side))
        extent = 50.0 * (n_side - 1)
        a = rng.uniform(0, extent, (2000, 3)) * [1, 1, 0]
        a[:, 2] = 1.5
        ang = rng.uniform(0, 2 * np.pi, 2000)
        b = a + 150.0 * np.column_stack([np.cos(ang), np.sin(ang), np.zeros(2000)])
        b[:, 2] = 100.0
        counts.append(obs.candidate_counts(a, b).mean())
    assert counts[1] <= 1.5 * counts[0] + 2
    assert counts[1] < 30  # a handful out of 3,025


# -- a real city -------------------------------------------------------------------------
def dense_sampled_lengths(city, a, b, step_m=0.05):
    """Brute force: points every step_m along each link, shapely point-in-footprint and
    height tests on the same prisms."""
    regions = [p.footprint() for p in city.prisms]
    bounds = city.building_bounds_m[len(city.boxes_m):]
    out = np.zeros(len(a))
    for k in range(len(a)):
        length = float(np.linalg.norm(b[k] - a[k]))
        n = max(int(math.ceil(length / step_m)), 1)
        t = (np.arange(n) + 0.5) / n
        pts = a[k] + t[:, None] * (b[k] - a[k])
        inside = np.zeros(n, dtype=bool)
        for region, bb in zip(regions, bounds, strict=True):
            m = ((pts[:, 0] > bb[0]) & (pts[:, 0] < bb[3]) & (pts[:, 1] > bb[1])
                 & (pts[:, 1] < bb[4]) & (pts[:, 2] > bb[2]) & (pts[:, 2] < bb[5]))
            if m.any():
                inside[m] |= shapely.contains_xy(region, pts[m, 0], pts[m, 1])
        out[k] = inside.mean() * length
    return out


def test_delft_agrees_with_dense_sampling():
    scenario = load_scenario(DELFT_SCENARIO)
    city = load_city(scenario)
    obs = Obstruction(city)
    rng = np.random.default_rng(2024)
    union = shapely.union_all(city.footprints())
    lo, hi = city.bounds_m[:2] - 20, city.bounds_m[3:5] + 20
    ground = []
    while len(ground) < 60:
        p = rng.uniform(lo, hi)
        if not union.contains(shapely.Point(p)):
            ground.append((p[0], p[1], 1.5))
    ground = np.array(ground)
    uav = np.column_stack([rng.uniform(lo, hi, (40, 2)), np.full(40, 100.0)])
    i, j = np.triu_indices(len(ground), 1)
    pick = rng.choice(len(i), 200, replace=False)
    a = np.concatenate([ground[i[pick]], ground[rng.integers(0, 60, 100)]])
    b = np.concatenate([ground[j[pick]], uav[rng.integers(0, 40, 100)]])
    got = obs.lengths_m(a, b)
    want = dense_sampled_lengths(city, a, b)
    assert np.max(np.abs(got - want)) < 0.5
    assert (want > 1.0).sum() > 80  # many links really are blocked
    np.testing.assert_allclose(got, reference_lengths_m(city, a, b), atol=1e-7)
