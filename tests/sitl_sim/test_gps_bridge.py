"""The bridges' pure parts: `GpsBridge` (seq, stamps, no-fix logging), gpsd's TPV reports
and a real TCP connection to a stand-in gpsd, and `MavlinkFixes` on packed MAVLink."""

from __future__ import annotations

import json
import logging
import math
import socket
import threading

import pytest

from protocol import keys
from protocol.errors import MessageError
from protocol.mavlink_commands import mavlink2
from protocol.mavlink_input import FrameReader
from protocol.messages import GroundFix, decode_as
from sitl_sim.ground.gps_bridge import (
    SIGMA_PER_95_1D,
    SIGMA_PER_95_2D,
    GpsBridge,
    NoFix,
    ReceiverFix,
)
from sitl_sim.ground.gpsd_client import GpsdClient, SourceLost, parse_endpoint, tpv_reading
from sitl_sim.ground.mavlink_bridge import MavlinkFixes
from sitl_sim.ground.publisher import MemorySink

T = 1_767_225_600.0
FIX = ReceiverFix(52.0, 4.3, 1.0, 2.5, T)


def published(sink: MemorySink) -> list[GroundFix]:
    return [decode_as(GroundFix, p) for _, p in sink.items]


def test_sigma_factors_are_the_gaussian_95_percent_points():
    from scipy.stats import chi2, norm

    assert SIGMA_PER_95_1D == pytest.approx(norm.ppf(0.975), rel=1e-6)
    assert SIGMA_PER_95_2D == pytest.approx(math.sqrt(chi2.ppf(0.95, 2)), rel=1e-12)


def test_bridge_seq_and_stamps():
    sink = MemorySink()
    bridge = GpsBridge("g1", sink, fleet="f")
    for k in range(3):
        bridge.handle(ReceiverFix(52.0, 4.3, 1.0, 2.5, T + k), host_s=0.0)
    bridge.handle(ReceiverFix(52.0, 4.3, 1.0, 2.5, T + 1.5), host_s=0.0)  # back in time
    bridge.handle(ReceiverFix(52.0, 4.3, 1.0, 2.5, None), host_s=T + 10)  # no receiver time
    fixes = published(sink)
    assert {k for k, _ in sink.items} == {keys.ground_gps("f", "g1")}
    assert [f.seq for f in fixes] == [0, 1, 2, 3]
    assert [f.stamp_s for f in fixes] == [T, T + 1, T + 2, T + 10]
    assert bridge.counters.stale == 1 and bridge.counters.published == 4


def test_bridge_warns_of_a_receiver_clock_far_from_the_host(caplog):
    bridge = GpsBridge("g1", MemorySink(), warn_interval_s=10.0)
    with caplog.at_level(logging.WARNING, logger="sitl_sim.ground.gps_bridge"):
        for k in range(5):
            bridge.handle(ReceiverFix(52.0, 4.3, 1.0, 2.5, T + k), host_s=T + 3600 + k)
    assert bridge.counters.published == 5
    (record,) = caplog.records
    assert "-3600 s from this host's clock" in record.getMessage()


def test_bridge_host_stamps():
    sink = MemorySink()
    bridge = GpsBridge("g1", sink, stamp="host")
    bridge.handle(FIX, host_s=T + 100)
    assert published(sink)[0].stamp_s == T + 100


def test_bridge_refuses_bad_and_inaccurate_fixes():
    sink = MemorySink()
    bridge = GpsBridge("g1", sink, max_accuracy_m=20.0)
    assert bridge.handle(ReceiverFix(95.0, 4.3, 1.0, 2.5, T), T) is None
    assert bridge.handle(ReceiverFix(52.0, 4.3, 1.0, 0.0, T), T) is None
    assert bridge.handle(ReceiverFix(52.0, 4.3, 1.0, 25.0, T), T) is None
    assert bridge.counters.invalid == 2 and bridge.counters.inaccurate == 1
    assert bridge.handle(FIX, T) is not None and published(sink)[0].seq == 0
    with pytest.raises(MessageError):
        GpsBridge("g/1", sink)


