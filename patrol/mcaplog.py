"""The MCAP log: writing and reading the log contract.

Channel topic = the Zenoh key expression; message encoding ``json``; schema
encoding ``jsonschema`` generated from the msgspec types (object root, so
Foxglove opens the log). Metadata record ``patrol.scenario`` holds the
resolved scenario as JSON under the key ``json``.

log_time and publish_time are the message's sim-time stamp [ns].

By default the writer also emits a Foxglove 3D scene (``foxglove.SceneUpdate``,
JSON, on ``foxglove/scene``, 2 Hz of sim time) built from the pose, target and
status messages it writes (patrol.scene); ``read`` skips that channel.
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterator
from itertools import chain
from pathlib import Path
from typing import IO, Any, NamedTuple

import msgspec
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import MessageIndex
from mcap.writer import CompressionType, Writer

from patrol import wire
from patrol.scene import SCENE_SCHEMA, SCENE_TOPIC, SceneBuilder
from patrol.scene import schema_bytes as scene_schema_bytes

SCENARIO_METADATA = "patrol.scenario"
PROFILE = ""
NS = 1_000_000_000


# An MCAP Message record header: opcode, record length, channel id, sequence, log time,
# publish time (little endian, no padding).
_MESSAGE_HEADER = struct.Struct("<BQHIQQ")
_ENCODE = wire.encode


class _MessageIndex(MessageIndex):
    """mcap's MessageIndex record with the same bytes written by one pack instead of 2n.

    The library writes each (log time, offset) entry with two struct.pack calls
    (~1.5 us an entry, paid for every message when a chunk is finalised); this
    packs the whole entry list at once through the same public RecordBuilder
    calls, so the file is identical.
    """

    def write(self, stream: RecordBuilder) -> None:
        recs = self.records
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write(_INDEX_HEAD.pack(self.channel_id, len(recs) * 16))
        stream.write(struct.pack(f"<{2 * len(recs)}Q", *chain.from_iterable(recs)))
        stream.finish_record()


_INDEX_HEAD = struct.Struct("<HI")


def _fast_path(w: Writer, chunk_size: int) -> tuple[Any, Any, int, Any] | None:
    """(statistics, chunk builder, chunk size, finalize) of a chunked mcap Writer, or None."""
    try:
        stats = w._Writer__statistics  # type: ignore[attr-defined]
        cb = w._Writer__chunk_builder  # type: ignore[attr-defined]
        finalize = w._Writer__finalize_chunk  # type: ignore[attr-defined]
        cb.record_writer._buffer.tell()
        _ = (cb.num_messages, cb.message_indices, cb.message_start_time, cb.message_end_time)
        _ = (stats.message_count, stats.channel_message_counts, stats.message_end_time)
    except AttributeError:
        return None
    return stats, cb, chunk_size, finalize


class LogError(ValueError):
    """A log that cannot be used; str() is one line naming the file and the problem."""


class LogWriter:
    """Writes wire messages to an MCAP file, registering schemas and channels on first use.

    ``chunk_size`` is small by default so that a killed writer loses little: a
    chunk is written out as soon as it exceeds this many bytes.
    """

    def __init__(
        self,
        path: str | Path,
        scenario_json: bytes,
        chunk_size: int = 64 * 1024,
        scene: bool = True,
    ) -> None:
        """``scene``: also write a Foxglove 3D scene (patrol.scene, 2 Hz of sim time)."""
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._w = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile=PROFILE, library="patrol")
        self._w.add_metadata(SCENARIO_METADATA, {"json": scenario_json.decode()})
        self._schemas: dict[type[Any], int] = {}
        self._channels: dict[str, int] = {}
        self.count = 0
        self._closed = False
        self._fast = _fast_path(self._w, chunk_size)  # write path, see _add_message
        self._scene: SceneBuilder | None = None
        self._scene_ch = 0
        if scene:
            self._scene = SceneBuilder(scenario_json)
            sid = self._w.register_schema(
                name=SCENE_SCHEMA, encoding="jsonschema", data=scene_schema_bytes()
            )
            self._scene_ch = self._w.register_channel(
                topic=SCENE_TOPIC, message_encoding="json", schema_id=sid
            )

    def _channel(self, key: str, kind: type[msgspec.Struct] | None) -> int:
        ch = self._channels.get(key)
        if ch is None:
            if kind is None:
                sid = 0  # schemaless channel (e.g. liveliness events)
            else:
                sid = self._schemas.get(kind, 0)
                if not sid:
                    data = json.dumps(wire.json_schema(kind)).encode()
                    sid = self._schemas[kind] = self._w.register_schema(
                        name=kind.__name__, encoding="jsonschema", data=data
                    )
            ch = self._channels[key] = self._w.register_channel(
                topic=key, message_encoding="json", schema_id=sid
            )
        return ch

    def write(self, key: str, msg: msgspec.Struct, stamp: float | None = None) -> None:
        """Log `msg` on `key` at its stamp [s] (or the given one).

        The same steps as ``write_raw`` (hot path: inlined), and the scene gets
        the struct itself, so it need not decode the payload again.
        """
        t = stamp if stamp is not None else float(getattr(msg, "stamp", 0.0))
        t_ns = int(t * NS)
        payload = _ENCODE(msg)
        ch = self._channels.get(key)
        if ch is None:
            ch = self._channel(key, type(msg))
        sc = self._scene
        if sc is not None:
            due = sc.see(key, msg, t_ns)
            if due is not None:
                self._add_message(self._scene_ch, due[0], due[1])
        self._add_message(ch, t_ns, payload)
        self.count += 1

    def write_raw(
        self, key: str, payload: bytes, log_time_ns: int, kind: type[msgspec.Struct] | None = None
    ) -> None:
        ch = self._channels.get(key)
        if ch is None:
            if kind is None:
                kind = wire.type_of_key(key)
            ch = self._channel(key, kind)
        # Foxglove scene hook (keep when optimising): cheap unless an update is due (2 Hz).
        sc = self._scene
        if sc is not None:
            due = sc.see(key, payload, log_time_ns)
            if due is not None:
                self._add_message(self._scene_ch, due[0], due[1])
        self._add_message(ch, log_time_ns, payload)
        self.count += 1

    def _add_message(self, ch: int, t: int, data: bytes) -> None:
        """mcap's Writer.add_message (log_time = publish_time = t, sequence 0), inlined.

        The library's version costs ~8 us a message (a record object, six
        struct.pack calls, a seek back to patch the length); this one writes
        the same bytes with one pack into the same chunk and updates the same
        statistics and message index, so the file is identical. It reaches into
        the pinned mcap writer's private state; if that is not there (another
        mcap version), the public add_message is used.
        """
        fast = self._fast
        if fast is None:
            self._w.add_message(ch, log_time=t, data=data, publish_time=t)
            return
        stats, cb, chunk_size, finalize = fast
        if stats.message_count == 0 or t < stats.message_start_time:
            stats.message_start_time = t
        if t > stats.message_end_time:
            stats.message_end_time = t
        stats.channel_message_counts[ch] += 1
        stats.message_count += 1
        if cb.num_messages == 0 or t < cb.message_start_time:
            cb.message_start_time = t
        if t > cb.message_end_time:
            cb.message_end_time = t
        index = cb.message_indices.get(ch)
        if index is None:
            index = cb.message_indices[ch] = _MessageIndex(channel_id=ch, records=[])
        buf = cb.record_writer._buffer
        index.records.append((t, buf.tell()))
        cb.num_messages += 1
        buf.write(_MESSAGE_HEADER.pack(Opcode.MESSAGE, 22 + len(data), ch, 0, t, t))
        buf.write(data)
        if buf.tell() > chunk_size:
            finalize()

    def flush(self) -> None:
        """Close the current chunk and push it to disk (bounded loss on SIGKILL)."""
        self._w.flush()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._w.finish()
            self._file.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class Record(NamedTuple):
    topic: str
    log_time: float  # [s]
    msg: msgspec.Struct


class Log(NamedTuple):
    scenario_json: bytes
    records: list[Record]
    bad: int  # records that failed to decode


def read(path: str | Path) -> Log:
    """Read a whole log into memory, decoding every message of the contract.

    Raises LogError for a missing file, a file that is not MCAP, or one with
    no ``patrol.scenario`` metadata.
    """
    path = Path(path)
    if not path.exists():
        raise LogError(f"{path}: no such file")
    records: list[Record] = []
    bad = 0
    scenario: bytes | None = None
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            for md in reader.iter_metadata():
                if md.name == SCENARIO_METADATA:
                    scenario = md.metadata["json"].encode()
            for _schema, channel, message in reader.iter_messages(log_time_order=True):
                kind = wire.type_of_key(channel.topic)
                if kind is None:
                    continue
                try:
                    msg = wire.decoder(kind).decode(message.data)
                except (msgspec.ValidationError, msgspec.DecodeError):
                    bad += 1
                    continue
                records.append(Record(channel.topic, message.log_time / NS, msg))
    except LogError:
        raise
    except Exception as exc:  # the mcap reader raises many types for a bad file
        raise LogError(f"{path}: not a readable MCAP log: {type(exc).__name__}: {exc}") from None
    if scenario is None:
        raise LogError(f"{path}: no {SCENARIO_METADATA} metadata; not a patrol log")
    return Log(scenario, records, bad)


def iter_topic(log: Log, prefix: str) -> Iterator[Record]:
    return (r for r in log.records if r.topic.startswith(prefix))
