"""MAVLink 2 message signing: the shared key, the timestamp rules and a guarded verifier.

Theory of operation (https://mavlink.io/en/guide/message_signing.html). A signed
MAVLink 2 frame has bit 0x01 of its incompat_flags set and 13 more bytes after the
CRC: the link id (1 byte), a 48-bit little-endian timestamp in 10 us units since
2015-01-01 00:00 UTC, and the first 6 bytes of

    signature = SHA-256(secret_key + header + payload + CRC + link_id + timestamp).

A receiver keeps, per logical stream (link_id, system id, component id), the newest
timestamp it accepted and rejects a frame whose timestamp is not newer (a replay),
and a frame opening a new stream whose timestamp is more than one minute behind the
receiver's own clock (an old capture).

The guard. pymavlink's ``MAVLink.check_signature`` writes the frame's timestamp into
its stream table BEFORE it compares the signature, so one forged frame with a huge
timestamp (no key needed) locks the genuine sender of that stream out until the end
of time. `SigningVerifier` instead checks the signature first and updates its own
table (and the local clock) only after a valid one: forged frames change nothing.
The shells therefore parse with a key-less pymavlink parser (which skips the
signature block unverified) and pass every frame's raw bytes to `check_frame`.

Our own timestamps (`TimestampClock`) follow the spec's rules: each outgoing frame
gets max(wall clock, previous + 1), the clock also moves up to every timestamp
accepted from a peer, and it never goes backwards, also across restarts: before a
timestamp above the persisted high-water mark is used, a new mark ``lease_s`` ahead
is written to a file next to the key (`timestamp_path`); a clean shutdown writes the
exact last value. After a crash the restart begins above the mark, so even a wall
clock stepped backwards cannot make a timestamp repeat.

The key file holds either the 32 raw key bytes, or 64 hexadecimal characters
(surrounding whitespace allowed). The key itself is never logged or put in an error.
"""

from __future__ import annotations

import hashlib
import hmac
import math
import os
import struct
from enum import StrEnum
from pathlib import Path

from protocol.errors import ProtocolError, fmt_value

__all__ = [
    "KEY_LEN",
    "MAVLINK_EPOCH_UNIX_S",
    "TICKS_PER_S",
    "MAX_TIMESTAMP",
    "NEW_STREAM_WINDOW_TICKS",
    "SigningKeyError",
    "SigningVerdict",
    "parse_key",
    "load_key",
    "key_file_warning",
    "timestamp_from_unix",
    "timestamp_path",
    "read_timestamp_file",
    "write_timestamp_file",
    "TimestampClock",
    "SigningVerifier",
    "frame_signature",
    "enable_outgoing",
]

KEY_LEN = 32
MAVLINK_EPOCH_UNIX_S = 1_420_070_400  # 2015-01-01T00:00:00Z
TICKS_PER_S = 100_000  # the timestamp counts 10 us units
MAX_TIMESTAMP = 2**48 - 1
NEW_STREAM_WINDOW_TICKS = 60 * TICKS_PER_S  # a new stream may be one minute behind us

_MAGIC_V1, _MAGIC_V2 = 0xFE, 0xFD
_IFLAG_SIGNED = 0x01
_HEADER_V2 = 10
_SIGNATURE_BLOCK = 13  # link id (1) + timestamp (6) + signature (6)


class SigningKeyError(ProtocolError):
    """A signing key file that cannot be read or does not hold a usable key."""


class SigningVerdict(StrEnum):
    OK = "ok"
    MAVLINK1 = "mavlink1"  # MAVLink 1 frames cannot carry a signature
    UNSIGNED = "unsigned"  # MAVLink 2 without the signature block
    BAD_SIGNATURE = "bad_signature"  # signed with another key, or altered
    REPLAYED = "replayed"  # validly signed, timestamp not newer than the stream's last
    STALE = "stale"  # validly signed new stream, more than a minute behind our clock