def test_no_fix_is_logged_once_then_at_a_limited_rate(caplog):
    bridge = GpsBridge("g1", MemorySink(), warn_interval_s=10.0)
    with caplog.at_level(logging.INFO, logger="sitl_sim.ground.gps_bridge"):
        for k in range(30):  # 30 s without a fix at 1 Hz
            bridge.handle(NoFix("GGA fix quality 0"), T + k)
        bridge.handle(FIX, T + 30)
    messages = [r.getMessage() for r in caplog.records]
    assert messages[0].startswith("no fix (GGA fix quality 0)")
    assert sum(m.startswith("still no fix") for m in messages) == 2  # at 10 s and 20 s
    assert "9 more since the last warning" in messages[1]
    assert messages[-1].startswith("fix: 52.000000, 4.300000")
    assert bridge.counters.no_fix == 30


# -- gpsd -----------------------------------------------------------------------------
TPV = {"class": "TPV", "device": "/dev/ttyACM0", "mode": 3, "time": "2026-01-01T00:00:01.500Z",
       "lat": 52.0, "lon": 4.3, "altHAE": 12.0, "altMSL": -35.0, "geoidSep": 47.0,
       "epx": 3.0, "epy": 4.0, "eph": 6.0}


def test_tpv_reading():
    fix = tpv_reading(TPV)
    assert fix == ReceiverFix(52.0, 4.3, 12.0, 4.0 / SIGMA_PER_95_1D, T + 1.5)
    eph_only = {k: v for k, v in TPV.items() if k not in ("epx", "epy")}
    assert tpv_reading(eph_only).accuracy_m == pytest.approx(6.0 / SIGMA_PER_95_2D)
    msl = {k: v for k, v in TPV.items() if k != "altHAE"}
    assert tpv_reading(msl).alt_m == 12.0
    assert tpv_reading({**TPV, "mode": 2}) == NoFix("gpsd: 2-D fix")
    assert tpv_reading({**TPV, "mode": 1}) == NoFix("gpsd: no fix")
    assert tpv_reading({"class": "TPV", "mode": 0}) == NoFix("gpsd: no fix")
    for incomplete in ("lat", "altHAE", "eph"):
        partial = {k: v for k, v in TPV.items()
                   if k not in (incomplete, "altMSL", "alt", "epx", "epy")}
        assert tpv_reading(partial) is None
    assert tpv_reading({**TPV, "time": "soon"}).stamp_s is None
    assert tpv_reading({**TPV, "lat": True}) is None


def test_parse_endpoint():
    assert parse_endpoint("localhost") == ("localhost", 2947)
    assert parse_endpoint("10.0.0.2:3000") == ("10.0.0.2", 3000)
    assert parse_endpoint("[::1]:2948") == ("::1", 2948)
    assert parse_endpoint("[::1]") == ("::1", 2947)
    for bad in ("host:x", "host:0", ":2947", "host:70000"):
        with pytest.raises(ValueError):
            parse_endpoint(bad)


class FakeGpsd:
    """A TCP server speaking just enough of gpsd: it greets, waits for the WATCH, then
    writes the given chunks (split anywhere) and closes."""

    def __init__(self, chunks: list[bytes]) -> None:
        self.server = socket.create_server(("127.0.0.1", 0))
        self.port = self.server.getsockname()[1]
        self.chunks = chunks
        self.watch = b""
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        conn, _ = self.server.accept()
        with conn:
            conn.sendall(b'{"class":"VERSION","release":"3.22"}\n')
            self.watch = conn.recv(1024)
            for chunk in self.chunks:
                conn.sendall(chunk)
        self.server.close()


