"""The mission recorder: true metrics per period, command statistics, and its live inputs
(tlogs, the companions' reports, ground truth over Zenoh, telemetry over UDP)."""

import math
import socket
import struct
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.messages import CompanionReport, TruthSample, encode
from protocol.params import RadioParams
from protocol.scenario import Origin
from sitl_sim.harness.diagnostics import ReportLog
from sitl_sim.harness.recorder import (
    MissionRecorder,
    NetworkMetrics,
    PeriodRecord,
    command_stats,
    series_means,
)
from sitl_sim.harness.tlog import TlogFollower, TlogFormatError, parse_records, read_tlog

RADIO = RadioParams()
ORIGIN = Origin(52.0116, 4.3571, 0.0)


# -- the true metrics against a brute-force oracle ------------------------------------

def oracle_weights(pos: np.ndarray, is_uav: np.ndarray, radio: RadioParams) -> np.ndarray:
    """W_t in open space, straight from Eqs. 3-8: W_o = sigma^2 gamma D^alpha / (C P),
    plus W_ph once on every link with a UAV below the minimum altitude."""
    n = len(pos)
    w = np.zeros((n, n))
    low = is_uav & (pos[:, 2] < radio.min_uav_altitude_m)
    for i in range(n):
        for j in range(n):
            if i == j:
                continue
            d = math.dist(pos[i], pos[j])
            w[i, j] = (radio.noise_power_w * radio.snr_threshold * d ** radio.path_loss_exponent
                       / (radio.antenna_gain * radio.tx_power_w))
            if low[i] or low[j]:
                w[i, j] += radio.height_penalty
    return w


def oracle_metrics(w: np.ndarray, w_d: float) -> NetworkMetrics:
    """Prim by hand, then Eqs. 9-16 read literally off the doubled tree entries."""
    n = len(w)
    in_tree = [0]
    edges = []
    while len(in_tree) < n:
        best = min((w[i, j], i, j) for i in in_tree for j in range(n) if j not in in_tree)
        edges.append(best[0])
        in_tree.append(best[2])
    entries = sorted([e for e in edges for _ in range(2)], reverse=True)  # vec(W_t A')
    beta = sum(1 for e in entries if e > w_d)
    return NetworkMetrics(gmc=sum(entries), wcc=max(edges, default=0.0),
                          mgmc=sum(entries[:beta]), beta=beta,
                          weak_links=sum(1 for e in edges if e > w_d))


coord = st.floats(-450.0, 450.0, allow_nan=False)


@settings(max_examples=40, deadline=None)
@given(uav_xy=st.lists(st.tuples(coord, coord, st.floats(10.0, 150.0)), min_size=1,
                       max_size=3),
       ground_xy=st.lists(st.tuples(coord, coord), min_size=2, max_size=6),
       w_d=st.floats(0.5, 30.0))
def test_record_matches_the_paper_definitions(uav_xy, ground_xy, w_d):
    uav = np.array(uav_xy, dtype=float)
    ground = np.array([(x, y, 1.5) for x, y in ground_xy], dtype=float)
    rec = MissionRecorder(len(uav), len(ground), RADIO, None, w_d)
    r = rec.record(0.0, uav, ground)
    pos = np.concatenate([uav, ground])
    is_uav = np.arange(len(pos)) < len(uav)
    full = oracle_metrics(oracle_weights(pos, is_uav, RADIO), w_d)
    alone = oracle_metrics(oracle_weights(ground, is_uav[len(uav):], RADIO), w_d)
    for got, want in ((r.with_uavs, full), (r.ground_only, alone)):
        assert got.beta == want.beta and got.weak_links == want.weak_links
        assert got.beta == 2 * got.weak_links
        for name in ("gmc", "wcc", "mgmc"):
            assert getattr(got, name) == pytest.approx(getattr(want, name), rel=1e-9, abs=1e-12)
    np.testing.assert_array_equal(r.uav_pos_m, uav)
    assert rec.last_network is not None and rec.last_network.n == len(pos)


