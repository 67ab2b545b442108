"""`relay-sim evaluate` as a real subprocess: the JSON contract and exit code 2 on bad input."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from companion.comms.network import evaluate_network
from protocol.params import RadioParams
from sitl_sim.harness.cli import build_parser
from sitl_sim.scenarios import DEFAULT_SCENARIO
from tests.companion.test_network import BoxObstruction

RELAY_SIM = str(Path(sys.executable).parent / "relay-sim")

BOXES = [[-20, -40, 0, 20, 40, 45], [60, -10, 0, 90, 30, 25]]
# Four ground vehicles 360 m apart (W_t about 4.7 > W_d = 2) with a building across
# the middle; each UAV sits between two of them.
UAVS = [{"id": 7, "position_m": [-100, 150, 100], "heading_rad": 1.57},
        {"id": 3, "position_m": [100, -150, 80]}]
GROUND = [{"id": "g-b", "position_m": [-200, 0, 1.5]},
          {"id": "g-a", "position_m": [200, 0, 1.5]},
          {"id": "g-c", "position_m": [0, 300, 1.5]},
          {"id": "g-d", "position_m": [0, -300, 1.5]}]


def scenario(**extra):
    base = {
        "version": 1,
        "name": "two-blocks",
        "origin": {"lat_deg": 52.0116, "lon_deg": 4.3571, "alt_m": 0.0},
        "desired_weight": 2.0,
        "buildings": [{"box": b} for b in BOXES],
        "ground": [dict(g) for g in GROUND],
        "uavs": [dict(u) for u in UAVS],
    }
    base.update(extra)
    return base


def write(tmp_path, obj, name="scenario.json"):
    path = tmp_path / name
    path.write_text(json.dumps(obj))
    return path


def relay_sim(*args):
    return subprocess.run([RELAY_SIM, "evaluate", *map(str, args)], capture_output=True,
                          text=True, timeout=240)


def is_spanning_tree(edges, n):
    seen = {0} if n else set()
    edges = [tuple(e) for e in edges]
    grew = True
    while grew:
        grew = False
        for i, j in edges:
            if (i in seen) != (j in seen):
                seen |= {i, j}
                grew = True
    return len(edges) == max(n - 1, 0) and len(seen) == n


def reference(pos, is_uav, w_d):
    return evaluate_network(np.array(pos, float), np.array(is_uav), RadioParams(),
                            BoxObstruction(BOXES), w_d)


def test_json_contract(tmp_path):
    proc = relay_sim(write(tmp_path, scenario()), "--json")
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)  # exactly one JSON object on stdout
    assert set(out) == {"nodes", "weights", "inside_m", "tree_edges", "gmc", "wcc", "mgmc",
                        "beta", "ground_only"}
    assert out["nodes"] == [7, 3, "g-b", "g-a", "g-c", "g-d"]  # UAVs first, file order
    n = 6
    w = np.array(out["weights"])
    assert w.shape == (n, n) and np.all(np.diag(w) == 0)
    assert all(i < j for i, j in out["tree_edges"]) and is_spanning_tree(out["tree_edges"], n)

    pos = [u["position_m"] for u in UAVS] + [g["position_m"] for g in GROUND]
    ref = reference(pos, [True, True, False, False, False, False], 2.0)
    np.testing.assert_allclose(w, ref.weights, rtol=1e-9, atol=1e-9)
    assert sorted(map(tuple, out["tree_edges"])) == sorted(map(tuple, ref.tree_edges.tolist()))
    tree_w = np.array([w[i, j] for i, j in out["tree_edges"]])
    assert out["gmc"] == pytest.approx(2 * tree_w.sum(), rel=1e-9)  # Eq. 9
    assert out["wcc"] == pytest.approx(tree_w.max(), rel=1e-9)  # Eq. 11
    assert out["beta"] == 2 * int(np.sum(tree_w > 2.0)) == ref.beta  # Eq. 14
    assert out["mgmc"] == pytest.approx(ref.mgmc, rel=1e-9)  # Eq. 16
    assert isinstance(out["beta"], int)

    g = out["ground_only"]
    assert set(g) == {"nodes", "tree_edges", "gmc", "wcc", "mgmc", "beta"}
    assert g["nodes"] == ["g-b", "g-a", "g-c", "g-d"]
    assert is_spanning_tree(g["tree_edges"], 4)
    ref_g = reference([gg["position_m"] for gg in GROUND], [False] * 4, 2.0)
    assert sorted(map(tuple, g["tree_edges"])) == sorted(map(tuple, ref_g.tree_edges.tolist()))
    for key in ("gmc", "wcc", "mgmc"):
        assert g[key] == pytest.approx(getattr(ref_g, key), rel=1e-9)
    assert g["beta"] == ref_g.beta
    # The relays help: fewer weak links and a better worst link than the ground alone.
    assert out["beta"] < g["beta"] and out["wcc"] < g["wcc"]


def test_human_report(tmp_path):
    proc = relay_sim(write(tmp_path, scenario()))
    assert proc.returncode == 0, proc.stderr
    text = proc.stdout
    for needle in ("two-blocks", "uav 7", "uav 3", "g-d", "minimum spanning tree",
                   "J_GMC", "J_WCC", "beta", "J_mGMC", "ground nodes alone"):
        assert needle in text


def test_default_scenario_is_the_builtin_one():
    args = build_parser().parse_args(["evaluate"])
    assert args.scenario == str(DEFAULT_SCENARIO)
    proc = relay_sim("--json")
    if DEFAULT_SCENARIO.exists():
        assert proc.returncode == 0, proc.stderr
        assert "weights" in json.loads(proc.stdout)
    else:
        assert proc.returncode == 2 and "default.json" in proc.stderr


OPEN_BOX_OBJ = """\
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
f 1 2 6
f 1 6 5
f 2 3 7
f 2 7 6
f 3 4 8
f 3 8 7
f 4 1 5
f 4 5 8
"""  # a cube without its lid: two faces missing, not watertight


def _missing_origin(d):
    d.pop("origin")


def _wrong_type(d):
    d["origin"]["lat_deg"] = "north"


def _wrong_type_position(d):
    d["uavs"][0]["position_m"] = "high"


def _box_max_below_min(d):
    d["buildings"][0]["box"] = [20, -40, 0, -20, 40, 45]


def _bowtie(d):
    d["buildings"].append({"footprint": [[0, 0], [10, 10], [10, 0], [0, 10]],
                           "height_m": 10})


def _negative_height(d):
    d["buildings"].append({"footprint": [[0, 0], [10, 0], [10, 10]], "height_m": -3})


def _open_mesh(d):
    d["buildings"].append({"mesh": "open_box.obj"})


def _unknown_field(d):
    d["radio"] = {"tx_pwr": 1.0}


@pytest.mark.parametrize(
    "mutate, where",
    [
        (_missing_origin, "origin"),
        (_wrong_type, "origin.lat_deg"),
        (_wrong_type_position, "uavs[0].position_m"),
        (_box_max_below_min, "buildings[0].box"),
        (_bowtie, "buildings[2].footprint"),
        (_negative_height, "buildings[2].height_m"),
        (_open_mesh, "buildings[2]"),
        (_unknown_field, "radio.tx_pwr"),
    ],
)
def test_malformed_scenario_exits_2_with_one_line(tmp_path, mutate, where):
    (tmp_path / "open_box.obj").write_text(OPEN_BOX_OBJ)
    d = scenario()
    mutate(d)
    proc = relay_sim(write(tmp_path, d), "--json")
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in proc.stderr, proc.stderr
    assert lines[0].startswith("relay-sim evaluate: error:")
    assert where in lines[0]
    assert proc.stdout == ""


def test_unreadable_files_exit_2(tmp_path):
    proc = relay_sim(tmp_path / "nope.json")
    assert proc.returncode == 2 and "nope.json" in proc.stderr
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    proc = relay_sim(bad)
    assert proc.returncode == 2 and "invalid JSON" in proc.stderr
    assert "Traceback" not in proc.stderr
