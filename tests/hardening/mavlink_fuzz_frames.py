"""Hostile MAVLink frames with valid CRCs, from a seeded generator.

Each datagram is one of (weights in `KINDS`):

    random        a message of the dialect with random field values (NaN, inf, huge,
                  boundary and random-bit values), from a random system and component
    mutated       a valid message (commands, telemetry) with 1-4 payload bytes flipped
    wrong_target  a valid command addressed to another system (or component)
    bogus_length  a valid frame whose length byte is changed, the payload cut or padded
                  with random bytes to match, the CRC recomputed
    unknown_id    a message id outside the dialect (random payload, a CRC of its own)
    mavlink1      a random message in MAVLink 1 framing
    truncated     a valid frame cut short inside the datagram
    two_frames    two of the above in one datagram

Every frame built from a dialect message carries the CRC a receiver expects (with the
message's CRC_EXTRA), so the parser accepts it and the receiver's handlers see it:
the fuzz reaches past the CRC check into the message handling.
"""

from __future__ import annotations

import math
import struct

import numpy as np

from protocol.mavlink_commands import (
    bank_command,
    command_long,
    companion_heartbeat,
    mavlink2,
    param_request_read,
    param_set,
    set_message_interval,
    set_mode,
)

__all__ = ["KINDS", "generate", "templates", "recrc"]

M = mavlink2
_CLASSES = [M.mavlink_map[k] for k in sorted(M.mavlink_map)]
_KNOWN_IDS = frozenset(M.mavlink_map)

KINDS = {"random": 0.35, "mutated": 0.22, "wrong_target": 0.1, "bogus_length": 0.15,
         "unknown_id": 0.05, "mavlink1": 0.05, "truncated": 0.04, "two_frames": 0.04}

_INT_RANGES = {
    "int8_t": (-(2**7), 2**7 - 1), "uint8_t": (0, 2**8 - 1),
    "int16_t": (-(2**15), 2**15 - 1), "uint16_t": (0, 2**16 - 1),
    "int32_t": (-(2**31), 2**31 - 1), "uint32_t": (0, 2**32 - 1),
    "int64_t": (-(2**63), 2**63 - 1), "uint64_t": (0, 2**64 - 1),
}
_SPECIAL_FLOATS = (math.nan, math.inf, -math.inf, 0.0, -0.0, 1e38, -1e38, 1e-45, 2.0**31,
                   -1.0, 1.0, 21196.0)


def _float(rng: np.random.Generator, double: bool) -> float:
    r = rng.random()
    if r < 0.5:
        return float(rng.uniform(-1e3, 1e3))
    if r < 0.75:
        return _SPECIAL_FLOATS[int(rng.integers(len(_SPECIAL_FLOATS)))]
    raw = rng.bytes(8 if double else 4)
    return struct.unpack("<d" if double else "<f", raw)[0]


def _int(rng: np.random.Generator, kind: str) -> int:
    lo, hi = _INT_RANGES[kind]
    r = rng.random()
    if r < 0.2:
        return (lo, hi, 0, 1)[int(rng.integers(4))]
    if hi > 2**62:  # numpy cannot draw the 64-bit range directly
        return int.from_bytes(rng.bytes(8), "little", signed=lo < 0)
    return int(rng.integers(lo, hi, endpoint=True))


def _value(rng: np.random.Generator, kind: str, length: int):
    if kind == "char":
        return rng.bytes(int(rng.integers(0, max(length, 1) + 1)))
    one = (lambda: _float(rng, kind == "double")) if kind in ("float", "double") else \
        (lambda: _int(rng, kind))
    return [one() for _ in range(length)] if length else one()


def random_message(rng: np.random.Generator):
    cls = _CLASSES[int(rng.integers(len(_CLASSES)))]
    args = [_value(rng, t, n) for t, n in zip(cls.fieldtypes, cls.array_lengths, strict=True)]
    return cls(*args)


