"""The flight recorder's file and thread: channels and schemas read back with the mcap
reader, a bounded queue whose drops are counted, the size cap, write errors, names that
never overwrite, a scenario that travels with its files, and a record cut short."""

from __future__ import annotations

import json
import logging
import os
import time
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import trimesh
from mcap.reader import make_reader

from companion.core import CorePolicy
from companion.daemon.config import DaemonConfig
from companion.daemon.flight_recorder import (
    FlightRecorder,
    meta_fields,
    record_path,
    scenario_document,
)
from protocol import recording as rec
from protocol.scenario import load_scenario
from sitl_sim.harness.flight_record import FlightRecord
from tests.companion.daemon.fakes import SCENARIO_JSON, write_scenario

MIB = 1024 * 1024


def _meta(tmp_path: Path, **policy) -> dict:
    path = write_scenario(tmp_path)
    config = DaemonConfig(scenario=path, policy=CorePolicy(uav_id=1, **policy))
    return meta_fields(config, load_scenario(path), 1.7e9)


# One event of every channel, as the core and the service hand them over.
EVENTS = [
    (rec.ZENOH_IN, {"kind": "fix", "key": "relay/v1/default/ground/g1/gps",
                    "payload": b'{"id":"g1"}'}),
    (rec.ZENOH_IN, {"kind": "plan", "key": "relay/v1/default/uav/2/plan",
                    "payload": b"\xff\x00not utf-8"}),
    (rec.ZENOH_IN, {"kind": "state", "key": "relay/v1/default/uav/2/state", "payload": None,
                    "oversized_bytes": 70000, "limit_bytes": 65536}),
    (rec.LIVELINESS_IN, {"key": "relay/v1/default/alive/uav/2", "alive": True}),
    (rec.MAVLINK_IN, {"msg": "HEARTBEAT", "frame": bytes(range(0xFD, 0xFD + 3)) + b"\x00" * 9}),
    (rec.POLL, {}),
    (rec.TICK, {}),
    (rec.COMMAND_OUT, {"command_rad_s": 0.1, "source": "plan", "link": "engaged",
                       "plan_for_s": 1.7e9 + 0.5}),
    (rec.PREPARE, {"plan_for_s": 1.7e9 + 1.0, "rng_state": '{"bit_generator":"PCG64"}'}),
    (rec.ACCEPT, {"plan_for_s": 1.7e9 + 1.0, "outcome": {
        "planner": "ga", "stop_reason": "generations", "evaluations": 225, "cost": 1.5,
        "beta": 2, "wall_time_s": 0.003, "safety": "unconstrained", "command_rad_s": 0.1,
        "commands_rad_s": [0.1, 0.0, 0.0, -0.1, 0.0]}}),
    (rec.ACCEPT, {"plan_for_s": 1.7e9 + 1.5, "outcome": {"error": "ValueError: boom"}}),
    (rec.MISSED, {"ticks": 2}),
    (rec.MAVLINK_OUT, {"msg": "SET_ATTITUDE_TARGET", "frame": b"\xfd\x01\x02", "ok": False}),
    (rec.ZENOH_OUT, {"key": "relay/v1/default/uav/1/plan", "payload": b"{}", "ok": True}),
]


def test_every_channel_reads_back_with_the_mcap_reader_and_matches_its_schema(tmp_path):
    path = tmp_path / "r.mcap"
    recorder = FlightRecorder(path, _meta(tmp_path))
    for i, (topic, fields) in enumerate(EVENTS):
        recorder.put(topic, 1.7e9 + 0.01 * i, dict(fields))
    recorder.close()
    assert recorder.counters == {"record_dropped": 0, "record_capped": 0}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == set(rec.CHANNELS)
        for c in channels.values():
            schema = summary.schemas[c.schema_id]
            assert (c.message_encoding, schema.encoding) == ("json", "jsonschema")
            assert json.loads(schema.data) == rec.CHANNELS[c.topic].schema
        messages = [(ch.topic, json.loads(m.data), m.sequence)
                    for _, ch, m in reader.iter_messages(log_time_order=False)]
    assert [m[0] for m in messages] == [rec.META] + [t for t, _ in EVENTS]
    for topic, msg, sequence in messages:
        jsonschema.validate(msg, rec.CHANNELS[topic].schema)
        assert sequence == msg["seq"]
    assert [m[1]["seq"] for m in messages] == list(range(len(EVENTS) + 1))
    # Bytes come back exactly: JSON text as text, anything else as base64.
    for (_topic, fields), (_, msg, _) in zip(EVENTS, messages[1:], strict=True):
        for name in ("payload", "frame"):
            if name in fields:
                assert rec.record_bytes(msg, name) == fields[name]
    assert messages[1][1]["payload_encoding"] == "utf-8"
    assert messages[2][1]["payload_encoding"] == "base64"
    meta = messages[0][1]
    assert meta["policy"]["uav_id"] == 1 and meta["rng_seed"] == 1
    assert meta["scenario"]["uavs"][0]["id"] == SCENARIO_JSON["uavs"][0]["id"]
    assert meta["daemon"]["signing"] is False and "signing_key" not in meta["daemon"]


def test_a_full_queue_drops_and_counts_and_the_seq_numbers_show_the_gap(tmp_path):
    path = tmp_path / "r.mcap"
    # The writer sleeps for a minute between drains: everything queues.
    recorder = FlightRecorder(path, _meta(tmp_path), queue_items=10, drain_period_s=60.0)
    for i in range(25):
        recorder.put(rec.POLL, 1.7e9 + i, {})
    assert recorder.counters["record_dropped"] == 15  # put never waited for the writer
    recorder.close()
    seqs = [m["seq"] for _, m in FlightRecord(path).messages()]
    assert seqs == list(range(1, 11))