def test_fig7_style_example_two_weak_links():
    # Four ground nodes on a line, 700 m apart then 300 m apart: W = 34.3, 2.7, 34.3.
    ground = np.array([[0, 0, 0], [700, 0, 0], [1000, 0, 0], [1700, 0, 0]], dtype=float)
    rec = MissionRecorder(0, 4, RADIO, None, 20.0)
    r = rec.record(0.0, np.zeros((0, 3)), ground).ground_only
    assert r.weak_links == 2 and r.beta == 4
    assert r.mgmc == pytest.approx(4 * 34.3)
    assert r.wcc == pytest.approx(34.3)
    assert r.gmc == pytest.approx(2 * (34.3 + 34.3 + 2.7))


def test_recorder_rejects_bad_input():
    rec = MissionRecorder(1, 2, RADIO, None, 20.0)
    good_u, good_g = np.zeros((1, 3)), np.ones((2, 3))
    rec.record(1.0, good_u, good_g)
    with pytest.raises(ValueError, match="t_s"):
        rec.record(1.0, good_u, good_g)
    with pytest.raises(ValueError, match="uav_pos_m"):
        rec.record(2.0, np.zeros((2, 3)), good_g)
    with pytest.raises(ValueError, match="ground_pos_m"):
        rec.record(2.0, good_u, np.full((2, 3), np.nan))
    with pytest.raises(ValueError, match="desired_weight"):
        MissionRecorder(1, 2, RADIO, None, -1.0)


def _rec(t, mgmc_with, mgmc_alone, weak_with, weak_alone):
    def m(mgmc, weak):
        return NetworkMetrics(gmc=2 * mgmc, wcc=mgmc, mgmc=mgmc, beta=2 * weak, weak_links=weak)
    return PeriodRecord(t, m(mgmc_with, weak_with), m(mgmc_alone, weak_alone), np.zeros((0, 3)),
                        np.zeros((0, 3)))


def test_series_means():
    recs = [_rec(0.0, 10.0, 30.0, 1, 3), _rec(0.5, 20.0, 50.0, 0, 5)]
    m = series_means(recs)
    assert m["mean_mgmc_with_uavs"] == 15.0 and m["mean_mgmc_ground_only"] == 40.0
    assert m["mean_weak_links_with_uavs"] == 0.5 and m["mean_weak_links_ground_only"] == 4.0
    assert m["mean_beta_ground_only"] == 8.0
    assert all(math.isnan(v) for v in series_means([]).values())


# -- command statistics ----------------------------------------------------------------

def test_periodic_commands():
    s = command_stats(0.5 * np.arange(1, 41) + 3.2, 0.5)
    assert s.commands_sent == 40 and s.first_s == pytest.approx(3.7)
    assert s.max_command_gap_s == pytest.approx(0.5)
    assert s.jitter_p99_s == pytest.approx(0.0, abs=1e-12)
    assert s.mean_period_s == pytest.approx(0.5)


def test_a_missing_command_shows_as_a_gap():
    t = np.delete(0.5 * np.arange(20), 7)
    s = command_stats(t, 0.5)
    assert s.commands_sent == 19
    assert s.max_command_gap_s == pytest.approx(1.0)
    assert s.jitter_max_s == pytest.approx(0.5)


@settings(max_examples=60, deadline=None)
@given(n=st.integers(2, 200), eps=st.floats(0.0, 0.05), seed=st.integers(0, 2**32 - 1))
def test_jitter_is_bounded_by_twice_the_arrival_noise(n, eps, seed):
    rng = np.random.default_rng(seed)
    t = 0.5 * np.arange(n) + rng.uniform(-eps, eps, n)
    s = command_stats(rng.permutation(t), 0.5)  # order does not matter
    assert s.commands_sent == n
    assert s.jitter_max_s <= 2 * eps + 1e-12
    assert s.jitter_p99_s <= s.jitter_max_s
    assert s.max_command_gap_s <= 0.5 + 2 * eps + 1e-12
    assert s == command_stats(np.sort(t), 0.5)