# -- the key ------------------------------------------------------------------------
def parse_key(data: bytes, where: str = "--signing-key") -> bytes:
    """The 32-byte key held by ``data``: 32 raw bytes, or 64 hex characters."""
    if not isinstance(data, bytes | bytearray):
        raise SigningKeyError(where, f"expected bytes, got {type(data).__name__}")
    if len(data) == KEY_LEN:
        key = bytes(data)
    else:
        text = bytes(data).strip()
        if len(text) != 2 * KEY_LEN:
            raise SigningKeyError(where, f"expected {KEY_LEN} raw bytes or {2 * KEY_LEN} "
                                         f"hexadecimal characters, got {len(data)} bytes")
        try:
            key = bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            raise SigningKeyError(where, f"{2 * KEY_LEN} characters that are not all "
                                         "hexadecimal digits") from None
    if not any(key):
        raise SigningKeyError(where, "the key is all zeros; generate a random one, e.g. "
                                     "python -c \"import secrets; print(secrets.token_hex(32))\"")
    return key


def load_key(path: str | Path, where: str = "--signing-key") -> bytes:
    """The key in the file ``path`` (`parse_key`); errors name ``where`` and the file."""
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise SigningKeyError(where, f"cannot read {p}: {exc.strerror or exc}") from None
    try:
        return parse_key(data, where)
    except SigningKeyError as exc:
        raise SigningKeyError(where, f"{p}: {exc.message}") from None


def key_file_warning(path: str | Path) -> str | None:
    """A warning if the key file can be read by other users (None if it is private)."""
    try:
        mode = Path(path).stat().st_mode
    except OSError:
        return None
    if mode & 0o077:
        return f"signing key file {path} is readable by other users (mode {mode & 0o777:o}); " \
               "chmod 600 it"
    return None


# -- timestamps ---------------------------------------------------------------------
def timestamp_from_unix(unix_s: float) -> int:
    """The signing timestamp of a UNIX time: 10 us units since 2015-01-01 (0 before)."""
    if not math.isfinite(unix_s):
        raise ValueError(f"unix_s: must be finite, got {unix_s!r}")
    return min(MAX_TIMESTAMP, max(0, int((unix_s - MAVLINK_EPOCH_UNIX_S) * TICKS_PER_S)))


def timestamp_path(key_path: str | Path, system_id: int, component_id: int) -> Path:
    """Where the sender (system, component) persists its timestamp: beside the key."""
    p = Path(key_path)
    return p.with_name(f"{p.name}.{int(system_id)}-{int(component_id)}.timestamp")


def read_timestamp_file(path: str | Path) -> int | None:
    """The timestamp persisted in ``path``; None if there is none. A file that does not
    hold one decimal integer in 0..2^48-1 raises `SigningKeyError` naming it."""
    p = Path(path)
    try:
        text = p.read_text(encoding="ascii")
    except FileNotFoundError:
        return None
    except (OSError, UnicodeDecodeError) as exc:
        raise SigningKeyError(str(p), f"cannot read the signing timestamp: {exc}") from None
    try:
        value = int(text.strip())
    except ValueError:
        raise SigningKeyError(str(p), f"expected one decimal integer, got "
                                      f"{fmt_value(text.strip())}") from None
    if not 0 <= value <= MAX_TIMESTAMP:
        raise SigningKeyError(str(p), f"timestamp {value} is outside 0..2^48-1")
    return value


def write_timestamp_file(path: str | Path, value: int) -> None:
    """Persist ``value`` atomically (temporary file, fsync, rename); raises OSError."""
    p = Path(path)
    tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
    with open(tmp, "w", encoding="ascii") as f:
        f.write(f"{int(value)}\n")
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, p)


