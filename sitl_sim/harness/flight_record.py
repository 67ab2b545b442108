"""Reading a flight record (`relay-companion --record`): its meta, its messages, its counts.

`FlightRecord(path)` checks the file once: an MCAP file whose first ``/relay/meta``
message is a record of this format and version (`protocol.recording`); anything else is
a `protocol.errors.ProtocolError` naming the file, which the CLIs print as one line and
exit 2. `FlightRecord.messages` yields ``(topic, message)`` in the order they were
written, which is the order of ``seq``: the recorder writes from one thread, in the
order the events came. A file that ends early (the companion was killed before it could
close it: no summary) is read up to its last whole chunk, and `truncated` says so.

`FlightRecord.scenario` rebuilds the recorded scenario, with the building files the
record carries, and `policy` the core's `companion.core.CorePolicy`.
"""

from __future__ import annotations

import base64
import binascii
import tempfile
from collections import Counter
from collections.abc import Iterator
from pathlib import Path

from protocol import recording as rec
from protocol.errors import ProtocolError

__all__ = ["FlightRecord"]


class FlightRecord:
    """One flight record file, checked (module docstring)."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.truncated = False
        self.meta = self._read_meta()

    def _fail(self, message: str) -> ProtocolError:
        return ProtocolError(str(self.path), message)

    def _open(self):
        """(stream, reader): the indexed reader, or a linear one for a file without a
        readable summary (cut short)."""
        from mcap.reader import NonSeekingReader, SeekingReader

        try:
            stream = open(self.path, "rb")  # noqa: SIM115 - closed by the callers
        except OSError as exc:
            raise self._fail(f"cannot read: {exc.strerror}") from None
        try:
            reader = SeekingReader(stream)
        except Exception:  # the mcap reader's errors, struct.error on a short file
            stream.close()
            raise self._fail("not an MCAP file") from None
        try:
            reader.get_summary()
            return stream, reader
        except Exception:  # no footer: the record was cut short; read it front to back
            stream.seek(0)
            return stream, NonSeekingReader(stream)

    def _read_meta(self) -> dict:
        for topic, message in self._iter(None, limit=1):
            if topic != rec.META:
                break
            if message.get("format") != rec.FORMAT:
                raise self._fail(f"not a flight record (format {message.get('format')!r})")
            if message.get("version") != rec.VERSION:
                raise self._fail(f"flight record version {message.get('version')!r}; this "
                                 f"relay-sim reads version {rec.VERSION}")
            return message
        raise self._fail(f"not a flight record: it does not begin with a {rec.META} message")

    def _iter(self, topics, limit: int | None = None) -> Iterator[tuple[str, dict]]:
        stream, reader = self._open()
        n = 0
        try:
            for _schema, channel, message in reader.iter_messages(topics=topics,
                                                                   log_time_order=False):
                try:
                    record = rec.decode_record(message.data)
                except Exception:
                    raise self._fail(f"message {n} on {channel.topic} is not JSON") from None
                if not isinstance(record, dict):
                    raise self._fail(f"message {n} on {channel.topic} is not a JSON object")
                yield channel.topic, record
                n += 1
                if limit is not None and n >= limit:
                    return
        except ProtocolError:
            raise
        except Exception as exc:  # the mcap reader's errors at a cut
            if n == 0:
                why = f": {exc}" if str(exc) else ""
                raise self._fail(f"no message can be read (cut short?{why})") from None
            self.truncated = True  # a record cut short: what came before it stands
        finally:
            stream.close()

    def messages(self, topics=None) -> Iterator[tuple[str, dict]]:
        """(topic, message) after the meta message, in record order."""
        it = self._iter(topics)
        for topic, message in it:
            if topic == rec.META:
                continue
            yield topic, message

    def counts(self) -> dict[str, int]:
        """Messages per topic (from the file's statistics; counted if it has none)."""
        stream, reader = self._open()
        try:
            summary = reader.get_summary() if hasattr(reader, "_summary") else None
        finally:
            stream.close()
        if summary is not None and summary.statistics is not None:
            topic_of = {cid: c.topic for cid, c in summary.channels.items()}
            return {topic_of[cid]: n for cid, n in
                    summary.statistics.channel_message_counts.items() if cid in topic_of}
        return dict(Counter(topic for topic, _ in self._iter(None)))

    @property
    def uav_id(self) -> int:
        return int(self.meta["uav_id"])

    @property
    def policy(self):
        from companion.core import policy_from_json

        try:
            return policy_from_json(self.meta.get("policy"), "meta.policy")
        except ProtocolError as exc:
            raise self._fail(f"{exc.path}: {exc.message}") from None

    def scenario(self, work_dir: Path | None = None):
        """The recorded scenario; its building files are written to ``work_dir`` (a
        temporary folder, kept as long as this record, when None)."""
        from protocol.scenario import parse_scenario

        if work_dir is None:
            self._tmp = tempfile.TemporaryDirectory(prefix="relay-replay-")
            work_dir = Path(self._tmp.name)
        files = self.meta.get("files") or {}
        if not isinstance(files, dict):
            raise self._fail("meta.files: expected an object")
        for name, data in files.items():
            target = (work_dir / name).resolve()
            if work_dir.resolve() not in target.parents:
                raise self._fail(f"meta.files: {name!r} is outside the record's folder")
            target.parent.mkdir(parents=True, exist_ok=True)
            try:
                target.write_bytes(base64.b64decode(data, validate=True))
            except (binascii.Error, TypeError):
                raise self._fail(f"meta.files: {name!r} is not base64") from None
        try:
            return parse_scenario(self.meta.get("scenario"), base_dir=work_dir,
                                  source=f"{self.path} (recorded scenario)")
        except ProtocolError as exc:
            raise self._fail(f"meta.scenario: {exc}") from None
