"""Fast-time missions on both autopilot profiles: PX4's OFFBOARD flight held by the
companion's energy loop, and the scenario's airspace uploaded as the fence first."""

import dataclasses
import math

import numpy as np
import pytest

from companion.comms.obstruction import Obstruction
from protocol.airspace import Airspace
from protocol.buildings import load_city
from protocol.fence_items import fence_items
from protocol.scenario import load_scenario
from sitl_sim.harness.fast_mission import run_fast
from sitl_sim.scenarios import DEFAULT_SCENARIO

COM_OF_LOSS_T_S = 1.0  # PX4's default offboard-loss timeout (the px4 profile's too)
# A keep-in around the default scenario's area, a no-fly zone in one corner, a band.
AIRSPACE = Airspace(
    keep_in_m=((-1200.0, -1200.0), (1200.0, -1200.0), (1200.0, 1200.0), (-1200.0, 1200.0)),
    altitude_band_m=(50.0, 200.0),
    no_fly_m=(((-1100.0, 1000.0), (-900.0, 1000.0), (-1000.0, 1150.0)),),
)


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(DEFAULT_SCENARIO)


@pytest.fixture(scope="module")
def obstruction(scenario):
    return Obstruction(load_city(scenario))


class _Track:
    """Per UAV: the worst height and airspeed deviations in OFFBOARD, the modes seen."""

    def __init__(self) -> None:
        self.height_dev_m: dict[int, float] = {}
        self.airspeed_dev_m_s: dict[int, float] = {}
        self.modes: dict[int, list] = {}
        self.ready: dict[int, list] = {}

    def __call__(self, world, record) -> None:
        v = world.scenario.fleet.speed_m_s
        for u in world.uavs:
            self.modes.setdefault(u.id, []).append(u.autopilot.mode.name)
            self.ready.setdefault(u.id, []).append(u.core.setup.ready)
            f = getattr(u.autopilot, "flight", None)
            if f is None:
                continue
            z0 = world.scenario.uav(u.id).position_m[2]
            self.height_dev_m[u.id] = max(self.height_dev_m.get(u.id, 0.0), abs(f.z_m - z0))
            self.airspeed_dev_m_s[u.id] = max(self.airspeed_dev_m_s.get(u.id, 0.0),
                                              abs(f.airspeed_m_s - v))


@pytest.fixture(scope="module")
def missions(scenario, obstruction):
    out = {}
    for autopilot in ("ardupilot", "px4"):
        track = _Track()
        r = run_fast(scenario, 60.0, seed=0, planner="ga", obstruction=obstruction,
                     on_period=track, autopilot=autopilot)
        out[autopilot] = (r, track)
    return out


def test_px4_offboard_holds_height_and_airspeed_over_a_60_s_mission(missions, scenario):
    r, track = missions["px4"]
    assert set(r.extras["final_modes"].values()) == {"OFFBOARD"}
    assert sorted(track.height_dev_m) == [1, 2, 3]  # every UAV flew attitude setpoints
    for uid in (1, 2, 3):
        # from the first period in OFFBOARD to the end: on it all along
        modes = track.modes[uid]
        first = modes.index("OFFBOARD")
        assert first <= 6 and set(modes[first:]) == {"OFFBOARD"}, modes
        assert track.height_dev_m[uid] <= 10.0, track.height_dev_m
        assert track.airspeed_dev_m_s[uid] <= 3.0, track.airspeed_dev_m_s
    # Setpoints streamed at 20 Hz: never a gap PX4 would call an offboard loss.
    for uid, stats in r.command_stats().items():
        assert stats.max_command_gap_s < COM_OF_LOSS_T_S / 10, (uid, stats)
        assert stats.mean_period_s == pytest.approx(0.05, rel=0.05)
    assert r.command_interval_s == 0.05


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_both_profiles_beat_ground_only_on_mgmc(missions, autopilot):
    m = missions[autopilot][0].means()
    assert m["mean_mgmc_with_uavs"] < m["mean_mgmc_ground_only"]
    assert m["mean_weak_links_with_uavs"] <= m["mean_weak_links_ground_only"]


def test_ardupilot_flies_guided_one_command_per_tick(missions, scenario):
    r, _ = missions["ardupilot"]
    assert set(r.extras["final_modes"].values()) == {"GUIDED"}
    for stats in r.command_stats().values():
        assert stats.max_command_gap_s == pytest.approx(0.5)
    fence = "none" if scenario.airspace is None else "confirmed"  # nothing to upload, or
    for autopilot in ("ardupilot", "px4"):  # the scenario's airspace confirmed first
        assert set(missions[autopilot][0].extras["fence"].values()) == {fence}


@pytest.mark.parametrize("autopilot", ["ardupilot", "px4"])
def test_the_airspace_is_the_autopilots_fence_before_guided(scenario, obstruction, autopilot,
                                                           figures):
    sc = dataclasses.replace(scenario, airspace=AIRSPACE)
    worlds = []

    def keep(world, record):
        if not worlds:
            worlds.append(world)
        track(world, record)

    track = _Track()
    r = run_fast(sc, 6.0, seed=0, planner="ga", obstruction=obstruction, on_period=keep,
                 autopilot=autopilot)
    assert r.extras["fence"] == {"1": "confirmed", "2": "confirmed", "3": "confirmed"}
    guided = "OFFBOARD" if autopilot == "px4" else "GUIDED"
    for uid in (1, 2, 3):
        # never in GUIDED / OFFBOARD before the companion confirmed the fence
        assert all(ready for mode, ready in zip(track.modes[uid], track.ready[uid],
                                                strict=True) if mode == guided)
        assert track.modes[uid][-1] == guided
    expect = fence_items(AIRSPACE, sc.origin)
    for u in worlds[0].uavs:
        ap = u.autopilot
        assert ap.fence.transfer.items == expect
        if autopilot == "ardupilot":
            p = ap.params
            assert (p["FENCE_ENABLE"], p["FENCE_TYPE"]) == (1, 4 | 1 | 8)
            home = ap.home_enu_m[2]
            assert p["FENCE_ALT_MIN"] == pytest.approx(50.0 - home, abs=1e-3)
            assert p["FENCE_ALT_MAX"] == pytest.approx(200.0 - home, abs=1e-3)
        else:
            assert ap.params["GF_MAX_VER_DIST"] == pytest.approx(200.0 - ap.home_enu_m[2],
                                                                 abs=1e-3)
        assert ap.fence.breach_count == 0
        assert not math.isnan(float(np.sum(ap.state.pos_enu_m)))
    prefix = f"fast_fence.{autopilot}"
    figures(f"{prefix}.uavs", len(worlds[0].uavs))
    figures(f"{prefix}.confirmed", sum(v == "confirmed" for v in r.extras["fence"].values()))
    figures(f"{prefix}.breaches", sum(u.autopilot.fence.breach_count for u in worlds[0].uavs))
    figures(f"{prefix}.items", len(expect))
