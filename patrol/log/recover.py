"""``patrol log recover IN OUT``: salvage a log whose writer was killed, or whose file was damaged.

A killed writer leaves the header, metadata and the chunks written so far, and no data
end, summary or footer; the last chunk may be cut anywhere. A damaged file (a flipped bit,
a bad sector) has a chunk whose CRC does not match, or a record that does not parse. This
reads the file record by record and checks every CRC (patrol.log.scan): every record it
can vouch for is kept (schemas, channels, metadata and messages, including the whole
records of a cut final chunk that decompress: for patrol's small zstd chunks usually none,
so a killed writer loses its last, unfinished chunk: the recorder flushes every second to
bound that); a damaged chunk is left out and said (how many messages, which time span),
and reading goes on after it; a record that loses the framing is skipped to the next
chunk the file's summary indexes, when it has a sound one. The result is written with the
mcap Writer, so it has a summary, chunk and message indexes and opens in any MCAP
reader; what was lost is in its ``patrol.missing`` metadata (``patrol report`` says it).

It says "complete file" only for a file with nothing lost: the footer reached, every
chunk's CRC and the data section's holding, and the summary counting the messages kept.

Channel and schema ids are kept as in the input (the Writer numbers them in
registration order, and ids are remapped if the input's were not 1..n).
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from patrol.errors import UserError
from patrol.log.scan import Scan, scan
from patrol.log.writer import MISSING_METADATA, NS


class RecoverError(UserError):
    """The input cannot be salvaged at all (missing, not MCAP); one line."""


def recover(src: str | Path, dst: str | Path) -> Scan:
    """Salvage `src` into a valid indexed MCAP file at `dst`; returns what was kept."""
    src, dst = Path(src), Path(dst)
    if not src.exists():
        raise RecoverError(f"{src}: no such file")
    if src.is_dir():
        raise RecoverError(f"{src}: is a directory")
    if dst.exists() and src.resolve() == dst.resolve():
        raise RecoverError(f"{dst}: the output must not be the input")
    try:
        s = scan(src.read_bytes(), salvage_cut=True)
    except ValueError as exc:
        raise RecoverError(f"{src}: {exc}") from None
    if not s.header:
        raise RecoverError(f"{src}: the MCAP header is cut short or damaged; nothing to salvage")
    write(s, dst)
    return s


def missing(s: Scan) -> list[dict[str, Any]]:
    """What `s` lost, as the ``patrol.missing`` entries (times [s], None when unknown)."""
    out: list[dict[str, Any]] = [
        {"start": d.start, "end": d.end, "messages": d.messages, "why": d.line()} for d in s.damage
    ]
    if s.cut:
        last = max((m.log_time for m in s.messages), default=None)
        out.append(
            {
                "start": None if last is None else last / NS,
                "end": None,
                "messages": None,
                "why": f"the file ends at byte {s.stopped_at}: {s.cut}",
            }
        )
    if s.counted is not None and s.counted > len(s.messages) and not s.cut:
        n = s.counted - len(s.messages)
        out.append({"start": None, "end": None, "messages": n, "why": "counted by the summary"})
    return out


def write(s: Scan, dst: Path) -> None:
    dst.parent.mkdir(parents=True, exist_ok=True)
    with open(dst, "wb") as out:
        w = Writer(out, chunk_size=256 * 1024, compression=CompressionType.ZSTD)
        w.start(profile=s.profile, library=s.library or "patrol recover")
        for md in s.metadata:
            w.add_metadata(md.name, md.metadata)
        lost = missing(s)
        if lost:
            w.add_metadata(MISSING_METADATA, {"json": json.dumps(lost)})
        schema_ids: dict[int, int] = {0: 0}
        for sid in sorted(s.schemas):
            sch = s.schemas[sid]
            schema_ids[sid] = w.register_schema(name=sch.name, encoding=sch.encoding, data=sch.data)
        channel_ids: dict[int, int] = {}
        for cid in sorted(s.channels):
            ch = s.channels[cid]
            channel_ids[cid] = w.register_channel(
                topic=ch.topic,
                message_encoding=ch.message_encoding,
                schema_id=schema_ids.get(ch.schema_id, 0),
                metadata=ch.metadata,
            )
        for m in s.messages:
            ch_id = channel_ids.get(m.channel_id)
            if ch_id is None:
                continue  # a message whose channel record was lost cannot be decoded
            w.add_message(
                ch_id,
                log_time=m.log_time,
                data=m.data,
                publish_time=m.publish_time,
                sequence=m.sequence,
            )
        w.finish()


def cmd_recover(args: argparse.Namespace) -> int:
    s = recover(args.input, args.output)
    kept = len(s.messages)
    if s.complete:
        print(f"{args.input}: complete file; rewrote {kept} messages to {args.output}")
        return 0
    print(
        f"{args.input}: salvaged {kept} messages ({s.partial} from a cut chunk), "
        f"{len(s.channels)} channels, {len(s.metadata)} metadata records; "
        f"{'; '.join(s.problems())}; wrote {args.output}"
    )
    return 0


def read_complete(path: str | Path) -> Iterator[tuple[str, float, bytes]]:
    """(topic, log_time [s], payload) of every complete message in a log, even a truncated one.

    For a log whose writer was killed: reads records in file order and stops
    at the first incomplete one.
    """
    from mcap.records import Channel, Chunk, Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    channels: dict[int, str] = {}

    def emit(rec: Any) -> Iterator[tuple[str, float, bytes]]:
        if isinstance(rec, Channel):
            channels[rec.id] = rec.topic
        elif isinstance(rec, Message):
            yield channels.get(rec.channel_id, ""), rec.log_time / NS, rec.data

    with open(path, "rb") as f:
        reader = StreamReader(f, emit_chunks=True)
        try:
            for rec in reader.records:
                if isinstance(rec, Chunk):
                    for inner in breakup_chunk(rec):
                        yield from emit(inner)
                else:
                    yield from emit(rec)
        except Exception:  # a truncated tail ends the complete part
            return
