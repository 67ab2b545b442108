"""Reading untrusted MAVLink input: bytes in, classified frames out.

Theory of operation. `FrameReader.feed(data, unix_s)` runs pymavlink's generated
parser (robust mode: garbage becomes BAD_DATA instead of an exception) over the bytes
of one datagram, or one chunk of a serial / TCP stream, and returns one `Frame` per
frame found, each with a `Verdict`:

    ok              a message of the dialect (and, with signing, validly signed)
    bad_data        garbage, a bad prefix or CRC, bad incompat flags, an undecodable payload
    truncated       a datagram that ended inside a frame (its bytes are dropped)
    unknown         a message id outside the dialect (pymavlink cannot check its CRC)
    mavlink1, unsigned, bad_signature, replayed, stale
                    rejected by `protocol.signing.SigningVerifier` (only with a key)

Datagrams are parsed one by one: UDP keeps message boundaries, so bytes left over at
the end of a datagram are dropped rather than kept for the next one, where they would
swallow the next genuine frame. A stream keeps its leftovers for the next chunk.

`WarnLimiter` decides when a kind of bad input may be logged again: at most once per
kind per interval, with the number held back since, so a flood of bad input costs a
few log lines, never one per frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

from protocol.mavlink_commands import mavlink2
from protocol.signing import SigningVerdict, SigningVerifier

__all__ = ["Verdict", "Frame", "FrameReader", "WarnLimiter", "SIGNING_VERDICTS"]


class Verdict(StrEnum):
    OK = "ok"
    BAD_DATA = "bad_data"
    TRUNCATED = "truncated"
    UNKNOWN = "unknown"
    MAVLINK1 = SigningVerdict.MAVLINK1.value
    UNSIGNED = SigningVerdict.UNSIGNED.value
    BAD_SIGNATURE = SigningVerdict.BAD_SIGNATURE.value
    REPLAYED = SigningVerdict.REPLAYED.value
    STALE = SigningVerdict.STALE.value


SIGNING_VERDICTS = frozenset({Verdict.MAVLINK1, Verdict.UNSIGNED, Verdict.BAD_SIGNATURE,
                              Verdict.REPLAYED, Verdict.STALE})


@dataclass(frozen=True, eq=False)
class Frame:
    verdict: Verdict
    msg: object | None  # the parsed pymavlink message; None for a truncated datagram
    raw: bytes  # the frame's bytes as received

    @property
    def accepted(self) -> bool:
        return self.verdict is Verdict.OK


def _parser():
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    return mav


class FrameReader:
    """Parse and classify received bytes (module docstring); pure apart from pymavlink."""

    def __init__(self, verifier: SigningVerifier | None = None, *, datagrams: bool = True
                 ) -> None:
        self.verifier = verifier
        self.datagrams = bool(datagrams)
        self._mav = _parser()

    def feed(self, data: bytes, unix_s: float = 0.0) -> list[Frame]:
        """The frames in ``data``; ``unix_s`` (the time of reception) is the signing
        verifier's local time."""
        if not data:
            return []
        msgs = self._mav.parse_buffer(bytearray(data)) or []
        frames = [self._classify(m, unix_s) for m in msgs]
        if self.datagrams and self._mav.buf_len() > 0:
            leftover = bytes(self._mav.buf[self._mav.buf_index:])
            frames.append(Frame(Verdict.TRUNCATED, None, leftover))
            self._mav = _parser()
        return frames

    def _classify(self, msg, unix_s: float) -> Frame:
        raw = bytes(msg.get_msgbuf())
        kind = msg.get_type()
        if kind == "BAD_DATA":
            return Frame(Verdict.BAD_DATA, msg, raw)
        if self.verifier is not None:
            verdict = self.verifier.check_frame(raw, unix_s)
            if verdict is not SigningVerdict.OK:
                return Frame(Verdict(verdict.value), msg, raw)
        if kind.startswith("UNKNOWN_"):
            return Frame(Verdict.UNKNOWN, msg, raw)
        return Frame(Verdict.OK, msg, raw)


class WarnLimiter:
    """At most one warning per kind per ``interval_s``; `due` says when, and how many
    were held back since the last one."""

    def __init__(self, interval_s: float) -> None:
        if not (math.isfinite(interval_s) and interval_s > 0):
            raise ValueError(f"interval_s: must be > 0, got {interval_s!r}")
        self.interval_s = float(interval_s)
        self._last: dict[str, float] = {}
        self._held: dict[str, int] = {}

    def due(self, kind: str, now_s: float) -> int | None:
        """None: hold this one back. Otherwise log it now, mentioning the returned count
        of warnings of this kind held back since the last one."""
        last = self._last.get(kind)
        if last is not None and now_s - last < self.interval_s:
            self._held[kind] = self._held.get(kind, 0) + 1
            return None
        self._last[kind] = now_s
        return self._held.pop(kind, 0)
