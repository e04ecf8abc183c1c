"""The MCAP log writer: the log contract, written.

Channel topic = the Zenoh key expression; message encoding ``json``; schema
encoding ``jsonschema`` generated from the msgspec types (object root, so
Foxglove opens the log). Metadata record ``patrol.scenario`` holds the
resolved scenario as JSON under the key ``json``.

log_time and publish_time are the message's sim-time stamp [ns].

By default the writer also emits a Foxglove 3D scene (``foxglove.SceneUpdate``,
JSON: the UAVs on ``foxglove/scene`` at 2 Hz of sim time, the static region on
``foxglove/region`` every 10 s) built from the pose, target and status messages
it writes (patrol.log.scene); patrol.log.reader skips those channels.
"""

from __future__ import annotations

import functools
import json
import struct
from collections.abc import Sequence
from itertools import chain
from pathlib import Path
from typing import IO, Any

import msgspec
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import MessageIndex
from mcap.writer import CompressionType, Writer

from patrol import wire
from patrol.log.scene import REGION_TOPIC, SCENE_SCHEMA, SCENE_TOPIC, SceneBuilder
from patrol.log.scene import schema_bytes as scene_schema_bytes

SCENARIO_METADATA = "patrol.scenario"
PROFILE = ""
NS = 1_000_000_000


# An MCAP Message record header: opcode, record length, channel id, sequence, log time,
# publish time (little endian, no padding): 31 bytes, of which the record length counts 22.
_MESSAGE_HEADER = struct.Struct("<BQHIQQ")
_OP_MESSAGE = int(Opcode.MESSAGE)  # an enum attribute lookup costs more than the pack
_ENCODE = wire.encode
_NO_TIME = 1 << 64  # above any log time [ns]: "no message yet" for a running minimum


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


def _private_state(w: Writer) -> tuple[Any, Any, Any] | None:
    """(statistics, chunk builder, finalize) of a chunked mcap Writer, or None."""
    try:
        stats = w._Writer__statistics  # type: ignore[attr-defined]
        cb = w._Writer__chunk_builder  # type: ignore[attr-defined]
        finalize = w._Writer__finalize_chunk  # type: ignore[attr-defined]
        _ = (cb.record_writer._buffer.tell(), cb.count, cb.num_messages, cb.message_indices)
        _ = (cb.message_start_time, cb.message_end_time)
        _ = (stats.message_count, stats.channel_message_counts, stats.message_start_time)
        _ = stats.message_end_time
    except AttributeError:
        return None
    return stats, cb, finalize


@functools.cache
def _schema_data(kind: type[msgspec.Struct]) -> bytes:
    """The jsonschema record data of a message type, generated once per process.

    msgspec's schema generation inspects the type's annotations (~0.2 ms a
    type); the simulator and the batch harness write a new log per run.
    """
    return json.dumps(wire.json_schema(kind)).encode()


