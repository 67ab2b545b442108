"""Identity and ports: no second process can take a companion's autopilot or its UAV id.

Real processes:

* a ``udpin:`` MAVLink port already bound on this host (by another socket, or by a
  running relay-companion) is one error line naming ``--mavlink``, exit 2, before any
  loading (the socket has no SO_REUSEADDR, so the port cannot be shared);
* a relay-companion whose UAV id's liveliness token is alive in its fleet exits 2 with
  one line naming ``--uav-id``; with ``--takeover`` it starts and says so;
* after a SIGKILL the router drops the old token at once, so a restart is not refused
  and commands its autopilot again within 5 s (tests/hardening/test_restart.py
  measures the whole rejoin);
* no console script accepts an abbreviated option.
"""

from __future__ import annotations

import socket
import subprocess
import time

import pytest

from tests.hardening.support import (
    BIN,
    RELAY_COMPANION,
    RELAY_SITL,
    Relay,
    client_config,
    companion,
    free_port,
    sitl,
    stop_all,
    write_scenario,
    zenoh_listen,
    zenoh_session,
)

pytestmark = [pytest.mark.system, pytest.mark.timeout(180)]

_FIRST_COMMAND = r"tick \d+: u=\S+ rad/s \((plan|hold)\)"


def _run(args: list[str], timeout_s: float = 60.0) -> tuple[subprocess.CompletedProcess, float]:
    t0 = time.monotonic()
    out = subprocess.run(args, capture_output=True, text=True, timeout=timeout_s)
    return out, time.monotonic() - t0


def _error_lines(out: subprocess.CompletedProcess) -> list[str]:
    return [line for line in out.stderr.splitlines() if "error:" in line]


def test_a_udpin_port_in_use_is_one_error_line_and_exit_2(tmp_path, figures):
    scenario = write_scenario(tmp_path)
    port = free_port()
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # plain bind, no SO_REUSEADDR
    holder.bind(("127.0.0.1", port))
    try:
        out, took = _run([RELAY_COMPANION, "--scenario", str(scenario), "--uav-id", "1",
                          "--mavlink", f"udpin:127.0.0.1:{port}", "--zenoh-listen",
                          zenoh_listen()])
    finally:
        holder.close()
    lines = _error_lines(out)
    assert out.returncode == 2, out.stderr[-2000:]
    assert len(lines) == 1 and "--mavlink" in lines[0] and "already in use" in lines[0], lines
    assert "Traceback" not in out.stderr
    assert "warmed up" not in out.stderr  # refused before any loading
    print(f"\nport in use: exit {out.returncode} after {took:.2f} s: {lines[0]}")
    figures("identity.port_in_use.exit_code", out.returncode)
    figures("identity.port_in_use.exit_after_s", took)
    figures("identity.port_in_use.error_lines", len(lines))


def test_a_second_companion_on_the_same_port_is_refused(tmp_path, figures):
    scenario = write_scenario(tmp_path)
    port = free_port()
    first = companion(tmp_path, scenario, port, name="first")
    try:
        assert first.wait_log(r"relay-companion UAV 1 ready", 120), first.tail()
        out, _ = _run([RELAY_COMPANION, "--scenario", str(scenario), "--uav-id", "2",
                       "--mavlink", f"udpin:127.0.0.1:{port}", "--zenoh-listen",
                       zenoh_listen()])
        assert first.alive(), first.tail()
    finally:
        stop_all([first])
    lines = _error_lines(out)
    assert out.returncode == 2 and len(lines) == 1 and "already in use" in lines[0], out.stderr
    figures("identity.second_companion.exit_code", out.returncode)


