"""`relay-companion --record FILE.mcap`: the flight recorder's file and its writer thread.

Theory of operation. The core (`companion.core.RecordingCore`) and the service's send
and publish hand every event to `FlightRecorder.put` on the main thread. ``put`` only
appends ``(seq, topic, t_s, fields)`` to a bounded deque and returns: it never waits,
never encodes, never touches the file. When the deque holds ``queue_items`` events or
``queue_bytes`` of payload, the event is dropped and counted (``record_dropped``); the
record's ``seq`` numbers then show the gap. The writer thread wakes every
``drain_period_s`` (50 ms), takes what has accumulated, encodes each event as JSON
(`protocol.recording`) and adds it to the MCAP file (the ``mcap`` package's writer,
zstd-compressed chunks of ``chunk_bytes``), and flushes the file about once a second: a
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

import base64
import dataclasses
import logging
import os
import sys
import threading
import time
from collections import deque
from pathlib import Path

from companion.core.recording import policy_json
from companion.daemon.config import ConfigError, DaemonConfig
from protocol import recording as rec
from protocol.scenario import CityJsonSpec, GeoJsonSpec, MeshSpec, Scenario, scenario_to_json

__all__ = ["FlightRecorder", "record_path", "scenario_document", "meta_fields",
           "DEFAULT_MAX_MB"]

log = logging.getLogger(__name__)

DEFAULT_MAX_MB = 1024.0
_MIB = 1024 * 1024
_SUMMARY_RESERVE = 1 * _MIB  # room kept below the cap for the summary and the open chunk
_ENTRY_BYTES = 96  # what one queued event costs beyond its payload bytes


def record_path(template: str | Path, uav_id: int) -> Path:
    """The file to record into: ``{uav_id}`` replaced, and never an existing file."""
    path = Path(str(template).replace("{uav_id}", str(int(uav_id))))
    if not path.exists():
        return path
    for n in range(1, 10_000):
        other = path.with_name(f"{path.stem}-{n}{path.suffix}")
        if not other.exists():
            return other
    raise ConfigError("--record", f"{path}: no free name beside it")


def scenario_document(scenario: Scenario) -> tuple[dict, dict[str, str]]:
    """The scenario as JSON with every building file embedded: (scenario, files), the
    file-based specs renamed ``files/<i>-<name>`` and ``files`` mapping those names to
    the files' bytes (base64)."""
    doc = scenario_to_json(scenario)
    files: dict[str, str] = {}
    for i, (spec, entry) in enumerate(zip(scenario.buildings, doc["buildings"], strict=True)):
        kind = {MeshSpec: "mesh", GeoJsonSpec: "geojson", CityJsonSpec: "cityjson"}.get(
            type(spec))
        if kind is None:
            continue
        source = Path(spec.path)
        if not source.is_absolute():
            source = scenario.base_dir / source
        name = f"files/{i}-{source.name}"
        try:
            files[name] = base64.b64encode(source.read_bytes()).decode("ascii")
        except OSError as exc:
            raise ConfigError("--record", f"cannot read {source} for the record: "
                                          f"{exc.strerror}") from None
        entry[kind] = name
    return doc, files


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


def _software() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    try:
        mine = version("relay-uav")
    except PackageNotFoundError:
        mine = "unknown"
    return {"relay-uav": mine, "python": sys.version.split()[0]}


def meta_fields(config: DaemonConfig, scenario: Scenario, start_s: float,
                notes: dict | None = None) -> dict:
    """The fields of the record's ``/relay/meta`` message."""
    doc, files = scenario_document(scenario)
    policy = config.policy
    return {"format": rec.FORMAT, "version": rec.VERSION, "uav_id": policy.uav_id,
            "start_s": float(start_s), "period_s": float(scenario.planner.control_period_s),
            "planner": policy.planner, "rng_seed": policy.rng_seed,
            "policy": policy_json(policy), "daemon": _daemon_json(config),
            "scenario": doc, "files": files, "software": _software(),
            "notes": dict(notes or {})}


class _Capped(Exception):
    """The file has reached its cap (not an error)."""