class TimestampClock:
    """Outgoing signing timestamps: strictly increasing, never behind ``floor``.

    ``next(unix_s)`` = max(wall clock, previous + 1); ``observe(ts)`` moves the clock up
    to a timestamp accepted from a peer (the spec's rule for systems without a real-time
    clock). ``lease()`` returns a new high-water mark to persist whenever the clock has
    reached the last one; persisting it before the timestamp is used keeps a restart
    after a crash above everything already sent.
    """

    def __init__(self, floor: int = 0, lease_s: float = 10.0) -> None:
        if isinstance(floor, bool) or not isinstance(floor, int) or not \
                0 <= floor <= MAX_TIMESTAMP:
            raise ValueError(f"floor: must be an integer in 0..2^48-1, got {floor!r}")
        if not (math.isfinite(lease_s) and lease_s > 0):
            raise ValueError(f"lease_s: must be > 0, got {lease_s!r}")
        self._last = floor  # the newest timestamp used or observed
        self._reserved = floor  # the persisted high-water mark
        self._lease_ticks = int(lease_s * TICKS_PER_S)

    @property
    def last(self) -> int:
        return self._last

    def now(self, unix_s: float) -> int:
        """The local timestamp at ``unix_s``, without using one up."""
        return max(timestamp_from_unix(unix_s), self._last)

    def next(self, unix_s: float) -> int:
        """The timestamp of the next outgoing frame."""
        ts = max(timestamp_from_unix(unix_s), self._last + 1)
        if ts > MAX_TIMESTAMP:
            raise OverflowError("signing timestamp: the 48-bit counter is exhausted")
        self._last = ts
        return ts

    def observe(self, timestamp: int) -> None:
        self._last = max(self._last, min(int(timestamp), MAX_TIMESTAMP))

    def lease(self) -> int | None:
        """A new high-water mark to persist now, or None while the last one holds."""
        if self._last < self._reserved:
            return None
        self._reserved = min(MAX_TIMESTAMP, self._last + self._lease_ticks)
        return self._reserved


# -- frames -------------------------------------------------------------------------
def frame_signature(key: bytes, signed_part: bytes) -> bytes:
    """The 6 signature bytes of a frame whose bytes up to the timestamp are given."""
    return hashlib.sha256(key + signed_part).digest()[:6]


class SigningVerifier:
    """Accepts only frames signed with the key, newer than their stream's last one.

    Pure: ``check_frame(raw, unix_s)`` classifies one complete frame; only a frame with
    a valid signature updates the stream table and the clock (see the module
    docstring for why that order matters).
    """

    def __init__(self, key: bytes, clock: TimestampClock) -> None:
        if not isinstance(key, bytes) or len(key) != KEY_LEN:
            raise ValueError(f"key: must be {KEY_LEN} bytes")
        self._key = key
        self.clock = clock
        self._accepted: dict[tuple[int, int, int], int] = {}  # stream -> newest timestamp

    def __repr__(self) -> str:  # never show the key
        return f"SigningVerifier(streams={len(self._accepted)})"

    def stream_timestamp(self, link_id: int, system_id: int, component_id: int) -> int | None:
        return self._accepted.get((link_id, system_id, component_id))

    def check_frame(self, raw: bytes, unix_s: float) -> SigningVerdict:
        """The verdict on one complete MAVLink frame (header to signature)."""
        if not raw or raw[0] == _MAGIC_V1:
            return SigningVerdict.MAVLINK1
        if raw[0] != _MAGIC_V2 or len(raw) < _HEADER_V2 + 2 or not raw[2] & _IFLAG_SIGNED:
            return SigningVerdict.UNSIGNED
        if len(raw) < _HEADER_V2 + 2 + _SIGNATURE_BLOCK:
            return SigningVerdict.BAD_SIGNATURE
        if not hmac.compare_digest(frame_signature(self._key, bytes(raw[:-6])),
                                   bytes(raw[-6:])):
            return SigningVerdict.BAD_SIGNATURE
        link_id = raw[-13]
        low, high = struct.unpack("<IH", bytes(raw[-12:-6]))
        timestamp = low | (high << 32)
        stream = (link_id, raw[5], raw[6])
        last = self._accepted.get(stream)
        if last is not None and timestamp <= last:
            return SigningVerdict.REPLAYED
        if last is None and timestamp + NEW_STREAM_WINDOW_TICKS < self.clock.now(unix_s):
            return SigningVerdict.STALE
        self._accepted[stream] = timestamp
        self.clock.observe(timestamp)
        return SigningVerdict.OK


def enable_outgoing(mav, key: bytes, link_id: int) -> None:
    """Make the pymavlink ``MAVLink`` object ``mav`` sign what it packs.

    Its parser must not be used for receiving afterwards (it would run pymavlink's own
    check, see the module docstring); set ``mav.signing.timestamp`` from a
    `TimestampClock` before each pack.
    """
    if not 0 <= int(link_id) <= 255:
        raise ValueError(f"link_id: must be in 0..255, got {link_id!r}")
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = int(link_id)
