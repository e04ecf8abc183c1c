"""Reading an MCAP log record by record and checking every CRC it carries.

``scan(data)`` walks the data section from the magic to the footer (the MCAP
specification's layout, patrol.log.mcapfile) and keeps every schema, channel, metadata
record and message it can vouch for. What it checks:

- each chunk decompresses to its declared size and its records' CRC (``uncompressed_crc``)
  matches: a chunk that fails is *damaged*, its messages are not kept, and the damage says
  how many messages it held (its message indexes, which follow it) and which time span
  (the chunk's start and end log times);
- the data section's CRC (``DataEnd.data_section_crc``, when the writer recorded one:
  every patrol log does) over everything before the DataEnd record: a mismatch with every
  chunk sound is damage outside the messages (the header, a metadata or an index record);
- the summary's CRC (``Footer.summary_crc``), and the message count of its statistics
  against the messages kept.

A record cut by the end of the file ends the scan (``cut``: a writer killed or a disk
full); a record that does not parse loses the record framing, and the scan goes on at the
next chunk the summary indexes, when the file has a sound summary, or stops there.
A chunk cut at the end yields, with ``salvage_cut``, the whole records that decompress.

No reading of the summary's indexes for the messages: the scan is linear, so a damaged or
missing summary never hides a message, and the messages come in file order (their
log-time order is a stable sort of it, patrol.log.reader).
"""

from __future__ import annotations

import contextlib
import io
import struct
import zlib
from dataclasses import dataclass, field
from typing import NamedTuple

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, ChunkIndex, Footer, Header, Metadata, Schema, Statistics

from patrol.log.mcapfile import MAGIC

NS = 1_000_000_000
_RECORD = struct.Struct("<BQ")  # opcode, length
_MESSAGE = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_CHUNK = struct.Struct("<QQQII")  # start, end, uncompressed size, crc, compression length
_FOOTER_SIZE = 1 + 8 + 8 + 8 + 4  # opcode, length, summary start, offsets start, crc


class Message(NamedTuple):
    channel_id: int
    sequence: int
    log_time: int  # [ns]
    publish_time: int  # [ns]
    data: bytes


class Damage(NamedTuple):
    """A stretch of the file whose records are lost (or cannot be vouched for)."""

    offset: int  # [bytes] where it starts
    reason: str
    messages: int | None = None  # how many messages it held, when its indexes say
    start: float | None = None  # [s] log time of its first and last message, when known
    end: float | None = None

    def line(self) -> str:
        n = "messages unknown" if self.messages is None else f"{self.messages} messages"
        span = "" if self.start is None else f", t={self.start:.2f}..{self.end:.2f} s"
        return f"byte {self.offset}: {self.reason} ({n}{span})"


@dataclass
class Scan:
    profile: str = ""
    library: str = ""
    header: bool = False  # the header record was read
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: list[Metadata] = field(default_factory=list)
    messages: list[Message] = field(default_factory=list)  # in file order
    damage: list[Damage] = field(default_factory=list)
    cut: str = ""  # why the scan stopped before the footer ("" if it reached it)
    stopped_at: int = 0  # [bytes] where it stopped
    counted: int | None = None  # messages the summary's statistics count, if sound
    partial: int = 0  # messages salvaged from a cut chunk (salvage_cut)

    @property
    def complete(self) -> bool:
        """Nothing lost that the file can tell of: footer reached, nothing damaged, and the
        summary (if any) counts no more messages than were kept."""
        counted_ok = self.counted is None or self.counted == len(self.messages)
        return not self.cut and not self.damage and counted_ok

    def problems(self) -> list[str]:
        """One line per thing lost, for a user."""
        out = [d.line() for d in self.damage]
        if self.cut:
            out.append(f"reading stopped at byte {self.stopped_at}: {self.cut}")
        if self.counted is not None and self.counted > len(self.messages) and not self.cut:
            missing = self.counted - len(self.messages)
            out.append(f"the summary counts {self.counted} messages: {missing} are missing")
        return out


class _Corrupt(Exception):
    """A record that does not parse (its fields run past its length, a bad string, ...)."""


def scan(data: bytes, salvage_cut: bool = False) -> Scan:
    """Every record of the MCAP file `data` the scan can vouch for (module docstring).
    Raises ValueError when `data` is not an MCAP file at all (bad magic, no header)."""
    if data[:8] != MAGIC:
        raise ValueError("not an MCAP file (bad magic)")
    s = Scan()
    chunks = _summary_chunks(data, s)
    pos, size = 8, len(data)
    while True:
        s.stopped_at = pos
        if pos + _RECORD.size > size:
            s.cut = "end of file (no footer)" if pos == size else "record header cut"
            return s
        opcode, length = _RECORD.unpack_from(data, pos)
        end = pos + _RECORD.size + length
        why = ""
        if end > size:
            if not chunks:  # no sound summary: a file cut here (a writer killed, a full disk)
                if opcode == Opcode.CHUNK and salvage_cut:
                    s.partial = _cut_chunk(s, data[pos + _RECORD.size :])
                s.cut = f"record (opcode 0x{opcode:02x}) cut at {size - pos} of {end - pos} bytes"
                return s
            why = f"record (opcode 0x{opcode:02x}) runs past the end of the file"
        elif opcode not in _KNOWN:
            why = f"unknown record (opcode 0x{opcode:02x})"
        else:
            try:
                if _record(s, data, opcode, data[pos + _RECORD.size : end], pos, end):
                    return _after_data(s, data)
            except (_Corrupt, ValueError, struct.error, UnicodeDecodeError) as exc:
                why = f"record (opcode 0x{opcode:02x}) does not parse: {type(exc).__name__}"
        if why:
            pos = _resync(s, data, chunks, pos, why)
            if pos < 0:
                s.cut = why
                return s
        else:
            pos = end


