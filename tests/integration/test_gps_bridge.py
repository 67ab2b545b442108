"""`relay-gps-bridge` as real processes: a real gpsd (gpsfake) with a live companion, an
NMEA log file, and a pty standing in for a serial receiver that is unplugged.

The log is tests/data/ground_g1.nmea (`tests.data.ground_nmea`), made to start now so
that the receiver's stamps are current. The replays at the recorded pace (the file, and
gpsd) take the same 40 epochs from a 5 Hz receiver: every feature of the log (the void
epochs of the tunnel, the bad checksums, the noise) in 8 s rather than 40. The test's
Zenoh router records what the bridge publishes; the companion is the real
`CompanionService` of `relay-companion`, built from its own command line and run in this
process so that its tracker can be read.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import socket
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from protocol import keys
from protocol.geodesy import enu_from_geodetic
from protocol.messages import GroundFix, decode_as
from protocol.scenario import load_scenario
from tests.data.ground_nmea import (
    OUTAGE,
    SCENARIO,
    epoch_lines,
    logged_positions,
    nmea_log,
)
from tests.hardening.support import zenoh_session
from tests.processes import Recorder, free_port, log_lines, start, stop

pytestmark = pytest.mark.system

BRIDGE = "sitl_sim.ground.gps_bridge_cli"
GPS_KEY = keys.ground_gps("default", "g1")
UERE_M = 4.0
REPLAY_RATE_HZ = 5.0  # the paced replays: 40 epochs in 8 s


@pytest.fixture
def router():
    port = free_port(socket.SOCK_STREAM)
    session = zenoh_session(f"tcp/127.0.0.1:{port}")
    rec = Recorder()
    sub = session.declare_subscriber(keys.ground_gps_all("default"), rec)
    yield f"tcp/127.0.0.1:{port}", rec
    sub.undeclare()
    session.close()


def fixes_of(rec: Recorder) -> list[GroundFix]:
    return [decode_as(GroundFix, p) for _, k, _, p in rec.snapshot() if k == GPS_KEY]


def wait_for(predicate, timeout_s: float, what: str) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out waiting for {what}")


def check_against_log(fixes: list[GroundFix], text: str) -> None:
    """Every fix is an epoch of the log: its receiver time, position, and HDOP x UERE."""
    logged = {round(t, 3): (lat, lon, h, hdop) for t, lat, lon, h, hdop in
              logged_positions(text)}
    for f in fixes:
        lat, lon, h, hdop = logged[round(f.stamp_s, 3)]
        assert abs(f.lat_deg - lat) < 1e-9 and abs(f.lon_deg - lon) < 1e-9
        assert abs(f.alt_m - h) < 1e-6
        assert f.accuracy_m == pytest.approx(hdop * UERE_M / math.sqrt(2.0))
    assert [f.seq for f in fixes] == list(range(fixes[0].seq, fixes[0].seq + len(fixes)))
    assert all(b.stamp_s > a.stamp_s for a, b in zip(fixes, fixes[1:], strict=False))


def test_nmea_file_replay(tmp_path, router):
    endpoint, rec = router
    text = nmea_log(time.time() + 1.0, REPLAY_RATE_HZ)
    log_file = tmp_path / "g1.nmea"
    log_file.write_text(text, newline="")
    out = tmp_path / "bridge.log"
    proc = start([BRIDGE, "--id", "g1", "--nmea", str(log_file), "--zenoh-mode", "client",
                  "--zenoh-connect", endpoint, "--summary-s", "5"], out)
    try:
        assert proc.wait(timeout=120) == 0, out.read_text()  # the run ends with the file
    finally:
        stop(proc)
    time.sleep(0.5)
    fixes = fixes_of(rec)
    expected = logged_positions(text)
    # Every epoch with a valid GGA but the first, which may go out before the router has
    # told the new client about the subscriber.
    assert len(expected) - 1 <= len(fixes) <= len(expected) == 40 - len(OUTAGE) - 1
    check_against_log(fixes, text)
    assert fixes[-1].seq == len(expected) - 1
    # Replayed at the recorded pace, not as fast as the file reads.
    arrivals = [t for t, k, _, _ in rec.snapshot() if k == GPS_KEY]
    assert arrivals[-1] - arrivals[0] >= 0.9 * (fixes[-1].stamp_s - fixes[0].stamp_s)
    lines = [line for _, _, line in log_lines(out)]
    assert any("no fix (RMC status void)" in line for line in lines)
    summary = [line for line in lines if "published 35 fixes" in line][-1]
    assert "no fix 4" in summary and "bad_checksum 2" in summary and "malformed 1" in summary
    assert any("end of the log" in line for line in lines)


def test_nmea_serial_device_unplugged_and_back(tmp_path, router):
    """A pty is the serial receiver; the bridge opens it by a stable symlink (as udev's
    /dev/serial/by-id/ names are), loses it when it is unplugged, and finds it again."""
    endpoint, rec = router
    epochs = epoch_lines(nmea_log(time.time()))[:16]
    link = tmp_path / "gps0"
    master, slave = os.openpty()
    link.symlink_to(os.ttyname(slave))
    out = tmp_path / "bridge.log"
    proc = start([BRIDGE, "--id", "g1", "--nmea", str(link), "--baud", "38400",
                  "--retry-s", "0.2", "--zenoh-mode", "client", "--zenoh-connect", endpoint],
                 out)
    try:
        wait_for(lambda: any("reading " in line for _, _, line in log_lines(out)), 30,
                 "the bridge to open the device")
        for chunk in epochs[:8]:
            os.write(master, chunk.encode())
            time.sleep(0.1)
        wait_for(lambda: len(fixes_of(rec)) >= 7, 10, "the first fixes")
        os.close(master)  # unplugged
        os.close(slave)
        wait_for(lambda: any("reconnecting" in line for _, _, line in log_lines(out)), 10,
                 "the bridge to notice")
        link.unlink()
        master, slave = os.openpty()  # plugged in again, under another pts number
        link.symlink_to(os.ttyname(slave))
        wait_for(lambda: sum("reading " in line for _, _, line in log_lines(out)) >= 2, 10,
                 "the bridge to reopen the device")
        for chunk in epochs[8:]:
            os.write(master, chunk.encode())
            time.sleep(0.1)
        wait_for(lambda: len(fixes_of(rec)) >= 14, 10, "the fixes after the reconnection")
    finally:
        stop(proc)
        os.close(master)
        os.close(slave)
    assert proc.returncode == 0
    fixes = fixes_of(rec)
    check_against_log(fixes, "".join(epochs))
    assert len(fixes) == 16  # the epoch with the bad RMC keeps its GGA, so its fix


# -- gpsd -----------------------------------------------------------------------------
def _gpsfake(log_path: Path, port: int, out: Path) -> subprocess.Popen:
    # -1: once through the log; -n: gpsd reads the receiver without waiting for a client
    # (gpsd -n, as receivers are usually run), so it has found the sentences' rhythm when
    # the bridge connects; -c: seconds between sentences (3 per epoch, at the log's rate).
    with open(out, "ab") as f:
        return subprocess.Popen(["gpsfake", "-1", "-n", "-q", "-P", str(port), "-c",
                                 f"{1.0 / (3 * REPLAY_RATE_HZ):.4f}", str(log_path)],
                                stdout=f, stderr=subprocess.STDOUT)


def _require_gpsfake() -> None:
    if shutil.which("gpsfake") and shutil.which("gpsd"):
        return
    if os.environ.get("CI"):
        raise AssertionError("gpsd and gpsfake are missing: .ci/run installs gpsd and "
                             "gpsd-clients")
    pytest.skip("gpsd / gpsfake not installed (apt-get install gpsd gpsd-clients)")


class CompanionTracks:
    """The real relay-companion service in a thread, and its track of g1 sampled."""

    def __init__(self, endpoint: str) -> None:
        from companion.daemon.cli import build_parser, config_from_args
        from companion.daemon.service import CompanionService

        mav_port = free_port(socket.SOCK_DGRAM)
        args = build_parser().parse_args([
            "--scenario", str(SCENARIO), "--uav-id", "1", "--planner", "none",
            "--zenoh-connect", endpoint, "--mavlink", f"udpin:127.0.0.1:{mav_port}"])
        self.service = CompanionService(config_from_args(args))
        self.samples: dict[float, tuple[float, float]] = {}
        self._stop = threading.Event()
        self._run = threading.Thread(target=self.service.run, daemon=True)
        self._sampler = threading.Thread(target=self._sample, daemon=True)

    def __enter__(self):
        self._run.start()
        wait_for(lambda: self.service.bus is not None, 120, "the companion to start")
        self._sampler.start()
        return self

    def _sample(self) -> None:
        from companion.tracking.motion_models import POS_INDEX

        while not self._stop.is_set():
            core = self.service.core
            if core is not None and "g1" in core.tracker:
                state = core.tracker.track("g1").state  # one frozen posterior
                if state is not None:
                    x = np.asarray(state.x)
                    self.samples[state.stamp_s] = (float(x[POS_INDEX[0]]),
                                                   float(x[POS_INDEX[1]]))
            self._stop.wait(0.02)

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._sampler.join(5)
        self.service.should_exit = True
        self._run.join(30)


def test_gpsd_bridge_feeds_a_live_companion(tmp_path, router):
    """gpsfake replays the log into a real gpsd in two runs (gpsd goes away in between,
    at the tunnel), relay-gps-bridge --gpsd publishes it, and the companion's track of g1
    stays within 5 m of every logged position."""
    _require_gpsfake()
    endpoint, rec = router
    gpsd_port = free_port(socket.SOCK_STREAM)
    gpsd_log = tmp_path / "gpsfake.log"
    out = tmp_path / "bridge.log"
    with CompanionTracks(endpoint) as companion:
        text = nmea_log(time.time() + 3.0, REPLAY_RATE_HZ)  # the receiver's clock: the host's
        epochs = epoch_lines(text)
        halves = (tmp_path / "first.nmea", tmp_path / "second.nmea")
        halves[0].write_text("".join(epochs[:OUTAGE.start]), newline="")
        halves[1].write_text("".join(epochs[OUTAGE.start:]), newline="")
        last_stamps = (logged_positions(halves[0].read_text())[-1][0], logged_positions(
            text)[-1][0])
        # The bridge comes first: gpsd is not there yet, so it retries.
        bridge = start([BRIDGE, "--id", "g1", "--gpsd", f"127.0.0.1:{gpsd_port}",
                        "--retry-s", "0.5", "--zenoh-mode", "client", "--zenoh-connect",
                        endpoint, "--summary-s", "5"], out)
        try:
            wait_for(lambda: any("cannot connect" in line for _, _, line in log_lines(out)),
                     30, "the bridge to try gpsd")
            for half, last in zip(halves, last_stamps, strict=True):
                fake = _gpsfake(half, gpsd_port, gpsd_log)
                try:
                    wait_for(lambda last=last: any(abs(f.stamp_s - last) < 1e-3
                                                   for f in fixes_of(rec)),
                             90, f"the last fix of {half.name}")
                finally:
                    stop(fake)  # gpsd goes away
            time.sleep(1.0)
        finally:
            stop(bridge)
        counters = companion.service.core.counters
    assert bridge.returncode == 0
    lines = [line for _, _, line in log_lines(out)]
    assert sum("reading gpsd" in line for line in lines) == 2
    assert any("closed the connection; reconnecting" in line for line in lines)

    fixes = fixes_of(rec)
    logged = logged_positions(text)
    assert len(fixes) >= 0.8 * len(logged)  # gpsd drops an epoch or two as it starts
    assert [f.seq for f in fixes] == list(range(len(fixes)))
    assert all(b.stamp_s > a.stamp_s for a, b in zip(fixes, fixes[1:], strict=False))
    by_time = {round(t, 3): (lat, lon, h) for t, lat, lon, h, _ in logged}
    origin = load_scenario(SCENARIO).origin
    for f in fixes:  # gpsd's TPV: the logged position, and its eph (95 %) as 1 sigma
        lat, lon, h = by_time[round(f.stamp_s, 3)]
        assert abs(f.lat_deg - lat) < 1e-8 and abs(f.lon_deg - lon) < 1e-8
        assert abs(f.alt_m - h) < 1e-3
    # gpsd's eph is HDOP x its UERE (about 19 m): 15-23 m here, 6-9.4 m as 1 sigma. Right
    # after the tunnel gpsd still holds the void epochs' HDOP of 99.9 for a fix or two.
    sigmas = sorted(f.accuracy_m for f in fixes)
    assert 5.0 < sigmas[0] and sigmas[-3] < 10.0

    assert counters.fixes_accepted == len(fixes)
    assert counters.fixes_invalid == counters.fixes_misdated == counters.fixes_rejected == 0
    errors = []
    for stamp, (e, n) in companion.samples.items():
        lat, lon, h = by_time[round(stamp, 3)]
        e0, n0, _ = (float(v) for v in enu_from_geodetic(lat, lon, h, origin))
        errors.append(math.hypot(e - e0, n - n0))
    assert len(errors) >= 0.9 * len(fixes)
    report = {"fixes": len(fixes), "tracked": len(errors), "max_m": max(errors),
              "median_m": float(np.median(errors)), "rms_m": float(np.sqrt(np.mean(
                  np.square(errors))))}
    (tmp_path / "track_error.json").write_text(json.dumps(report))
    print(f"gpsd -> relay-gps-bridge -> companion track error: {report}")
    assert max(errors) <= 5.0


def test_nmea_over_tcp_url_reconnects(tmp_path, router):
    """--nmea socket://HOST:PORT (a receiver or a phone app serving NMEA over TCP): the
    server closes the connection, comes back, and the bridge carries on."""
    endpoint, rec = router
    epochs = epoch_lines(nmea_log(time.time()))[:12]
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    out = tmp_path / "bridge.log"
    proc = start([BRIDGE, "--id", "g1", "--nmea", f"socket://127.0.0.1:{port}",
                  "--retry-s", "0.2", "--zenoh-mode", "client", "--zenoh-connect", endpoint],
                 out)
    try:
        server.settimeout(30)
        for part, want in ((epochs[:6], 5), (epochs[6:], 11)):
            conn, _ = server.accept()
            with conn:
                for chunk in part:
                    conn.sendall(chunk.encode())
                    time.sleep(0.1)
                wait_for(lambda want=want: len(fixes_of(rec)) >= want, 10, "the fixes")
            # closed: the receiver went away; the bridge reconnects to the next accept()
    finally:
        stop(proc)
        server.close()
    assert proc.returncode == 0
    fixes = fixes_of(rec)
    check_against_log(fixes, "".join(epochs))
    assert len(fixes) >= 11 and fixes[-1].seq == len(fixes) - 1
    assert any("socket disconnected; reconnecting" in line for _, _, line in log_lines(out))