def test_command_stats_edge_cases():
    assert command_stats([], 0.5).commands_sent == 0
    one = command_stats([2.0], 0.5)
    assert (one.commands_sent, one.first_s, one.max_command_gap_s) == (1, 2.0, 0.0)
    assert one.to_json()["mean_period_s"] is None
    with pytest.raises(ValueError, match="period_s"):
        command_stats([1.0, 2.0], 0.0)
    with pytest.raises(ValueError, match="arrivals_s"):
        command_stats([1.0, float("nan")], 0.5)


# -- tlogs -------------------------------------------------------------------------------

def _packets():
    from pymavlink.dialects.v10 import ardupilotmega as m1
    from pymavlink.dialects.v20 import ardupilotmega as m2

    v2 = m2.MAVLink(None, srcSystem=3, srcComponent=1)
    signed = m2.MAVLink(None, srcSystem=7, srcComponent=191)
    signed.signing.secret_key = bytes(range(32))
    signed.signing.sign_outgoing = True
    signed.signing.link_id = 1
    signed.signing.timestamp = 1
    v1 = m1.MAVLink(None, srcSystem=9, srcComponent=2)
    return [
        (m2.MAVLink_heartbeat_message(1, 3, 0, 15, 4, 3).pack(v2), 0, 3, 1),
        (m2.MAVLink_set_attitude_target_message(0, 3, 1, 198, [1, 0, 0, 0], 0, 0, 0, 0)
         .pack(signed), 82, 7, 191),
        (m1.MAVLink_heartbeat_message(1, 3, 0, 0, 4, 3).pack(v1), 0, 9, 2),
        (m2.MAVLink_statustext_message(6, b"hello").pack(v2), 253, 3, 1),
    ]


def _tlog_bytes(packets, t0=1.7e9):
    return b"".join(struct.pack(">Q", int((t0 + 0.25 * k) * 1e6)) + bytes(p)
                    for k, (p, *_) in enumerate(packets))


def test_parse_records_reads_headers_of_v1_v2_and_signed_packets(tmp_path):
    packets = _packets()
    data = _tlog_bytes(packets)
    records, used = parse_records(data)
    assert used == len(data)
    assert [(r.msg_id, r.src_system, r.src_component) for r in records] == \
        [(mid, sys_, comp) for _, mid, sys_, comp in packets]
    assert [r.version for r in records] == [2, 2, 1, 2]
    assert [r.stamp_s for r in records] == pytest.approx([1.7e9 + 0.25 * k for k in range(4)])
    assert [r.packet for r in records] == [bytes(p) for p, *_ in packets]
    # pymavlink's own tlog reader agrees.
    path = tmp_path / "x.tlog"
    path.write_bytes(data)
    from pymavlink import mavutil

    log = mavutil.mavlink_connection(str(path), dialect="ardupilotmega")
    ids = []
    while (m := log.recv_match()) is not None:
        ids.append((m.get_msgId(), m.get_srcSystem(), round(m._timestamp, 3)))
    assert ids == [(r.msg_id, r.src_system, round(r.stamp_s, 3)) for r in records]
    assert read_tlog(path) == records


@given(cut=st.integers(0, 200))
def test_a_partial_record_waits(cut):
    data = _tlog_bytes(_packets())
    cut = min(cut, len(data))
    head, used = parse_records(data[:cut])
    whole, _ = parse_records(data)
    assert head == whole[:len(head)]
    assert used == sum(8 + len(r.packet) for r in head)


def test_follower_reads_a_growing_file(tmp_path):
    path = tmp_path / "growing.tlog"
    f = TlogFollower(path)
    assert f.poll() == []  # not created yet
    data = _tlog_bytes(_packets())
    half = len(data) // 2
    path.write_bytes(data[:half])
    first = f.poll()
    with open(path, "ab") as out:
        out.write(data[half:])
    rest = f.poll()
    assert [r.msg_id for r in first + rest] == [0, 82, 0, 253]
    assert f.records_read == 4 and f.poll() == []


