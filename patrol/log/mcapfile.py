"""An MCAP file written chunk by chunk, from mcap's public record types.

``McapFile`` has the calls of ``mcap.writer.Writer`` that the log uses and writes the
bytes that Writer writes with its default options and the data-section CRC
(``enable_data_crcs=True``): chunked, zstd, every index, the statistics, summary offsets,
the summary CRC and the CRC of the data section in the DataEnd record, so that a reader
can tell a damaged metadata or index record too (patrol.log.scan; tests/test_mcaplog.py
compares the two files byte for byte). The difference is the cost
of a message: the Writer builds a record object and packs each of its fields apart,
while here a message is one ``struct.pack`` and two list appends into the open chunk,
and the chunk's message index is packed in one call when the chunk is written.
mcap's Writer has no public call that takes records already serialised.

Layout (the MCAP specification): magic, Header, then the data section: Metadata records
outside chunks; Schema, Channel and Message records inside Chunks, each Chunk followed
by one MessageIndex per channel it holds. Then DataEnd, the summary (Schemas and
Channels repeated, Statistics, ChunkIndexes, MetadataIndexes, one SummaryOffset per
group), the Footer and the magic again.

A write that fails (a full disk) leaves the file as it was at the last whole record group
(a whole point: after the header and metadata, after each chunk with its message indexes);
``ends`` are the short ends a file truncated at one of the last few such points gets (a
DataEnd with the CRC of what precedes it, a footer without summary, the magic): a valid
MCAP file that any reader reads linearly. The newest first: a file system full to within
a few bytes of the last point takes the short end only at an earlier one.
"""

from __future__ import annotations

import struct
import zlib
from collections import deque
from typing import IO

import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MAGIC = b"\x89MCAP0\r\n"
COMPRESSION = "zstd"

# A Message record up to its data: opcode, record length, channel id, sequence, log time,
# publish time (little endian, no padding). The record length counts what follows it.
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
_MESSAGE_FIELDS = _MESSAGE_HEAD.size - 9  # channel id .. publish time [bytes]
_OP_MESSAGE = int(Opcode.MESSAGE)  # an int: packing an enum member is slower
# A MessageIndex record up to its entries: opcode, record length, channel id, entries'
# length; each entry is (log time, offset of the message in the chunk), two u64.
_INDEX_HEAD = struct.Struct("<BQHI")


WHOLES_KEPT = 8  # whole points kept for a short end (McapFile.ends)


def write_all(stream: IO[bytes], data: bytes) -> None:
    """Every byte of `data` to `stream`: a raw file may take fewer than it is given (a full
    disk takes what fits, then refuses the rest with OSError)."""
    view = memoryview(data)
    while view:
        n = stream.write(view)
        if n == 0:
            raise OSError(28, "No space left on device")  # ENOSPC: nothing more fits
        view = view[len(view) if n is None else n :]


def record_bytes(record: McapRecord) -> bytes:
    """One record, serialised by mcap."""
    builder = RecordBuilder()
    record.write(builder)
    return bytes(builder.end())


def message_index_bytes(channel_id: int, entries: list[int]) -> bytes:
    """The MessageIndex record of one channel in a chunk; ``entries`` is
    [log time, offset, log time, offset, ...] in the order the messages were added."""
    body = struct.pack(f"<{len(entries)}Q", *entries)
    head = _INDEX_HEAD.pack(int(Opcode.MESSAGE_INDEX), 6 + len(body), channel_id, len(body))
    return head + body


