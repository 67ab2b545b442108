"""The signed sender of a MAVLink link: its key, its timestamp clock and where that persists.

`protocol.signing` holds the pure rules (key format, timestamps, the guarded verifier);
this module does the file I/O around them, the same way in every program that signs:

- `load_signing_key` reads the key file and warns (once, at WARNING) if other users can
  read it;
- `LinkSigning.from_key_file(path, system, component)` adds the sender's
  `protocol.signing.TimestampClock`, started above the timestamp persisted beside the
  key (``KEYFILE.<system>-<component>.timestamp``, `protocol.signing.timestamp_path`);
- `LinkSigning.stamp(mav, unix_s)` gives the next frame its timestamp, first persisting a
  new high-water mark whenever the clock has reached the last one (so that a restart
  after a crash begins above everything already sent); `close` persists the exact last
  value. A file that cannot be written is logged at most once per ``warn_interval_s``
  and the timestamps still follow the wall clock.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from protocol.mavlink_input import WarnLimiter
from protocol.signing import (
    SigningVerifier,
    TimestampClock,
    enable_outgoing,
    key_file_warning,
    load_key,
    read_timestamp_file,
    timestamp_path,
    write_timestamp_file,
)

__all__ = ["load_signing_key", "LinkSigning"]

log = logging.getLogger(__name__)

_WARN_INTERVAL_S = 5.0


def load_signing_key(path: str | Path, where: str = "--signing-key") -> bytes:
    """The key in ``path`` (`protocol.signing.load_key`); a WARNING if others can read it."""
    key = load_key(path, where)
    warning = key_file_warning(path)
    if warning:
        log.warning("%s", warning)
    return key


@dataclass(eq=False)
class LinkSigning:
    """MAVLink 2 signing of one sender: the key, its timestamp clock, where it persists."""

    key: bytes
    clock: TimestampClock
    timestamp_file: Path | None = None
    warn_interval_s: float = _WARN_INTERVAL_S
    monotonic: Callable[[], float] = time.monotonic
    _warn: WarnLimiter = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._warn = WarnLimiter(self.warn_interval_s)

    def __repr__(self) -> str:  # never show the key
        return f"LinkSigning(timestamp_file={self.timestamp_file})"

    @classmethod
    def from_key(cls, key: bytes, key_path: str | Path, system_id: int, component_id: int
                 ) -> LinkSigning:
        """``key`` (already loaded from ``key_path``) and the sender's persisted timestamp."""
        ts_file = timestamp_path(key_path, system_id, component_id)
        floor = read_timestamp_file(ts_file) or 0
        return cls(key, TimestampClock(floor), ts_file)

    @classmethod
    def from_key_file(cls, path: str | Path, system_id: int, component_id: int
                      ) -> LinkSigning:
        """Load the key (`load_signing_key`) and the persisted timestamp."""
        return cls.from_key(load_signing_key(path), path, system_id, component_id)

    def verifier(self) -> SigningVerifier:
        """The guarded verifier of incoming frames, sharing this sender's clock."""
        return SigningVerifier(self.key, self.clock)

    def sign_outgoing(self, mav, link_id: int) -> None:
        """Make the pymavlink ``MAVLink`` object ``mav`` sign what it packs."""
        enable_outgoing(mav, self.key, link_id=link_id)

    def stamp(self, mav, unix_s: float) -> None:
        """Give the next frame ``mav`` packs its signing timestamp."""
        mav.signing.timestamp = self.next_timestamp(unix_s)

    def next_timestamp(self, unix_s: float) -> int:
        ts = self.clock.next(unix_s)
        mark = self.clock.lease()
        if mark is not None:
            self.persist(mark)
        return ts

    def persist(self, value: int) -> None:
        """Write ``value`` to the timestamp file (if any); a failure is only logged."""
        if self.timestamp_file is None:
            return
        try:
            write_timestamp_file(self.timestamp_file, value)
        except OSError as exc:
            if self._warn.due("timestamp-file", self.monotonic()) is not None:
                log.warning("cannot persist the signing timestamp in %s: %s (timestamps "
                            "still follow the wall clock)", self.timestamp_file, exc)

    def close(self) -> None:
        """Persist the exact last timestamp used (a clean stop)."""
        self.persist(self.clock.last)
