"""`relay-sim experiment`: statistics, writers, mission specs and every experiment at CI size.

The whole reduced set runs once (module fixture, one process) and each experiment's
outputs are checked: runs.csv with data, PNG figures, claim.md with a well-formed claim
table, and RESULTS.md linking them all. Statistics are checked against scipy and by
property tests; the mission driver by invariants that must hold whatever the planner
does (faults change nothing before they start; the ground-only network does not depend
on the fleet).
"""

from __future__ import annotations

import csv
import math
import re

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats as sps

from sitl_sim.harness.experiments import EXPERIMENTS, Context, Settings, run_experiments, static
from sitl_sim.harness.experiments.common import directional_verdict
from sitl_sim.harness.experiments.missions import MissionSpec, fly_mission, uniform_horizon_s
from sitl_sim.harness.experiments.report import (
    HOLDS_VALUES,
    Claim,
    ExperimentReport,
    Table,
    holds_cell,
    markdown_table,
    render_report,
    splice_results_md,
    write_csv,
    write_results_md,
)
from sitl_sim.harness.experiments.runner import run_seeds
from sitl_sim.harness.experiments.static import PlaceTask, desired_weight_for, run_place
from sitl_sim.harness.experiments.stats import (
    Power,
    fraction_lowest,
    is_monotone,
    paired_difference,
    summarize,
    t_interval,
)

finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
SAMPLE_SEARCH_CI = 20  # seeds S1 searches for its sample scene in the reduced run


# -- statistics ------------------------------------------------------------------------
def test_summary_matches_scipy():
    x = np.array([3.1, 2.7, 4.4, 3.9, 3.3, 5.0, 2.2])
    s = summarize(x, 0.95)
    lo, hi = sps.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=sps.sem(x))
    assert s.n == 7
    assert s.mean == pytest.approx(x.mean())
    assert s.std == pytest.approx(np.std(x, ddof=1))
    assert (s.ci_low, s.ci_high) == (pytest.approx(lo), pytest.approx(hi))
    assert t_interval(x, 0.9) == pytest.approx(sps.t.interval(0.9, 6, loc=x.mean(),
                                                              scale=sps.sem(x)))


@settings(deadline=None)
@given(st.lists(finite, min_size=2, max_size=40), st.floats(-1e3, 1e3))
def test_summary_properties(values, shift):
    s = summarize(values)
    assert s.ci_low <= s.mean + 1e-9 * max(1, abs(s.mean))
    assert s.mean <= s.ci_high + 1e-9 * max(1, abs(s.mean))
    wide, narrow = summarize(values, 0.99), summarize(values, 0.8)
    assert wide.half_width >= narrow.half_width - 1e-9 * max(1.0, wide.half_width)
    moved = summarize(np.asarray(values) + shift)
    assert moved.mean == pytest.approx(s.mean + shift, abs=1e-6)
    assert moved.std == pytest.approx(s.std, rel=1e-6, abs=1e-6)


def test_single_value_has_no_spread():
    s = summarize([4.0])
    assert s.mean == 4.0 and math.isnan(s.std) and math.isnan(s.ci_low)
    assert "n/a" in s.fmt()


@settings(deadline=None)
@given(st.lists(st.tuples(finite, finite), min_size=2, max_size=30))
def test_paired_difference_is_the_summary_of_differences(pairs):
    a, b = np.array(pairs).T
    d = paired_difference(a, b)
    ref = summarize(a - b)
    assert (d.mean, d.std) == (pytest.approx(ref.mean), pytest.approx(ref.std, nan_ok=True))


@pytest.mark.parametrize("bad, field", [
    (lambda: summarize([1.0, float("nan")]), "values"),
    (lambda: summarize([]), "values"),
    (lambda: summarize([1.0, 2.0], confidence=1.0), "confidence"),
    (lambda: paired_difference([1.0, 2.0], [1.0]), "b"),
    (lambda: fraction_lowest({"a": [1.0]}, "b"), "label"),
    (lambda: fraction_lowest({"a": [1.0, 2.0], "b": [1.0]}, "a"), "curves"),
])
def test_statistics_reject_bad_input(bad, field):
    with pytest.raises(ValueError, match=field):
        bad()


@settings(deadline=None)
@given(st.integers(1, 30).flatmap(lambda t: st.lists(
    st.lists(st.integers(0, 5).map(float), min_size=t, max_size=t), min_size=1, max_size=4)))
