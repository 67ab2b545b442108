"""`relay-sim place`: the JSON contract as a real subprocess, the options, exit code 2."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.comms.network import evaluate_network
from protocol.params import RadioParams
from protocol.scenario import load_scenario
from sitl_sim.harness.cli import build_parser, main
from tests.companion.test_network import BoxObstruction

RELAY_SIM = str(Path(sys.executable).parent / "relay-sim")
RADIO = RadioParams()
QUICK = ["--method", "pso-paper", "--particles", "12", "--iterations", "15"]
QUICK_MULTISTART = ["--particles", "12", "--evaluations", "3000"]

BOXES = [[-20, -40, 0, 20, 40, 45], [60, -10, 0, 90, 30, 25]]
UAVS = [{"id": 7, "position_m": [-100, 150, 100], "heading_rad": 1.57},
        {"id": 3, "position_m": [100, -150, 80]}]
GROUND = [{"id": "g-b", "position_m": [-200, 0, 1.5]},
          {"id": "g-a", "position_m": [200, 0, 1.5]},
          {"id": "g-c", "position_m": [0, 300, 1.5]},
          {"id": "g-d", "position_m": [0, -300, 1.5]}]
W_D = 2.0
# Horizontal extent of ground, UAVs and buildings: x [-200, 200], y [-300, 300].
BOX_LOWER = [-300.0, -400.0, RADIO.min_uav_altitude_m]
BOX_UPPER = [300.0, 400.0, 300.0]

CUBE_OBJ = """\
v 0 0 0
v 10 0 0
v 10 10 0
v 0 10 0
v 0 0 10
v 10 0 10
v 10 10 10
v 0 10 10
f 1 3 2
f 1 4 3
f 5 6 7
f 5 7 8
f 1 2 6
f 1 6 5
f 2 3 7
f 2 7 6
f 3 4 8
f 3 8 7
f 4 1 5
f 4 5 8
"""  # a closed 10 m cube, outward wound


def scenario(**extra):
    base = {
        "version": 1,
        "name": "two-blocks",
        "origin": {"lat_deg": 52.0116, "lon_deg": 4.3571, "alt_m": 0.0},
        "desired_weight": W_D,
        "buildings": [{"box": b} for b in BOXES],
        "ground": [dict(g) for g in GROUND],
        "uavs": [dict(u) for u in UAVS],
    }
    base.update(extra)
    return base


def write(path, obj):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(obj))
    return path


def relay_sim(*args):
    return subprocess.run([RELAY_SIM, "place", *map(str, args)], capture_output=True,
                          text=True, timeout=240)


def network(uav_pos, beta=None):
    pos = np.array(list(uav_pos) + [g["position_m"] for g in GROUND], dtype=float)
    is_uav = np.arange(len(pos)) < len(uav_pos)
    return evaluate_network(pos, is_uav, RADIO, BoxObstruction(BOXES), W_D, beta=beta)


def run_main(capsys, *args):
    code = main(["place", *map(str, args)])
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize("metric", ["gmc", "wcc", "mgmc"])
def test_json_contract(tmp_path, metric):
    proc = relay_sim(write(tmp_path / "s.json", scenario()), "--metric", metric, "--json",
                     "--seed", 4, *QUICK)
    assert proc.returncode == 0, proc.stderr
    assert "pso-paper" not in proc.stderr  # no progress bar with --json
    out = json.loads(proc.stdout)  # exactly one JSON object on stdout
    assert {"uavs", "before", "after"} <= set(out)
    assert [u["id"] for u in out["uavs"]] == [7, 3]
    assert all(set(u) == {"id", "position_m"} for u in out["uavs"])
    placed = np.array([u["position_m"] for u in out["uavs"]])
    assert placed.shape == (2, 3)
    assert np.all((placed >= BOX_LOWER) & (placed <= BOX_UPPER))
    assert out["search_box_m"] == {"lower_m": BOX_LOWER, "upper_m": BOX_UPPER}

    before = network([u["position_m"] for u in UAVS])
    for key in ("before", "after"):
        assert set(out[key]) == {"gmc", "wcc", "mgmc", "beta"}
        assert isinstance(out[key]["beta"], int)
    for key in ("gmc", "wcc", "mgmc"):
        assert out["before"][key] == pytest.approx(getattr(before, key), rel=1e-9)
    assert out["before"]["beta"] == before.beta == out["mgmc_beta"]
    # "after": the network at the placed positions, J_mGMC at the initial beta.
    after = network(placed, beta=before.beta)
    for key in ("gmc", "wcc", "mgmc"):
        assert out["after"][key] == pytest.approx(getattr(after, key), rel=1e-9)
    assert out["after"]["beta"] == after.beta
    # The given positions are inside the box and seed the swarm: never worse.
    assert out["after"][metric] <= out["before"][metric] * (1 + 1e-12)
    assert out["metric"] == metric and out["seed"] == 4
    assert out["method"] == "pso-paper" and out["evaluations"] == 12 * 16
    assert out["search"] == {"particles": 12, "iterations": 15, "evaluations": 12 * 16,
                             "wall_time_s": out["search"]["wall_time_s"],
                             "stop_reason": "iterations", "r1_on_inertia": True}


def test_the_default_method_is_multistart_and_reports_its_evaluations(tmp_path):
    proc = relay_sim(write(tmp_path / "s.json", scenario()), "--metric", "gmc", "--json",
                     *QUICK_MULTISTART)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["method"] == "multistart"
    search = out["search"]
    assert search["evaluation_budget"] == 3000 and search["particles"] == 12
    assert out["evaluations"] == search["evaluations"] and 1000 < search["evaluations"] <= 3000
    assert search["swarms"] >= 1 and search["stop_reason"] == "evaluations"
    assert out["after"]["gmc"] <= out["before"]["gmc"] * (1 + 1e-12)
    human = relay_sim(write(tmp_path / "s.json", scenario()), "--metric", "gmc",
                      *QUICK_MULTISTART)
    assert human.returncode == 0, human.stderr
    assert "method multistart:" in human.stdout and "evaluations" in human.stdout


def test_help_documents_the_methods():
    proc = subprocess.run([RELAY_SIM, "place", "--help"], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0
    for text in ("--method", "multistart", "pso-paper", "Eq. 17", "--evaluations"):
        assert text in proc.stdout, text


def test_human_report_and_progress_bar(tmp_path):
    proc = relay_sim(write(tmp_path / "s.json", scenario()), "--metric", "wcc", *QUICK)
    assert proc.returncode == 0, proc.stderr
    for needle in ("two-blocks", "placed UAVs", "uav   7", "uav   3", "before", "after",
                   "J_GMC", "J_WCC", "J_mGMC", "beta"):
        assert needle in proc.stdout
    assert "pso-paper J_wcc" in proc.stderr  # the tqdm bar
    assert "method pso-paper: one swarm, 15 iterations" in proc.stdout


def test_same_seed_same_placement(tmp_path, capsys):
    path = write(tmp_path / "s.json", scenario())
    runs = [run_main(capsys, path, "--metric", "mgmc", "--json", "--seed", s, *QUICK)
            for s in (11, 11, 12)]
    assert [r[0] for r in runs] == [0, 0, 0]
    a, b, c = (json.loads(r[1]) for r in runs)
    assert a["uavs"] == b["uavs"] and a["after"] == b["after"]
    assert a["uavs"] != c["uavs"]


def test_uavs_option_and_output_file(tmp_path, capsys):
    path = write(tmp_path / "s.json", scenario())
    out_file = tmp_path / "placed.json"
    code, out, _ = run_main(capsys, path, "--metric", "gmc", "--json", "--uavs", 3,
                            "-o", out_file, *QUICK)
    assert code == 0
    res = json.loads(out)
    assert [u["id"] for u in res["uavs"]] == [7, 3, 1]  # kept ids, then the lowest free one
    placed = load_scenario(out_file)
    assert [u.id for u in placed.uavs] == [7, 3, 1]
    for spec, u in zip(placed.uavs, res["uavs"], strict=True):
        assert list(spec.position_m) == u["position_m"]
    assert [u.heading_rad for u in placed.uavs] == [1.57, 0.0, 0.0]
    original = load_scenario(path)
    assert placed.ground == original.ground and placed.buildings == original.buildings
    assert placed.desired_weight == W_D and placed.radio == original.radio
    # "before" is still the scenario's given network, with its two UAVs.
    assert res["before"]["gmc"] == pytest.approx(network([u["position_m"] for u in UAVS]).gmc,
                                                 rel=1e-9)

    code, out, _ = run_main(capsys, path, "--metric", "gmc", "--json", "--uavs", 1, *QUICK)
    assert code == 0 and [u["id"] for u in json.loads(out)["uavs"]] == [7]


def test_scenario_without_uavs(tmp_path, capsys):
    path = write(tmp_path / "s.json", scenario(uavs=[]))
    code, _, err = run_main(capsys, path, "--metric", "gmc", *QUICK)
    assert code == 2 and "--uavs" in err
    code, out, _ = run_main(capsys, path, "--metric", "mgmc", "--json", "--uavs", 2, *QUICK)
    assert code == 0
    res = json.loads(out)
    assert [u["id"] for u in res["uavs"]] == [1, 2]
    ground_only = network([])
    assert res["before"]["beta"] == ground_only.beta == res["mgmc_beta"]
    assert res["before"]["gmc"] == pytest.approx(ground_only.gmc, rel=1e-9)
    assert res["after"]["mgmc"] < res["before"]["mgmc"]


def test_output_rebases_relative_building_files(tmp_path, capsys):
    src = tmp_path / "in" / "s.json"
    (tmp_path / "in").mkdir()
    (tmp_path / "in" / "cube.obj").write_text(CUBE_OBJ)
    write(src, scenario(buildings=[{"box": BOXES[0]}, {"mesh": "cube.obj"}]))
    out_file = tmp_path / "elsewhere" / "deep" / "placed.json"
    out_file.parent.mkdir(parents=True)
    code, _, err = run_main(capsys, src, "--metric", "wcc", "-o", out_file, *QUICK)
    assert code == 0, err
    text = json.loads(out_file.read_text())
    assert text["buildings"][1]["mesh"] == "../../in/cube.obj"
    from protocol.buildings import load_city

    assert len(load_city(load_scenario(out_file)).meshes) == 1


def _missing_origin(d):
    d.pop("origin")


def _no_ground(d):
    d["ground"] = []


@pytest.mark.parametrize(
    "args, mutate, where",
    [
        (["--metric", "best"], None, "--metric"),
        (["--metric", "gmc", "--particles", "1"], None, "--particles"),
        (["--metric", "gmc", "--method", "pso-paper", "--iterations", "0"], None,
         "--iterations"),
        (["--metric", "gmc", "--iterations", "10"], None, "--iterations"),
        (["--metric", "gmc", "--method", "pso-paper", "--evaluations", "500"], None,
         "--evaluations"),
        (["--metric", "gmc", "--evaluations", "5"], None, "--evaluations"),
        (["--metric", "gmc", "--method", "grid"], None, "--method"),
        (["--metric", "gmc", "--uavs", "0"], None, "--uavs"),
        (["--metric", "gmc", "--seed", "-1"], None, "--seed"),
        (["--metric", "gmc", "--max-altitude-m", "20"], None, "--max-altitude-m"),
        (["--metric", "gmc", "--margin-m", "-5"], None, "--margin-m"),
        (["--metric", "gmc"], _missing_origin, "origin"),
        (["--metric", "gmc"], _no_ground, "ground"),
    ],
)
def test_bad_input_exits_2_with_one_line(tmp_path, args, mutate, where):
    d = scenario()
    if mutate:
        mutate(d)
    proc = relay_sim(write(tmp_path / "s.json", d), "--json", *args)
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert lines[0].startswith("relay-sim place: error:")
    assert where in lines[0]
    assert proc.stdout == ""


def test_unreadable_scenario_exits_2(tmp_path):
    proc = relay_sim(tmp_path / "nope.json", "--metric", "gmc")
    assert proc.returncode == 2 and "nope.json" in proc.stderr
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    proc = relay_sim(bad, "--metric", "gmc")
    assert proc.returncode == 2 and "invalid JSON" in proc.stderr
    assert "Traceback" not in proc.stderr


def test_parser_defaults():
    args = build_parser().parse_args(["place"])
    assert args.metric is None and args.seed == 1 and not args.json
    assert args.margin_m == 100.0 and args.max_altitude_m == 300.0


@pytest.mark.parametrize("flag, seeded", [([], True), (["--random-start"], False)])
def test_random_start_flag_reaches_the_placement(tmp_path, capsys, monkeypatch, flag, seeded):
    import companion.placement.static

    calls = []
    real = companion.placement.static.place_relays

    def spy(*args, **kwargs):
        calls.append(kwargs)
        return real(*args, **kwargs)

    monkeypatch.setattr(companion.placement.static, "place_relays", spy)
    path = write(tmp_path / "s.json", scenario())
    code, _, _ = run_main(capsys, path, "--metric", "gmc", "--json", *QUICK, *flag)
    assert code == 0 and len(calls) == 1
    assert calls[0]["seed_initial"] is seeded
    np.testing.assert_array_equal(calls[0]["initial_uav_m"], [u["position_m"] for u in UAVS])
