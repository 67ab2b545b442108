"""Key expressions are exactly the documented ones; geodesy round-trips and matches pymap3d."""

import math

import numpy as np
import pymap3d
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import keys
from protocol.errors import MessageError
from protocol.geodesy import enu_from_geodetic, geodetic_from_enu
from protocol.scenario import Origin


def test_exact_keys():
    assert keys.ground_gps("default", "g1") == "relay/v1/default/ground/g1/gps"
    assert keys.truth_ground("f", "g1") == "relay/v1/f/truth/ground/g1"
    assert keys.uav_plan("f", 2) == "relay/v1/f/uav/2/plan"
    assert keys.uav_state("f", 2) == "relay/v1/f/uav/2/state"
    assert keys.uav_diag("f", 2) == "relay/v1/f/uav/2/diag"
    assert keys.uav_diag_all("f") == "relay/v1/f/uav/*/diag"
    assert keys.alive_uav("f", 3) == "relay/v1/f/alive/uav/3"
    assert keys.ground_gps_all("f") == "relay/v1/f/ground/*/gps"
    assert keys.alive_uav_all("f") == "relay/v1/f/alive/uav/*"


@pytest.mark.parametrize(
    "key, parsed",
    [
        ("relay/v1/f/ground/g1/gps", ("f", "gps", "g1")),
        ("relay/v1/f/truth/ground/g7", ("f", "truth", "g7")),
        ("relay/v1/f/uav/2/plan", ("f", "plan", "2")),
        ("relay/v1/f/uav/2/state", ("f", "state", "2")),
        ("relay/v1/f/uav/2/diag", ("f", "diag", "2")),
        ("relay/v1/f/alive/uav/9", ("f", "alive", "9")),
    ],
)
def test_parse_key(key, parsed):
    assert keys.parse_key(key) == parsed


@pytest.mark.parametrize("bad", ["relay/v2/f/uav/2/plan", "relay/v1/f/uav/2/other", "x", ""])
def test_parse_key_rejects(bad):
    with pytest.raises(MessageError):
        keys.parse_key(bad)


@pytest.mark.parametrize("name", ["", "a/b", "a*", "$x", "a b", "x" * 65])
def test_bad_names(name):
    with pytest.raises(MessageError):
        keys.ground_gps(name, "g1")
    with pytest.raises(MessageError):
        keys.ground_gps("default", name)


ORIGIN = Origin(52.0116, 4.3571, 0.0)


def test_enu_axes():
    e, n, u = enu_from_geodetic(ORIGIN.lat_deg + 0.001, ORIGIN.lon_deg, 0.0, ORIGIN)
    assert abs(e) < 0.01 and n == pytest.approx(111.25, abs=0.5) and abs(u) < 0.01
    e, n, u = enu_from_geodetic(ORIGIN.lat_deg, ORIGIN.lon_deg + 0.001, 0.0, ORIGIN)
    assert e == pytest.approx(68.6, abs=0.5) and abs(n) < 0.01


@given(
    st.floats(-5000, 5000), st.floats(-5000, 5000), st.floats(-50, 500),
)
def test_round_trip(e, n, u):
    lat, lon, alt = geodetic_from_enu(e, n, u, ORIGIN)
    e2, n2, u2 = enu_from_geodetic(lat, lon, alt, ORIGIN)
    np.testing.assert_allclose([e2, n2, u2], [e, n, u], atol=1e-6)


# One point takes the scalar path of protocol.geodesy; pymap3d (the array path) is the
# oracle. Tolerances: about a nanometre and 1e-12 degrees (1e-7 m) over the whole globe.
ATOL_M = 5e-9
ATOL_DEG = 1e-12

origins = st.builds(Origin, st.floats(-90, 90), st.floats(-180, 180), st.floats(-500, 9000))
offsets_m = st.floats(-2e6, 2e6)


def _lon_diff_deg(a, b):
    return abs((float(a) - float(b) + 180.0) % 360.0 - 180.0)


def _assert_geodetic_close(got, want):
    lat, lon, alt = (float(v) for v in got)
    lat0, lon0, alt0 = (float(v) for v in want)
    assert abs(lat - lat0) <= ATOL_DEG
    # At a pole every longitude is the same place.
    if abs(lat0) < 90.0 - 1e-9:
        assert _lon_diff_deg(lon, lon0) <= ATOL_DEG
    assert abs(alt - alt0) <= ATOL_M


@settings(max_examples=500, deadline=None)
@given(origins, offsets_m, offsets_m, st.floats(-2e4, 2e5))
def test_scalar_geodetic_from_enu_matches_pymap3d(origin, e, n, u):
    want = pymap3d.enu2geodetic(np.asarray(e), np.asarray(n), np.asarray(u),
                                origin.lat_deg, origin.lon_deg, origin.alt_m)
    _assert_geodetic_close(geodetic_from_enu(e, n, u, origin), want)


@settings(max_examples=500, deadline=None)
@given(origins, st.floats(-90, 90), st.floats(-180, 180), st.floats(-1e4, 1e5))
def test_scalar_enu_from_geodetic_matches_pymap3d(origin, lat, lon, alt):
    want = pymap3d.geodetic2enu(np.asarray(lat), np.asarray(lon), np.asarray(alt),
                                origin.lat_deg, origin.lon_deg, origin.alt_m)
    got = enu_from_geodetic(lat, lon, alt, origin)
    np.testing.assert_allclose([float(v) for v in got], [float(v) for v in want], rtol=0,
                               atol=ATOL_M)