class FlightRecorder:
    """One MCAP flight record, written on its own thread (module docstring)."""

    def __init__(self, path: str | Path, meta: dict, *, max_bytes: int = int(DEFAULT_MAX_MB
                 * _MIB), queue_items: int = 16384, queue_bytes: int = 16 * _MIB,
                 chunk_bytes: int = 256 * 1024, drain_period_s: float = 0.05) -> None:
        from mcap.writer import CompressionType, IndexType, Writer

        if max_bytes < 2 * _SUMMARY_RESERVE:
            raise ConfigError("record_max_mb", f"must be at least "
                              f"{2 * _SUMMARY_RESERVE / _MIB:g} MiB, got {max_bytes / _MIB:g}")
        self.path = Path(path)
        self.max_bytes = int(max_bytes)
        self.queue_items = int(queue_items)
        self.queue_bytes = int(queue_bytes)
        self.drain_period_s = float(drain_period_s)
        try:
            self._file = open(self.path, "xb")  # noqa: SIM115 - closed by the writer thread
        except OSError as exc:
            raise ConfigError("--record", f"cannot create {self.path}: {exc.strerror}") from None
        # No per-message index: readers find every message through the chunk index, and
        # the message index would be a sixth of the file (16 bytes a message, uncompressed).
        self._writer = Writer(self._file, chunk_size=int(chunk_bytes),
                              compression=CompressionType.ZSTD,
                              index_types=IndexType.ALL & ~IndexType.MESSAGE)
        self._writer.start(profile="", library=f"relay-uav {meta['software']['relay-uav']}")
        self._channels: dict[str, int] = {}
        for topic, channel in rec.CHANNELS.items():
            schema_id = self._writer.register_schema(channel.schema_name, "jsonschema",
                                                     rec.schema_json(topic))
            self._channels[topic] = self._writer.register_channel(topic, "json", schema_id)
        self._writer.add_metadata(rec.FORMAT, {
            "version": str(rec.VERSION), "uav_id": str(meta["uav_id"]),
            "planner": str(meta["planner"]), "rng_seed": str(meta["rng_seed"])})
        self._queue: deque = deque()
        self._seq = 1  # only the main thread numbers events
        self._put_bytes = 0  # payload bytes queued so far (main thread)
        self._taken_bytes = 0  # payload bytes taken by the writer (writer thread)
        self.dropped = 0  # queue full (main thread)
        self.write_dropped = 0  # not written after a write error (writer thread)
        self.capped = 0  # not written: the file reached max_bytes (writer thread)
        self.written = 0
        self._failed = False
        self._write(0, rec.META, meta["start_s"], meta)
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
        return {"record_dropped": self.dropped + self.write_dropped,
                "record_capped": self.capped}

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
        next_flush = time.monotonic() + 1.0
        while True:
            closing = self._closing.wait(self.drain_period_s)
            queue = self._queue
            while queue:
                seq, topic, t_s, fields, size = queue.popleft()
                self._taken_bytes += size
                self._write(seq, topic, t_s, fields)
            now = time.monotonic()
            if now >= next_flush and not self._failed:
                next_flush = now + 1.0
                self._guard(self._file.flush)
            if closing:
                break
        if not self._failed:
            self._guard(self._writer.finish)
        self._guard(self._file.close)

    def _write(self, seq: int, topic: str, t_s: float, fields: dict) -> None:
        if self._failed:
            self.write_dropped += 1
        elif self.capped:
            self.capped += 1
        elif self._guard(lambda: self._add(seq, topic, t_s, fields)):
            self.written += 1
        elif not self.capped:
            self.write_dropped += 1

    def _add(self, seq: int, topic: str, t_s: float, fields: dict) -> None:
        data = rec.encode_record(seq, t_s, fields)
        if self._file.tell() + len(data) + _SUMMARY_RESERVE > self.max_bytes:
            self.capped += 1
            log.warning("flight record %s reached its cap of %.0f MiB: nothing more is "
                        "recorded (counted record_capped)", self.path, self.max_bytes / _MIB)
            raise _Capped
        ns = int(round(float(t_s) * 1e9))
        self._writer.add_message(self._channels[topic], log_time=ns, data=data,
                                 publish_time=ns, sequence=seq & 0xFFFFFFFF)

    def _guard(self, fn) -> bool:
        try:
            fn()
            return True
        except _Capped:
            return False
        except Exception as exc:  # a full disk, a closed file: never the control loop's
            if not self._failed:
                log.error("flight record %s: write failed, recording stops: %s",
                          self.path, exc)
            self._failed = True
            return False
