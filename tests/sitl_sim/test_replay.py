"""`relay-sim replay` on records of the real service, run in memory on a fake clock (its
bus, link and autopilot are the daemon tests' in-memory ones): every command reproduced,
plans cut by their deadline named and followed, a tampered record caught, the counts of
the record equal to the companion's own counters, the exhaustive planner's per-period
comparison (never dearer than the GA: it is the minimum), and bad files refused."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.writer import Writer

from protocol import recording as rec
from protocol.messages import CompanionReport, decode_as
from sitl_sim.harness.cli import main as relay_sim
from sitl_sim.harness.flight_record import FlightRecord
from sitl_sim.harness.replay_cmd import replay_file
from tests.companion.daemon.fakes import FakeClock
from tests.companion.daemon.test_service import Harness, SlowRunner


class JumpyClock(FakeClock):
    """A fake clock that also moves while the planner reads it (3 ms on one read in
    five, seeded), so that some plans run out of their deadline."""

    def __init__(self, start_s: float) -> None:
        super().__init__(start_s)
        self._rng = np.random.default_rng(5)

    def __call__(self) -> float:
        if self._rng.random() < 0.2:
            self.now_s += 0.003
        return self.now_s


def _recorded(tmp_path: Path, clock=None, **cfg) -> tuple[Harness, Path]:
    h = Harness(tmp_path, record=tmp_path / "uav{uav_id}.mcap", **cfg)
    if clock is not None:  # the service was built with h.clock: give it the new behaviour
        h.clock.__class__ = type(clock)
        h.clock.__dict__.update(clock.__dict__)
    h.run()
    return h, tmp_path / "uav1.mcap"


@pytest.fixture(scope="module")
def steady(tmp_path_factory):
    return _recorded(tmp_path_factory.mktemp("steady"))


def _final_report(path: Path) -> CompanionReport:
    reports = [decode_as(CompanionReport, rec.record_bytes(m, "payload"))
               for _, m in FlightRecord(path).messages([rec.ZENOH_OUT])
               if m["key"].endswith("/diag")]
    assert reports[-1].final and not any(r.final for r in reports[:-1])
    return reports[-1]


def test_the_replay_reproduces_every_command_frame_plan_and_counter(steady):
    h, path = steady
    record, result = replay_file(path)
    assert result.exact, result
    assert len(result.ticks) == h.service.core.counters.ticks
    assert all(t.status == "identical" for t in result.ticks)
    assert all(p.status == "identical" for p in result.plans)
    sent = [m for m in h.link.sent if m[1].get_type() != "HEARTBEAT"]
    assert result.frames_compared == len(sent) and not result.frame_mismatches
    # The generator's state was checked before every plan the record prepared.
    assert result.rng_checked == FlightRecord(path).counts()[rec.PREPARE] >= len(result.plans)
    assert not result.rng_resynced and result.counters_checked
    assert not result.counter_mismatches and result.gaps == 0
    assert result.publications_compared > 2 * len(result.plans) - 2


def test_the_record_counts_are_the_companions_own_counters(steady):
    h, path = steady
    counts = FlightRecord(path).counts()
    c = _final_report(path).counters
    assert c["record_dropped"] == 0 and c["record_capped"] == 0
    by_kind: dict[str, int] = {}
    for _, m in FlightRecord(path).messages([rec.ZENOH_IN]):
        by_kind[m["kind"]] = by_kind.get(m["kind"], 0) + 1
    assert by_kind.get("fix", 0) == c["fixes_received"]
    assert by_kind.get("plan", 0) == c["plans_received"]
    assert by_kind.get("state", 0) == c["states_received"]
    assert counts[rec.TICK] == counts[rec.COMMAND_OUT] == c["ticks"]
    assert counts[rec.ACCEPT] == c["plans_made"] + c["plans_late"] + c["plan_errors"]
    assert counts[rec.MAVLINK_OUT] == len(h.link.sent)  # (the real link's counters: the
    # system test)
    commands = [m for _, m in FlightRecord(path).messages([rec.COMMAND_OUT])]
    assert sum(m["command_rad_s"] is not None for m in commands) == c["commands_sent"]
    assert sum(m["source"] == "plan" for m in commands) == c["commands_planned"]
    published: dict[str, int] = {}
    for _, m in FlightRecord(path).messages([rec.ZENOH_OUT]):
        kind = m["key"].rsplit("/", 1)[1]
        published[kind] = published.get(kind, 0) + 1
    # A plan for each plan made, a report each tick and the final one, a state each tick
    # once the telemetry has a position.
    assert published["plan"] == c["plans_made"] and published["diag"] == c["ticks"] + 1
    assert c["ticks"] - 2 <= published["state"] <= c["ticks"]


def test_every_recorded_message_matches_its_channel_schema(steady):
    _, path = steady
    schemas = {t: c.schema for t, c in rec.CHANNELS.items()}
    validator = {t: jsonschema.Draft202012Validator(s) for t, s in schemas.items()}
    record = FlightRecord(path)
    validator[rec.META].validate(record.meta)
    n = 0
    for topic, msg in record.messages():
        validator[topic].validate(msg)
        n += 1
    assert n > 500


@pytest.mark.parametrize("delay_s", [0.2, 0.7])
def test_plans_collected_between_ticks_or_too_late_are_replayed_exactly(tmp_path, delay_s):
    # As with the daemon's planner thread: each plan is collected delay_s after its tick
    # (0.2 s: between two ticks, while inputs keep coming; 0.7 s: after the next tick,
    # discarded late, that tick an overrun).
    h, path = _recorded(tmp_path, runner=lambda clock: SlowRunner(clock, delay_s),
                        duration_s=8.0)
    c = h.service.core.counters
    assert (c.plans_late > 3) == (delay_s > 0.5) and c.plans_made + c.plans_late > 5
    _, result = replay_file(path)
    assert result.exact and {t.status for t in result.ticks} == {"identical"}
    assert len(result.plans) == c.plans_made + c.plans_late
    assert not result.counter_mismatches and result.counters_checked


def test_plans_cut_by_their_deadline_are_named_and_the_rest_reproduced(tmp_path):
    h, path = _recorded(tmp_path, JumpyClock(1000.0), planning_fraction=0.05)
    c = h.service.core.counters
    assert 0 < c.plans_deadline < c.plans_made  # some plans cut, some not
    record, result = replay_file(path)
    cut = [p for p in result.plans if p.cut]
    assert len(cut) == c.plans_deadline
    # A plan not cut is found again exactly; a cut one is either the same or named.
    assert all(p.status == "identical" for p in result.plans if not p.cut)
    assert {p.status for p in cut} <= {"identical", "cut"}
    assert any(p.status == "cut" for p in cut)
    for p in cut:
        if p.status == "cut":
            assert "cut by its deadline" in p.reason
            assert p.replayed["evaluations"] > p.recorded["evaluations"]
    assert {t.status for t in result.ticks} <= {"identical", "cut"}
    # A cut GA plan of 15 generations had made all its draws in one block before its
    # first generation (companion.control.planners.ga), so the generator is never behind.
    assert result.rng_resynced == []
    assert result.exact and not result.counter_mismatches and not result.frame_mismatches


def _rewrite(src: Path, dst: Path, change) -> None:
    """Copy a record, message by message, through ``change(topic, msg) -> msg``."""
    from mcap.reader import make_reader

    with open(src, "rb") as f, open(dst, "wb") as out:
        reader = make_reader(f)
        summary = reader.get_summary()
        w = Writer(out)
        w.start()
        ids = {}
        for cid, ch in summary.channels.items():
            sc = summary.schemas[ch.schema_id]
            ids[cid] = w.register_channel(ch.topic, ch.message_encoding,
                                          w.register_schema(sc.name, sc.encoding, sc.data))
        for _, ch, m in reader.iter_messages(log_time_order=False):
            msg = change(ch.topic, json.loads(m.data))
            w.add_message(ids[ch.id], m.log_time, json.dumps(msg).encode(), m.publish_time,
                          m.sequence)
        w.finish()


def test_a_tampered_record_is_caught_and_the_tick_named(steady, tmp_path):
    _, path = steady
    commands = [m for _, m in FlightRecord(path).messages([rec.COMMAND_OUT])
                if m["source"] == "plan"]
    target = commands[len(commands) // 2]

    def change(topic, msg):
        if topic == rec.COMMAND_OUT and msg["seq"] == target["seq"]:
            msg["command_rad_s"] = -msg["command_rad_s"] - 0.1
        return msg

    bad = tmp_path / "bad.mcap"
    _rewrite(path, bad, change)
    _, result = replay_file(bad)
    assert not result.exact
    (tick,) = [t for t in result.ticks if t.status == "differs"]
    assert tick.tick_s == target["t_s"]


def test_another_seed_is_caught_at_the_first_plan(steady, tmp_path):
    _, path = steady

    def change(topic, msg):
        if topic == rec.META:
            msg["policy"]["seed"] = 12345
        return msg

    bad = tmp_path / "seed.mcap"
    _rewrite(path, bad, change)
    _, result = replay_file(bad)
    assert not result.exact
    assert result.rng_resynced[0]["after"] == "unexplained"


def test_the_exhaustive_planner_compared_period_by_period(steady, tmp_path, capsys):
    _, path = steady
    out = tmp_path / "out"
    code = relay_sim(["replay", str(path), "--planner", "exhaustive", "--out", str(out),
                      "--quiet"])
    assert code == 0
    rows = list(csv.DictReader(open(out / "compare-exhaustive.csv")))
    summary = json.loads((out / "compare-exhaustive.json").read_text())
    replay = json.loads((out / "replay.json").read_text())
    ga_plans = replay["plans"]["identical"]
    assert len(rows) == summary["periods"] > 10 and len(rows) <= ga_plans
    for r in rows:
        assert r["recorded_planner"] == "ga" and r["alternative_planner"] == "exhaustive"
        assert r["alternative_stop"] == "exhausted"
        # The exhaustive search is the minimum over every sequence: never dearer.
        assert float(r["alternative_cost"]) <= float(r["recorded_cost"])
    assert summary["alternative_higher"] == 0
    assert summary["alternative_lower"] + summary["equal"] == summary["periods"]
    assert replay["exact"] and (out / "ticks.csv").exists()


@pytest.mark.parametrize("content, message", [
    (b"", "not an MCAP file"),
    (b"hello, not a record", "not an MCAP file"),
    (None, "does not begin with a /relay/meta message"),
    ("version", "flight record version 99"),
    ("field", "on /relay/in/zenoh: missing or bad field (KeyError: 'key')"),
])
def test_a_bad_file_is_one_line_and_exit_2(tmp_path, capsys, content, message, steady):
    path = tmp_path / "bad.mcap"
    if content is None:  # an MCAP file, but not a flight record
        with open(path, "wb") as f:
            w = Writer(f)
            w.start()
            cid = w.register_channel("/other", "json", 0)
            w.add_message(cid, 0, b"{}", 0)
            w.finish()
    elif content == "version":
        _rewrite(steady[1], path, lambda t, m: {**m, "version": 99} if t == rec.META else m)
    elif content == "field":
        _rewrite(steady[1], path, lambda t, m: {k: v for k, v in m.items() if k != "key"}
                 if t == rec.ZENOH_IN else m)
    else:
        path.write_bytes(content)
    code = relay_sim(["replay", str(path), "--quiet"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and message in err[0], err
    code = relay_sim(["replay", str(tmp_path / "missing.mcap"), "--quiet"])
    assert code == 2 and "cannot read" in capsys.readouterr().err