def test_a_uav_id_already_alive_is_refused_unless_takeover(tmp_path, figures):
    scenario = write_scenario(tmp_path)
    endpoint = zenoh_listen()
    session = zenoh_session(endpoint)
    zenoh = ("--zenoh-config", str(client_config(tmp_path, endpoint)))
    first = companion(tmp_path, scenario, free_port(), zenoh=zenoh, name="first")
    second = None
    try:
        assert first.wait_log(r"relay-companion UAV 1 ready", 120), first.tail()
        out, took = _run([RELAY_COMPANION, "--scenario", str(scenario), "--uav-id", "1",
                          "--mavlink", f"udpin:127.0.0.1:{free_port()}", *zenoh])
        lines = _error_lines(out)
        assert out.returncode == 2, out.stderr[-2000:]
        assert len(lines) == 1 and "--uav-id" in lines[0] and "already alive" in lines[0] \
            and "--takeover" in lines[0], lines
        assert "warmed up" not in out.stderr and "Traceback" not in out.stderr
        assert first.alive(), first.tail()
        # A deliberate restart while the old process is still registered.
        second = companion(tmp_path, scenario, free_port(), "--takeover", zenoh=zenoh,
                           name="takeover")
        assert second.wait_log(r"relay-companion UAV 1 ready", 120), second.tail()
        assert "--takeover: UAV 1's token is alive" in second.log()
        code, _ = second.stop()
        assert code == 0, second.tail()
    finally:
        stop_all([second, first])
        session.close()
    print(f"\nduplicate UAV id: exit 2 after {took:.2f} s: {lines[0]}")
    figures("identity.duplicate_id.exit_code", out.returncode)
    figures("identity.duplicate_id.exit_after_s", took)


def test_a_restart_after_sigkill_is_not_refused_and_commands_within_5_s(tmp_path, figures):
    scenario = write_scenario(tmp_path)
    endpoint = zenoh_listen()
    session = zenoh_session(endpoint)
    zenoh = ("--zenoh-config", str(client_config(tmp_path, endpoint)))
    port = free_port()
    relay = Relay(port)
    ap = sitl(tmp_path, scenario, [relay.link])
    first = companion(tmp_path, scenario, port, zenoh=zenoh, name="first")
    again = None
    try:
        assert first.wait_log(_FIRST_COMMAND, 120), first.tail() + ap.tail()
        first.kill()  # SIGKILL: no clean shutdown, the token is not withdrawn by us
        again = companion(tmp_path, scenario, port, zenoh=zenoh, name="again")
        t_start = again.started_s
        assert again.wait_log(_FIRST_COMMAND, 30), again.tail()
        cmds = relay.commands(since_s=t_start)
        assert cmds.size, again.tail()
        assert cmds[0] - t_start <= 5.0, (cmds[0] - t_start, again.tail())
        assert "already alive" not in again.log()
    finally:
        stop_all([again, first, ap])
        relay.close()
        session.close()
    print(f"\nrestart after SIGKILL: first command {cmds[0] - t_start:.2f} s after the start")
    figures("identity.restart_after_kill.first_command_s", float(cmds[0] - t_start))


@pytest.mark.parametrize("args", [
    [RELAY_COMPANION, "--scen", "s.json", "--uav-id", "1"],
    [RELAY_COMPANION, "--scenario", "s.json", "--uav-id", "1", "--fau", "planner-hang-after=1"],
    [RELAY_COMPANION, "--scenario", "s.json", "--uav-id", "1", "--take"],
    [RELAY_SITL, "--scenario", "s.json", "--uav", "1"],
    [str(BIN / "relay-ground"), "--scenario", "s.json", "--dur", "1"],
    [str(BIN / "relay-sim"), "--verb", "bench", "input"],
    [str(BIN / "relay-sim"), "bench", "input", "--rep", "1"],
    [str(BIN / "relay-sim"), "router", "--list", "tcp/127.0.0.1:7447"],
], ids=["companion", "companion-fault", "companion-takeover", "sitl", "ground", "sim",
        "sim-bench", "sim-router"])
def test_abbreviated_options_are_refused(args, figures, request):
    out, _ = _run(args)
    assert out.returncode == 2, (out.returncode, out.stderr[-2000:])
    # The prefix is not taken for the option it abbreviates: it is unknown, or the option
    # it would have abbreviated is still missing.
    prefix = next(a for a in args[1:] if a.startswith("--") and a not in (
        "--scenario", "--uav-id"))
    assert f"unrecognized arguments: {prefix}" in out.stderr or \
        "required: --uav-id" in out.stderr, out.stderr
    assert "Traceback" not in out.stderr
    case = request.node.callspec.id.replace("-", "_")
    figures(f"identity.abbreviated.{case}.exit_code", out.returncode)
