"""Reading telemetry logs (pymavlink's .tlog), also while the autopilot is still writing.

Theory of operation. A tlog is a sequence of records, each a big-endian uint64 of UNIX
microseconds followed by one raw MAVLink packet, with no record length: the length
comes from the packet's own header,

    MAVLink 2: 0xFD len incompat compat seq sysid compid msgid[3] payload[len] crc[2]
               (+ a 13-byte signature when incompat bit 0 is set)  -> 12 + len (+ 13)
    MAVLink 1: 0xFE len seq sysid compid msgid payload[len] crc[2]   -> 8 + len

`parse_records(buf)` splits a byte buffer into `TlogRecord` headers and says how many
bytes it consumed, so that a partial record at the end (the writer's buffer not flushed
yet) waits for the next read; `TlogFollower` keeps reading a growing file that way. Only
headers are decoded (id, source): counting commands needs no payload, and the packets
stay available for a full pymavlink decode.

The relay-sitl tlog holds every packet the autopilot sent or received; its stamps are
the wall time at start plus the simulated time of the physics step at which the packet
was handled (`sitl_sim.autopilot.cli`).
"""

from __future__ import annotations

import logging
import struct
from dataclasses import dataclass
from pathlib import Path

__all__ = ["TlogRecord", "TlogFormatError", "parse_records", "read_tlog", "TlogFollower"]

log = logging.getLogger(__name__)

_STAMP = struct.Struct(">Q")
_V2, _V1 = 0xFD, 0xFE
_SIGNED = 0x01


class TlogFormatError(ValueError):
    """A record does not start with a MAVLink start byte: the file cannot be followed."""


@dataclass(frozen=True)
class TlogRecord:
    stamp_s: float  # UNIX seconds written with the packet
    msg_id: int
    src_system: int
    src_component: int
    packet: bytes

    @property
    def version(self) -> int:
        return 2 if self.packet[0] == _V2 else 1


def _packet_length(buf: bytes | bytearray, i: int) -> int | None:
    """Length of the packet starting at ``buf[i]``, None if its header is incomplete."""
    stx = buf[i]
    if stx == _V2:
        if len(buf) < i + 3:
            return None
        return 12 + buf[i + 1] + (13 if buf[i + 2] & _SIGNED else 0)
    if stx == _V1:
        if len(buf) < i + 2:
            return None
        return 8 + buf[i + 1]
    raise TlogFormatError(f"byte 0x{stx:02x} at offset {i} is not a MAVLink start byte")


def parse_records(buf: bytes | bytearray) -> tuple[list[TlogRecord], int]:
    """The complete records at the start of ``buf`` and the number of bytes they take."""
    out: list[TlogRecord] = []
    pos = 0
    n = len(buf)
    while pos + _STAMP.size < n:
        start = pos + _STAMP.size
        length = _packet_length(buf, start)
        if length is None or start + length > n:
            break
        pkt = bytes(buf[start:start + length])
        if pkt[0] == _V2:
            msg_id = pkt[7] | (pkt[8] << 8) | (pkt[9] << 16)
            sysid, compid = pkt[5], pkt[6]
        else:
            msg_id, sysid, compid = pkt[5], pkt[3], pkt[4]
        stamp_us = _STAMP.unpack_from(buf, pos)[0]
        out.append(TlogRecord(stamp_us * 1e-6, msg_id, sysid, compid, pkt))
        pos = start + length
    return out, pos


def read_tlog(path: Path | str) -> list[TlogRecord]:
    """Every complete record of a tlog file."""
    data = Path(path).read_bytes()
    records, used = parse_records(data)
    if used != len(data):
        log.warning("%s: %d trailing bytes of an incomplete record ignored", path,
                    len(data) - used)
    return records


class TlogFollower:
    """Reads the records appended to a tlog since the last call (the file may not exist yet)."""

    def __init__(self, path: Path | str) -> None:
        self.path = Path(path)
        self._offset = 0
        self._pending = b""
        self.records_read = 0
        self.broken = False

    def poll(self) -> list[TlogRecord]:
        if self.broken or not self.path.exists():
            return []
        with open(self.path, "rb") as f:
            f.seek(self._offset)
            chunk = f.read()
        self._offset += len(chunk)
        buf = self._pending + chunk
        try:
            records, used = parse_records(buf)
        except TlogFormatError as exc:
            log.warning("%s: %s; no longer followed", self.path, exc)
            self.broken = True
            return []
        self._pending = buf[used:]
        self.records_read += len(records)
        return records
