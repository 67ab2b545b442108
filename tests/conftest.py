"""The ``figures`` fixture: tests record what they measured, for docs/SAFETY.md.

``figures(name, value)`` records one measured figure under a dotted name (checked at
once, so a bad record fails its test in every run). With ``--figures FILE`` the run
merges every recorded figure into FILE at its end (`sitl_sim.harness.safety_report`);
without it the records are checked and dropped. A figure is written only by a test
that passed.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from sitl_sim.harness.safety_report import check_name, check_value, merge_figures

_RECORDED = pytest.StashKey[dict]()


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--figures", default=None, metavar="FILE",
                     help="merge the figures that passing tests record into FILE (JSON; "
                          "docs/safety/figures.json renders docs/SAFETY.md)")


def pytest_configure(config: pytest.Config) -> None:
    config.stash[_RECORDED] = {}


class Figures:
    """Records (value, test id) by figure name; kept only if the test passes."""

    def __init__(self, nodeid: str) -> None:
        self.nodeid = nodeid
        self.pending: dict[str, tuple[object, str]] = {}

    def __call__(self, name: str, value: object) -> None:
        self.pending[check_name(name)] = (check_value(name, value), self.nodeid)


@pytest.fixture
def figures(request: pytest.FixtureRequest):
    rec = Figures(request.node.nodeid)
    yield rec
    report = getattr(request.node, "_figures_call_report", None)
    if report is not None and report.passed:
        request.config.stash[_RECORDED].update(rec.pending)


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):
    report = yield
    if report.when == "call":
        item._figures_call_report = report
    return report


def pytest_sessionfinish(session: pytest.Session) -> None:
    path = session.config.getoption("--figures")
    recorded = session.config.stash[_RECORDED]
    if path and recorded:
        n = merge_figures(Path(path), recorded)
        tr = session.config.pluginmanager.get_plugin("terminalreporter")
        if tr is not None:
            tr.write_line(f"figures: {n} recorded into {path}")