def test_gpsd_client_over_tcp():
    tpv = json.dumps(TPV).encode() + b"\n"
    chunks = [tpv[:10], tpv[10:] + b"not json\n" + b"[" * 100_000 + b"\n",
              json.dumps({**TPV, "device": "/dev/other"}).encode() + b"\n",
              json.dumps({**TPV, "time": "2026-01-01T00:00:02.500Z"}).encode() + b"\n"]
    server = FakeGpsd(chunks)
    client = GpsdClient("127.0.0.1", server.port, device="/dev/ttyACM0")
    client.open()
    readings = []
    with pytest.raises(SourceLost, match="closed the connection"):
        for _ in range(100):
            readings += client.read(1.0)
    client.close()
    assert server.watch == b'?WATCH={"enable":true,"json":true}\n'
    assert [r.stamp_s for r in readings] == [T + 1.5, T + 2.5]
    c = client.counters
    assert (c.tpv, c.bad_json, c.other) == (2, 1, 2) and c.dropped_bytes == 100_000


def test_gpsd_client_cannot_connect():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(SourceLost, match="cannot connect"):
        GpsdClient("127.0.0.1", port).open()


# -- MAVLink --------------------------------------------------------------------------
def frames(*messages, system: int = 7):
    mav = mavlink2.MAVLink(None, srcSystem=system, srcComponent=1)
    data = b"".join(m.pack(mav) for m in messages)
    return [f.msg for f in FrameReader(datagrams=False).feed(data)]


def position(boot_ms: int, lat: float = 52.0, lon: float = 4.3, alt_mm: int = 5000):
    return mavlink2.MAVLink_global_position_int_message(
        boot_ms, round(lat * 1e7), round(lon * 1e7), alt_mm, 0, 0, 0, 0, 0)


def gps_raw(fix_type: int = 3, eph: int = 120, h_acc: int = 0, alt_mm: int = 5000,
            alt_ellipsoid_mm: int = 52_000):
    return mavlink2.MAVLink_gps_raw_int_message(
        0, fix_type, 0, 0, alt_mm, eph, 150, 0, 0, 10, alt_ellipsoid_mm, h_acc, 0, 0, 0, 0)


def test_mavlink_fixes():
    fixes = MavlinkFixes(max_rate_hz=2.0, default_accuracy_m=3.0)
    msgs = frames(position(1000), gps_raw(),
                  mavlink2.MAVLink_system_time_message(int((T - 1.0) * 1e6), 1000),
                  position(1100), position(3600), gps_raw(h_acc=1500), position(4200),
                  gps_raw(fix_type=2), position(4800))
    out = [r for r in (fixes.apply(m, T + i) for i, m in enumerate(msgs)) if r is not None]
    first, second, third, no_fix = out
    assert first == ReceiverFix(52.0, 4.3, 5.0, 3.0, T)  # no GPS_RAW_INT yet: host time
    # From SYSTEM_TIME on, the vehicle's clock: boot 1100 ms is T - 0.9, too soon after
    # the first fix for 2 Hz; boot 3600 ms is T + 1.6.
    assert fixes.counters.decimated == 1
    assert second.stamp_s == pytest.approx(T + 1.6)
    assert second.accuracy_m == pytest.approx(1.2 * 4.0 / math.sqrt(2.0))  # eph x UERE
    assert second.alt_m == pytest.approx(5.0 + 47.0)  # + alt_ellipsoid - alt
    assert third.accuracy_m == pytest.approx(1.5 / math.sqrt(2.0))  # h_acc
    assert third.stamp_s == pytest.approx(T + 2.2)
    assert no_fix == NoFix("GPS_RAW_INT fix_type 2")
    assert fixes.system_id == 7 and fixes.counters.positions == 5


def test_mavlink_fixes_follow_one_system():
    fixes = MavlinkFixes(system_id=3)
    other = frames(position(1000), system=4)[0]
    assert fixes.apply(other, T) is None and fixes.counters.other_systems == 1
    mine = frames(position(1000, lat=0.0, lon=0.0), system=3)[0]
    assert isinstance(fixes.apply(mine, T), NoFix)
