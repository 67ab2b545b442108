"""The ``figures`` fixture, and which tests run on the real clock.

Real-clock tests carry the ``system`` mark: every test under tests/hardening,
tests/integration, tests/system and tests/companion/daemon (they start real processes,
open real sockets and sessions, and check cadences and deadlines), and the few tests
elsewhere that open real Zenoh sessions or time real processes, marked in their
modules. A test that only waits for a process's output, with a generous timeout, may
run off it (the Dask executors, the CLI runs).
`make test` runs the other tests on two workers first, then these one at a time, so
that no other test's load shifts their timing.

The ``figures`` fixture: tests record what they measured, for docs/SAFETY.md.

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


_TESTS = Path(__file__).resolve().parent
_REAL_CLOCK_DIRS = tuple(_TESTS / d for d in ("hardening", "integration", "system",
                                              "companion/daemon"))


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    for item in items:
        path = Path(item.path).resolve()
        if any(path.is_relative_to(d) for d in _REAL_CLOCK_DIRS):
            item.add_marker(pytest.mark.system)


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
