"""Key expressions are exactly the documented ones; geodesy round-trips."""

import numpy as np
import pytest
from hypothesis import given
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
