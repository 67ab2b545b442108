"""GPS faults: outliers, frozen fixes, silence and a far reappearance.

What the companion does with each (companion.tracking.tracker, Sec. 4.2.2, and the core's input
checks):

* a 100 m outlier fails the chi-square gate on the innovation (NIS, 2 degrees of
  freedom) and leaves the filter exactly as it was: the track equals one never given
  the outlier;
* frozen fixes (the same position again and again with new stamps) are what a parked
  vehicle sends, and cannot be told from one: the filter converges to a stopped vehicle
  at the frozen position, and the track stays live;
* a vehicle gone silent is flagged stale after ``stale_timeout_s`` (its predictions keep
  going, with growing covariance) and removed after ``dead_timeout_s``: the planner
  then stops relaying it;
* a vehicle that reappears far away restarts its track at the new place: at once after
  a gap longer than ``reinit_gap_s`` (or as a new track once removed); after a short gap,
  on the ``max_consecutive_rejections``-th fix in a row that the gate refuses, carrying
  the velocity those fixes show.

And over a long run with all of these at once, plus fixes carrying raw NaN, every
planning problem's inputs are finite.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from companion.tracking.motion_models import POS_INDEX
from companion.tracking.track import TrackState
from companion.tracking.tracker import TrackerParams
from tests.hardening.fuzz_inputs import good_fix
from tests.hardening.rig import T0, CoreRig, request_inputs_finite

P = TrackerParams()
VEL = [POS_INDEX[0] + 1, POS_INDEX[1] + 1]
RATE_HZ = 2.0


def _pos(core, gid: str) -> np.ndarray:
    return np.asarray(core.tracker.track(gid).state.x)[list(POS_INDEX)]


def _vel(core, gid: str) -> np.ndarray:
    return np.asarray(core.tracker.track(gid).state.x)[VEL]


def _feed(core, gid: str, t: float, e: float, n: float, seq: int, sigma: float = 3.0) -> str:
    key, payload = good_fix("default", core.scenario.origin, gid, e, n, t, seq, sigma)
    return core.on_fix(key, payload, t + 0.05)


def test_outliers_of_100_m_are_rejected_and_change_nothing(figures):
    core = CoreRig().core
    oracle = CoreRig().core
    rng = np.random.default_rng(3)
    worst = 0.0
    sent = 0
    for k in range(240):
        t = T0 + k / RATE_HZ
        truth = np.array([-300.0 + 8.0 * (t - T0), 0.0])
        z = truth + rng.normal(0.0, 1.0, 2)
        if k > 10 and k % 7 == 0:
            angle = rng.uniform(0.0, 2.0 * math.pi)
            z_out = truth + 100.0 * np.array([math.cos(angle), math.sin(angle)])
            assert _feed(core, "g1", t, *z_out, k) == "rejected_outlier"
            sent += 1
            continue
        assert _feed(core, "g1", t, *z, k) in ("created", "accepted")
        assert _feed(oracle, "g1", t, *z, k) in ("created", "accepted")
        if k > 10:
            worst = max(worst, float(np.linalg.norm(_pos(core, "g1") - truth)))
    np.testing.assert_array_equal(core.tracker.track("g1").state.x,
                                  oracle.tracker.track("g1").state.x)
    assert core.counters.fixes_rejected == sent == sum(1 for k in range(11, 240) if k % 7 == 0)
    assert worst < 5.0
    for name, value in (("sent", sent), ("rejected", core.counters.fixes_rejected),
                        ("outlier_m", 100), ("noise_m", 1), ("worst_error_m", worst)):
        figures(f"gps_faults.outliers.{name}", value)


def test_frozen_fixes_converge_to_a_stopped_vehicle(figures):
    core = CoreRig().core
    frozen_at = None
    off: list[float] = []  # ages after the freeze at which the track is not yet stopped
    for k in range(200):
        t = T0 + k / RATE_HZ
        if t - T0 < 20.0:  # driving east at 10 m/s
            e = -300.0 + 10.0 * (t - T0)
            frozen_at = np.array([e, 0.0])
        else:  # the receiver repeats its last position with fresh stamps
            e = float(frozen_at[0])
        status = _feed(core, "g1", t, e, 0.0, k)
        assert status in ("created", "accepted", "rejected_outlier", "reinitialised")
        age = t - T0 - 20.0
        if age >= 0.0 and (np.linalg.norm(_pos(core, "g1") - frozen_at) >= 2.0
                           or np.linalg.norm(_vel(core, "g1")) >= 0.5):
            off.append(age)
        if age >= 15.0:
            assert np.linalg.norm(_pos(core, "g1") - frozen_at) < 2.0, age
            assert np.linalg.norm(_vel(core, "g1")) < 0.5, age
    track = core.tracker.track("g1")
    assert track.track_state(T0 + 100.0) is TrackState.LIVE
    horizon = T0 + 99.5 + np.array([0.0, 5.0, 10.0, 20.0])
    pred, _ = track.predict(horizon)
    assert np.all(np.linalg.norm(pred - frozen_at, axis=1) < 5.0)
    # From then on within 2 m and 0.5 m/s of the stop: the sample after the last miss.
    settled_s = (max(off) if off else -1.0 / RATE_HZ) + 1.0 / RATE_HZ
    for name, value in (("speed_m_s", 10), ("position_tol_m", 2), ("speed_tol_m_s", 0.5),
                        ("settled_after_s", settled_s)):
        figures(f"gps_faults.frozen.{name}", value)


def test_silence_goes_stale_then_dead_and_leaves_the_plan(figures):
    rig = CoreRig()
    core = rig.core
    for k in range(20):
        t = T0 + k / RATE_HZ
        for gid, e, n in (("g1", -300.0 + 5.0 * k, 0.0), ("g2", 300.0, 0.0)):
            rig.publish(*good_fix("default", core.scenario.origin, gid, e, n, t, k), t)
        rig.tick(t + 0.05)
    last_s = T0 + 19 / RATE_HZ
    seen = {}
    stale_at = None
    for k in range(20, 100):  # g1 silent from here on; g2 keeps sending
        t = T0 + k / RATE_HZ
        rig.publish(*good_fix("default", core.scenario.origin, "g2", 300.0, 0.0, t, k), t)
        rig.tick(t + 0.05)
        req = rig.requests[-1]
        silent_s = req.stamp_s - last_s
        if "g1" in req.ground_ids:
            state = core.tracker.track("g1").track_state(req.stamp_s)
            want = TrackState.STALE if silent_s > P.stale_timeout_s else TrackState.LIVE
            assert state is want, silent_s
            assert core.tracker.track("g1").stale == (want is TrackState.STALE)
            if state is TrackState.STALE and stale_at is None:
                stale_at = silent_s
        seen[round(silent_s, 2)] = "g1" in req.ground_ids
    assert all(v for s, v in seen.items() if s <= P.dead_timeout_s)
    assert not any(v for s, v in seen.items() if s > P.dead_timeout_s)
    assert core.tracker.tracks_removed == 1
    assert all(request_inputs_finite(r) for r in rig.requests)
    gone_at = min(s for s, v in seen.items() if not v)
    for name, value in (("stale_timeout_s", P.stale_timeout_s), ("stale_after_s", stale_at),
                        ("dead_timeout_s", P.dead_timeout_s), ("removed_after_s", gone_at),
                        ("period_s", 1.0 / RATE_HZ)):
        figures(f"gps_faults.silence.{name}", value)


@pytest.mark.parametrize(("gap_s", "first_status"), [
    (3.0, "rejected_outlier"),  # short gap: the gate refuses, then the run restarts it
    (12.0, "reinitialised"),  # longer than reinit_gap_s: restarted at once
    (40.0, "created"),  # longer than dead_timeout_s: removed, then a new track
])
def test_a_vehicle_reappearing_far_away_restarts_there(gap_s, first_status, figures):
    rig = CoreRig()
    core = rig.core
    k = 0
    t = T0
    for k in range(20):
        t = T0 + k / RATE_HZ
        assert _feed(core, "g1", t, -300.0 + 5.0 * k / RATE_HZ, 0.0, k) in ("created",
                                                                            "accepted")
    t_back = t + gap_s
    core.tracker.prune(t_back)  # what the next plan does first
    statuses = []
    far = np.array([600.0, 400.0])
    for j in range(8):
        tj = t_back + j / RATE_HZ
        statuses.append(_feed(core, "g1", tj, far[0] + 6.0 * j / RATE_HZ, far[1], k + 1 + j))
    assert statuses[0] == first_status
    if first_status == "rejected_outlier":
        n = P.max_consecutive_rejections
        assert statuses[:n - 1] == ["rejected_outlier"] * (n - 1)
        assert statuses[n - 1] == "reinitialised"
        # The restarted track already carries the run's velocity (6 m/s east).
        assert abs(_vel(core, "g1")[0] - 6.0) < 1.5
    assert all(s == "accepted" for s in statuses[-2:])
    end = far + np.array([6.0 * 7 / RATE_HZ, 0.0])
    error_m = float(np.linalg.norm(_pos(core, "g1") - end))
    assert error_m < 3.0
    name = f"gps_faults.reappear.gap_{gap_s:g}s"
    figures(f"{name}.gap_s", gap_s)
    figures(f"{name}.error_m", error_m)
    figures(f"{name}.after_s", 7 / RATE_HZ)


def test_planning_inputs_stay_finite_through_every_fault_at_once(figures):
    """Many steps of outliers (g1), frozen fixes (g2), silence then a far return (g3),
    bursts of NaN and out-of-range values, with the planner running every period."""
    rig = CoreRig()
    core = rig.core
    origin = core.scenario.origin
    rng = np.random.default_rng(9)
    nan_payloads = 0
    for k in range(240):
        t = T0 + k / RATE_HZ
        age = t - T0
        truth1 = np.array([-300.0 + 7.0 * age, 20.0 * math.sin(0.05 * age)])
        z1 = truth1 + rng.normal(0.0, 2.0, 2)
        if k % 9 == 4:
            z1 = truth1 + 100.0 * rng.choice([-1.0, 1.0], 2)
        rig.publish(*good_fix("default", origin, "g1", *z1, t, k), t)
        e2 = 300.0 - 6.0 * min(age, 30.0)  # frozen after 30 s
        rig.publish(*good_fix("default", origin, "g2", e2, 0.0, t, k), t)
        if age < 25.0 or age > 70.0:  # silent for 45 s, then 1.5 km away
            shift = 0.0 if age < 25.0 else 1500.0
            rig.publish(*good_fix("default", origin, "g3", shift + 3.0 * age, 300.0, t, k), t)
        if k % 5 == 0:
            key, payload = good_fix("default", origin, "g1", 0.0, 0.0, t, 10_000 + k)
            text = payload.decode()
            for name in ("lat_deg", "accuracy_m", "stamp_s"):
                bad = text.replace(f'"{name}":', f'"{name}":NaN,"x{name}":', 1)
                rig.publish(key, bad.encode(), t)
                nan_payloads += 1
            rig.publish(key, text.replace('"accuracy_m":3.0', '"accuracy_m":1e400').encode(), t)
            nan_payloads += 1
        rig.tick(t + 0.05)
    assert core.counters.fixes_invalid == nan_payloads
    assert len(rig.requests) >= 235
    assert all(request_inputs_finite(r) for r in rig.requests)
    assert all(o.status == "ok" and np.isfinite(o.result.cost) and
               np.all(np.isfinite(o.result.commands_rad_s)) for o in rig.outputs)
    # g3 left the plan while dead and came back at its new place.
    gone = [r for r in rig.requests if 25.0 + P.dead_timeout_s + 1.0 < r.stamp_s - T0 < 70.0]
    assert gone and all("g3" not in r.ground_ids for r in gone)
    last = rig.requests[-1]
    i3 = last.ground_ids.index("g3")
    assert last.inputs.ground_enu_m[0, i3, 0] > 1500.0
    # g1's outliers never pulled its planned position off the road.
    for r in rig.requests[10:]:
        i1 = r.ground_ids.index("g1")
        t0 = r.plan_for_s - T0
        truth = np.array([-300.0 + 7.0 * t0, 20.0 * math.sin(0.05 * t0)])
        assert np.linalg.norm(r.inputs.ground_enu_m[0, i1, :2] - truth) < 10.0
    figures("gps_faults.all_at_once.periods", len(rig.requests))
    figures("gps_faults.all_at_once.plans", len(rig.outputs))
    figures("gps_faults.all_at_once.nan_payloads", nan_payloads)
