"""docs/SAFETY.md is rendered from recorded figures: the renderer, the recorder, the file."""

import json
import re
import subprocess
import sys
from datetime import UTC, datetime
from pathlib import Path

import pytest

from protocol.errors import ProtocolError
from sitl_sim.harness.safety_report import (
    DEFAULT_FIGURES,
    DEFAULT_OUTPUT,
    DEFAULT_TEMPLATE,
    load_figures,
    merge_figures,
    prune_figures,
    render,
    typed_figures,
)

ROOT = Path(__file__).resolve().parents[2]
RELAY_SIM = str(Path(sys.executable).with_name("relay-sim"))
NOW = datetime(2025, 1, 2, 3, 4, 5, tzinfo=UTC)


def _figures(**values):
    return {k.replace("__", "."): {"value": v, "test": f"t::{k}", "recorded_utc": "x"}
            for k, v in values.items()}


def test_placeholders_are_replaced_formatted_and_traced():
    figs = _figures(a__n=12345, a__t_s=1.23456, a__s="Oversized(1, 2)", c__x__k=1, c__y__k=2,
                    c__y__j=3)
    text = render("n {{a.n}}, t {{ a.t_s:.2f }} s, {{a.s}}, {{#c}} cases\n", figs)
    first = text.splitlines()[0]
    assert first == "n 12,345, t 1.23 s, Oversized(1, 2), 2 cases"
    # The appendix names every figure used, its value and its test.
    assert "## Where each figure comes from" in text
    for name in ("a.n", "a.t_s", "a.s", "c.x.k", "c.y.k", "c.y.j"):
        assert f"`{name}`" in text
    assert "`t::a__n`" in text


def test_a_figure_never_recorded_is_an_error_naming_it():
    with pytest.raises(ProtocolError, match=r"2 figure\(s\).*never recorded: a\.gone, b\.gone"):
        render("{{a.gone}} {{b.gone}} {{a.here}}", _figures(a__here=1))
    with pytest.raises(ProtocolError, match="#z"):
        render("{{#z}}", _figures(a__here=1))
    with pytest.raises(ProtocolError, match="cannot format"):
        render("{{a.s:.2f}}", _figures(a__s="text"))


def test_typed_figures_finds_numbers_outside_placeholders_in_the_figure_column():
    template = "\n".join([
        "| promise | test | figure measured |",
        "|---|---|---|",
        "| within 2 s | t1 | {{a.b}} of {{a.c}}, p99 {{a.d:.1f}} ms, MAVLink v1 |",
        "| 20 of 20 | t2 | 20 of 20 |",
        "| x | t3 | {{a.b}} in 1.5 s |",
        "",
        "| other | table |",
        "|---|---|",
        "| 12 | 13 |",
    ])
    assert [no for no, _ in typed_figures(template)] == [4, 5]


def test_the_template_types_no_figure_by_hand():
    assert typed_figures(DEFAULT_TEMPLATE.read_text(encoding="utf-8")) == []


def test_merge_keeps_other_figures_and_replaces_the_recorded_ones(tmp_path):
    path = tmp_path / "sub" / "figures.json"
    assert merge_figures(path, {"a.x": (1, "t::one"), "a.y": (2.5, "t::one")}, NOW) == 2
    merge_figures(path, {"a.x": (3, "t::two")}, NOW)
    figs = load_figures(path)
    assert {k: v["value"] for k, v in figs.items()} == {"a.x": 3, "a.y": 2.5}
    assert figs["a.x"]["test"] == "t::two" and figs["a.y"]["recorded_utc"] == \
        "2025-01-02T03:04:05Z"
    assert list(path.parent.iterdir()) == [path]  # no temporary file left behind


def test_prune_drops_exactly_the_figures_the_template_does_not_use(tmp_path):
    path = tmp_path / "figures.json"
    merge_figures(path, {"a.x": (1, "t"), "old.x": (2, "t"), "c.one.v": (3, "t"),
                         "c.two.v": (4, "t"), "cx.v": (5, "t")}, NOW)
    template = "| {{a.x}} | {{#c}} cases | {{missing.name}} |"
    assert prune_figures(path, template) == ["cx.v", "old.x"]
    assert set(load_figures(path)) == {"a.x", "c.one.v", "c.two.v"}
    assert prune_figures(path, template) == []  # nothing more to drop


