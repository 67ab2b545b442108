"""Airspace safety in fast-time missions: 0 separation losses, 0 samples outside the
keep-in or inside a no-fly zone, from the true positions at 10 Hz.

CI flies one short mission of each demanding scene (a crowded 5-UAV layer, a head-on
encounter, Delft, 8 m/s of wind); the slow variant flies the acceptance set: 20
missions of 120 s over the default grid, the crowded scene, head-on, Delft and wind.
"""

import pytest

from sitl_sim.harness.experiments.airspace import airspace_specs
from sitl_sim.harness.experiments.missions import fly_mission


def _assert_safe(o):
    a = o.airspace
    what = (o.spec.scene, o.spec.seed, o.spec.wind_enu_m_s)
    assert a["constrained"], what
    assert a["separation_losses"] == 0, (what, a["pairs"])
    assert a["outside_keep_in_samples"] == 0, what
    assert a["inside_no_fly_samples"] == 0, what
    assert a["samples"] >= 10 * o.spec.duration_s - 1, what


def _record(figures, prefix, outcomes):
    """One scene's figures for docs/SAFETY.md, summed (or the least) over its missions."""
    a = [o.airspace for o in outcomes]
    figures(f"{prefix}.missions", len(outcomes))
    figures(f"{prefix}.duration_s", outcomes[0].spec.duration_s)
    figures(f"{prefix}.uavs", len(a[0]["per_uav"]))
    figures(f"{prefix}.samples", sum(x["samples"] for x in a))
    figures(f"{prefix}.separation_losses", sum(x["separation_losses"] for x in a))
    figures(f"{prefix}.min_separation_m", min(x["min_separation_m"] for x in a))
    for key in ("outside_keep_in_samples", "inside_no_fly_samples", "outside_band_samples",
                "plan_conflicts", "plans_substituted"):
        figures(f"{prefix}.{key}", sum(x[key] for x in a))
    figures(f"{prefix}.plans", sum(o.counters.get("plans_made", 0) for o in outcomes))


@pytest.mark.parametrize("scene, duration_s", [("crowded", 40.0), ("head-on", 30.0),
                                               ("delft", 30.0), ("wind", 40.0)])
def test_short_missions_keep_the_airspace(scene, duration_s, figures):
    (spec,) = airspace_specs(scene, [1], duration_s, True)
    o = fly_mission(spec)
    _assert_safe(o)
    _record(figures, f"airspace.fast.{scene.replace('-', '_')}", [o])


@pytest.mark.slow
@pytest.mark.parametrize("scene", ["grid", "crowded", "head-on", "delft", "wind"])
def test_acceptance_missions_keep_the_airspace(scene, figures):
    outcomes = []
    for spec in airspace_specs(scene, [0, 1, 2, 3], 120.0, True):
        outcomes.append(fly_mission(spec))
        _assert_safe(outcomes[-1])
    _record(figures, f"airspace.acceptance.{scene.replace('-', '_')}", outcomes)


def test_crowded_layer_seed_9_keeps_its_separation(figures):
    """Five UAVs in one layer, seed 9: two relays met head-on at 84 s while each one's
    plan alternated between a left and a right turn every period, and closed to 14 m.
    Plans kept consistent with the shared ones pass them separated."""
    (spec,) = airspace_specs("crowded", [9], 120.0, True)
    o = fly_mission(spec)
    _assert_safe(o)
    assert o.airspace["min_separation_m"] >= 50.0
    _record(figures, "airspace.regression.crowded_9", [o])
