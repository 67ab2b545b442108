"""`relay-companion --record FILE.mcap`: the flight recorder's file and its writer thread.

Theory of operation. The core (`companion.core.RecordingCore`) and the service's send
and publish hand every event to `FlightRecorder.put` on the main thread. ``put`` only
appends ``(seq, topic, t_s, fields)`` to a bounded deque and returns: it never waits,
never encodes, never touches the file. When the deque holds ``queue_items`` events or
``queue_bytes`` of payload, the event is dropped and counted (``record_dropped``); the
record's ``seq`` numbers then show the gap. The writer thread wakes every
``drain_period_s`` (50 ms), takes what has accumulated and hands each event to the
record's file (`protocol.links.record_file.RecordFile`: JSON per `protocol.recording`,
zstd-compressed MCAP chunks of ``chunk_bytes``), and flushes it about once a second: a
crash loses the chunk being filled (the last 8 s or so at the default rates). Waking on
a period rather than on every event keeps the thread from contending for the
interpreter at every input.

Bounded. The file stops growing at ``max_bytes`` (``record_max_mb``, 1024 MiB by
default): the events after that are counted ``record_capped`` and logged once, and
the file is still closed properly (its summary and index written) at shutdown. At the
default rates a companion of the sample mission (three UAVs, twelve ground vehicles)
takes in about 110 events a second and writes about 31 MB an hour (docs/COMPANION.md,
"Flight recorder"), so the cap holds about 34 hours. A write error (a full disk) is
logged once; the events after it are ``record_dropped``.
The file is never overwritten: a name that exists gets ``-1``, ``-2``, ... before its
suffix, and ``{uav_id}`` in the name is replaced by the UAV id (one TOML for a fleet).

The first message (seq 0, ``/relay/meta``) makes the file stand alone: the core's
`CorePolicy` (planner, seed), the daemon's settings (no key material: only whether
signing was on), the scenario with every file its buildings name, and the core's start
time. `sitl_sim.harness.replay` re-runs the core from it.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import threading
import time
from collections import deque
from pathlib import Path

from companion.core.recording import policy_json
from companion.daemon.config import ConfigError, DaemonConfig
from protocol.errors import ProtocolError
from protocol.links import record_file
from protocol.links.record_file import MIB, RecordFile, scenario_document
from protocol.scenario import Scenario

__all__ = ["FlightRecorder", "record_path", "scenario_document", "meta_fields",
           "DEFAULT_MAX_MB"]

log = logging.getLogger(__name__)

DEFAULT_MAX_MB = 1024.0
_ENTRY_BYTES = 96  # what one queued event costs beyond its payload bytes


def record_path(template: str | Path, uav_id: int) -> Path:
    """The file to record into (`protocol.links.record_file.record_path`)."""
    try:
        return record_file.record_path(template, uav_id)
    except ProtocolError as exc:
        raise ConfigError(exc.path, exc.message) from None


def _daemon_json(config: DaemonConfig) -> dict:
    out = {}
    for f in dataclasses.fields(config):
        value = getattr(config, f.name)
        if f.name == "policy":
            continue
        if f.name == "signing_key":  # never the key, nor where it is kept
            out["signing"] = value is not None
            continue
        out[f.name] = str(value) if isinstance(value, Path) else (
            list(value) if isinstance(value, tuple) else value)
    return out


def meta_fields(config: DaemonConfig, scenario: Scenario, start_s: float,
                notes: dict | None = None) -> dict:
    """The fields of the record's ``/relay/meta`` message."""
    policy = config.policy
    try:
        return record_file.record_meta(
            uav_id=policy.uav_id, start_s=start_s, scenario=scenario,
            planner=policy.planner, rng_seed=policy.rng_seed, policy=policy_json(policy),
            daemon=_daemon_json(config), notes=notes)
    except ProtocolError as exc:
        raise ConfigError(exc.path, exc.message) from None


class FlightRecorder:
    """One MCAP flight record, written on its own thread (module docstring)."""

    def __init__(self, path: str | Path, meta: dict, *, max_bytes: int = int(DEFAULT_MAX_MB
                 * MIB), queue_items: int = 16384, queue_bytes: int = 16 * MIB,
                 chunk_bytes: int = 256 * 1024, drain_period_s: float = 0.05) -> None:
        self.path = Path(path)
        self.max_bytes = int(max_bytes)
        self.queue_items = int(queue_items)
        self.queue_bytes = int(queue_bytes)
        self.drain_period_s = float(drain_period_s)
        try:  # opens the file and writes the meta message (seq 0)
            self._record = RecordFile(self.path, meta, max_bytes=max_bytes,
                                      chunk_bytes=chunk_bytes)
        except ProtocolError as exc:
            raise ConfigError(exc.path, exc.message) from None
        self._queue: deque = deque()
        self._seq = 1  # only the main thread numbers events
        self._put_bytes = 0  # payload bytes queued so far (main thread)
        self._taken_bytes = 0  # payload bytes taken by the writer (writer thread)
        self.dropped = 0  # queue full (main thread)
        self._closing = threading.Event()
        self._thread = threading.Thread(target=self._run, name="flight-recorder", daemon=True)
        self._thread.start()

    # -- the main thread ------------------------------------------------------------------
    def put(self, topic: str, t_s: float, fields: dict) -> None:
        """Queue one event; never blocks. Dropped (and counted) when the queue is full."""
        size = _ENTRY_BYTES
        for value in fields.values():
            if isinstance(value, bytes):
                size += len(value)
        seq = self._seq
        self._seq = seq + 1
        if len(self._queue) >= self.queue_items or \
                self._put_bytes - self._taken_bytes + size > self.queue_bytes:
            self.dropped += 1
            return
        self._put_bytes += size
        self._queue.append((seq, topic, t_s, fields, size))

    @property
    def counters(self) -> dict[str, int]:
        """``record_dropped`` (queue full or write error) and ``record_capped``."""
        r = self._record
        return {"record_dropped": self.dropped + r.write_dropped, "record_capped": r.capped}

    @property
    def written(self) -> int:
        return self._record.written

    def close(self, timeout_s: float = 5.0) -> None:
        """Write what is queued, then the file's summary, and close it."""
        self._closing.set()
        self._thread.join(timeout_s)
        if self._thread.is_alive():
            log.warning("flight record %s: the writer did not finish within %.1f s",
                        self.path, timeout_s)
            return
        log.info("flight record %s: %d messages, %.2f MB%s", self.path, self.written,
                 self.size_bytes / 1e6, "".join(
                     f", {k} {v}" for k, v in self.counters.items() if v))

    @property
    def size_bytes(self) -> int:
        try:
            return os.path.getsize(self.path)
        except OSError:
            return 0

    # -- the writer thread ----------------------------------------------------------------
    def _run(self) -> None:
        record = self._record
        next_flush = time.monotonic() + 1.0
        while True:
            closing = self._closing.wait(self.drain_period_s)
            queue = self._queue
            while queue:
                seq, topic, t_s, fields, size = queue.popleft()
                self._taken_bytes += size
                record.write(seq, topic, t_s, fields)
            now = time.monotonic()
            if now >= next_flush:
                next_flush = now + 1.0
                record.flush()
            if closing:
                break
        record.finish()
