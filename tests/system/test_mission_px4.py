"""`relay-sim run --autopilot px4`: a whole mission on relay-sitl's PX4 profile, as real
processes, with the scenario's airspace uploaded as every autopilot's geofence first.

One 32 s mission of the default scenario plus an airspace (a keep-in around the area, a
no-fly zone in a corner, an altitude band): every companion confirms its fence, then
flies OFFBOARD with attitude + thrust setpoints streamed at 20 Hz, and the relays improve
the true network as they do on the ArduPlane profile (tests/system/test_mission_run.py).
"""

import json

import pytest

from sitl_sim.scenarios import DEFAULT_SCENARIO
from tests.system import cli_mission, tail

pytestmark = pytest.mark.system

MISSION_S = 32.0
COM_OF_LOSS_T_S = 1.0
AIRSPACE = {
    "keep_in_m": [[-1200.0, -1200.0], [1200.0, -1200.0], [1200.0, 1200.0], [-1200.0, 1200.0]],
    "altitude_band_m": [50.0, 200.0],
    "no_fly_m": [[[-1100.0, 1000.0], [-900.0, 1000.0], [-1000.0, 1150.0]]],
}


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    data = json.loads(DEFAULT_SCENARIO.read_text())
    data["airspace"] = AIRSPACE
    path = tmp_path_factory.mktemp("px4") / "default-airspace.json"
    path.write_text(json.dumps(data))
    m = cli_mission(str(path), "--duration", str(MISSION_S), "--seed", "0", "--planner", "ga",
                    "--autopilot", "px4", "--no-plots")
    assert m.returncode == 0, tail(m.stderr)
    return m


def test_every_companion_confirms_its_fence_before_offboard(mission, figures):
    n_confirmed = 0
    for uid in (1, 2, 3):
        log = (mission.out / "logs" / f"companion-{uid}.log").read_text()
        assert "fence uploaded: 7 item(s)" in log and "fence confirmed on the autopilot" in log
        confirmed = log.index("fence confirmed on the autopilot")
        assert log.index("autopilot in OFFBOARD: commanding") > confirmed
        sitl = (mission.out / "logs" / f"sitl-{uid}.log").read_text()
        assert "fence: 7 item(s), 2 polygon(s) stored" in sitl
        n_confirmed += 1
    figures("mission_px4.fence_confirmed_before_offboard", n_confirmed)
    figures("mission_px4.uavs", len(mission.summary["uavs"]))


def test_offboard_setpoints_stream_at_20_hz_without_a_loss(mission):
    s = mission.summary
    assert s["autopilot"] == "px4" and s["command_period_s"] == 0.05
    for u in s["uavs"]:
        expected = (MISSION_S - u["first_command_s"]) / 0.05
        assert u["commands_sent"] >= 0.9 * expected, u
        assert u["max_command_gap_s"] < COM_OF_LOSS_T_S / 2, u  # never an offboard loss
        assert u["first_command_s"] < 5.0, u
    for uid, changes in s["mode_changes"].items():
        assert changes[-1][1] == "OFFBOARD", (uid, changes)
        first = [m for _, m in changes].index("OFFBOARD")
        assert all(m == "OFFBOARD" for _, m in changes[first:]), (uid, changes)


def test_the_energy_hold_keeps_height_in_offboard(mission):
    """The companion's pitch and thrust keep the start height (100 m) within 10 m, all
    mission long, although PX4's TECS is off in OFFBOARD (the recorder's positions)."""
    rows = (mission.out / "timeseries.csv").read_text().splitlines()
    header = rows[0].split(",")
    worst = 0.0
    for uid in (1, 2, 3):
        col = header.index(f"uav{uid}_z_m")
        z = [float(r.split(",")[col]) for r in rows[1:]]
        worst = max(worst, max(abs(h - 100.0) for h in z))
    print(f"\npx4 mission: worst height error {worst:.2f} m")
    assert worst <= 10.0


def test_relays_improve_the_true_network_on_px4(mission):
    s = mission.summary
    print(f"\npx4 mission: mGMC {s['mean_mgmc_with_uavs']:.1f} with the relays, "
          f"{s['mean_mgmc_ground_only']:.1f} ground only")
    assert s["mean_mgmc_with_uavs"] < s["mean_mgmc_ground_only"]
    assert s["mean_weak_links_with_uavs"] <= s["mean_weak_links_ground_only"]
    assert all(c == 0 for c in s["exit_codes"].values()), s["exit_codes"]