class LogWriter:
    """Writes wire messages to an MCAP file, registering schemas and channels on first use.

    ``chunk_size`` is small by default so that a killed writer loses little: a
    chunk is written out as soon as it exceeds this many bytes.

    Write path (the simulator writes ~27 messages per second of sim time, so
    this is most of ``patrol simulate``'s cost): mcap's ``Writer.add_message``
    costs ~8 us a message (a record object, six struct.pack calls, a seek back
    to patch the length, a growing BytesIO). Here a message is one pack and two
    list appends into the pending chunk (``_parts``, ``_index``); the pending
    bytes go into mcap's chunk builder in one write, with the same message
    index entries and statistics, just before anything else touches the chunk
    (a channel or schema record, the chunk's end, flush, close), so the file
    is byte for byte what ``add_message`` writes. This reaches into the pinned
    mcap writer's private state; if that is not there (another mcap version),
    the public ``add_message`` is used.
    """

    def __init__(
        self,
        path: str | Path,
        scenario_json: bytes,
        chunk_size: int = 64 * 1024,
        scene: bool = True,
    ) -> None:
        """``scene``: also write a Foxglove 3D scene (patrol.log.scene, 2 Hz of sim time)."""
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: IO[bytes] = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        self._w = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._w.start(profile=PROFILE, library="patrol")
        self._w.add_metadata(SCENARIO_METADATA, {"json": scenario_json.decode()})
        self._schemas: dict[type[Any], int] = {}
        # key -> (channel id, whether the scene keeps its latest message)
        self._channels: dict[str, tuple[int, bool]] = {}
        self.count = 0
        self._closed = False
        self._chunk_size = chunk_size
        self._private = _private_state(self._w)
        # the pending chunk (class docstring): record bytes, channel -> [t, offset, t, ...],
        # the chunk builder's size plus the pending bytes, and the pending log-time range [ns]
        self._parts: list[bytes] = []
        self._index: dict[int, list[int]] = {}
        self._off = 0
        self._t_min, self._t_max = _NO_TIME, -1
        self._scene: SceneBuilder | None = None
        self._scene_ch = self._region_ch = 0
        self._scene_latest: dict[str, bytes | msgspec.Struct] = {}
        if scene:
            self._scene = SceneBuilder(scenario_json)
            self._scene_latest = self._scene.latest
            sid = self._register(
                self._w.register_schema,
                name=SCENE_SCHEMA,
                encoding="jsonschema",
                data=scene_schema_bytes(),
            )
            self._scene_ch, self._region_ch = (
                self._register(
                    self._w.register_channel, topic=topic, message_encoding="json", schema_id=sid
                )
                for topic in (SCENE_TOPIC, REGION_TOPIC)
            )

    def _register(self, fn: Any, **kw: Any) -> int:
        """A schema or channel record: mcap writes it into the chunk, after the pending bytes."""
        self._push()
        out = int(fn(**kw))
        if self._private is not None:
            self._off = self._private[1].count
        return out

    def _channel(self, key: str, kind: type[msgspec.Struct] | None) -> tuple[int, bool]:
        entry = self._channels.get(key)
        if entry is None:
            if kind is None:
                sid = 0  # schemaless channel (e.g. liveliness events)
            else:
                sid = self._schemas.get(kind, 0)
                if not sid:
                    sid = self._schemas[kind] = self._register(
                        self._w.register_schema,
                        name=kind.__name__,
                        encoding="jsonschema",
                        data=_schema_data(kind),
                    )
            ch = self._register(
                self._w.register_channel, topic=key, message_encoding="json", schema_id=sid
            )
            entry = self._channels[key] = (ch, SceneBuilder.wants(key))
        return entry

    def write(self, key: str, msg: msgspec.Struct, stamp: float | None = None) -> None:
        """Log `msg` on `key` at its stamp [s] (or the given one).

        The same steps as ``write_raw`` (hot path: inlined), and the scene gets
        the struct itself, so it need not decode the payload again.
        """
        t = stamp if stamp is not None else float(getattr(msg, "stamp", 0.0))
        t_ns = int(t * NS)
        entry = self._channels.get(key)
        if entry is None:
            entry = self._channel(key, type(msg))
        sc = self._scene
        if sc is not None:  # Foxglove scene hook: cheap unless an update is due (2 Hz)
            if t_ns > sc.last_ns:
                self._scene_advance(t_ns)
            if entry[1]:
                self._scene_latest[key] = msg
        self._add_message(entry[0], t_ns, _ENCODE(msg))
        self.count += 1

    def write_all(self, keys: Sequence[str], msgs: Sequence[msgspec.Struct], stamp: float) -> None:
        """Log ``msgs[i]`` on ``keys[i]``, all stamped ``stamp`` [s] (the in-process
        simulator's poses of one tick): the same file as ``write`` for each in turn, with
        the per-call work (log time, scene hook) done once and the record loop inlined."""
        t_ns = int(stamp * NS)
        sc = self._scene
        if sc is not None and t_ns > sc.last_ns:
            self._scene_advance(t_ns)  # as write does at the first message of a new time
        channels, latest = self._channels, self._scene_latest
        if self._private is None:  # another mcap version: the public path
            for key, msg in zip(keys, msgs, strict=True):
                self.write(key, msg, stamp)
            return
        index_of, parts, pack, limit = (
            self._index,
            self._parts,
            _MESSAGE_HEADER.pack,
            self._chunk_size,
        )
        for key, msg in zip(keys, msgs, strict=True):
            entry = channels.get(key)
            if entry is None:
                entry = self._channel(key, type(msg))
            if sc is not None and entry[1]:
                latest[key] = msg
            data = _ENCODE(msg)
            ch = entry[0]
            # _add_message, inlined
            index = index_of.get(ch)
            if index is None:
                index = index_of[ch] = []
            index += (t_ns, self._off)
            parts += (pack(_OP_MESSAGE, 22 + len(data), ch, 0, t_ns, t_ns), data)
            self._off += 31 + len(data)
            if t_ns < self._t_min:
                self._t_min = t_ns
            if t_ns > self._t_max:
                self._t_max = t_ns
            if self._off > limit:
                self._push()
                self._private[2]()  # finalize the chunk (compress, write, index)
                self._off = self._private[1].count
        self.count += len(msgs)

    def write_raw(
        self, key: str, payload: bytes, log_time_ns: int, kind: type[msgspec.Struct] | None = None
    ) -> None:
        entry = self._channels.get(key)
        if entry is None:
            entry = self._channel(key, kind if kind is not None else wire.type_of_key(key))
        sc = self._scene
        if sc is not None:  # as in write; the scene decodes the payload if it needs it
            if log_time_ns > sc.last_ns:
                self._scene_advance(log_time_ns)
            if entry[1]:
                self._scene_latest[key] = payload
        self._add_message(entry[0], log_time_ns, payload)
        self.count += 1

    def _scene_advance(self, t_ns: int) -> None:
        """Log time moved on to t_ns: write the scene update that is due, if any."""
        assert self._scene is not None
        due = self._scene.advance(t_ns)
        if due is not None:
            t, scene, region = due
            if region is not None:
                self._add_message(self._region_ch, t, region)
            self._add_message(self._scene_ch, t, scene)

    def _add_message(self, ch: int, t: int, data: bytes) -> None:
        """mcap's Writer.add_message (log_time = publish_time = t, sequence 0) into the
        pending chunk (class docstring)."""
        if self._private is None:
            self._w.add_message(ch, log_time=t, data=data, publish_time=t)
            return
        index = self._index.get(ch)
        if index is None:
            index = self._index[ch] = []
        index += (t, self._off)
        self._parts += (_MESSAGE_HEADER.pack(_OP_MESSAGE, 22 + len(data), ch, 0, t, t), data)
        self._off += 31 + len(data)
        if t < self._t_min:
            self._t_min = t
        if t > self._t_max:
            self._t_max = t
        if self._off > self._chunk_size:
            self._push()
            self._private[2]()  # finalize the chunk (compress, write, index)
            self._off = self._private[1].count

    def _push(self) -> None:
        """Move the pending messages into mcap's chunk builder: bytes, index, statistics.

        The same state, in the same order, as one ``add_message`` per message.
        """
        if not self._parts or self._private is None:
            return
        stats, cb, _finalize = self._private
        cb.record_writer._buffer.write(b"".join(self._parts))
        self._parts.clear()
        n = 0
        indices = cb.message_indices
        counts = stats.channel_message_counts
        for ch, flat in self._index.items():
            k = len(flat) // 2
            n += k
            mi = indices.get(ch)
            if mi is None:
                mi = indices[ch] = _MessageIndex(channel_id=ch, records=[])
            mi.records.extend(zip(flat[0::2], flat[1::2], strict=True))
            counts[ch] += k
        self._index.clear()
        t_min, t_max = self._t_min, self._t_max
        self._t_min, self._t_max = _NO_TIME, -1
        if cb.num_messages == 0 or t_min < cb.message_start_time:
            cb.message_start_time = t_min
        if t_max > cb.message_end_time:
            cb.message_end_time = t_max
        cb.num_messages += n
        if stats.message_count == 0 or t_min < stats.message_start_time:
            stats.message_start_time = t_min
        if t_max > stats.message_end_time:
            stats.message_end_time = t_max
        stats.message_count += n

    def metadata(self, name: str, data: dict[str, str]) -> None:
        """An extra metadata record (e.g. a rotated part's ``patrol.part``)."""
        self._push()
        self._w.add_metadata(name, data)
        if self._private is not None:
            self._off = self._private[1].count

    def size(self) -> int:
        """Bytes written to the file so far plus those still in the open chunk (about)."""
        return self._file.tell() + self._off

    def flush(self) -> None:
        """Close the current chunk and push it to disk (bounded loss on SIGKILL)."""
        self._push()
        self._w.flush()
        if self._private is not None:
            self._off = self._private[1].count

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._push()
            self._w.finish()
            self._file.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
