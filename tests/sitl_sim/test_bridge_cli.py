"""The bridges' command lines: --help, one-line errors with exit 2, and SIGTERM while the
source is away (a real process)."""

from __future__ import annotations

import signal
import socket
import time

import pytest

from sitl_sim.ground import gps_bridge_cli, mavlink_bridge_cli
from tests.processes import free_port, log_lines, start


@pytest.mark.parametrize("cli", [gps_bridge_cli, mavlink_bridge_cli])
def test_help_explains_itself(cli, capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "GroundFix" in out and "--zenoh-connect" in out and "examples:" in out


GPS_CASES = [
    (["--id", "g1"], "one of the arguments --gpsd --nmea is required"),
    (["--id", "g1", "--gpsd", "h", "--nmea", "f"], "not allowed with argument"),
    (["--id", "g 1", "--gpsd", "h"], "--id: invalid key chunk"),
    (["--id", "g1", "--gpsd", "h:port"], "--gpsd: expected HOST:PORT"),
    (["--id", "g1", "--nmea", "missing.nmea"], "--nmea: no such file or device"),
    (["--id", "g1", "--nmea", "/dev/ttyUSB9", "--baud", "0"], "--baud: must be > 0"),
    (["--id", "g1", "--nmea", "/dev/ttyUSB9", "--uere-m", "nan"], "--uere-m: must be"),
    (["--id", "g1", "--gpsd", "h", "--retry-s", "-1"], "--retry-s: must be"),
    (["--id", "g1", "--gpsd", "h", "--fleet", "a/b"], "--fleet: invalid key chunk"),
    (["--id", "g1", "--gpsd", "h", "--zenoh-config", "nope.json5"], "--zenoh-config"),
    (["--id", "g1", "--nmea", "x", "--bau", "1"], "unrecognized arguments: --bau"),  # no abbrev.
]
MAVLINK_CASES = [
    (["--id", "g7"], "the following arguments are required: --mavlink"),
    (["--id", "g7", "--mavlink", "udpin:127.0.0.1"], "expected udpin:HOST:PORT"),
    (["--id", "g7", "--mavlink", "somewhere"], "use udpin:HOST:PORT"),
    (["--id", "g7", "--mavlink", "udpin:127.0.0.1:1", "--system", "0"], "--system"),
    (["--id", "g7", "--mavlink", "udpin:127.0.0.1:1", "--max-rate-hz", "0"], "--max-rate-hz"),
    (["--id", "g7", "--mavlink", "udpin:127.0.0.1:1", "--signing-key", "nope.key"],
     "--signing-key: cannot read"),
]


@pytest.mark.parametrize("cli, argv, message",
                         [(gps_bridge_cli, *c) for c in GPS_CASES]
                         + [(mavlink_bridge_cli, *c) for c in MAVLINK_CASES])
def test_bad_flags(cli, argv, message, capsys):
    try:
        code = cli.main(argv)
    except SystemExit as exc:
        code = exc.code
    assert code == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1


@pytest.mark.system
def test_sigterm_while_gpsd_is_away(tmp_path):
    port = free_port(socket.SOCK_STREAM)  # nothing listens there
    out = tmp_path / "bridge.log"
    proc = start(["sitl_sim.ground.gps_bridge_cli", "--id", "g1", "--gpsd",
                  f"127.0.0.1:{port}", "--retry-s", "0.3",
                  "--zenoh-listen", f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"], out)
    try:
        deadline = time.monotonic() + 30
        while not any("cannot connect" in line for _, _, line in log_lines(out)):
            assert time.monotonic() < deadline and proc.poll() is None, out.read_text()
            time.sleep(0.1)
        time.sleep(1.0)  # a few more retries, rate-limited in the log
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=10) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    lines = [line for _, _, line in log_lines(out)]
    assert sum("cannot connect" in line for line in lines) == 1
    assert any("SIGTERM: stopping" in line for line in lines) and "stopped" in lines[-1]
