"""The flight records of a real-process mission: `relay-sim run` records every companion
(relay-companion --record), each record reads back with the mcap reader, its counts are
the companion's own counters, its size is within the stated budget, and its replay
reproduces every command whose plan was not cut by its deadline, naming the others.

It reuses the 32 s mission of `test_mission_run` (`cli_mission` runs it once).
"""

from __future__ import annotations

import pytest

from protocol import recording as rec
from protocol.messages import CompanionReport, decode_as
from sitl_sim.harness.flight_record import FlightRecord
from sitl_sim.harness.replay_cmd import replay_file, summary
from tests.system import cli_mission, tail
from tests.system.test_mission_run import MISSION_ARGS

pytestmark = pytest.mark.system

UAVS = (1, 2, 3)
# docs/COMPANION.md states the size at the default rates (three UAVs, twelve ground
# vehicles): about 31 MB an hour per companion, within a budget of 40 MB an hour (a
# short mission weighs its meta message and start-up a little more).
BUDGET_MB_PER_HOUR = 40.0


@pytest.fixture(scope="module")
def mission():
    m = cli_mission(*MISSION_ARGS)
    assert m.returncode == 0, tail(m.stderr)
    return m


def _records(mission):
    return {uid: FlightRecord(mission.out / f"companion-{uid}.mcap") for uid in UAVS}


def _final(record: FlightRecord) -> CompanionReport:
    reports = [decode_as(CompanionReport, rec.record_bytes(m, "payload"))
               for _, m in record.messages([rec.ZENOH_OUT]) if m["key"].endswith("/diag")]
    assert reports and reports[-1].final
    return reports[-1]


def test_every_companion_record_reads_back_and_its_counts_are_its_counters(mission):
    for uid, record in _records(mission).items():
        assert record.uav_id == uid and not record.truncated
        assert record.policy.planner == "ga" and record.policy.seed == uid  # seed 0 * 256 + N
        counts = record.counts()
        assert set(counts) <= set(rec.CHANNELS)
        c = _final(record).counters
        # The harness took the same last report over Zenoh: the same counters.
        assert c == mission.summary["diagnostics"][str(uid)]["counters"], uid
        assert c["record_dropped"] == 0 and c["record_capped"] == 0
        kinds: dict[str, int] = {}
        for _, m in record.messages([rec.ZENOH_IN]):
            kinds[m["kind"]] = kinds.get(m["kind"], 0) + 1
        assert (kinds["fix"], kinds["plan"], kinds["state"]) == (
            c["fixes_received"], c["plans_received"], c["states_received"]), uid
        assert counts[rec.TICK] == counts[rec.COMMAND_OUT] == c["ticks"]
        assert counts.get(rec.MISSED, 0) == 0 or c["missed_ticks"] > 0
        assert counts[rec.ACCEPT] == c["plans_made"] + c["plans_late"] + c["plan_errors"]
        assert counts[rec.MAVLINK_IN] == c["mavlink_received"]
        sent_ok = sum(m["ok"] for _, m in record.messages([rec.MAVLINK_OUT]))
        assert sent_ok == c["mavlink_sent"] - c["mavlink_heartbeats"]
        commands = [m for _, m in record.messages([rec.COMMAND_OUT])]
        assert sum(m["command_rad_s"] is not None for m in commands) == c["commands_sent"]


def test_every_record_is_within_the_stated_size_budget(mission):
    for uid, record in _records(mission).items():
        times = [m["t_s"] for t, m in record.messages([rec.TICK])]
        hours = (times[-1] - times[0]) / 3600.0
        size_mb = record.path.stat().st_size / 1e6
        rate = size_mb / hours
        print(f"UAV {uid}: {size_mb:.3f} MB over {3600 * hours:.1f} s of ticks: "
              f"{rate:.1f} MB/h")
        assert rate <= BUDGET_MB_PER_HOUR, (uid, rate)


def test_the_replay_reproduces_every_command_not_cut_by_its_deadline(mission):
    for uid in UAVS:
        record, result = replay_file(mission.out / f"companion-{uid}.mcap")
        s = summary(record, result)
        assert result.exact, s
        assert {t.status for t in result.ticks} <= {"identical", "cut"}, s
        # Every plan not cut is found again; a cut one is the same or named with why.
        for p in result.plans:
            assert p.status == "identical" or (p.cut and p.status == "cut"
                                               and "cut by its deadline" in p.reason), s
        for t in result.ticks:
            assert t.status == "identical" or t.reason, s
        assert result.frames_compared >= len(result.ticks) - 10
        assert not result.frame_mismatches and not result.counter_mismatches
        print(f"UAV {uid}: {s['commands']}, plans {s['plans']}, "
              f"{len(s['rng']['resynced'])} generator states set back")
