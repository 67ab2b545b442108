"""The fast-time mission: determinism, the same traffic as relay-ground, the autopilot's
model, the companions' pipeline, the experiment knobs, and the outputs."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.comms.network import evaluate_network
from companion.comms.obstruction import Obstruction
from protocol.buildings import load_city
from protocol.errors import ProtocolError
from protocol.params import HORIZON_PRESETS_S
from protocol.scenario import load_scenario
from sitl_sim.ground.traffic import Traffic
from sitl_sim.harness.fast_mission import apply_overrides, replay_aircraft_starts, run_fast
from sitl_sim.harness.mission import summary, write_outputs
from sitl_sim.scenarios import DEFAULT_SCENARIO

RELAY_SIM = str(Path(sys.executable).parent / "relay-sim")
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def scenario():
    return load_scenario(DEFAULT_SCENARIO)


@pytest.fixture(scope="module")
def city(scenario):
    return load_city(scenario)


@pytest.fixture(scope="module")
def obstruction(city):
    return Obstruction(city)


@pytest.fixture(scope="module")
def ga_run(scenario, city, obstruction):
    worlds = []
    result = run_fast(scenario, 8.0, seed=3, planner="ga", city=city, obstruction=obstruction,
                      on_period=lambda world, rec: worlds.append(world))
    return result, worlds[-1]


@pytest.fixture(scope="module")
def ga_mission(ga_run):
    return ga_run[0]


def _series(result):
    return [(r.t_s, r.with_uavs, r.ground_only, r.uav_pos_m.tolist(), r.ground_pos_m.tolist())
            for r in result.records]


def test_same_seed_same_mission(scenario, city, obstruction, ga_mission):
    again = run_fast(scenario, 8.0, seed=3, planner="ga", city=city, obstruction=obstruction)
    assert _series(again) == _series(ga_mission)
    for uid in ga_mission.uav_ids:
        np.testing.assert_array_equal(again.command_arrivals_s[uid],
                                      ga_mission.command_arrivals_s[uid])
    other = run_fast(scenario, 8.0, seed=4, planner="ga", city=city, obstruction=obstruction)
    assert other.records[-1].ground_pos_m.tolist() != ga_mission.records[-1].ground_pos_m.tolist()


@pytest.mark.parametrize("pool", [{"plan_threads": 2}, {"plan_processes": 1},
                                  {"plan_processes": 2}])
def test_plans_off_the_main_loop_give_the_same_mission(scenario, city, obstruction, ga_run,
                                                         pool):
    # Each period's plans are independent, solved while the aircraft fly, and collected
    # in UAV order before the next tick (sitl_sim.harness.plan_pool), on threads or in
    # worker processes: the records, the commands and every companion's final counters
    # do not change.
    ga_mission, world = ga_run
    worlds = []
    pooled = run_fast(scenario, 8.0, seed=3, planner="ga", city=city, obstruction=obstruction,
                      on_period=lambda w, rec: worlds.append(w), **pool)
    assert _series(pooled) == _series(ga_mission)
    for uid in ga_mission.uav_ids:
        np.testing.assert_array_equal(pooled.command_arrivals_s[uid],
                                      ga_mission.command_arrivals_s[uid])
    assert [u.reports.counters for u in worlds[-1].uavs] == \
        [u.reports.counters for u in world.uavs]
    assert all(len(u.cycle_wall_s) == len(pooled.records) for u in worlds[-1].uavs)


def test_ground_truth_is_relay_grounds_traffic(scenario, obstruction, ga_mission):
    # An independent replay of the traffic, stepped at the publisher's epochs.
    traffic = Traffic.from_scenario(scenario, np.random.default_rng(3))
    is_ground = np.zeros(len(scenario.ground), dtype=bool)
    for rec in ga_mission.records:
        traffic.advance_to(rec.t_s)
        truth = traffic.truth_enu_m()
        np.testing.assert_array_equal(rec.ground_pos_m, truth)
        net = evaluate_network(truth, is_ground, scenario.radio, obstruction,
                               scenario.desired_weight)
        assert rec.ground_only.mgmc == net.mgmc and rec.ground_only.beta == net.beta


def test_one_command_per_tick(ga_mission):
    n = len(ga_mission.records)
    assert n == 16
    for uid in ga_mission.uav_ids:
        # No telemetry yet at the tick at t = 0; then one command every period.
        np.testing.assert_allclose(ga_mission.command_arrivals_s[uid], 0.5 * np.arange(1, n))
    for stats in ga_mission.command_stats().values():
        assert stats.max_command_gap_s == pytest.approx(0.5)
        assert stats.jitter_max_s == pytest.approx(0.0, abs=1e-9)


def test_companions_plan_around_each_other(ga_run, ga_mission):
    ga_mission_cores = {u.id: u.core for u in ga_run[1].uavs}
    diag = ga_mission.diagnostics
    assert {u: d.peers_seen for u, d in diag.items()} == {1: (2, 3), 2: (1, 3), 3: (1, 2)}
    assert {d.max_peers for d in diag.values()} == {2}
    for uid, d in diag.items():
        # A report per period and the last one; its counters are the core's own.
        assert (d.reports, d.reports_missed, d.final, d.last_tick) == (17, 0, True, 15), uid
        c = d.counters
        assert c == ga_mission_cores[uid].counter_values(), uid
        assert (d.ticks, d.plans_made, d.plan_conflicts) == (c["ticks"], c["plans_made"], 0)
        assert d.link == "engaged" and [s for _, s in d.link_changes][-1] == "engaged"
        assert c["plans_made"] >= 14, uid
        assert c["plans_used"] >= 2 * 13, uid
        assert c["commands_planned"] >= 13, uid
        assert c["plans_invalid"] == c["fixes_invalid"] == 0, uid
        assert c["fixes_received"] == 12 * 16, uid  # 12 vehicles at 2 Hz, every fix
    assert set(ga_mission.extras["final_modes"].values()) == {"GUIDED"}


def test_aircraft_fly_the_sitl_model(scenario, city, obstruction):
    # The loiter planner ramps to +omega_max and holds: after the lag has settled, each
    # UAV flies a counter-clockwise circle of radius v / omega_max = 100 m at its start
    # altitude, the bank command decoded by the autopilot as the SITL decodes it.
    r = run_fast(scenario, 30.0, planner="loiter", city=city, obstruction=obstruction)
    v, w = scenario.fleet.speed_m_s, scenario.fleet.max_turn_rate_rad_s
    for k, u in enumerate(scenario.uavs):
        p = np.array([rec.uav_pos_m[k] for rec in r.records])
        step = np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1)
        assert step.max() <= v * 0.5 + 1e-6  # a chord is never longer than the arc
        np.testing.assert_allclose(p[:, 2], u.position_m[2], atol=0.05)
        late = p[20:, :2]  # t >= 10 s
        # Least-squares circle: x^2 + y^2 = 2 a x + 2 b y + c.
        A = np.column_stack([2 * late, np.ones(len(late))])
        (a, b, c), *_ = np.linalg.lstsq(A, (late ** 2).sum(axis=1), rcond=None)
        radius = math.sqrt(c + a * a + b * b)
        assert radius == pytest.approx(v / w, rel=0.01)
        rel = late - [a, b]
        turn = rel[:-1, 0] * rel[1:, 1] - rel[:-1, 1] * rel[1:, 0]  # z of the cross product
        assert (turn > 0).all()  # counter-clockwise


def test_aircraft_start_holds_the_uavs(scenario, city, obstruction):
    r = run_fast(scenario, 3.0, planner="none", aircraft_start_s={1: 1.2, 2: 0.0, 3: 2.1},
                 city=city, obstruction=obstruction)
    start = np.array([u.position_m for u in scenario.uavs])
    for rec in r.records:
        for k, boot in enumerate((1.2, 0.0, 2.1)):
            moved = not np.allclose(rec.uav_pos_m[k], start[k])
            assert moved == (rec.t_s > boot), (rec.t_s, k)
    assert r.command_arrivals_s[1].min() > 1.2 and r.command_arrivals_s[3].min() > 2.1
    assert r.extras["aircraft_start_s"] == {"1": 1.2, "2": 0.0, "3": 2.1}
    with pytest.raises(ProtocolError, match="aircraft_start_s"):
        run_fast(scenario, 1.0, aircraft_start_s=-1.0, city=city, obstruction=obstruction)
    with pytest.raises(ProtocolError, match="no start time"):
        run_fast(scenario, 1.0, aircraft_start_s={1: 0.0}, city=city, obstruction=obstruction)


@settings(max_examples=50, deadline=None)
@given(boot=st.floats(0.0, 3.0), delay=st.floats(0.0, 1.4))
def test_replayed_start_keeps_the_delay_to_the_first_command(boot, delay):
    period = 0.5
    run = {"control_period_s": period, "aircraft_start_s": {"1": boot},
           "uavs": [{"id": 1, "first_command_s": boot + delay}]}
    a = replay_aircraft_starts(run)[1]
    assert a >= 0.0
    first_tick = math.ceil(a / period - 1e-9) * period
    assert first_tick - a == pytest.approx(delay % period, abs=1e-9)
    assert abs(a - boot) <= period / 2 + 1e-9 or a <= period  # moved past mission time 0


def test_overrides(scenario):
    s = apply_overrides(scenario, metric="wcc", horizon_s=10, speed_m_s=15.0,
                        max_turn_rate_rad_s=0.3, n_uavs=2)
    assert s.planner.metric == "wcc"
    assert s.planner.horizon_steps_s == HORIZON_PRESETS_S[10]
    assert (s.fleet.speed_m_s, s.fleet.max_turn_rate_rad_s) == (15.0, 0.3)
    assert [u.id for u in s.uavs] == [1, 2]
    assert apply_overrides(scenario) == scenario
    for kwargs, flag in (({"metric": "best"}, "--metric"), ({"horizon_s": 7}, "--horizon"),
                         ({"speed_m_s": -1.0}, "--speed"),
                         ({"max_turn_rate_rad_s": 0.0}, "--max-turn-rate"),
                         ({"n_uavs": 4}, "--uavs")):
        with pytest.raises(ProtocolError) as exc:
            apply_overrides(scenario, **kwargs)
        assert exc.value.path == flag


def test_bad_arguments(scenario):
    with pytest.raises(ProtocolError, match="--duration"):
        run_fast(scenario, 0.0)
    with pytest.raises(ProtocolError, match="--planner"):
        run_fast(scenario, 1.0, planner="magic")


def test_outputs(ga_mission, city, tmp_path):
    summ = write_outputs(ga_mission, tmp_path, city)
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk == json.loads(json.dumps(summ))
    assert on_disk["mode"] == "fast" and on_disk["duration_s"] == 8.0
    assert [u["id"] for u in on_disk["uavs"]] == [1, 2, 3]
    assert all(u["commands_sent"] == 15 for u in on_disk["uavs"])
    assert sorted(on_disk["diagnostics"]) == ["1", "2", "3"]
    for uid, d in on_disk["diagnostics"].items():
        assert d == ga_mission.diagnostics[int(uid)].to_json()
        assert d["peers_seen"] == sorted({1, 2, 3} - {int(uid)}) and d["final"] is True
        assert d["link_changes"][0][0] == 0.0  # mission time of the first report
    means = ga_mission.means()
    assert on_disk["mean_mgmc_with_uavs"] == pytest.approx(means["mean_mgmc_with_uavs"])
    assert on_disk["mean_weak_links_ground_only"] == \
        pytest.approx(np.mean([r.ground_only.weak_links for r in ga_mission.records]))
    rows = (tmp_path / "timeseries.csv").read_text().splitlines()
    assert len(rows) == 17
    header = rows[0].split(",")
    first = dict(zip(header, rows[1].split(","), strict=True))
    assert float(first["mgmc_ground_only"]) == pytest.approx(
        ga_mission.records[0].ground_only.mgmc, rel=1e-5)
    assert float(first["uav2_x_m"]) == pytest.approx(ga_mission.scenario.uavs[1].position_m[0],
                                                     rel=1e-5)
    for name in ("map.png", "metrics.png"):
        assert (tmp_path / name).read_bytes().startswith(PNG)
    assert summary(ga_mission)["periods"] == 16


def test_cli(tmp_path):
    out = tmp_path / "fast"
    proc = subprocess.run([RELAY_SIM, "fast", "--duration", "3", "--seed", "1", "--planner",
                           "random", "--horizon", "15", "--out", str(out)],
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr
    s = json.loads((out / "summary.json").read_text())
    assert (s["planner"], s["seed"], s["periods"]) == ("random", 1, 6)
    assert s["horizon_steps_s"] == list(HORIZON_PRESETS_S[15])
    assert (out / "map.png").exists() and (out / "metrics.png").exists()
    assert str(out.resolve()) in proc.stderr
    bad = subprocess.run([RELAY_SIM, "fast", "--uavs", "9", "--out", str(tmp_path / "b")],
                         capture_output=True, text=True, timeout=240)
    assert bad.returncode == 2 and "--uavs" in bad.stderr
    assert bad.stderr.count("\n") == 1
    bad = subprocess.run([RELAY_SIM, "fast", "--plan-threads", "0", "--out", str(tmp_path / "c")],
                         capture_output=True, text=True, timeout=240)
    assert bad.returncode == 2 and "--plan-threads" in bad.stderr
    (tmp_path / "a-file").write_text("")
    bad = subprocess.run([RELAY_SIM, "fast", "--out", str(tmp_path / "a-file" / "x")],
                         capture_output=True, text=True, timeout=240)
    assert bad.returncode == 2 and "--out" in bad.stderr and "is not a folder" in bad.stderr
    assert bad.stderr.count("\n") == 1


def test_cli_in_process_leaves_the_collector_running(tmp_path):
    """`relay-sim fast` pauses the garbage collector while it loads and freezes what it
    loaded at the first period; called in a process that goes on (argv given), it leaves
    the collector running, after a mission and after a refused flag alike, and freezes
    nothing more on its way out."""
    import gc

    from sitl_sim.harness.cli import main

    assert gc.isenabled()
    code = main(["fast", "--duration", "1", "--planner", "random", "--no-plots", "--quiet",
                 "--plan-threads", "1", "--out", str(tmp_path / "ok")])
    assert code == 0 and gc.isenabled()
    assert json.loads((tmp_path / "ok" / "summary.json").read_text())["periods"] == 2
    frozen = gc.get_freeze_count()
    assert frozen > 0  # what the mission's setup loaded
    assert main(["fast", "--plan-threads", "0", "--out", str(tmp_path / "bad")]) == 2
    assert gc.isenabled() and gc.get_freeze_count() == frozen
    gc.unfreeze()


def test_message_loss_needs_the_plans_inline(scenario):
    # FaultPlan draws its losses in delivery order, which a plan pool changes.
    from sitl_sim.harness.fast_time import FastWorld
    from sitl_sim.harness.fault_plan import FaultPlan

    with pytest.raises(ProtocolError, match="inline"):
        FastWorld(scenario, plan_threads=2, faults=FaultPlan(loss_prob=0.1, loss_seed=1))


def test_cli_refuses_bad_plan_runners(tmp_path, capsys):
    from sitl_sim.harness.cli import main

    for argv, flag in ((["--plan-processes", "-1"], "--plan-processes"),
                       (["--plan-threads", "0"], "--plan-threads"),
                       (["--plan-processes", "1", "--plan-threads", "2"], "not both")):
        assert main(["fast", *argv, "--out", str(tmp_path / "x")]) == 2
        err = capsys.readouterr().err
        assert flag in err and err.count("\n") == 1, err