class McapFile:
    """Writes an MCAP file to ``stream`` (left open by ``finish``): the calls and bytes of
    ``mcap.writer.Writer(stream, chunk_size)`` (module docstring).

    A chunk is written once its uncompressed records exceed ``chunk_size`` bytes, and
    only if it holds a message: until then the schema and channel records wait in it.
    """

    def __init__(self, stream: IO[bytes], chunk_size: int) -> None:
        self._stream = stream
        self._chunk_size = chunk_size
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._chunk_indexes: list[ChunkIndex] = []
        # the messages in written chunks: count, per channel, first and last log time [ns]
        self._message_count = 0
        self._channel_counts: dict[int, int] = {}
        self._start_ns = self._end_ns = 0
        # the open chunk: its records, their size [bytes], and per channel the message
        # index entries (message_index_bytes)
        self._records: list[bytes] = []
        self._size = 0
        self._index: dict[int, list[int]] = {}
        self._crc = 0  # the data section's CRC so far
        # the last few whole points (module docstring): (offset [bytes], data CRC, messages
        # before it)
        self._wholes: deque[tuple[int, int, int]] = deque(maxlen=WHOLES_KEPT)

    def _out(self, data: bytes) -> None:
        """Bytes of the data section: into its CRC, then to the stream."""
        self._crc = zlib.crc32(data, self._crc)
        self._put(data)

    def _put(self, data: bytes) -> None:
        write_all(self._stream, data)

    def _whole(self) -> None:
        """The file is whole up to here (a reader can stop here and lose nothing written)."""
        self._wholes.append((self._stream.tell(), self._crc, self._message_count))

    def ends(self) -> list[tuple[int, int, bytes]]:
        """The last few whole points, newest first: (offset [bytes], messages before it,
        the end of a file cut back there: DataEnd with the CRC of what precedes it, a
        footer that points to no summary, the magic)."""
        footer = record_bytes(Footer(summary_start=0, summary_offset_start=0, summary_crc=0))
        return [
            (at, count, record_bytes(DataEnd(data_section_crc=crc)) + footer + MAGIC)
            for at, crc, count in reversed(self._wholes)
        ]

    @property
    def pending(self) -> int:
        """Bytes in the open chunk, uncompressed."""
        return self._size

    @property
    def written(self) -> int:
        """Messages in the chunks written so far."""
        return self._message_count

    def start(self, profile: str, library: str) -> None:
        self._out(MAGIC)
        self._out(record_bytes(Header(profile=profile, library=library)))
        self._whole()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A Metadata record, written at once (outside the open chunk)."""
        offset = self._stream.tell()
        record = record_bytes(Metadata(name=name, metadata=data))
        self._out(record)
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=len(record), name=name))
        self._whole()

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, data=data, encoding=encoding, name=name)
        self._schemas.append(schema)
        self._add_record(record_bytes(schema))
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        channel = Channel(
            id=len(self._channels) + 1,
            topic=topic,
            message_encoding=message_encoding,
            metadata={},
            schema_id=schema_id,
        )
        self._channels.append(channel)
        self._add_record(record_bytes(channel))
        return channel.id

    def add_message(
        self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0
    ) -> None:
        """A Message record into the open chunk; times [ns]."""
        entries = self._index.get(channel_id)
        if entries is None:
            entries = self._index[channel_id] = []
        entries += (log_time, self._size)
        head = _MESSAGE_HEAD.pack(
            _OP_MESSAGE, _MESSAGE_FIELDS + len(data), channel_id, sequence, log_time, publish_time
        )
        self._records += (head, data)
        self._size += len(head) + len(data)
        if self._size > self._chunk_size:
            self._write_chunk()

    def flush(self) -> None:
        """Write the open chunk (if it holds a message) and flush the stream."""
        self._write_chunk()
        self._stream.flush()

    def finish(self) -> None:
        """Write the open chunk, the data end, the summary and the footer."""
        self._write_chunk()
        self._put(record_bytes(DataEnd(data_section_crc=self._crc)))
        self._write_summary()

    def _add_record(self, record: bytes) -> None:
        self._records.append(record)
        self._size += len(record)
        if self._size > self._chunk_size:
            self._write_chunk()

    def _write_chunk(self) -> None:
        """The open chunk, compressed, then its message indexes; a new chunk opens."""
        if not self._index:
            return
        data = b"".join(self._records)
        start = min(min(entries[0::2]) for entries in self._index.values())
        end = max(max(entries[0::2]) for entries in self._index.values())
        compressed = zstandard.compress(data)
        chunk = Chunk(
            compression=COMPRESSION,
            data=compressed,
            message_start_time=start,
            message_end_time=end,
            uncompressed_crc=zlib.crc32(data),
            uncompressed_size=len(data),
        )
        chunk_offset = self._stream.tell()
        chunk_record = record_bytes(chunk)
        self._out(chunk_record)
        indexes_offset = position = chunk_offset + len(chunk_record)
        offsets: dict[int, int] = {}  # channel id -> offset of its MessageIndex in the file
        indexes: list[bytes] = []
        for channel_id, entries in self._index.items():
            offsets[channel_id] = position
            indexes.append(message_index_bytes(channel_id, entries))
            position += len(indexes[-1])
        self._out(b"".join(indexes))
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=start,
                message_end_time=end,
                chunk_start_offset=chunk_offset,
                chunk_length=len(chunk_record),
                message_index_offsets=offsets,
                message_index_length=position - indexes_offset,
                compression=COMPRESSION,
                compressed_size=len(compressed),
                uncompressed_size=len(data),
            )
        )
        self._count_messages(start, end)
        self._records, self._size, self._index = [], 0, {}
        self._whole()

    def _count_messages(self, start: int, end: int) -> None:
        """The open chunk's messages, log times [start, end] [ns], into the statistics."""
        if self._message_count == 0:
            self._start_ns = start
        self._start_ns = min(self._start_ns, start)
        self._end_ns = max(self._end_ns, end)
        for channel_id, entries in self._index.items():
            n = len(entries) // 2
            self._channel_counts[channel_id] = self._channel_counts.get(channel_id, 0) + n
            self._message_count += n

    def _statistics(self) -> Statistics:
        return Statistics(
            message_count=self._message_count,
            schema_count=len(self._schemas),
            channel_count=len(self._channels),
            attachment_count=0,
            metadata_count=len(self._metadata_indexes),
            chunk_count=len(self._chunk_indexes),
            message_start_time=self._start_ns,
            message_end_time=self._end_ns,
            channel_message_counts=self._channel_counts,
        )

    def _write_summary(self) -> None:
        """The summary section (its groups in the Writer's order), the footer, the magic."""
        summary_start = self._stream.tell()
        groups: list[tuple[Opcode, list[McapRecord]]] = [
            (Opcode.SCHEMA, [*self._schemas]),
            (Opcode.CHANNEL, [*self._channels]),
            (Opcode.STATISTICS, [self._statistics()]),
            (Opcode.CHUNK_INDEX, [*self._chunk_indexes]),
            (Opcode.ATTACHMENT_INDEX, []),
            (Opcode.METADATA_INDEX, [*self._metadata_indexes]),
        ]
        builder = RecordBuilder()
        offsets: list[SummaryOffset] = []
        for opcode, records in groups:
            group_start = builder.count
            for record in records:
                record.write(builder)
            offsets.append(
                SummaryOffset(
                    group_opcode=opcode,
                    group_start=summary_start + group_start,
                    group_length=builder.count - group_start,
                )
            )
        offsets_start = summary_start + builder.count
        for offset in offsets:
            offset.write(builder)
        summary = builder.end()
        # the CRC covers the summary and the footer up to the CRC field (its last 4 bytes)
        footer = Footer(
            summary_start=summary_start, summary_offset_start=offsets_start, summary_crc=0
        )
        footer.summary_crc = zlib.crc32(record_bytes(footer)[:-4], zlib.crc32(summary))
        self._put(bytes(summary) + record_bytes(footer) + MAGIC)


__all__ = ["COMPRESSION", "MAGIC", "McapFile", "message_index_bytes", "record_bytes"]
