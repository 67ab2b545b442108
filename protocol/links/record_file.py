"""One flight-record file: the MCAP channels of `protocol.recording`, written in order.

`RecordFile` is the synchronous half of the flight recorder, shared by both writers of
a record: relay-companion's `companion.daemon.flight_recorder.FlightRecorder`, which
calls it from its writer thread, and `relay-sim fast --record`, which calls it inline
(fast time has no control loop to protect). It opens the file (never over an existing
one), registers every channel with its JSON Schema, writes the meta message (seq 0)
first, then each event as it is given: JSON (`protocol.recording.encode_record`) in
zstd-compressed chunks, without MCAP's per-message index (readers find every message
through the chunk index; the message index would be a sixth of the file).

Bounded: the file stops growing at ``max_bytes``; the events after that are counted
``capped`` and logged once, and the file is still closed properly (its summary and
index written) by `finish`. A write error (a full disk) is logged once; the events
after it are counted ``write_dropped``. Neither is ever raised to the caller.

`record_path` picks the file name (``{uav_id}`` replaced, never an existing file),
`scenario_document` embeds the scenario with every building file it names, and
`record_meta` assembles the meta message, so a record stands alone.
"""

from __future__ import annotations

import base64
import logging
import sys
from pathlib import Path

from protocol import recording as rec
from protocol.errors import ProtocolError
from protocol.scenario import CityJsonSpec, GeoJsonSpec, MeshSpec, Scenario, scenario_to_json

__all__ = ["RecordFile", "record_path", "scenario_document", "record_meta", "MIB",
           "SUMMARY_RESERVE_BYTES"]

log = logging.getLogger(__name__)

MIB = 1024 * 1024
SUMMARY_RESERVE_BYTES = 1 * MIB  # room kept below the cap for the summary and open chunk


def record_path(template: str | Path, uav_id: int) -> Path:
    """The file to record into: ``{uav_id}`` replaced, and never an existing file."""
    path = Path(str(template).replace("{uav_id}", str(int(uav_id))))
    if not path.exists():
        return path
    for n in range(1, 10_000):
        other = path.with_name(f"{path.stem}-{n}{path.suffix}")
        if not other.exists():
            return other
    raise ProtocolError("--record", f"{path}: no free name beside it")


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
            raise ProtocolError("--record", f"cannot read {source} for the record: "
                                            f"{exc.strerror}") from None
        entry[kind] = name
    return doc, files


def _software() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    try:
        mine = version("relay-uav")
    except PackageNotFoundError:
        mine = "unknown"
    return {"relay-uav": mine, "python": sys.version.split()[0]}


def record_meta(*, uav_id: int, start_s: float, scenario: Scenario, planner: str,
                rng_seed: int, policy: dict, daemon: dict, notes: dict | None = None) -> dict:
    """The fields of the record's ``/relay/meta`` message: the core's policy (as
    `companion.core.recording.policy_json` gives it), the writer's settings
    (``daemon``: never key material), the scenario with its files, the core's start."""
    doc, files = scenario_document(scenario)
    return {"format": rec.FORMAT, "version": rec.VERSION, "uav_id": int(uav_id),
            "start_s": float(start_s), "period_s": float(scenario.planner.control_period_s),
            "planner": planner, "rng_seed": int(rng_seed), "policy": policy,
            "daemon": daemon, "scenario": doc, "files": files, "software": _software(),
            "notes": dict(notes or {})}


class _Capped(Exception):
    """The file has reached its cap (not an error)."""


class RecordFile:
    """One MCAP flight record, written synchronously (module docstring)."""

    def __init__(self, path: str | Path, meta: dict, *, max_bytes: int = 1024 * MIB,
                 chunk_bytes: int = 256 * 1024) -> None:
        from mcap.writer import CompressionType, IndexType, Writer

        if max_bytes < 2 * SUMMARY_RESERVE_BYTES:
            raise ProtocolError("record_max_mb", f"must be at least "
                                f"{2 * SUMMARY_RESERVE_BYTES / MIB:g} MiB, got "
                                f"{max_bytes / MIB:g}")
        self.path = Path(path)
        self.max_bytes = int(max_bytes)
        try:
            self._file = open(self.path, "xb")  # noqa: SIM115 - closed by finish()
        except OSError as exc:
            raise ProtocolError("--record", f"cannot create {self.path}: "
                                            f"{exc.strerror}") from None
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
        self.write_dropped = 0  # not written after a write error
        self.capped = 0  # not written: the file reached max_bytes
        self.written = 0
        self.failed = False
        self.write(0, rec.META, meta["start_s"], meta)

    def write(self, seq: int, topic: str, t_s: float, fields: dict) -> None:
        """Add one event (never raises: a full file or a write error is counted)."""
        if self.failed:
            self.write_dropped += 1
        elif self.capped:
            self.capped += 1
        elif self._guard(lambda: self._add(seq, topic, t_s, fields)):
            self.written += 1
        elif not self.capped:
            self.write_dropped += 1

    def flush(self) -> None:
        if not self.failed:
            self._guard(self._file.flush)

    def finish(self) -> None:
        """Write the summary and the index, and close the file."""
        if not self.failed:
            self._guard(self._writer.finish)
        self._guard(self._file.close)

    def _add(self, seq: int, topic: str, t_s: float, fields: dict) -> None:
        data = rec.encode_record(seq, t_s, fields)
        if self._file.tell() + len(data) + SUMMARY_RESERVE_BYTES > self.max_bytes:
            self.capped += 1
            log.warning("flight record %s reached its cap of %.0f MiB: nothing more is "
                        "recorded (counted record_capped)", self.path, self.max_bytes / MIB)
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
        except Exception as exc:  # a full disk, a closed file: never the caller's
            if not self.failed:
                log.error("flight record %s: write failed, recording stops: %s",
                          self.path, exc)
            self.failed = True
            return False