def test_fraction_lowest_brute_force(rows):
    curves = {f"c{i}": r for i, r in enumerate(rows)}
    steps = len(rows[0])
    expect = sum(all(rows[0][k] < r[k] for r in rows[1:]) for k in range(steps)) / steps
    assert fraction_lowest(curves, "c0") == pytest.approx(expect)


def test_monotone_and_verdicts():
    assert is_monotone([3, 2, 1], decreasing=True)
    assert not is_monotone([3, 3, 1], decreasing=True)
    assert is_monotone([1, 2, 5], decreasing=False)
    sig_pos = summarize([1.0, 1.1, 0.9, 1.2])
    noisy_pos = summarize([1.0, -0.8, 1.5, -0.5])
    assert directional_verdict(sig_pos, positive=True) == "yes"
    assert directional_verdict(noisy_pos, positive=True) == "partly"
    assert directional_verdict(sig_pos, positive=False) == "no"


# -- writers ---------------------------------------------------------------------------
def test_markdown_table_escapes_and_checks_width():
    md = markdown_table(("a", "b"), [("x|y", 1.5), ("line\nbreak", float("nan"))])
    lines = md.splitlines()
    assert lines[0] == "| a | b |" and lines[1] == "|---|---|"
    assert "x\\|y" in lines[2] and "n/a" in lines[3] and "line break" in lines[3]
    with pytest.raises(ValueError, match=r"rows\[0\]"):
        markdown_table(("a", "b"), [("only one",)])
    with pytest.raises(ValueError, match="header"):
        markdown_table((), [])


def test_csv_round_trip(tmp_path):
    path = write_csv(tmp_path / "sub" / "x.csv", ("seed", "value", "label"),
                     [(1, 0.123456789012, "a"), (2, 3.0, "b")])
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["seed", "value", "label"]
    assert float(rows[1][1]) == pytest.approx(0.123456789012, rel=1e-7)
    with pytest.raises(ValueError, match=r"rows\[0\]"):
        write_csv(tmp_path / "y.csv", ("a", "b"), [(1,)])


def test_claim_verdicts_are_checked():
    with pytest.raises(ValueError, match="holds"):
        Claim("X", "c", "p", "o", "maybe", "crit", power=Power(3))


def test_render_report_links_relative(tmp_path):
    out = tmp_path / "exp"
    fig = out / "f.png"
    fig.parent.mkdir()
    fig.write_bytes(b"")
    r = ExperimentReport("exp", "title", "Fig. 1", "relay-sim experiment exp", out,
                         setup=["one"], tables=[Table("cap", ("h",), (("v",),))],
                         claims=[Claim("E-1", "c", "p", "o", "yes", "crit",
                                       power=Power(30, "scenes"))], figures=[fig])
    assert "](f.png)" in render_report(r, out)
    assert "](exp/f.png)" in render_report(r, tmp_path)
    assert "| E-1 | c | p | o | **yes** (n = 30 scenes) | crit |  |" in render_report(r, out)


def _report(name: str, out, ours: str, holds: str = "yes") -> ExperimentReport:
    return ExperimentReport(name, f"title {name}", "Fig. 1", f"relay-sim experiment {name}",
                            out / name, setup=[f"set-up of {name}: {ours}"],
                            claims=[Claim(f"{name}-1", "c | with a pipe", "p", ours, holds,
                                          "crit", power=Power(2)),
                                    Claim(f"{name}-2", "c2", "p", ours, "no", "crit",
                                          power=Power(2))])


def test_splicing_replaces_one_experiment_and_keeps_the_others(tmp_path):
    path = tmp_path / "RESULTS.md"
    old = [_report(n, tmp_path, "old") for n in ("alpha", "beta", "gamma")]
    write_results_md(old, path, command="relay-sim experiment all", preamble=["pre"])
    before = path.read_text()
    splice_results_md([_report("beta", tmp_path, "new", "vacuous")], path,
                      command="relay-sim experiment beta")
    after = path.read_text()
    assert "set-up of beta: new" in after and "set-up of beta: old" not in after
    assert after.count("set-up of alpha: old") == 1 and after.count("set-up of gamma: old") == 1
    assert "| beta-1 | beta | c \\| with a pipe | new | **vacuous** (n = 2 scenarios) |" in after
    assert "| beta-2 | beta | c2 | new | **no** (n = 2 scenarios) |" in after
    assert "| alpha-1 | alpha | c \\| with a pipe | old | **yes** (n = 2 scenarios) |" in after
    # The summary keeps its order; the sections keep theirs.
    ids = re.findall(r"^\| (\w+-\d) \|", after, flags=re.M)
    assert ids[:6] == ["alpha-1", "alpha-2", "beta-1", "beta-2", "gamma-1", "gamma-2"]
    assert after.index("## alpha:") < after.index("## beta:") < after.index("## gamma:")
    assert "Regenerated since, experiment by experiment: `relay-sim experiment beta` (beta)." \
        in after
    # Splicing the old report back gives the old document plus the note.
    splice_results_md([old[1]], path, command="again")
    text = path.read_text()
    note = [line for line in text.splitlines() if line.startswith("Regenerated since")]
    assert note == ["Regenerated since, experiment by experiment: `relay-sim experiment beta` "
                    "(beta); `again` (beta)."]
    assert [line for line in text.splitlines() if not line.startswith("Regenerated")
            and line] == [line for line in before.splitlines() if line]


