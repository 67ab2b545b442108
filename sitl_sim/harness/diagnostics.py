"""What each companion reported about itself: the mission's per-UAV diagnostics.

Theory of operation. Every companion publishes a `protocol.messages.CompanionReport` on
``relay/v1/<fleet>/uav/<id>/diag`` at its control ticks (every ``diag_every_ticks``; one
per period by default) and once more at shutdown: its counters, the peers of the plan
it has just prepared and the state of its autopilot link. `relay-sim run` receives them
over Zenoh (`sitl_sim.harness.live.TruthFollower`); fast time takes the report each core
makes at each tick (`CompanionCore.report`). Both hand them to one `ReportLog` per UAV:

* the reports are taken in ``seq`` order, as the companion's own sequence guard takes
  its inputs: a ``seq`` not above the last one is a duplicate and is dropped, unless its
  stamp is newer than any before (the companion restarted and counts again from 1:
  ``restarts``; from then on a report stamped before the restart is the previous run's
  and is dropped too); a gap in ``seq`` counts the reports lost on the way
  (``reports_missed``);
* the latest report is kept whole (its counters are the companion's own, up to that
  tick; after the ``final`` one, sent at shutdown, they are those of its last
  ``counters:`` log line), and ``peers_used`` and ``link`` are kept as runs of equal
  values, each with the stamps of its first and last report. Memory grows with the
  number of changes, not with the length of the mission.

From the runs: the peers used at least once, the most peers of one plan, and when a
companion stopped using a peer: `ReportLog.first_drop_after` is the stamp of the first
report whose plan left out a peer that the report before had used. With a report every
period that is the first tick after the drop, as the companion's own log would say.

`UavDiagnostics` is the per-UAV entry of summary.json's ``"diagnostics"``, the same type
in run and fast.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from protocol.messages import CompanionReport

__all__ = ["Run", "ReportLog", "UavDiagnostics"]


@dataclass
class Run:
    """Consecutive reports with one value: from ``first_s`` to ``last_s`` (UNIX)."""

    value: Any
    first_s: float
    last_s: float
    reports: int = 1


def _extend(runs: list[Run], value: Any, stamp_s: float) -> None:
    if runs and runs[-1].value == value:
        runs[-1].last_s = stamp_s
        runs[-1].reports += 1
    else:
        runs.append(Run(value, stamp_s, stamp_s))


def _mission_s(unix_s: float, epoch_unix_s: float | None) -> float | None:
    if epoch_unix_s is None or not math.isfinite(epoch_unix_s):
        return None
    return round(unix_s - epoch_unix_s, 3)


@dataclass(frozen=True)
class UavDiagnostics:
    """One companion's diagnostics over a mission, from its CompanionReports."""

    reports: int  # reports taken
    reports_missed: int  # seq gaps: reports lost on the bus
    restarts: int  # the companion started counting again
    final: bool  # its last report, sent at shutdown, arrived: the counters are complete
    last_tick: int | None  # the tick of the last report
    link: str | None  # the autopilot link state of the last report
    link_changes: tuple[tuple[float | None, str], ...]  # (mission time, state)
    peers_seen: tuple[int, ...]  # peers used in at least one report's plan
    max_peers: int  # the most peers of one plan
    ticks: int  # the last report's counters from here on
    plans_made: int
    plan_conflicts: int
    plans_substituted: int
    inputs_shed: int  # every shed_* counter, summed
    counters: dict[str, int] = field(default_factory=dict)  # the last report's, all of them

    def to_json(self) -> dict[str, Any]:
        return {
            "reports": self.reports,
            "reports_missed": self.reports_missed,
            "restarts": self.restarts,
            "final": self.final,
            "last_tick": self.last_tick,
            "link": self.link,
            "link_changes": [[t, s] for t, s in self.link_changes],
            "peers_seen": list(self.peers_seen),
            "max_peers": self.max_peers,
            "ticks": self.ticks,
            "plans_made": self.plans_made,
            "plan_conflicts": self.plan_conflicts,
            "plans_substituted": self.plans_substituted,
            "inputs_shed": self.inputs_shed,
            "counters": dict(self.counters),
        }


class ReportLog:
    """One UAV's CompanionReports, as runs of equal values (module docstring)."""

    def __init__(self, uav_id: int) -> None:
        self.uav_id = int(uav_id)
        self.last: CompanionReport | None = None
        self.reports = 0
        self.missed = 0
        self.restarts = 0
        self.dropped = 0  # duplicates, older seqs, another UAV's reports
        self.peer_runs: list[Run] = []
        self.link_runs: list[Run] = []
        self._newest_s = -math.inf
        self._restart_s = -math.inf  # stamp of the latest restart

    def add(self, report: CompanionReport) -> bool:
        """Take one report; False if it was dropped (another UAV's, a duplicate, old)."""
        last = self.last
        if report.uav_id != self.uav_id:
            self.dropped += 1
            return False
        if last is not None and (report.seq <= last.seq or report.stamp_s < self._restart_s):
            if report.stamp_s <= self._newest_s:
                self.dropped += 1
                return False
            self.restarts += 1
            self._restart_s = report.stamp_s
        elif last is not None:
            self.missed += report.seq - last.seq - 1
        self.last = report
        self.reports += 1
        self._newest_s = max(self._newest_s, report.stamp_s)
        _extend(self.peer_runs, tuple(sorted(report.peers_used)), report.stamp_s)
        _extend(self.link_runs, report.link, report.stamp_s)
        return True

    @property
    def final(self) -> bool:
        """Whether the last report taken was the companion's last (sent at shutdown)."""
        return self.last is not None and self.last.final

    @property
    def counters(self) -> dict[str, int]:
        """The counters of the latest report ({} before the first)."""
        return dict(self.last.counters) if self.last is not None else {}

    @property
    def peers_seen(self) -> tuple[int, ...]:
        return tuple(sorted({p for r in self.peer_runs for p in r.value}))

    @property
    def max_peers(self) -> int:
        return max((len(r.value) for r in self.peer_runs), default=0)

    def first_drop_after(self, peer: int, unix_s: float) -> float | None:
        """The stamp of the first report at or after ``unix_s`` whose plan no longer used
        ``peer`` while the report before had; None if there is none."""
        runs = self.peer_runs
        for before, run in zip(runs, runs[1:], strict=False):
            if run.first_s >= unix_s and peer in before.value and peer not in run.value:
                return run.first_s
        return None

    def peers_from(self, unix_s: float) -> set[tuple[int, ...]]:
        """The peer sets of the reports stamped at or after ``unix_s``."""
        return {r.value for r in self.peer_runs if r.last_s >= unix_s}

    def diagnostics(self, epoch_unix_s: float | None) -> UavDiagnostics:
        """The summary of the reports so far; times relative to ``epoch_unix_s``."""
        last = self.last
        c = self.counters
        return UavDiagnostics(
            reports=self.reports, reports_missed=self.missed, restarts=self.restarts,
            final=self.final,
            last_tick=None if last is None else last.tick,
            link=None if last is None else last.link,
            link_changes=tuple((_mission_s(r.first_s, epoch_unix_s), r.value)
                               for r in self.link_runs),
            peers_seen=self.peers_seen, max_peers=self.max_peers,
            ticks=c.get("ticks", 0), plans_made=c.get("plans_made", 0),
            plan_conflicts=c.get("plan_conflicts", 0),
            plans_substituted=c.get("plans_substituted", 0),
            inputs_shed=sum(v for k, v in c.items() if k.startswith("shed_")),
            counters=c)