def test_the_queue_is_bounded_in_bytes_too(tmp_path):
    recorder = FlightRecorder(tmp_path / "r.mcap", _meta(tmp_path), queue_bytes=2000,
                              drain_period_s=60.0)
    for _ in range(4):
        recorder.put(rec.ZENOH_OUT, 1.7e9, {"key": "k", "payload": b"x" * 700, "ok": True})
    assert recorder.dropped == 2  # 2 x (700 + 96) fit in 2000 bytes, a third does not
    recorder.close()


def test_the_cap_stops_the_file_which_still_closes_and_reads_back(tmp_path, caplog):
    path = tmp_path / "r.mcap"
    cap = 3 * MIB
    recorder = FlightRecorder(path, _meta(tmp_path), max_bytes=cap, chunk_bytes=64 * 1024,
                              drain_period_s=0.01)
    rng = np.random.default_rng(0)
    n = 0
    with caplog.at_level(logging.WARNING, "protocol.links.record_file"):
        for _ in range(400):  # 8 MB of incompressible frames
            recorder.put(rec.MAVLINK_IN, 1.7e9 + n, {"msg": "X", "frame": rng.bytes(20_000)})
            n += 1
            while len(recorder._queue) > 50:
                time.sleep(0.005)
        recorder.close()
    assert path.stat().st_size <= cap
    c = recorder.counters
    assert c["record_capped"] > 0 and c["record_dropped"] == 0
    assert recorder.written + c["record_capped"] == n + 1  # + the meta message
    assert sum(1 for _ in FlightRecord(path).messages()) == recorder.written - 1
    assert sum("reached its cap" in r.message for r in caplog.records) == 1


def test_a_write_error_is_logged_once_and_counted_and_put_goes_on(tmp_path, caplog):
    path = tmp_path / "r.mcap"
    recorder = FlightRecorder(path, _meta(tmp_path), chunk_bytes=4096, drain_period_s=0.01)
    full = os.open("/dev/full", os.O_WRONLY)  # the disk is full from now on (ENOSPC)
    os.dup2(full, recorder._record._file.fileno())  # the file protocol.links.record_file writes
    os.close(full)
    with caplog.at_level(logging.ERROR, "protocol.links.record_file"):
        for i in range(200):
            recorder.put(rec.ZENOH_OUT, 1.7e9 + i, {"key": "k", "payload": b"y" * 200,
                                                    "ok": True})
        try:
            recorder.close()
        except OSError:
            pytest.fail("close must not raise after a write error")
    assert recorder.counters["record_dropped"] > 0
    assert sum("write failed" in r.message for r in caplog.records) == 1


def test_record_names_fill_in_the_uav_id_and_never_overwrite(tmp_path):
    template = tmp_path / "uav{uav_id}.mcap"
    first = record_path(template, 7)
    assert first == tmp_path / "uav7.mcap"
    first.write_bytes(b"old flight")
    second = record_path(template, 7)
    assert second == tmp_path / "uav7-1.mcap"
    second.write_bytes(b"")
    assert record_path(template, 7) == tmp_path / "uav7-2.mcap"
    assert first.read_bytes() == b"old flight"


def test_the_record_carries_the_scenarios_building_files(tmp_path):
    from protocol.buildings import load_city

    (tmp_path / "city").mkdir()
    trimesh.creation.box(extents=(4, 4, 30)).apply_translation((100, 0, 15)).export(
        str(tmp_path / "city" / "tower.stl"))
    raw = json.loads(json.dumps(SCENARIO_JSON))
    raw["buildings"].append({"mesh": "city/tower.stl"})
    path = tmp_path / "s.json"
    path.write_text(json.dumps(raw))
    scenario = load_scenario(path)
    doc, files = scenario_document(scenario)
    assert doc["buildings"][1] == {"mesh": "files/1-tower.stl"} and list(files) == \
        ["files/1-tower.stl"]
    record = tmp_path / "r.mcap"
    config = DaemonConfig(scenario=path, policy=CorePolicy(uav_id=2, seed=9))
    FlightRecorder(record, meta_fields(config, scenario, 1.7e9)).close()
    (tmp_path / "city" / "tower.stl").unlink()  # the record stands alone
    read = FlightRecord(record)
    assert read.policy == config.policy
    city = load_city(read.scenario())
    assert city.n_buildings == 2
    assert sum(m.volume_m3 for m in city.meshes) == pytest.approx(480.0)


def test_a_record_cut_short_is_read_up_to_the_cut(tmp_path):
    path = tmp_path / "r.mcap"
    recorder = FlightRecorder(path, _meta(tmp_path), chunk_bytes=8192, drain_period_s=0.01)
    rng = np.random.default_rng(1)
    for i in range(300):
        recorder.put(rec.MAVLINK_IN, 1.7e9 + i, {"msg": "X", "frame": rng.bytes(100)})
    recorder.close()
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 6 // 10])  # as a kill -9 leaves it: no summary
    record = FlightRecord(cut)
    got = [m["seq"] for _, m in record.messages()]
    assert record.truncated and 0 < len(got) < 300
    assert got == list(range(1, len(got) + 1))


def test_relay_companion_refuses_a_record_folder_that_does_not_exist(tmp_path, capsys):
    from companion.daemon.cli import main

    code = main(["--scenario", str(write_scenario(tmp_path)), "--uav-id", "1",
                 "--record", str(tmp_path / "nowhere" / "r.mcap")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert "--record" in err[0] and "not a writable folder" in err[0]