_KNOWN = frozenset(int(op) for op in Opcode)


def _after_data(s: Scan, data: bytes) -> Scan:
    """The DataEnd record was read: every message is whole; the summary is not needed."""
    s.stopped_at = len(data)
    if data[-8:] != MAGIC:
        s.cut = "the summary or footer is cut (every message before it is whole)"
    return s


def _record(s: Scan, data: bytes, opcode: int, body: bytes, pos: int, end: int) -> bool:
    """Take one whole record at `pos`; True at the footer."""
    if opcode == Opcode.CHUNK:
        _chunk(s, data, body, pos, end)
    elif opcode == Opcode.MESSAGE:
        channel, seq, log_time, publish_time = _MESSAGE.unpack_from(body)
        s.messages.append(Message(channel, seq, log_time, publish_time, body[_MESSAGE.size :]))
    elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.HEADER, Opcode.METADATA):
        _small(s, opcode, body)
    elif opcode == Opcode.DATA_END:
        (crc,) = struct.unpack_from("<I", body)
        if crc != 0 and zlib.crc32(data[:pos]) != crc:
            where = "outside the chunks (the header, a metadata or an index record)"
            reason = "the data section's CRC does not match" + (
                "" if s.damage else f": the damage is {where}"
            )
            s.damage.append(Damage(pos, reason))
        return True
    elif opcode == Opcode.FOOTER:  # a footer before any DataEnd: an old writer's file
        return True
    return False


def _small(s: Scan, opcode: int, body: bytes) -> None:
    """A schema, channel, header or metadata record (parsed by mcap's record types)."""
    stream = ReadDataStream(io.BytesIO(body))
    try:
        if opcode == Opcode.SCHEMA:
            sch = Schema.read(stream)
            s.schemas.setdefault(sch.id, sch)
        elif opcode == Opcode.CHANNEL:
            ch = Channel.read(stream)
            s.channels.setdefault(ch.id, ch)
        elif opcode == Opcode.HEADER:
            h = Header.read(stream)
            s.profile, s.library, s.header = h.profile, h.library, True
        else:
            s.metadata.append(Metadata.read(stream))
    except Exception as exc:  # mcap's readers raise many types for a short or bad record
        raise _Corrupt(type(exc).__name__) from None
    if stream.count > len(body):
        raise _Corrupt("fields run past the record")


def _chunk(s: Scan, data: bytes, body: bytes, pos: int, end: int) -> None:
    """A whole chunk record: its records if its CRC holds, else a Damage."""
    start_ns, end_ns, usize, crc, clen = _CHUNK.unpack_from(body)
    o = _CHUNK.size
    compression = body[o : o + clen].decode()
    o += clen
    (rlen,) = struct.unpack_from("<Q", body, o)
    records = body[o + 8 : o + 8 + rlen]
    if o + 8 + rlen > len(body):
        raise _Corrupt("chunk records run past the record")
    why = ""
    try:
        inner = _decompress(compression, records, usize)
    except ValueError as exc:
        inner, why = b"", str(exc)
    if not why and len(inner) != usize:
        why = f"decompresses to {len(inner)} bytes, not {usize}"
    if not why and crc != 0 and zlib.crc32(inner) != crc:
        why = "CRC mismatch"
    if why:
        n = _indexed_messages(data, end)
        s.damage.append(Damage(pos, f"damaged chunk: {why}", n, start_ns / NS, end_ns / NS))
        return
    if _inner(s, inner) is not None:
        s.damage.append(Damage(pos, "chunk records do not parse", _indexed_messages(data, end)))


def _decompress(compression: str, records: bytes, size: int) -> bytes:
    if compression == "":
        return records
    if compression == "zstd":
        import zstandard

        try:
            return zstandard.ZstdDecompressor().decompress(records, max_output_size=size)
        except zstandard.ZstdError as exc:
            raise ValueError(f"does not decompress ({exc})") from None
    if compression == "lz4":
        import lz4.frame

        try:
            return bytes(lz4.frame.decompress(records))
        except RuntimeError as exc:
            raise ValueError(f"does not decompress ({exc})") from None
    raise ValueError(f"unknown compression {compression!r}")


