"""MAVLink 2 signing: the key file, the timestamp rules, the guarded verifier, and real
relay-sitl / relay-companion processes that refuse what is not validly signed.

pymavlink serves as the oracle where it is right (it accepts exactly the frames our
verifier accepts, and its signatures are the ones we check) and as the counter-example
where it is not: its ``check_signature`` stores a frame's timestamp before checking the
signature, so one forged frame locks the genuine sender out; ours does not.
"""

from __future__ import annotations

import os
import re
import secrets
import select
import socket
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol.mavlink_commands import (
    bank_command,
    command_long,
    companion_heartbeat,
    mavlink2,
    param_set,
    set_mode,
)
from protocol.mavlink_input import FrameReader, Verdict, WarnLimiter
from protocol.signing import (
    MAVLINK_EPOCH_UNIX_S,
    MAX_TIMESTAMP,
    NEW_STREAM_WINDOW_TICKS,
    TICKS_PER_S,
    SigningKeyError,
    SigningVerdict,
    SigningVerifier,
    TimestampClock,
    enable_outgoing,
    load_key,
    parse_key,
    read_timestamp_file,
    timestamp_from_unix,
    timestamp_path,
    write_timestamp_file,
)
from tests.hardening.support import (
    GUIDED,
    LOITER,
    RELAY_COMPANION,
    RELAY_SITL,
    Relay,
    companion,
    final_counters,
    free_port,
    sitl,
    sitl_input_counters,
    stop_all,
    write_scenario,
)

M = mavlink2
KEY = bytes(range(1, 33))
OTHER_KEY = bytes(range(101, 133))


def signer(key: bytes = KEY, system: int = 250, component: int = 191, link_id: int = 0,
           clock: TimestampClock | None = None):
    mav = M.MAVLink(None, srcSystem=system, srcComponent=component)
    enable_outgoing(mav, key, link_id)
    clock = clock or TimestampClock()

    def pack(msg, unix_s: float | None = None, timestamp: int | None = None) -> bytes:
        mav.signing.timestamp = timestamp if timestamp is not None else \
            clock.next(time.time() if unix_s is None else unix_s)
        return bytes(msg.pack(mav))
    return pack


def unsigned(msg, system: int = 250, component: int = 191, mavlink1: bool = False) -> bytes:
    return bytes(msg.pack(M.MAVLink(None, srcSystem=system, srcComponent=component),
                          force_mavlink1=mavlink1))


# -- the key file ---------------------------------------------------------------------
@given(st.binary(min_size=32, max_size=32).filter(any))
def test_key_files_raw_or_hex(key):
    assert parse_key(key) == key
    assert parse_key(key.hex().encode() + b"\n") == key
    assert parse_key(b"  " + key.hex().upper().encode() + b"\r\n") == key


@pytest.mark.parametrize("data, what", [
    (b"", "got 0 bytes"),
    (b"\x01" * 31, "got 31 bytes"),
    (b"\x01" * 33, "got 33 bytes"),
    (b"g" * 64, "not all hexadecimal"),
    (bytes(32), "all zeros"),
    (b"00" * 32, "all zeros"),
])
def test_bad_keys_are_named_errors_without_the_key(data, what):
    with pytest.raises(SigningKeyError) as info:
        parse_key(data)
    assert info.value.path == "--signing-key" and what in info.value.message
    assert data.hex() not in str(info.value) or not data


def test_load_key_names_the_file(tmp_path):
    with pytest.raises(SigningKeyError, match="cannot read .*missing.key"):
        load_key(tmp_path / "missing.key")
    (tmp_path / "k").write_bytes(KEY.hex().encode())
    assert load_key(tmp_path / "k") == KEY


# -- timestamps -----------------------------------------------------------------------
def test_timestamp_units_follow_the_spec():
    assert timestamp_from_unix(MAVLINK_EPOCH_UNIX_S) == 0
    assert timestamp_from_unix(MAVLINK_EPOCH_UNIX_S + 1.0) == TICKS_PER_S
    assert timestamp_from_unix(0.0) == 0  # before 2015: clamped, never negative
    assert timestamp_from_unix(MAVLINK_EPOCH_UNIX_S + 1e12) == MAX_TIMESTAMP


