"""Fast time against real time, on the same scenario and seed.

- The GA mission of `test_mission_run` (reused): the ground truth is the same code with
  the same seed in both modes, so the ground-only series must agree to the last digit;
  both must show the relays' benefit.
- A loiter mission (a deterministic command law, so the aircraft paths depend only on the
  world model, not on chaotic plan choices): fast time, replaying the run's measured
  aircraft start (`replay_aircraft_starts`), must give a mean J_mGMC within 15% of the
  real-time run, and the same circles.

With the GA the two modes are two realisations of the same process: a different tick
phase or a millisecond of telemetry age changes a roulette draw, the paths part after a
few seconds, and the mission mean of a thresholded metric (Eq. 16) follows. Replayed,
the means of 32 s missions came within 10% in four runs out of five (24% in the fifth),
so the GA figure of one pair is printed, not asserted. Over 20 seeds (a slow test) the
means and medians of the two modes are asserted to agree within 15%.
"""

import math

import numpy as np
import pytest

from protocol.scenario import load_scenario
from sitl_sim.harness.fast_mission import replay_aircraft_starts, run_fast
from sitl_sim.scenarios import DEFAULT_SCENARIO
from tests.system import cli_mission, tail
from tests.system.test_mission_run import MISSION_ARGS, MISSION_S

pytestmark = pytest.mark.system


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(DEFAULT_SCENARIO)


def _csv_column(path, name):
    rows = path.read_text().splitlines()
    col = rows[0].split(",").index(name)
    return np.array([float(r.split(",")[col]) for r in rows[1:]])


def test_ga_mission_same_truth_as_fast_time(scenario):
    run = cli_mission(*MISSION_ARGS)
    assert run.returncode == 0, tail(run.stderr)
    fast = run_fast(scenario, MISSION_S, seed=0, planner="ga",
                    aircraft_start_s=replay_aircraft_starts(run.summary))
    fast_ground = np.array([r.ground_only.mgmc for r in fast.records])
    run_ground = _csv_column(run.out / "timeseries.csv", "mgmc_ground_only")
    assert len(run_ground) == len(fast_ground)
    np.testing.assert_allclose(run_ground, fast_ground, rtol=1e-5, atol=1e-6)
    s = run.summary
    f = fast.means()
    assert s["mean_mgmc_ground_only"] == pytest.approx(f["mean_mgmc_ground_only"], rel=1e-9)
    assert s["mean_weak_links_ground_only"] == f["mean_weak_links_ground_only"]
    assert s["mean_mgmc_with_uavs"] < s["mean_mgmc_ground_only"]
    assert f["mean_mgmc_with_uavs"] < f["mean_mgmc_ground_only"]
    print(f"GA mean mGMC with UAVs: run {s['mean_mgmc_with_uavs']:.4g}, fast "
          f"{f['mean_mgmc_with_uavs']:.4g}; ground only {f['mean_mgmc_ground_only']:.4g}")


def test_loiter_mission_mean_mgmc_within_15_percent(scenario):
    duration_s = 20.0
    run = cli_mission("--duration", str(duration_s), "--seed", "0", "--planner", "loiter")
    assert run.returncode == 0, tail(run.stderr)
    assert all(0.0 <= a < 3.0 for a in run.summary["aircraft_start_s"].values())
    starts = replay_aircraft_starts(run.summary)
    fast = run_fast(scenario, duration_s, seed=0, planner="loiter", aircraft_start_s=starts)
    run_mgmc = run.summary["mean_mgmc_with_uavs"]
    fast_mgmc = fast.means()["mean_mgmc_with_uavs"]
    print(f"loiter mean mGMC with UAVs: run {run_mgmc:.4g}, fast {fast_mgmc:.4g} "
          f"(aircraft starts {starts})")
    assert abs(run_mgmc - fast_mgmc) <= 0.15 * fast_mgmc
    # Same traffic, so the ground-only means agree exactly.
    assert run.summary["mean_mgmc_ground_only"] == pytest.approx(
        fast.means()["mean_mgmc_ground_only"], rel=1e-9)
    # The aircraft fly the same circles (radius v / omega_max = 100 m), up to a tick of
    # difference in when the first command came (10 m of flight). The replay keeps the
    # first command's phase within a control period, not whole periods of lateness: when
    # the companion's first tick after the boot sends no command yet (it comes tens of
    # ms after the boot, on a loaded machine before the autopilot is heard), the aircraft
    # flies a period on its own before the first command, which the fast replay cannot
    # give it. Measured: 26-41 m apart by the end after a 0.50-0.54 s delay, at most
    # 6 m after delays under 0.5 s. Those periods shift the circle's centre by v per
    # second and its phase as much, and are measured from the run.
    uav1 = next(u for u in run.summary["uavs"] if u["id"] == 1)
    period_s = run.summary["control_period_s"]
    delay_s = max(0.0, uav1["first_command_s"] - run.summary["aircraft_start_s"]["1"])
    late_s = math.floor(delay_s / period_s + 1e-9) * period_s
    tolerance_m = 30.0 + 2.0 * scenario.fleet.speed_m_s * late_s
    for axis in ("x", "y"):
        run_c = _csv_column(run.out / "timeseries.csv", f"uav1_{axis}_m")
        fast_c = np.array([r.uav_pos_m[0, "xy".index(axis)] for r in fast.records])
        assert np.abs(run_c - fast_c).max() < tolerance_m, f"first command {late_s:.2f} s late"


ENSEMBLE_SEEDS = range(20)
ENSEMBLE_S = 60.0


@pytest.mark.slow
@pytest.mark.timeout(3600)
def test_ga_ensemble_fast_and_run_agree(scenario):
    """The GA's two modes as two samples of one process: over 20 seeds (60 s missions
    of the default scenario, each fast run replaying its run's aircraft start), the mean
    over seeds of the mission-mean J_mGMC agrees within 15 %, and so does the median.
    One pair alone does not: the closed loop is chaotic (a start 10 ms later changes a
    fast mission's mean by tens of percent, with the exhaustive planner as with the GA).
    Takes about 25 minutes: ``pytest -m slow -s tests/system/test_fast_vs_run.py``."""
    runs, fasts = [], []
    for seed in ENSEMBLE_SEEDS:
        run = cli_mission("--duration", str(ENSEMBLE_S), "--seed", str(seed),
                          "--planner", "ga")
        assert run.returncode == 0, tail(run.stderr)
        fast = run_fast(scenario, ENSEMBLE_S, seed=seed, planner="ga",
                        aircraft_start_s=replay_aircraft_starts(run.summary))
        runs.append(run.summary["mean_mgmc_with_uavs"])
        fasts.append(fast.means()["mean_mgmc_with_uavs"])
        print(f"seed {seed:2d}: run {runs[-1]:7.2f}  fast {fasts[-1]:7.2f}  "
              f"ground only {run.summary['mean_mgmc_ground_only']:7.2f}", flush=True)
    runs, fasts = np.array(runs), np.array(fasts)
    rel = np.abs(runs - fasts) / fasts
    print(f"mean over seeds: run {runs.mean():.2f}, fast {fasts.mean():.2f}; medians "
          f"{np.median(runs):.2f}, {np.median(fasts):.2f}; pairs within 15 %: "
          f"{int((rel <= 0.15).sum())}/{len(rel)}")
    assert abs(runs.mean() - fasts.mean()) <= 0.15 * fasts.mean()
    assert abs(np.median(runs) - np.median(fasts)) <= 0.15 * np.median(fasts)