def test_a_three_way_tie_is_found_and_a_two_way_one_is_not():
    from sitl_sim.harness.experiments.static import _tied_metrics

    values = {"gmc": (28.0, 3.78, 17.7), "wcc": (42.2, 3.78, 20.3),
              "mgmc": (32.9, 3.78 * (1 + 1e-12), 15.8)}
    assert _tied_metrics(values) == ["wcc"]
    values["wcc"] = (42.2, 3.9, 15.8)
    assert _tied_metrics(values) == []


# -- seeds, specs, W_d -----------------------------------------------------------------
def test_settings_and_seeds(tmp_path):
    s = Settings(out_dir=tmp_path, seed=7, runs=None, reduced=True)
    assert run_seeds(s, full=10, reduced=2) == [7, 8]
    assert run_seeds(Settings(out_dir=tmp_path, seed=7, runs=3), 10, 2) == [7, 8, 9]
    for kwargs, field in (({"seed": -1}, "seed"), ({"runs": 0}, "runs"), ({"jobs": 0}, "jobs"),
                          ({"max_uavs": 9}, "max_uavs")):
        with pytest.raises(ValueError, match=field):
            Settings(out_dir=tmp_path, **kwargs)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0.0, 500.0), min_size=4, max_size=30, unique=True))
def test_desired_weight_gives_beta_six(edges):
    from companion.comms.metrics import weak_link_count

    w_d = desired_weight_for(np.array(edges))
    assert weak_link_count(np.array(edges), w_d) == 6  # Eq. 14


def test_desired_weight_rejects_ties_and_small_trees():
    with pytest.raises(ValueError, match="tie"):
        desired_weight_for(np.array([9.0, 8.0, 5.0, 5.0, 1.0]))
    with pytest.raises(ValueError, match="tree_weights"):
        desired_weight_for(np.array([9.0, 8.0, 5.0]))
    with pytest.raises(ValueError, match="beta"):
        desired_weight_for(np.array([9.0, 8.0, 5.0, 4.0]), beta=3)


def test_mission_spec_validation():
    assert sum(uniform_horizon_s(8)) == pytest.approx(20.0)
    assert uniform_horizon_s(7)[0] == 0.5
    # Equal specs are one cache key whatever the sequence type of the horizon.
    assert MissionSpec(1, 5.0, horizon_steps_s=[0.5, 4.5, 5, 5, 5]) == MissionSpec(1, 5.0)
    for kwargs, field in (({"duration_s": 0.0}, "duration_s"), ({"planner": "x"}, "planner"),
                          ({"loss_prob": 1.0}, "loss_prob"), ({"n_uavs": 0}, "n_uavs"),
                          ({"uav_lost_at_s": 9.0}, "uav_lost_at_s"),
                          ({"n_uavs": 1, "uav_lost_at_s": 1.0}, "uav_lost_at_s"),
                          ({"horizon_steps_s": ()}, "horizon_steps_s"),
                          ({"wind_enu_m_s": (1.0,)}, "wind_enu_m_s")):
        with pytest.raises(ValueError, match=field):
            MissionSpec(**({"seed": 1, "duration_s": 5.0} | kwargs))


# -- the mission driver ----------------------------------------------------------------
def test_faults_change_nothing_before_they_start():
    nominal = fly_mission(MissionSpec(3, 3.0))
    lost = fly_mission(MissionSpec(3, 3.0, uav_lost_at_s=1.5))
    k = 3  # periods at 0, 0.5, 1.0 s come before the loss
    assert np.array_equal(nominal.mgmc_with[:k], lost.mgmc_with[:k])
    assert np.array_equal(nominal.mgmc_ground, lost.mgmc_ground)
    assert lost.counters["uav_lost_at_period"] == k
    assert len(nominal.t_s) == 6 and np.allclose(np.diff(nominal.t_s), 0.5)


