"""The recorder's safety scoring from true positions (sitl_sim/harness/airspace_monitor.py)."""

from __future__ import annotations

import numpy as np
import pytest

from protocol.airspace import Airspace, Separation
from sitl_sim.harness.airspace_monitor import AirspaceMonitor

KEEP = ((-500.0, -500.0), (500.0, -500.0), (500.0, 500.0), (-500.0, 500.0))
ZONE = ((100.0, 100.0), (200.0, 100.0), (200.0, 200.0), (100.0, 200.0))
AIR = Airspace(KEEP, (60.0, 140.0), (ZONE,), Separation(50.0, 15.0))


def fly(monitor, positions, dt=0.1):
    for k, p in enumerate(positions):
        monitor.observe(k * dt, np.asarray(p, dtype=float))
    monitor.finish()
    return monitor.summary()


def test_head_on_pass_gives_the_closest_approach_and_the_loss_time():
    # Two UAVs 200 m apart closing at 40 m/s, passing 30 m abeam: loss while |dx| < 40 m.
    t = np.arange(0, 101) * 0.1
    a = np.column_stack([-100 + 20 * t, np.zeros_like(t), np.full_like(t, 100.0)])
    b = np.column_stack([100 - 20 * t, np.full_like(t, 30.0), np.full_like(t, 100.0)])
    s = fly(AirspaceMonitor(AIR, (1, 2)), np.stack([a, b], axis=1))
    assert s["min_separation_m"] == pytest.approx(30.0)
    assert s["pairs"][0]["at_s"] == pytest.approx(5.0)
    # sqrt(dx^2 + 30^2) < 50 <=> |dx| < 40 m <=> |t - 5| < 1 s: 19 samples of 0.1 s.
    assert s["separation_losses"] == 19 and s["pairs"][0]["loss_time_s"] == pytest.approx(1.9)
    assert s["outside_keep_in_samples"] == s["inside_no_fly_samples"] == 0


def test_a_vertical_layer_apart_is_separated_and_not_counted():
    p = np.array([[[0.0, 0.0, 100.0], [5.0, 0.0, 120.0]]] * 10)
    s = fly(AirspaceMonitor(AIR, (1, 2)), p)
    assert s["min_separation_m"] is None and s["separation_losses"] == 0


def test_area_time_is_counted_per_uav():
    inside = [0.0, 0.0, 100.0]
    outside = [600.0, 0.0, 100.0]
    nofly = [150.0, 150.0, 100.0]
    low = [0.0, 300.0, 40.0]
    seq = [[inside, inside]] * 5 + [[outside, nofly]] * 3 + [[low, inside]] * 2
    s = fly(AirspaceMonitor(AIR, (1, 2)), np.array(seq), dt=0.5)
    assert s["outside_keep_in_samples"] == 3 and s["outside_keep_in_s"] == pytest.approx(1.5)
    assert s["inside_no_fly_samples"] == 3 and s["outside_band_samples"] == 2
    assert s["per_uav"]["1"]["outside_band_s"] == pytest.approx(1.0)
    assert s["per_uav"]["2"]["inside_no_fly_s"] == pytest.approx(1.5)


def test_a_lost_uav_is_left_out():
    m = AirspaceMonitor(AIR, (1, 2, 3))
    m.observe(0.0, np.array([[0, 0, 100], [300, 0, 100], [0, 300, 100.0]]))
    m.observe(0.1, np.array([[0, 0, 100], [0, 310, 100.0]]), (1, 3))
    m.finish()
    s = m.summary()
    assert s["samples"] == 2 and s["min_separation_m"] == pytest.approx(300.0)
