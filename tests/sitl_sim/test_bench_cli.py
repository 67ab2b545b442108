"""`relay-sim bench` prints the documented JSON keys with finite, positive figures.

Speed targets are measured by the benchmark itself (medians over repeats); this test
checks the contract only, never a timing.
"""

import json
import math
import subprocess
import sys
from pathlib import Path

RELAY_SIM = str(Path(sys.executable).with_name("relay-sim"))


def _bench(suite: str) -> dict:
    out = subprocess.run(
        [RELAY_SIM, "bench", suite, "--json", "--repeats", "1"],
        capture_output=True, text=True, timeout=240, check=True,
    )
    return json.loads(out.stdout)


def _positive(x) -> bool:
    return isinstance(x, float) and math.isfinite(x) and x > 0


def test_bench_comms_keys():
    r = _bench("comms")
    assert _positive(r["segment_box_tests_per_s"])
    assert _positive(r["city3000_118k_segments_ms"])
    assert set(r["tree_us_per_graph"]) == {"15", "50", "100"}
    assert all(_positive(v) for v in r["tree_us_per_graph"].values())


def test_bench_planner_keys():
    r = _bench("planner")
    for planner in ("ga_ms", "exhaustive_ms"):
        assert set(r[planner]) == {"paper", "paper_no_buildings", "paper_airspace", "city"}
        assert all(_positive(v) for v in r[planner].values())


def test_bench_input_keys():
    r = _bench("input")
    for key in ("fixes_per_s", "decode_us_per_fix", "tracker_us_per_fix"):
        assert _positive(r[key]), (key, r)


def test_bench_rejects_bad_repeats():
    out = subprocess.run([RELAY_SIM, "bench", "comms", "--repeats", "0"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "--repeats" in out.stderr


def test_every_comms_figure_times_a_production_function_by_identity():
    import inspect

    import companion.comms.metrics
    import companion.comms.obstruction
    from sitl_sim.harness.bench import cmd as bench
    from sitl_sim.harness.bench import geometry as bench_geometry
    from sitl_sim.harness.bench import network as bench_network

    production = {"segment_box_tests_per_s": companion.comms.obstruction.Obstruction.lengths_m,
                  "city3000_118k_segments_ms": companion.comms.obstruction.Obstruction.lengths_m,
                  "tree_us_per_graph": companion.comms.metrics.tree_metrics}
    timed = bench.comms_callables()
    assert set(timed) == set(production)
    for key, fn in timed.items():
        assert fn is production[key], key
    # The bench functions' own defaults are the same objects.
    defaults = {
        "segment_box_tests_per_s": (bench_geometry.bench_segment_box_tests_per_s, "lengths"),
        "city3000_118k_segments_ms": (bench_geometry.bench_city3000_118k_segments_ms,
                                      "lengths"),
        "tree_us_per_graph": (bench_network.bench_tree_us_per_graph, "kernel"),
    }
    for key, (fn, arg) in defaults.items():
        assert inspect.signature(fn).parameters[arg].default is production[key], key


def test_the_comms_benches_time_the_callable_they_are_given():
    """What a bench times is the callable handed to it: it is called, on the city."""
    from companion.comms.obstruction import Obstruction
    from sitl_sim.harness.bench import geometry as bench_geometry
    from sitl_sim.harness.bench import network as bench_network

    calls = []

    def spy(obstruction, a, b):
        calls.append(len(a))
        return Obstruction.lengths_m(obstruction, a, b)

    rate = bench_geometry.bench_segment_box_tests_per_s(repeats=2, n_segments=500,
                                                        n_boxes=200, lengths=spy)
    assert calls == [500, 500, 500] and _positive(rate)  # warm-up + 2 repeats

    seen = []

    def kernel(w, w_d):
        seen.append(w.shape)
        from companion.comms.metrics import tree_metrics
        return tree_metrics(w, w_d)

    out = bench_network.bench_tree_us_per_graph(sizes=(15,), repeats=1, kernel=kernel)
    assert seen and all(s[1:] == (15, 15) for s in seen) and _positive(out["15"])


def test_the_planner_benches_time_the_production_build_and_plan():
    from companion.control.planners.exhaustive import ExhaustivePlanner
    from companion.control.planners.ga import GaPlanner
    from companion.control.planning import build_problem
    from sitl_sim.harness.bench import cmd as bench

    timed = bench.planner_callables()
    assert timed["ga_ms"][0] is build_problem and timed["ga_ms"][1] is GaPlanner.plan
    assert timed["exhaustive_ms"][0] is build_problem
    assert timed["exhaustive_ms"][1] is ExhaustivePlanner.plan


def test_the_pruning_table_times_every_mode_and_restores_the_threshold():
    import companion.control.nmpc_cost as nmpc_cost
    from sitl_sim.harness.bench.pruning import MODES, markdown, prune_from, pruning_table

    before = nmpc_cost._PRUNE_MIN_WORK
    with prune_from(7):
        assert nmpc_cost._PRUNE_MIN_WORK == 7
    assert nmpc_cost._PRUNE_MIN_WORK == before
    table = pruning_table(counts=(5, 30), settings=("0 buildings",), seeds=(0,), repeats=1)
    assert set(table) == {"0 buildings"} and set(table["0 buildings"]) == {5, 30}
    for k, cell in table["0 buildings"].items():
        assert set(cell) == {*MODES, "old"} and all(_positive(v) for v in cell.values())
        # "old" (prune from 24 fixed nodes) is derived from the measured modes.
        assert cell["old"] == cell["never" if k < 24 else "always"]
    assert markdown(table).count("\n") == 5  # title, blank, header, rule, two rows
    assert nmpc_cost._PRUNE_MIN_WORK == before


def test_bench_fast_keys_against_a_second_checkout():
    """Whole-process runs of `relay-sim fast`; --against times another checkout (here
    this one again) alternately."""
    from sitl_sim.harness.bench.fast import package_root

    out = subprocess.run(
        [RELAY_SIM, "bench", "fast", "--json", "--repeats", "1", "--duration", "2",
         "--no-plots", "--against", str(package_root())],
        capture_output=True, text=True, timeout=240, check=True)
    r = json.loads(out.stdout)
    for side in ("this", "against"):
        for key in ("wall_s_median", "wall_s_min", "wall_s_max", "loop_s_median",
                    "cpu_s_median"):
            assert _positive(r[f"{side}_{key}"]), (side, key, r)
        assert len(r[f"{side}_wall_s_runs"]) == 1
        assert r[f"{side}_loop_s_median"] < r[f"{side}_wall_s_median"]
    assert _positive(r["against_over_this"]) and _positive(r["this_real_time_factor"])
    assert _positive(r["against_over_this_cpu"])
    assert r["plots"] is False and r["duration_s"] == 2.0


def test_bench_fast_rejects_a_folder_without_the_package(tmp_path):
    out = subprocess.run([RELAY_SIM, "bench", "fast", "--against", str(tmp_path)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2
    assert "--against" in out.stderr and len(out.stderr.strip().splitlines()) == 1