def test_ground_network_does_not_depend_on_the_fleet():
    one = fly_mission(MissionSpec(4, 2.0, n_uavs=1, planner="loiter"))
    two = fly_mission(MissionSpec(4, 2.0, n_uavs=2))
    assert np.array_equal(one.mgmc_ground, two.mgmc_ground)
    assert np.array_equal(one.weak_ground, two.weak_ground)


def test_message_loss_drops_the_requested_share():
    o = fly_mission(MissionSpec(5, 4.0, loss_prob=0.3))
    dropped, delivered = o.counters["fixes_dropped"], o.counters["fixes_delivered"]
    n = dropped + delivered
    # Binomial(n, 0.3): 5 standard deviations either side.
    assert abs(dropped - 0.3 * n) < 5 * math.sqrt(n * 0.3 * 0.7)
    assert o.counters["plans_dropped"] > 0


def test_results_do_not_depend_on_the_number_of_workers(tmp_path):
    tasks = [PlaceTask(0, n, "mgmc", 0, 20.0, 6, 8, 4) for n in (1, 2)]
    one = Context(Settings(out_dir=tmp_path, jobs=1, progress=False)).map(run_place, tasks, "x")
    with Context(Settings(out_dir=tmp_path, jobs=2, progress=False)) as ctx:
        two = ctx.map(run_place, tasks, "x")
        again = ctx.map(run_place, tasks, "x")  # on the workers the first map started
    for a, b in zip(two, again, strict=True):
        assert a.value == b.value and np.array_equal(a.uav_m, b.uav_m)
    for a, b in zip(one, two, strict=True):
        assert a.value == b.value and np.array_equal(a.uav_m, b.uav_m)


def test_cached_map_runs_each_item_once(tmp_path):
    ctx = Context(Settings(out_dir=tmp_path, jobs=1, progress=False))
    spec = MissionSpec(6, 1.0, planner="none")
    first = ctx.cached_map(fly_mission, [spec, spec], "x")
    again = ctx.cached_map(fly_mission, [MissionSpec(6, 1.0, planner="none")], "x")
    assert first[0] is first[1] is again[0]
    assert len(ctx.cache) == 1


def test_cached_groups_regroups_in_order_and_shares_the_cache(tmp_path):
    ctx = Context(Settings(out_dir=tmp_path, jobs=1, progress=False))
    a, b = MissionSpec(6, 1.0, planner="none"), MissionSpec(7, 1.0, planner="none")
    res = ctx.cached_groups(fly_mission, {"x": [a, b], ("y", 1): [b], "z": []}, "g")
    assert list(res) == ["x", ("y", 1), "z"] and res["z"] == []
    assert [o.spec for o in res["x"]] == [a, b] and res[("y", 1)][0] is res["x"][1]
    assert len(ctx.cache) == 2


# -- every experiment at the reduced size ----------------------------------------------
@pytest.fixture(scope="module")
def reduced_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("experiments")
    docs = tmp_path_factory.mktemp("docs") / "RESULTS.md"
    ctx = Context(Settings(out_dir=out, seed=0, reduced=True, jobs=1, progress=False))
    with pytest.MonkeyPatch.context() as mp:
        # S1 builds the city of every seed it searches for its sample scene (SAMPLE_SEARCH,
        # 200: most of this fixture's time). It takes the first candidate without a tie,
        # so a shorter search that finds one takes the scene the full search takes.
        mp.setattr(static, "SAMPLE_SEARCH", SAMPLE_SEARCH_CI)
        reports = run_experiments(["all"], ctx, results_md=docs)
    return out, docs, {r.name: r for r in reports}


def test_the_shorter_search_found_a_sample_scene_without_a_tie(reduced_run):
    # Not the fallbacks (every candidate ties; no seed with beta = 6), which the full
    # search could have avoided: S1 is the experiment it would be with SAMPLE_SEARCH.
    setup = reduced_run[2]["static-sample"].setup[0]
    assert "is the first seed from 0 whose ground-only tree has beta = 6 and whose three " \
           "optimised placements tie in no metric" in setup, setup


