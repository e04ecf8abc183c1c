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
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any, NamedTuple

import msgspec
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from patrol import wire
from patrol.scene import SCENE_SCHEMA, SCENE_TOPIC, SceneBuilder
from patrol.scene import schema_bytes as scene_schema_bytes

SCENARIO_METADATA = "patrol.scenario"
PROFILE = ""
NS = 1_000_000_000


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
        """Log `msg` on `key` at its stamp [s] (or the given one)."""
        t = stamp if stamp is not None else float(getattr(msg, "stamp", 0.0))
        self.write_raw(key, wire.encode(msg), int(t * NS), type(msg))

    def write_raw(
        self, key: str, payload: bytes, log_time_ns: int, kind: type[msgspec.Struct] | None = None
    ) -> None:
        if kind is None:
            kind = wire.type_of_key(key)
        ch = self._channel(key, kind)
        # Foxglove scene hook (keep when optimising): cheap unless an update is due (2 Hz).
        sc = self._scene
        if sc is not None:
            due = sc.see(key, payload, log_time_ns)
            if due is not None:
                self._w.add_message(
                    self._scene_ch, log_time=due[0], data=due[1], publish_time=due[0]
                )
        self._w.add_message(ch, log_time=log_time_ns, data=payload, publish_time=log_time_ns)
        self.count += 1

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