def _inner(s: Scan, data: bytes) -> int | None:
    """The records of an uncompressed chunk body; None if all parsed, else where it stopped."""
    pos, size = 0, len(data)
    while pos + _RECORD.size <= size:
        opcode, length = _RECORD.unpack_from(data, pos)
        end = pos + _RECORD.size + length
        if end > size:
            return pos
        body = data[pos + _RECORD.size : end]
        try:
            if opcode == Opcode.MESSAGE:
                channel, seq, log_time, publish_time = _MESSAGE.unpack_from(body)
                msg = Message(channel, seq, log_time, publish_time, body[_MESSAGE.size :])
                s.messages.append(msg)
            elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL):
                _small(s, opcode, body)
        except (_Corrupt, struct.error):
            return pos
        pos = end
    return None if pos == size else pos


def _indexed_messages(data: bytes, pos: int) -> int | None:
    """Messages counted by the MessageIndex records that follow a chunk ending at `pos`."""
    n, seen = 0, False
    while pos + _RECORD.size + 6 <= len(data):
        opcode, length = _RECORD.unpack_from(data, pos)
        if opcode != Opcode.MESSAGE_INDEX:
            break
        (entries,) = struct.unpack_from("<I", data, pos + _RECORD.size + 2)
        n += entries // 16
        seen = True
        pos += _RECORD.size + length
    return n if seen else None


def _cut_chunk(s: Scan, rest: bytes) -> int:
    """The messages of a chunk record cut by the end of the file: those of its records
    that decompress whole."""
    if len(rest) < _CHUNK.size:
        return 0
    _start, _end, _usize, _crc, clen = _CHUNK.unpack_from(rest)
    o = _CHUNK.size + clen
    if len(rest) < o + 8:
        return 0
    compression = rest[_CHUNK.size : o].decode(errors="replace")
    data = _decompress_prefix(compression, rest[o + 8 :])
    before = len(s.messages)
    _inner(s, data)
    return len(s.messages) - before


def _decompress_prefix(compression: str, data: bytes) -> bytes:
    """As much of a cut compressed chunk as decompresses."""
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard

        out = bytearray()
        dobj = zstandard.ZstdDecompressor().decompressobj()
        with contextlib.suppress(zstandard.ZstdError):
            out += dobj.decompress(data)
        return bytes(out)
    return b""


def _summary_chunks(data: bytes, s: Scan) -> list[tuple[int, ChunkIndex]]:
    """The chunk indexes of a sound summary (footer at the end, summary CRC holds), by
    offset, for resynchronising; the statistics' message count into `s`. [] without."""
    size = len(data)
    if size < 8 + _FOOTER_SIZE + 8 or data[-8:] != MAGIC:
        return []
    at = size - 8 - _FOOTER_SIZE
    opcode, length = _RECORD.unpack_from(data, at)
    if opcode != Opcode.FOOTER or length != _FOOTER_SIZE - _RECORD.size:
        return []
    footer = Footer.read(ReadDataStream(io.BytesIO(data[at + _RECORD.size : size - 8])))
    start = footer.summary_start
    if start == 0 or not 8 <= start < at:
        return []
    if footer.summary_crc != 0 and zlib.crc32(data[start : size - 8 - 4]) != footer.summary_crc:
        return []
    chunks: list[tuple[int, ChunkIndex]] = []
    pos = start
    try:
        while pos < at:
            opcode, length = _RECORD.unpack_from(data, pos)
            body = ReadDataStream(io.BytesIO(data[pos + _RECORD.size : pos + 9 + length]))
            if opcode == Opcode.CHUNK_INDEX:
                ci = ChunkIndex.read(body)
                chunks.append((ci.chunk_start_offset, ci))
            elif opcode == Opcode.STATISTICS:
                s.counted = Statistics.read(body).message_count
            pos += _RECORD.size + length
    except Exception:  # a summary whose CRC held but does not parse: not to be trusted
        s.counted = None
        return []
    return sorted(chunks, key=lambda c: c[0])


def _resync(s: Scan, data: bytes, chunks: list[tuple[int, ChunkIndex]], pos: int, why: str) -> int:
    """After the record framing was lost at `pos`: the offset of the next chunk the summary
    indexes, with the chunks skipped counted as damage; -1 when there is none."""
    nxt = next((o for o, _ci in chunks if o > pos), -1)
    lost = [ci for o, ci in chunks if pos <= o and (nxt < 0 or o < nxt)]
    counts = [_indexed_messages(data, ci.chunk_start_offset + ci.chunk_length) for ci in lost]
    n = None if not lost or None in counts else sum(c or 0 for c in counts)
    t0 = min((ci.message_start_time / NS for ci in lost), default=None)
    t1 = max((ci.message_end_time / NS for ci in lost), default=None)
    s.damage.append(Damage(pos, why, n, t0, t1))
    return nxt


__all__ = ["Damage", "Message", "Scan", "scan"]