def test_garbage_is_a_format_error(tmp_path):
    bad = struct.pack(">Q", 1) + b"\x00\x01\x02\x03garbage"
    with pytest.raises(TlogFormatError, match="start byte"):
        parse_records(bad)
    path = tmp_path / "bad.tlog"
    path.write_bytes(bad)
    f = TlogFollower(path)
    assert f.poll() == [] and f.broken


# -- the companions' reports -------------------------------------------------------------

def _report(seq: int, t: float, peers: tuple[int, ...], link: str = "engaged", *,
            final: bool = False, uav_id: int = 1) -> CompanionReport:
    counters = {"ticks": seq, "plans_made": seq - 1, "plan_conflicts": 0,
                "plans_substituted": 0, "shed_fix_other_keys": 2, "shed_plan_known_bytes": 1}
    return CompanionReport(uav_id, seq - 1, link, peers, seq - 1, counters, final, seq, t)


T0 = 1.7e9


def test_report_log_answers_what_the_companion_used():
    log = ReportLog(1)
    # Ticks every 0.5 s: UAV 2 from the second, UAV 3 from the third; 2 withdrawn at
    # 8.0 s, 3 timed out at 13.0 s and back at 14.0 s; one report (seq 20) lost.
    peers = {k: tuple(p for p, up in ((2, 1 <= k < 16), (3, 2 <= k < 26 or k >= 28)) if up)
             for k in range(32)}
    for k in range(32):
        if k != 19:
            assert log.add(_report(k + 1, T0 + 0.5 * k, peers[k],
                                   "waiting" if k == 0 else "engaged"))
    assert log.add(_report(33, T0 + 16.0, peers[31], final=True))
    assert not log.add(_report(33, T0 + 16.0, peers[31]))  # a duplicate
    assert not log.add(_report(5, T0 + 2.0, ()))  # an old one
    assert not log.add(_report(34, T0 + 16.5, (), uav_id=2))  # another UAV's
    assert (log.reports, log.missed, log.dropped, log.restarts) == (32, 1, 3, 0)
    assert log.peers_seen == (2, 3) and log.max_peers == 2
    assert log.first_drop_after(2, T0) == T0 + 8.0
    assert log.first_drop_after(3, T0) == T0 + 13.0
    assert log.first_drop_after(3, T0 + 13.5) is None  # back at 14.0, never dropped again
    assert log.first_drop_after(2, T0 + 8.001) is None
    assert log.peers_from(T0 + 8.0) == {(3,), ()}
    assert log.peers_from(T0 + 14.0) == {(3,)}
    d = log.diagnostics(T0)
    assert (d.reports, d.reports_missed, d.final, d.last_tick, d.link) == (32, 1, True, 32,
                                                                            "engaged")
    assert d.link_changes == ((0.0, "waiting"), (0.5, "engaged"))
    assert (d.ticks, d.plans_made, d.inputs_shed) == (33, 32, 3)
    assert d.to_json()["peers_seen"] == [2, 3]
    # Memory: one run per change of the peer set, not one per report.
    assert len(log.peer_runs) == 6


def test_report_log_takes_a_restarted_companion():
    log = ReportLog(1)
    for k in range(4):
        log.add(_report(k + 1, T0 + 0.5 * k, (2,)))
    assert log.add(_report(1, T0 + 10.0, ()))  # seq 1 again, later: a restart
    assert (log.reports, log.restarts, log.last.seq) == (5, 1, 1)
    assert not log.add(_report(3, T0 + 1.0, (2,)))  # the previous run's, late
    assert ReportLog(4).diagnostics(None).to_json()["reports"] == 0


# -- live inputs -----------------------------------------------------------------------