@pytest.mark.parametrize("name", list(EXPERIMENTS))
def test_experiment_outputs(reduced_run, name):
    out, _, reports = reduced_run
    d = out / name
    rows = list(csv.reader(open(d / "runs.csv", newline="")))
    assert len(rows) >= 3 and all(len(r) == len(rows[0]) for r in rows)
    pngs = sorted(d.glob("*.png"))
    assert pngs, f"{name} wrote no figure"
    for png in pngs:
        data = png.read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and 2_000 < len(data) < 150_000
    text = (d / "claim.md").read_text()
    assert text.startswith(f"# {name}: ") and "**Claims**" in text
    report = reports[name]
    assert report.claims and all(c.holds in HOLDS_VALUES for c in report.claims)
    for c in report.claims:
        assert f"| {c.id} |" in text and f"| {holds_cell(c)} |" in text
        assert isinstance(c.power, Power) and c.power.n >= 1
    for fig in report.figures:
        assert f"]({fig.name})" in text


def test_results_md_gathers_everything(reduced_run):
    out, docs, reports = reduced_run
    for path in (out / "RESULTS.md", docs):
        text = path.read_text()
        assert "## Summary of the claims" in text
        for name in EXPERIMENTS:
            assert f"## {name}: " in text
        links = re.findall(r"\]\(([^)]+)\)", text)
        assert len(links) >= 2 * len(EXPERIMENTS)
        for link in links:
            assert (path.parent / link).is_file(), link
        assert "Power. Beside each verdict" in text and "would settle it" in text
        for name, r in reports.items():
            for c in r.claims:  # the summary row and the section's row, each with its power
                assert text.count(f" | {holds_cell(c)} |") >= 2, (name, c.id)
    # The directional claims of the missions rest on their paired differences, the
    # counts and timings on their n alone (reduced: 2 scenarios).
    powers = {c.id: c.power for r in reports.values() for c in r.claims}
    for cid in ("D1-a", "D1-b", "D2-b", "D2-c", "D3-a", "D4-a", "D4-b", "D5", "X-search-1",
                "X-beta-1", "X-robust-1", "T1-a"):
        assert powers[cid].tested and powers[cid].n == 2, (cid, powers[cid])
    for cid in ("S1-a", "S2-a", "D2-a", "D3-b", "T1-b", "T1-c", "X-search-time", "X-air-1"):
        assert not powers[cid].tested, (cid, powers[cid])
    ids = [c.id for r in reports.values() for c in r.claims]
    assert len(ids) == len(set(ids))
    assert {"S1-a", "S2-a", "D1-a", "D2-a", "D3-a", "D4-a", "D5", "T1-a"} <= set(ids)


def test_cli_rejects_bad_arguments(capsys, tmp_path):
    from sitl_sim.harness.cli import main

    assert main(["experiment", "nope", "--out", str(tmp_path)]) == 2
    assert "unknown experiment" in capsys.readouterr().err
    assert main(["experiment", "horizon", "--runs", "0", "--out", str(tmp_path)]) == 2
    assert "--runs" in capsys.readouterr().err
    assert main(["experiment", "horizon", "--jobs", "0", "--out", str(tmp_path)]) == 2
    assert "--jobs" in capsys.readouterr().err


def test_a_comma_separated_selection_runs_once_and_splices(reduced_run, tmp_path, capsys):
    # Two experiments in one invocation share their missions (with-without reuses the
    # GA missions of baselines) and replace only their own sections and summary rows.
    import shutil

    from sitl_sim.harness.cli import main

    out, docs, _ = reduced_run
    mine = tmp_path / "out"
    shutil.copytree(out, mine)
    doc = tmp_path / "RESULTS.md"
    shutil.copy(docs, doc)
    before = doc.read_text()
    assert main(["experiment", "baselines,with-without", "--reduced", "--jobs", "1",
                 "--no-progress", "--out", str(mine), "--results-md", str(doc)]) == 0
    printed = capsys.readouterr().out
    assert printed.startswith("baselines: ") and "\nwith-without: " in printed
    after = doc.read_text()
    assert "(baselines, with-without)." in after
    for section in ("## static-sample: ", "## horizon: ", "## beyond-airspace: "):
        start = before.index(section)
        assert after[after.index(section):].split("\n## ")[0].rstrip() == \
            before[start:].split("\n## ")[0].rstrip(), section
    assert main(["experiment", "baselines,,horizon", "--out", str(tmp_path)]) == 2
    assert "empty name" in capsys.readouterr().err
    assert main(["experiment", "all,horizon", "--out", str(tmp_path)]) == 2
    assert "'all'" in capsys.readouterr().err
    assert main(["experiment", "baselines,nope", "--out", str(tmp_path)]) == 2
    assert "unknown experiment 'nope'" in capsys.readouterr().err
