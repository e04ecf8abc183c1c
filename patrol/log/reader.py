"""The MCAP log reader: a whole log of the contract (patrol.log.writer), decoded.

Channels outside the contract (the Foxglove scene) are skipped; a message that
fails to decode is counted, not returned.

The file is read record by record and every CRC it carries is checked (patrol.log.scan):
a damaged chunk, a data section whose CRC does not match, a file cut short or a summary
that counts messages the file does not hold is a ``LogError`` naming what is lost (how
many messages, which time span), never a log read with a hole in it: `patrol log
recover` salvages the rest, and says what it could not.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import NamedTuple

import msgspec
from mcap.records import Channel, Metadata, Schema

from patrol import wire
from patrol.errors import UserError
from patrol.log import scan
from patrol.log.mcapfile import MAGIC
from patrol.log.writer import MISSING_METADATA, NS, SCENARIO_METADATA
from patrol.wire import scenario as scen
from patrol.wire.scenario import LogScenario


class LogError(UserError):
    """A log that cannot be used; str() is one line naming the file and the problem."""


class Record(NamedTuple):
    topic: str
    log_time: float  # [s]
    msg: msgspec.Struct


class Missing(msgspec.Struct, frozen=True, kw_only=True):
    """A stretch of the run the log lacks (``patrol.missing`` metadata): a recorder that
    heard nothing for a while, a damaged chunk ``patrol log recover`` left out."""

    start: float | None = None  # [s] sim time, None when unknown
    end: float | None = None
    messages: int | None = None  # how many messages, when known
    why: str = ""


class Log(NamedTuple):
    scenario_json: bytes
    records: list[Record]
    bad: int  # records that failed to decode
    scenario: LogScenario  # scenario_json, decoded
    missing: tuple[Missing, ...] = ()  # what the log says it lacks, in its metadata


def _salvage_hint(path: Path) -> str:
    """What to do with a file that starts as an MCAP file but does not read: a log whose
    writer was killed, or whose end was lost, is for `patrol log recover`."""
    try:
        with open(path, "rb") as f:
            head = f.read(8)
    except OSError:
        return ""
    if head != MAGIC:
        return ""
    return f": `patrol log recover {path} SAVED.mcap` salvages what is whole and says what is not"


class Raw(NamedTuple):
    """A log's records as they are in the file, every CRC checked (``verified``)."""

    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    metadata: list[Metadata]
    messages: list[tuple[str, int, bytes]]  # (topic, log time [ns], payload), log-time order


def verified(path: str | Path) -> Raw:
    """Every record of the log at `path`, in log-time order (file order among equal times),
    after checking every CRC it carries; LogError for a missing file, a file that is not
    MCAP, or one that is damaged or cut (module docstring)."""
    path = Path(path)
    if not path.exists():
        raise LogError(f"{path}: no such file")
    if path.is_dir():
        raise LogError(f"{path}: is a directory, not a log")
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise LogError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        s = scan.scan(data)
    except ValueError as exc:
        raise LogError(f"{path}: not a readable MCAP log ({exc})") from None
    if not s.complete:
        problems = s.problems()
        more = f"; and {len(problems) - 3} more" if len(problems) > 3 else ""
        raise LogError(
            f"{path}: not a whole log: {'; '.join(problems[:3])}{more}{_salvage_hint(path)}"
        )
    topics = {cid: ch.topic for cid, ch in s.channels.items()}
    messages = [(topics.get(m.channel_id, ""), m.log_time, m.data) for m in s.messages]
    messages.sort(key=lambda m: m[1])  # stable: file order among equal log times
    return Raw(s.schemas, s.channels, s.metadata, messages)


def read(path: str | Path) -> Log:
    """Read a whole log into memory, decoding every message of the contract.

    Raises LogError for a missing file, a file that is not MCAP, one that is damaged or
    cut (``verified``), or one with no ``patrol.scenario`` metadata.
    """
    path = Path(path)
    raw = verified(path)
    records: list[Record] = []
    bad = 0
    scenario: bytes | None = None
    missing: list[Missing] = []
    for md in raw.metadata:
        if md.name == SCENARIO_METADATA and "json" in md.metadata:
            scenario = md.metadata["json"].encode()
        elif md.name == MISSING_METADATA:
            try:
                missing += msgspec.json.decode(md.metadata.get("json", ""), type=list[Missing])
            except (msgspec.ValidationError, msgspec.DecodeError):
                raise LogError(f"{path}: its {MISSING_METADATA} metadata is not valid") from None
    for topic, log_time, data in raw.messages:
        kind = wire.type_of_key(topic)
        if kind is None:
            continue
        try:
            msg = wire.decoder(kind).decode(data)
        except (msgspec.ValidationError, msgspec.DecodeError):
            bad += 1
            continue
        records.append(Record(topic, log_time / NS, msg))
    if scenario is None:
        raise LogError(f"{path}: no {SCENARIO_METADATA} metadata; not a patrol log")
    try:
        resolved = scen.from_json(scenario)
    except scen.ScenarioError as exc:
        raise LogError(f"{path}: {exc}") from None
    return Log(scenario, records, bad, resolved, tuple(missing))


def iter_topic(log: Log, prefix: str) -> Iterator[Record]:
    return (r for r in log.records if r.topic.startswith(prefix))