@pytest.fixture
def zenoh_pair():
    """A plain Zenoh session that publishes and the harness's bus that listens."""
    import zenoh

    from protocol.links.bus import ZenohBus
    from sitl_sim.harness.router import EmbeddedRouter, session_config

    with EmbeddedRouter() as router:
        a = zenoh.open(session_config("client", connect=[router.endpoint]))
        b = ZenohBus(session_config("client", connect=[router.endpoint]))
        yield a, b
        a.close()
        b.close()


def _wait(pred, timeout_s=5.0):
    deadline = time.monotonic() + timeout_s
    while not pred():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.02)


@pytest.mark.system  # real Zenoh / UDP on the real clock (tests/conftest.py)
def test_truth_follower_assembles_epochs(zenoh_pair):
    from protocol import keys
    from sitl_sim.harness.live import TruthFollower

    pub, sub = zenoh_pair
    follower = TruthFollower(sub, ["a", "b"])
    time.sleep(0.3)
    t0 = 1.7e9

    def put(gid, seq, x):
        pub.put(keys.truth_ground("default", gid),
                encode(TruthSample(gid, (x, 0.0, 1.5), seq, t0 + 0.5 * seq)))

    put("a", 0, 1.0)
    put("b", 0, 2.0)
    put("a", 1, 3.0)  # b's sample 1 is lost
    put("a", 2, 5.0)
    put("b", 2, 6.0)
    pub.put(keys.truth_ground("default", "a"), b"not json")
    epochs: list = []
    _wait(lambda: epochs.extend(follower.poll()) or len(epochs) >= 3)
    assert [e.seq for e in epochs] == [0, 1, 2]
    assert [e.complete for e in epochs] == [True, False, True]
    assert [e.positions_m[:, 0].tolist() for e in epochs] == [[1, 2], [3, 2], [5, 6]]
    assert epochs[2].stamp_s == t0 + 1.0
    _wait(lambda: follower.poll() == [] and follower.invalid == 1)
    follower.close()


@pytest.mark.system  # real Zenoh / UDP on the real clock (tests/conftest.py)
def test_aircraft_listener_positions_modes_and_boot(tmp_path):
    from protocol.mavlink_commands import PlaneMode, mavlink2, set_mode
    from protocol.scenario import load_scenario
    from sitl_sim.autopilot.autopilot import Autopilot, AutopilotConfig
    from sitl_sim.harness.live import AircraftListener
    from sitl_sim.scenarios import DEFAULT_SCENARIO

    sc = load_scenario(DEFAULT_SCENARIO)
    listener = AircraftListener([1], sc.origin)
    ap = Autopilot(AutopilotConfig.from_scenario(sc, 1))
    mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
    gcs = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
    out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    port = listener.port(1)
    assert listener.link_url(1) == f"udpout:127.0.0.1:{port}"
    boot = time.time()
    try:
        def send(items):
            for item in items:
                out.sendto(item.msg.pack(mav), ("127.0.0.1", port))

        send(ap.startup())
        for k in range(1, 26):
            if k == 10:
                msg = gcs.decode(bytearray(set_mode("GUIDED", target_system=1).pack(gcs)))
                send(ap.handle(msg))
            send(ap.advance(k * 0.02))
        deadline = time.monotonic() + 3.0
        while time.monotonic() < deadline and len(listener.modes(1)) < 2:
            listener.wait(0.05)
            listener.poll()
        t = listener.telemetry(1)
        assert [m.mode_number for m in listener.modes(1)] == [PlaneMode.LOITER, PlaneMode.GUIDED]
        assert listener.mode_number(1) == PlaneMode.GUIDED
        np.testing.assert_allclose(t.pos_enu_m, ap.state.pos_enu_m, atol=0.05)
        # Boot time: reception minus time_boot_ms, within the test's own sending time.
        assert abs(listener.boot_unix_s(1) - boot) < 0.5
        p = listener.position_at(1, time.time() + 100.0)  # held after the last reception
        np.testing.assert_allclose(p, t.pos_enu_m)
        assert listener.counts()[1]["bad"] == 0
    finally:
        out.close()
        listener.close()