@settings(max_examples=200)
@given(st.lists(st.tuples(st.sampled_from(["next", "observe", "crash"]),
                          st.floats(-100.0, 100.0), st.integers(0, 10**9)),
                min_size=1, max_size=60))
def test_timestamps_never_repeat_or_go_back_even_across_crashes(steps):
    """Wall clock jumping both ways, peers' timestamps observed, crashes that keep only
    the persisted lease: every timestamp ever sent is above every earlier one."""
    t0 = MAVLINK_EPOCH_UNIX_S + 3e8
    persisted = 0
    clock = TimestampClock(persisted)
    sent: list[int] = []
    for op, dt, peer in steps:
        if op == "next":
            ts = clock.next(t0 + dt)
            mark = clock.lease()
            if mark is not None:
                persisted = mark  # written before the frame goes out
            assert not sent or ts > sent[-1]
            assert ts >= timestamp_from_unix(t0 + dt) and ts <= persisted
            sent.append(ts)
        elif op == "observe":
            clock.observe(timestamp_from_unix(t0) + peer)
        else:  # SIGKILL: only the file survives
            clock = TimestampClock(persisted)


def test_timestamp_file_round_trip_and_bad_contents(tmp_path):
    path = timestamp_path(tmp_path / "fleet.key", 3, 191)
    assert path == tmp_path / "fleet.key.3-191.timestamp"
    assert read_timestamp_file(path) is None
    write_timestamp_file(path, 123456789)
    assert read_timestamp_file(path) == 123456789
    path.write_text("soon\n")
    with pytest.raises(SigningKeyError, match="one decimal integer"):
        read_timestamp_file(path)


# -- the verifier ---------------------------------------------------------------------
def test_genuine_frames_pass_ours_and_pymavlinks_check():
    pack = signer()
    ours = SigningVerifier(KEY, TimestampClock())
    theirs = M.MAVLink(None)
    theirs.signing.secret_key = KEY
    for msg in (companion_heartbeat(), set_mode(15, target_system=1),
                bank_command(0.1, 20.0, target_system=1)):
        frame = pack(msg)
        assert ours.check_frame(frame, time.time()) is SigningVerdict.OK
        parsed = theirs.parse_char(frame)
        assert parsed is not None and parsed.get_type() != "BAD_DATA"