@pytest.mark.parametrize(("name", "value", "match"), [
    ("Bad.Name", 1, "figure name"), ("single", 1, "figure name"),
    ("a.b", float("nan"), "finite"), ("a.b", [1, 2], "number or a short string"),
])
def test_bad_names_and_values_are_refused(tmp_path, name, value, match):
    with pytest.raises(ValueError, match=match):
        merge_figures(tmp_path / "f.json", {name: (value, "t")}, NOW)


def test_a_malformed_figures_file_is_one_named_error(tmp_path):
    bad = tmp_path / "f.json"
    bad.write_text(json.dumps({"version": 99, "figures": {}}))
    with pytest.raises(ProtocolError, match="version"):
        load_figures(bad)
    bad.write_text(json.dumps({"version": 1, "figures": {"a.b": {"value": [1]}}}))
    with pytest.raises(ProtocolError, match=r"figures\.a\.b"):
        load_figures(bad)


def test_the_figures_fixture_records_only_passing_tests(tmp_path):
    test_file = tmp_path / "test_rec.py"
    test_file.write_text(
        "def test_ok(figures):\n    figures('demo.ok', 7)\n\n"
        "def test_fails(figures):\n    figures('demo.failed', 1)\n    assert False\n\n"
        "def test_bad_name(figures):\n    figures('Bad', 1)\n")
    out = tmp_path / "figures.json"
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "tests.conftest", str(test_file),
         "--figures", str(out), "--rootdir", str(tmp_path), "-p", "no:cacheprovider"],
        cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert "2 failed, 1 passed" in proc.stdout, proc.stdout
    figs = load_figures(out)
    assert list(figs) == ["demo.ok"] and figs["demo.ok"]["value"] == 7
    assert figs["demo.ok"]["test"].endswith("test_rec.py::test_ok")


def test_safety_md_is_the_rendering_of_the_template_and_the_recorded_figures():
    """docs/SAFETY.md is generated: `relay-sim safety-report --check` must agree."""
    proc = subprocess.run([RELAY_SIM, "safety-report", "--check"], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert DEFAULT_OUTPUT.read_text(encoding="utf-8") == render(
        DEFAULT_TEMPLATE.read_text(encoding="utf-8"), load_figures(DEFAULT_FIGURES))


def test_the_command_names_a_missing_figure_and_exits_2(tmp_path):
    template = tmp_path / "t.md"
    template.write_text("| a | figure measured |\n|---|---|\n| x | {{a.missing}} |\n")
    figures = tmp_path / "f.json"
    merge_figures(figures, {"a.here": (1, "t")}, NOW)
    proc = subprocess.run([RELAY_SIM, "safety-report", "--template", str(template),
                           "--figures", str(figures), "-o", str(tmp_path / "o.md")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "a.missing" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    template.write_text("| a | figure measured |\n|---|---|\n| x | 3 of 3 |\n")
    proc = subprocess.run([RELAY_SIM, "safety-report", "--template", str(template),
                           "--figures", str(figures), "-o", str(tmp_path / "o.md")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2 and "typed by hand" in proc.stderr


def test_make_safety_runs_every_test_file_that_records_a_figure():
    # A test that records figures outside `make safety`'s list would leave SAFETY.md stale.
    make = (ROOT / "Makefile").read_text()
    listed = make[make.index("SAFETY_TESTS ="):make.index("safety:")]
    listed = listed.replace("\\", " ").split()[2:]
    pattern = re.compile(r"^def test\w*\([^)]*\bfigures\b", re.M)
    recording = {p.relative_to(ROOT).as_posix() for p in (ROOT / "tests").rglob("test_*.py")
                 if p.name != "test_safety_report.py" and pattern.search(p.read_text())}
    missing = sorted(r for r in recording if not any(r == w or r.startswith(w.rstrip("/") + "/")
                                                     for w in listed))
    assert recording and not missing, missing
