"""Airspace safety in fast-time missions: 0 separation losses, 0 samples outside the
keep-in or inside a no-fly zone, from the true positions at 10 Hz.

CI flies one short mission of each demanding scene (a crowded 5-UAV layer, a head-on
encounter, Delft, 8 m/s of wind); the slow variant flies the acceptance set: 20
missions of 120 s over the default grid, the crowded scene, head-on, Delft and wind.
"""

import pytest

from sitl_sim.harness.experiments.airspace import airspace_specs
from sitl_sim.harness.experiments.missions import run_mission


def _assert_safe(o):
    a = o.airspace
    what = (o.spec.scene, o.spec.seed, o.spec.wind_enu_m_s)
    assert a["constrained"], what
    assert a["separation_losses"] == 0, (what, a["pairs"])
    assert a["outside_keep_in_samples"] == 0, what
    assert a["inside_no_fly_samples"] == 0, what
    assert a["samples"] >= 10 * o.spec.duration_s - 1, what


@pytest.mark.parametrize("scene, duration_s", [("crowded", 40.0), ("head-on", 30.0),
                                               ("delft", 30.0), ("wind", 40.0)])
def test_short_missions_keep_the_airspace(scene, duration_s):
    (spec,) = airspace_specs(scene, [1], duration_s, True)
    _assert_safe(run_mission(spec))


@pytest.mark.slow
@pytest.mark.parametrize("scene", ["grid", "crowded", "head-on", "delft", "wind"])
def test_acceptance_missions_keep_the_airspace(scene):
    for spec in airspace_specs(scene, [0, 1, 2, 3], 120.0, True):
        _assert_safe(run_mission(spec))