def templates(target_system: int = 1):
    """Valid messages a companion, a ground station or an autopilot would send."""
    t = dict(target_system=target_system, target_component=1)
    return [
        companion_heartbeat(),
        bank_command(0.1, 20.0, **t, time_boot_ms=1000),
        set_mode(15, target_system=target_system),
        set_message_interval(M.MAVLINK_MSG_ID_ATTITUDE, 10.0, **t),
        command_long(M.MAV_CMD_REQUEST_MESSAGE, (float(M.MAVLINK_MSG_ID_HOME_POSITION),), **t),
        param_request_read("GUIDED_TIMEOUT", **t),
        param_set("FUZZ_NO_SUCH", 1.0, **t),
        M.MAVLink_param_request_list_message(target_system, 1),
        M.MAVLink_mission_request_list_message(target_system, 1, 0),
        M.MAVLink_mission_count_message(target_system, 1, 3, 0),
        M.MAVLink_timesync_message(0, 123456789),
        M.MAVLink_request_data_stream_message(target_system, 1, 0, 4, 1),
        M.MAVLink_set_position_target_global_int_message(
            0, target_system, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 0b110111111000,
            520116000, 43571000, 100.0, 0, 0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_command_int_message(target_system, 1, 0, M.MAV_CMD_DO_CHANGE_SPEED, 0, 0,
                                      0.0, 20.0, -1.0, 0.0, 0, 0, 0.0),
        M.MAVLink_heartbeat_message(M.MAV_TYPE_FIXED_WING, M.MAV_AUTOPILOT_ARDUPILOTMEGA,
                                    M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 15,
                                    M.MAV_STATE_ACTIVE, 3),
        M.MAVLink_global_position_int_message(1000, 520116000, 43571000, 100000, 100000,
                                              100, 2000, 0, 9000),
        M.MAVLink_attitude_message(1000, 0.1, 0.0, 1.0, 0.0, 0.0, -0.1),
        M.MAVLink_vfr_hud_message(20.0, 20.0, 90, 50, 100.0, 0.0),
        M.MAVLink_command_ack_message(511, 0, 0, 0, 250, 191),
        M.MAVLink_statustext_message(6, b"fuzz"),
    ]


def recrc(frame: bytearray) -> bytes:
    """``frame`` (a MAVLink 2 or 1 frame without signature) with its CRC recomputed."""
    v2 = frame[0] == 0xFD
    n = frame[1]
    head = 10 if v2 else 6
    msgid = frame[7] | (frame[8] << 8) | (frame[9] << 16) if v2 else frame[5]
    extra = M.mavlink_map[msgid].crc_extra if msgid in M.mavlink_map else 0
    crc = M.x25crc(bytes(frame[1:head + n]))
    crc.accumulate(struct.pack("B", extra))
    return bytes(frame[:head + n]) + struct.pack("<H", crc.crc)


def _pack(msg, rng: np.random.Generator, src=None, mavlink1: bool = False) -> bytes:
    system, component = src if src is not None else (int(rng.integers(0, 256)),
                                                     int(rng.integers(0, 256)))
    mav = M.MAVLink(None, srcSystem=system, srcComponent=component)
    mav.seq = int(rng.integers(0, 256))
    return bytes(msg.pack(mav, force_mavlink1=mavlink1))


def _wrong_target(msg, rng: np.random.Generator, target_system: int):
    names = msg.get_fieldnames()
    if "target_system" not in names:
        return msg
    other = int(rng.integers(2, 256))
    if other == target_system:
        other = 1 if target_system != 1 else 2
    msg.target_system = other
    if "target_component" in names and rng.random() < 0.3:
        msg.target_system = target_system
        msg.target_component = int(rng.integers(2, 256))
    return msg


def _one(rng: np.random.Generator, kind: str, target_system: int, src) -> bytes:
    if kind == "random":
        while True:
            try:
                return _pack(random_message(rng), rng, src)
            except (struct.error, OverflowError, ValueError, TypeError):
                continue  # a value this field type cannot hold; draw again
    if kind == "mavlink1":
        while True:
            msg = random_message(rng)
            if msg.get_msgId() > 255:
                continue
            try:
                return _pack(msg, rng, src, mavlink1=True)
            except (struct.error, OverflowError, ValueError, TypeError):
                continue
    base = templates(target_system)
    msg = base[int(rng.integers(len(base)))]
    if kind == "wrong_target":
        return _pack(_wrong_target(msg, rng, target_system), rng, src)
    frame = bytearray(_pack(msg, rng, src))
    n = frame[1]
    if kind == "mutated":
        for _ in range(int(rng.integers(1, 5))):
            i = 10 + int(rng.integers(n))
            frame[i] ^= int(rng.integers(1, 256))
        return recrc(frame)
    if kind == "bogus_length":
        new_n = int(rng.integers(0, 256))
        if new_n == n:
            new_n = (n + 1) % 256
        payload = bytes(frame[10:10 + n])[:new_n] + rng.bytes(max(0, new_n - n))
        frame = bytearray(frame[:10]) + bytearray(payload) + bytearray(2)
        frame[1] = new_n
        return recrc(frame)
    if kind == "unknown_id":
        while True:
            msgid = int(rng.integers(0, 2**24))
            if msgid not in _KNOWN_IDS:
                break
        frame[7:10] = bytes((msgid & 0xFF, (msgid >> 8) & 0xFF, msgid >> 16))
        return recrc(frame)
    if kind == "truncated":
        return bytes(frame[:int(rng.integers(1, len(frame)))])
    raise ValueError(f"kind: unknown fuzz kind {kind!r}")


def generate(rng: np.random.Generator, n: int, *, target_system: int = 1,
             src: tuple[int, int] | None = None) -> list[tuple[str, bytes]]:
    """``n`` (kind, datagram) pairs; ``src`` fixes the sender, else it is random."""
    names = list(KINDS)
    weights = np.array([KINDS[k] for k in names])
    picks = rng.choice(len(names), size=n, p=weights / weights.sum())
    out = []
    for i in picks:
        kind = names[int(i)]
        if kind == "two_frames":
            a, b = (names[int(j)] for j in rng.choice(len(names) - 2, size=2))
            data = _one(rng, a, target_system, src) + _one(rng, b, target_system, src)
        else:
            data = _one(rng, kind, target_system, src)
        out.append((kind, data))
    return out