def test_each_kind_of_bad_frame_is_classified():
    now = time.time()
    pack = signer()
    verifier = SigningVerifier(KEY, TimestampClock())
    cmd = set_mode(12, target_system=1)
    frame = pack(cmd, now)
    assert verifier.check_frame(frame, now) is SigningVerdict.OK
    assert verifier.check_frame(frame, now) is SigningVerdict.REPLAYED
    assert verifier.check_frame(unsigned(cmd), now) is SigningVerdict.UNSIGNED
    assert verifier.check_frame(unsigned(cmd, mavlink1=True), now) is SigningVerdict.MAVLINK1
    assert verifier.check_frame(signer(OTHER_KEY)(cmd, now), now) is \
        SigningVerdict.BAD_SIGNATURE
    altered = bytearray(pack(cmd, now))
    altered[12] ^= 0x01  # a payload byte, after signing
    assert verifier.check_frame(bytes(altered), now) is SigningVerdict.BAD_SIGNATURE
    # A new stream (another link id) may be at most one minute behind our clock.
    local = timestamp_from_unix(now)
    old = signer(link_id=7)(cmd, timestamp=local - 2 * NEW_STREAM_WINDOW_TICKS)
    assert verifier.check_frame(old, now) is SigningVerdict.STALE
    recent = signer(link_id=8)(cmd, timestamp=local - NEW_STREAM_WINDOW_TICKS // 2)
    assert verifier.check_frame(recent, now) is SigningVerdict.OK


def test_a_forged_huge_timestamp_locks_pymavlink_out_but_not_us():
    now = time.time()
    pack = signer()
    genuine_1, genuine_2 = pack(set_mode(15, target_system=1), now), \
        pack(set_mode(12, target_system=1), now)
    forged = bytearray(genuine_1)  # the genuine stream's link id, system and component
    forged[-12:-6] = MAX_TIMESTAMP.to_bytes(6, "little")  # no key: the signature is wrong
    # pymavlink: the forged timestamp is stored before its signature fails ...
    theirs = M.MAVLink(None)
    theirs.robust_parsing = True
    theirs.signing.secret_key = KEY
    assert theirs.parse_char(bytes(forged)).get_type() == "BAD_DATA"
    assert theirs.parse_char(genuine_2).get_type() == "BAD_DATA"  # ... locked out
    # Ours: the forgery changes nothing, the genuine frames keep coming.
    ours = SigningVerifier(KEY, TimestampClock())
    assert ours.check_frame(bytes(forged), now) is SigningVerdict.BAD_SIGNATURE
    assert ours.stream_timestamp(0, 250, 191) is None
    assert ours.check_frame(genuine_1, now) is SigningVerdict.OK
    assert ours.check_frame(genuine_2, now) is SigningVerdict.OK
    assert ours.clock.last < timestamp_from_unix(now) + TICKS_PER_S  # not dragged ahead


def test_a_datagram_cut_inside_a_frame_cannot_swallow_the_next():
    frame = unsigned(companion_heartbeat())
    cut, whole = frame[:7], unsigned(set_mode(15, target_system=1))
    # pymavlink's stream parser keeps the cut frame's bytes and loses the next frame.
    stream = M.MAVLink(None)
    stream.robust_parsing = True
    got = (stream.parse_buffer(cut) or []) + (stream.parse_buffer(whole) or [])
    assert "SET_MODE" not in [m.get_type() for m in got]
    reader = FrameReader(None, datagrams=True)
    frames = reader.feed(cut) + reader.feed(whole)
    assert [f.verdict for f in frames] == [Verdict.TRUNCATED, Verdict.OK]
    assert frames[1].msg.get_type() == "SET_MODE"


def test_warn_limiter_holds_back_and_counts():
    w = WarnLimiter(5.0)
    assert w.due("bad", 0.0) == 0
    assert [w.due("bad", t) for t in (1.0, 2.0, 4.9)] == [None, None, None]
    assert w.due("other", 1.0) == 0
    assert w.due("bad", 5.0) == 3 and w.due("bad", 9.0) is None


# -- real processes -------------------------------------------------------------------
@pytest.mark.system
@pytest.mark.parametrize("program", [RELAY_SITL, RELAY_COMPANION])
@pytest.mark.parametrize("contents, what", [
    (None, "cannot read"), (b"\x07" * 20, "got 20 bytes"), (b"z" * 64, "hexadecimal"),
    (bytes(32), "all zeros")])
def test_a_bad_key_file_is_one_error_line_and_exit_2(tmp_path, program, contents, what,
                                                     figures):
    scenario = write_scenario(tmp_path)
    key = tmp_path / "fleet.key"
    if contents is not None:
        key.write_bytes(contents)
    proc = subprocess.run([program, "--scenario", str(scenario), "--uav-id", "1",
                           "--signing-key", str(key)], capture_output=True, text=True,
                          timeout=60)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and "--signing-key" in lines[0] and what in lines[0], lines
    assert str(key) in lines[0] and proc.stdout == ""
    case = re.sub(r"\W+", "_", f"{Path(program).name}_{what}").lower()
    figures(f"signing.bad_key.{case}.error_lines", len(lines))


class SignedClient:
    """A ground-station stand-in on raw UDP: signed (or not) frames in, frames checked out."""

    def __init__(self, port: int, key: bytes = KEY) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.addr = ("127.0.0.1", port)
        self.pack = signer(key)
        self.reader = FrameReader(SigningVerifier(key, TimestampClock()))
        self.frames: list = []  # (arrival, verdict, msg) of everything received

    def send(self, data: bytes) -> bytes:
        self.sock.sendto(data, self.addr)
        return data

    def genuine(self, msg) -> bytes:
        return self.send(self.pack(msg))

    def pump(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            ready, _, _ = select.select([self.sock], [], [], 0.02)
            if ready:
                data, _ = self.sock.recvfrom(65535)
                for f in self.reader.feed(data, time.time()):
                    self.frames.append((time.time(), f.verdict, f.msg))

    def mode(self) -> int | None:
        beats = [m.custom_mode for _, v, m in self.frames
                 if v is Verdict.OK and m.get_type() == "HEARTBEAT"]
        return beats[-1] if beats else None

    def yaw_rate(self) -> float:
        att = [m.yawspeed for _, v, m in self.frames if v is Verdict.OK
               and m.get_type() == "ATTITUDE"]
        return float(att[-1])

    def close(self) -> None:
        self.sock.close()


@pytest.mark.system
@pytest.mark.timeout(120)
def test_sitl_refuses_unsigned_forged_replayed_and_mavlink1_commands(tmp_path, figures):
    key_file = tmp_path / "fleet.key"
    key_file.write_bytes(KEY.hex().encode() + b"\n")
    os.chmod(key_file, 0o600)
    port = free_port()
    ap = sitl(tmp_path, write_scenario(tmp_path), [f"udpin:127.0.0.1:{port}"],
              "--signing-key", str(key_file), "-v")
    c = SignedClient(port)
    wrong = signer(OTHER_KEY)
    sent = {"unsigned": 0, "bad_signature": 0, "mavlink1": 0, "replayed": 0, "turns": 0}

    def settle(seconds: float = 0.6) -> None:
        c.genuine(companion_heartbeat())
        c.pump(seconds)

    try:
        deadline = time.monotonic() + 30
        while c.mode() is None:
            assert time.monotonic() < deadline and ap.alive(), ap.tail()
            settle(0.3)
        for name, value in (("GUIDED_TIMEOUT", 600.0), ("FS_GCS_ENABL", 0.0)):
            c.genuine(param_set(name, value, target_system=1))
        old_loiter = c.genuine(set_mode(LOITER, target_system=1))  # captured for a replay
        settle()
        assert c.mode() == LOITER
        c.genuine(set_mode(GUIDED, target_system=1))
        c.genuine(bank_command(0.0, 20.0, target_system=1))
        sent["turns"] += 1
        settle(1.5)
        assert c.mode() == GUIDED and abs(c.yaw_rate()) < 0.05
        acks_before = sum(1 for _, v, m in c.frames if m.get_type() == "COMMAND_ACK")
        forged = [set_mode(LOITER, target_system=1), bank_command(0.2, 20.0, target_system=1),
                  command_long(M.MAV_CMD_NAV_RETURN_TO_LAUNCH, target_system=1)]
        for msg in forged:
            c.send(unsigned(msg))
            sent["unsigned"] += 1
            c.send(wrong(msg))
            sent["bad_signature"] += 1
            c.send(unsigned(msg, mavlink1=True))
            sent["mavlink1"] += 1
        c.send(old_loiter)
        sent["replayed"] += 1
        # The lock-out attempt: the genuine stream's ids, the largest timestamp, no key.
        lock = bytearray(c.pack(set_mode(LOITER, target_system=1)))
        lock[-12:-6] = MAX_TIMESTAMP.to_bytes(6, "little")
        lock[-6:] = secrets.token_bytes(6)
        c.send(bytes(lock))
        sent["bad_signature"] += 1
        settle(1.5)
        # None of it did anything: still GUIDED, still flying straight, no answer.
        assert c.mode() == GUIDED and abs(c.yaw_rate()) < 0.05  # a 0.2 rad/s turn: 0.2
        yaw_after_forgeries = abs(c.yaw_rate())
        acks = [m for _, v, m in c.frames if m.get_type() == "COMMAND_ACK"]
        assert len(acks) == acks_before
        # The genuine sender is not locked out.
        c.genuine(bank_command(0.1, 20.0, target_system=1))
        sent["turns"] += 1
        c.genuine(command_long(M.MAV_CMD_NAV_LOITER_UNLIM, target_system=1))
        settle(1.0)
        assert c.mode() == LOITER
        assert any(m.get_type() == "COMMAND_ACK" and m.command == M.MAV_CMD_NAV_LOITER_UNLIM
                   for _, v, m in c.frames)
        # Everything relay-sitl sent was validly signed, timestamps increasing per stream.
        verdicts = {v for _, v, _ in c.frames}
        assert verdicts == {Verdict.OK}, verdicts
        code, _ = ap.stop()
        assert code == 0
    finally:
        c.close()
        stop_all([ap])
    counts = sitl_input_counters(ap.log())
    for kind in ("unsigned", "bad_signature", "mavlink1", "replayed"):
        assert counts[kind] == sent[kind], (kind, counts)
    assert counts["turn_commands"] == sent["turns"] and counts["stale"] == 0
    assert counts["received"] == counts["handled"] + sum(
        v for k, v in counts.items() if k not in ("received", "handled"))
    log = ap.log()
    assert KEY.hex() not in log.lower() and "dropped since the last warning" in log
    for kind in ("unsigned", "bad_signature", "mavlink1", "replayed"):
        figures(f"signing.sitl_refuses.{kind}_sent", sent[kind])
        figures(f"signing.sitl_refuses.{kind}_counted", counts[kind])
    figures("signing.sitl_refuses.yaw_rate_after_rad_s", yaw_after_forgeries)


@pytest.mark.system
@pytest.mark.timeout(120)
def test_a_signing_sitl_sends_telemetry_only_to_validly_signed_senders(tmp_path, figures):
    key_file = tmp_path / "fleet.key"
    key_file.write_bytes(KEY)
    os.chmod(key_file, 0o600)
    port = free_port()
    ap = sitl(tmp_path, write_scenario(tmp_path), [f"udpin:127.0.0.1:{port}"],
              "--signing-key", str(key_file), "-v")
    plain, wrong, genuine = SignedClient(port), SignedClient(port, OTHER_KEY), SignedClient(port)
    heard = {}
    try:
        assert ap.wait_log(r"link 0: udpin", 30), ap.tail()
        for _ in range(10):  # 2 s of unsigned and wrongly signed heartbeats
            plain.send(unsigned(companion_heartbeat()))
            wrong.genuine(companion_heartbeat())  # signed, with another key
            plain.pump(0.1)
            wrong.pump(0.1)
        heard["before"] = (len(plain.frames), len(wrong.frames))
        deadline = time.monotonic() + 10
        while genuine.mode() is None:  # one validly signed heartbeat: telemetry follows
            assert time.monotonic() < deadline and ap.alive(), ap.tail()
            genuine.genuine(companion_heartbeat())
            genuine.pump(0.3)
        for _ in range(10):  # the others keep trying while the genuine one is served
            plain.send(unsigned(companion_heartbeat()))
            wrong.genuine(companion_heartbeat())
            genuine.genuine(companion_heartbeat())
            for c in (plain, wrong, genuine):
                c.pump(0.05)
        heard["after"] = (len(plain.frames), len(wrong.frames))
        code, _ = ap.stop()
        assert code == 0
    finally:
        for c in (plain, wrong, genuine):
            c.close()
        stop_all([ap])
    assert heard == {"before": (0, 0), "after": (0, 0)}, heard
    kinds = {m.get_type() for _, v, m in genuine.frames if v is Verdict.OK}
    assert {"HEARTBEAT", "ATTITUDE", "GLOBAL_POSITION_INT"} <= kinds, kinds
    counts = sitl_input_counters(ap.log())
    assert counts["unsigned"] >= 20 and counts["bad_signature"] >= 20, counts
    print(f"\nsigning SITL: {len(genuine.frames)} frames to the signed sender, 0 to the "
          f"unsigned and the wrongly signed ones ({counts['unsigned']} unsigned, "
          f"{counts['bad_signature']} wrongly signed frames refused)")
    figures("signing.telemetry.to_unsigned", heard["after"][0])
    figures("signing.telemetry.to_wrong_key", heard["after"][1])
    figures("signing.telemetry.to_signed", len(genuine.frames))
    figures("signing.telemetry.unsigned_refused", counts["unsigned"])
    figures("signing.telemetry.bad_signature_refused", counts["bad_signature"])


@pytest.mark.system
@pytest.mark.timeout(120)
def test_timestamps_stay_monotonic_across_restarts_and_crashes(tmp_path, figures):
    key_file = tmp_path / "fleet.key"
    key_file.write_bytes(KEY)
    scenario = write_scenario(tmp_path)
    port = free_port()
    ts_file = timestamp_path(key_file, 1, 1)

    def run(stop) -> list[int]:
        ap = sitl(tmp_path, scenario, [f"udpin:127.0.0.1:{port}"], "--signing-key",
                  str(key_file), name=f"sitl-{len(runs)}")
        c = SignedClient(port)
        try:
            end = time.monotonic() + 20
            while len(c.frames) < 30 and time.monotonic() < end:
                c.genuine(companion_heartbeat())
                c.pump(0.2)
            stop(ap)
        finally:
            c.close()
            stop_all([ap])
        stamps = [int.from_bytes(m.get_msgbuf()[-12:-6], "little") for _, _, m in c.frames]
        assert len(stamps) >= 30 and np.all(np.diff(stamps) > 0)
        return stamps

    runs: list[list[int]] = []
    runs.append(run(lambda p: p.stop()))
    assert read_timestamp_file(ts_file) >= runs[0][-1]  # the exact last one, after a stop
    runs.append(run(lambda p: p.kill()))  # SIGKILL: only the lease survives
    # A persisted timestamp an hour ahead of the wall clock (a clock stepped back since):
    ahead = timestamp_from_unix(time.time() + 3600.0)
    write_timestamp_file(ts_file, ahead)
    runs.append(run(lambda p: p.stop()))
    assert runs[1][0] > runs[0][-1]
    assert runs[2][0] > runs[1][-1] and runs[2][0] > ahead
    figures("signing.timestamps.runs", len(runs))
    figures("signing.timestamps.frames_min", min(len(r) for r in runs))


@pytest.mark.system
@pytest.mark.timeout(180)
def test_companion_and_sitl_fly_signed_and_a_wrong_key_engages_nothing(tmp_path, figures):
    scenario = write_scenario(tmp_path)
    key_a, key_b = tmp_path / "a.key", tmp_path / "b.key"
    key_a.write_bytes(KEY.hex().encode())
    key_b.write_bytes(OTHER_KEY.hex().encode())
    port = free_port()
    relay = Relay(port)
    comp = companion(tmp_path, scenario, port, "--signing-key", str(key_a), "-v")
    ap = sitl(tmp_path, scenario, [relay.link], "--signing-key", str(key_a), "-v")
    # The wrong key, with the companion sending first (udpout): relay-sitl refuses its
    # frames and, as none of them was signed with its key, never answers it.
    wrong_port = free_port()
    bad_ap = sitl(tmp_path, scenario, [f"udpin:127.0.0.1:{wrong_port}"], "--signing-key",
                  str(key_a), "-v", name="sitl-wrong")
    bad_comp = companion(tmp_path, scenario, f"udpout:127.0.0.1:{wrong_port}",
                         "--signing-key", str(key_b), "-v", name="companion-wrong")
    procs = [comp, ap, bad_ap, bad_comp]
    try:
        t_guided = relay.wait_for(lambda: relay.mode_after(0.0, GUIDED), 60, procs)
        assert t_guided, comp.tail() + ap.tail()
        assert relay.wait_for(lambda: relay.commands(since_s=t_guided).size >= 6, 10)
        up = [s for s in relay.snapshot() if s.up]
        assert up and all(s.msg.get_msgbuf()[2] & 0x01 for s in up)  # all signed
        assert bad_ap.wait_log("input: .* bad_signature", 30), bad_ap.tail()
        for p in procs:
            code, _ = p.stop()
            assert code == 0, p.tail()
    finally:
        stop_all(procs)
        relay.close()
    good = final_counters(comp.log())
    assert good.get("mavlink_bad_signature", 0) == 0 and good["commands_sent"] >= 6
    assert sitl_input_counters(ap.log())["bad_signature"] == 0
    bad = final_counters(bad_comp.log())
    assert bad.get("mavlink_received", 0) == 0 and bad.get("mavlink_bad_signature", 0) == 0
    assert bad.get("commands_sent", 0) == 0
    wrong = sitl_input_counters(bad_ap.log())
    assert wrong["bad_signature"] > 0 and wrong["handled"] == 0
    assert "GUIDED" not in bad_ap.log()  # never left its start mode
    name = "signing.flight"
    figures(f"{name}.unsigned_up", sum(1 for s in up if not s.msg.get_msgbuf()[2] & 0x01))
    figures(f"{name}.refused_same_key", good.get("mavlink_bad_signature", 0)
            + sitl_input_counters(ap.log())["bad_signature"])
    figures(f"{name}.commands_wrong_key", bad.get("commands_sent", 0))
    figures(f"{name}.bad_signatures_companion", bad.get("mavlink_bad_signature", 0))
    figures(f"{name}.bad_signatures_sitl", wrong["bad_signature"])
    for p in procs:
        text = p.log().lower()
        assert KEY.hex() not in text and OTHER_KEY.hex() not in text