@settings(max_examples=200, deadline=None)
@given(origins, st.lists(st.tuples(offsets_m, offsets_m, st.floats(-2e4, 2e5)), min_size=1,
                         max_size=5))
def test_scalar_and_array_paths_agree(origin, points):
    e, n, u = (np.array(c) for c in zip(*points, strict=True))
    lat, lon, alt = geodetic_from_enu(e, n, u, origin)
    east, north, up = enu_from_geodetic(lat, lon, alt, origin)
    for k, p in enumerate(points):
        _assert_geodetic_close(geodetic_from_enu(*p, origin), (lat[k], lon[k], alt[k]))
        got = enu_from_geodetic(float(lat[k]), float(lon[k]), float(alt[k]), origin)
        np.testing.assert_allclose([float(v) for v in got], [east[k], north[k], up[k]],
                                   rtol=0, atol=ATOL_M)


@pytest.mark.parametrize("origin, enu", [
    (Origin(90.0, 0.0, 0.0), (0.0, 0.0, 100.0)),  # above the north pole: the polar axis
    (Origin(-90.0, 45.0, 10.0), (0.0, 0.0, -50.0)),  # below the south pole
    (Origin(0.0, 0.0, 0.0), (0.0, 0.0, -6378137.0)),  # the Earth's centre
    (Origin(0.0, 0.0, 0.0), (0.0, 0.0, -6000000.0)),  # inside, in the equatorial plane
    (Origin(0.0, 180.0, 0.0), (-1.0, 0.0, 0.0)),  # across the antimeridian
    (Origin(89.9999, -120.0, 0.0), (30.0, -20.0, 5.0)),  # next to the pole
    (Origin(45.0, 7.0, 0.0), (0.0, 0.0, -3.0e6)),  # deep inside: negative height
])
def test_scalar_path_at_singular_and_inside_points(origin, enu):
    want = pymap3d.enu2geodetic(*(np.asarray(c) for c in enu), origin.lat_deg,
                                origin.lon_deg, origin.alt_m)
    _assert_geodetic_close(geodetic_from_enu(*enu, origin), want)
    lat, lon, alt = (float(v) for v in want)
    back = pymap3d.geodetic2enu(np.asarray(lat), np.asarray(lon), np.asarray(alt),
                                origin.lat_deg, origin.lon_deg, origin.alt_m)
    np.testing.assert_allclose([float(v) for v in enu_from_geodetic(lat, lon, alt, origin)],
                               [float(v) for v in back], rtol=0, atol=ATOL_M)


def test_input_kinds_and_result_shapes():
    ref = [float(v) for v in geodetic_from_enu(120.0, -40.0, 75.0, ORIGIN)]
    for e in (120, np.float64(120.0), np.asarray(120.0), np.float32(120.0)):
        got = geodetic_from_enu(e, -40.0, 75.0, ORIGIN)
        assert all(isinstance(v, np.ndarray) and v.shape == () for v in got)
        assert [float(v) for v in got] == ref
    one = geodetic_from_enu(np.array([120.0]), np.array([-40.0]), np.array([75.0]), ORIGIN)
    assert all(v.shape == (1,) for v in one)
    _assert_geodetic_close([v[0] for v in one], ref)
    e, n, u = enu_from_geodetic(np.array([52.0, 52.01]), np.array([4.36, 4.35]),
                                np.zeros(2), ORIGIN)
    assert e.shape == n.shape == u.shape == (2,)


def test_non_finite_points_take_the_array_path():
    with np.errstate(invalid="ignore"):
        lat, lon, alt = geodetic_from_enu(math.nan, 0.0, 0.0, ORIGIN)
        assert math.isnan(float(lat)) and math.isnan(float(alt))
        e, n, u = enu_from_geodetic(math.inf, 4.36, 0.0, ORIGIN)
    assert not math.isfinite(float(e)) or not math.isfinite(float(n))


# Arrays take pymap3d's own operation sequence without its checks (protocol.geodesy):
# the same bits as pymap3d, NaN rows (dropped fixes) included; singular points and poles
# are pymap3d's own.
@settings(max_examples=300, deadline=None)
@given(origins, st.lists(st.tuples(offsets_m, offsets_m, st.floats(-2e4, 2e5)), min_size=1,
                         max_size=16), st.booleans())
def test_array_geodetic_from_enu_is_pymap3d_bit_for_bit(origin, points, with_nan):
    e, n, u = (np.array(c) for c in zip(*points, strict=True))
    if with_nan:
        e[0] = n[0] = u[0] = np.nan
    want = pymap3d.enu2geodetic(e, n, u, origin.lat_deg, origin.lon_deg, origin.alt_m)
    for got, ref in zip(geodetic_from_enu(e, n, u, origin), want, strict=True):
        assert got.shape == ref.shape and got.tobytes() == np.asarray(ref).tobytes()


def test_array_path_singular_points_are_pymap3d_s():
    for origin, enu in [(Origin(90.0, 0.0, 0.0), (0.0, 0.0, 100.0)),
                        (Origin(0.0, 0.0, 0.0), (0.0, 0.0, -6378137.0))]:
        e, n, u = (np.array([c, c]) for c in enu)
        want = pymap3d.enu2geodetic(e, n, u, origin.lat_deg, origin.lon_deg, origin.alt_m)
        for got, ref in zip(geodetic_from_enu(e, n, u, origin), want, strict=True):
            assert got.tobytes() == np.asarray(ref).tobytes()
