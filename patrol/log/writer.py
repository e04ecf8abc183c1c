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

import contextlib
import functools
import json
from collections.abc import Sequence
from pathlib import Path
from typing import IO, Any

import msgspec

from patrol import wire
from patrol.log.mcapfile import McapFile, write_all
from patrol.log.scene import REGION_TOPIC, SCENE_SCHEMA, SCENE_TOPIC, SceneBuilder
from patrol.log.scene import schema_bytes as scene_schema_bytes

SCENARIO_METADATA = "patrol.scenario"
# what a log lacks (a recorder's stall, a damaged chunk recover left out): key "json", a
# JSON list of {"start": s, "end": s, "messages": n, "why": text}, unknowns null
MISSING_METADATA = "patrol.missing"
PROFILE = ""
LIBRARY = "patrol"
NS = 1_000_000_000


@functools.cache
def _schema_data(kind: type[msgspec.Struct]) -> bytes:
    """The jsonschema record data of a message type, generated once per process
    (the simulator and the batch harness write a new log per run)."""
    return json.dumps(wire.json_schema(kind)).encode()


class LogWriter:
    """Writes wire messages to an MCAP file, registering schemas and channels on first use.

    ``chunk_size`` [bytes] is small by default so that a killed writer loses little: a
    chunk is written out as soon as it exceeds this many bytes (patrol.log.mcapfile).

    The file is written without a buffer of Python's (each chunk is one write): a write
    that fails (OSError: a full disk) raises at once, and ``abandon`` then closes the file
    as a valid log of everything written before.
    """

    def __init__(
        self,
        path: str | Path,
        scenario_json: bytes,
        chunk_size: int = 64 * 1024,
        scene: bool = True,
        exclusive: bool = False,
    ) -> None:
        """``scene``: also write a Foxglove 3D scene (patrol.log.scene, 2 Hz of sim time);
        ``exclusive``: FileExistsError rather than overwrite a file that exists."""
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        mode = "xb" if exclusive else "wb"
        self._file: IO[bytes] = open(self.path, mode, buffering=0)  # noqa: SIM115 - close()
        self._mcap = McapFile(self._file, chunk_size)
        try:
            self._mcap.start(profile=PROFILE, library=LIBRARY)
            self._mcap.add_metadata(SCENARIO_METADATA, {"json": scenario_json.decode()})
        except OSError:  # a file that cannot take its header (a full disk) is not left behind
            self._file.close()
            self.path.unlink(missing_ok=True)
            raise
        self._schemas: dict[type[Any], int] = {}
        # key -> (channel id, whether the scene keeps its latest message)
        self._channels: dict[str, tuple[int, bool]] = {}
        self.count = 0
        self._closed = False
        self._scene: SceneBuilder | None = None
        self._scene_ch = self._region_ch = 0
        if scene:
            self._scene = SceneBuilder(scenario_json)
            sid = self._mcap.register_schema(
                name=SCENE_SCHEMA, encoding="jsonschema", data=scene_schema_bytes()
            )
            self._scene_ch, self._region_ch = (
                self._mcap.register_channel(topic=topic, message_encoding="json", schema_id=sid)
                for topic in (SCENE_TOPIC, REGION_TOPIC)
            )

    def _channel(self, key: str, kind: type[msgspec.Struct] | None) -> tuple[int, bool]:
        """The channel of `key`, registered (with the schema of `kind`) on first use."""
        entry = self._channels.get(key)
        if entry is None:
            sid = 0 if kind is None else self._schema(kind)  # 0: schemaless (liveliness)
            ch = self._mcap.register_channel(topic=key, message_encoding="json", schema_id=sid)
            entry = self._channels[key] = (ch, SceneBuilder.wants(key))
        return entry

    def _schema(self, kind: type[msgspec.Struct]) -> int:
        sid = self._schemas.get(kind)
        if sid is None:
            sid = self._schemas[kind] = self._mcap.register_schema(
                name=kind.__name__, encoding="jsonschema", data=_schema_data(kind)
            )
        return sid

    def write(self, key: str, msg: msgspec.Struct, stamp: float | None = None) -> None:
        """Log `msg` on `key` at its stamp [s] (or the given one)."""
        t = stamp if stamp is not None else float(getattr(msg, "stamp", 0.0))
        self._write(key, msg, int(t * NS))

    def write_all(self, keys: Sequence[str], msgs: Sequence[msgspec.Struct], stamp: float) -> None:
        """Log ``msgs[i]`` on ``keys[i]``, all stamped ``stamp`` [s] (the in-process
        simulator's poses of one tick)."""
        t_ns = int(stamp * NS)
        self._scene_advance(t_ns)  # the update due goes before the batch's channels
        for key, msg in zip(keys, msgs, strict=True):
            self._write(key, msg, t_ns)

    def write_raw(
        self, key: str, payload: bytes, log_time_ns: int, kind: type[msgspec.Struct] | None = None
    ) -> None:
        """Log an encoded `payload` on `key` at `log_time_ns` [ns]; the schema is that of
        `kind`, else of the key's wire type (none for a key outside the contract)."""
        entry = self._channels.get(key)
        if entry is None:
            entry = self._channel(key, kind if kind is not None else wire.type_of_key(key))
        self._scene_see(key, entry[1], log_time_ns, payload)
        self._mcap.add_message(entry[0], log_time_ns, payload, log_time_ns)
        self.count += 1

    def _write(self, key: str, msg: msgspec.Struct, t_ns: int) -> None:
        """``write_raw`` for a struct: the scene keeps the struct, not its encoding."""
        entry = self._channels.get(key)
        if entry is None:
            entry = self._channel(key, type(msg))
        self._scene_see(key, entry[1], t_ns, msg)
        self._mcap.add_message(entry[0], t_ns, wire.encode(msg), t_ns)
        self.count += 1

    def _scene_see(self, key: str, kept: bool, t_ns: int, msg: bytes | msgspec.Struct) -> None:
        """The scene hears of a message at t_ns [ns] on `key` (kept: its latest is kept)."""
        sc = self._scene
        if sc is not None:
            if t_ns > sc.last_ns:
                self._scene_advance(t_ns)
            if kept:
                sc.latest[key] = msg

    def _scene_advance(self, t_ns: int) -> None:
        """Log time moves on to t_ns [ns]: write the scene update that is due, if any.

        The update is stamped with the previous log time (SceneBuilder.advance)."""
        if self._scene is None:
            return
        due = self._scene.advance(t_ns)
        if due is not None:
            t, scene, region = due
            if region is not None:
                self._mcap.add_message(self._region_ch, t, region, t)
            self._mcap.add_message(self._scene_ch, t, scene, t)

    def metadata(self, name: str, data: dict[str, str]) -> None:
        """An extra metadata record (e.g. a rotated part's ``patrol.part``)."""
        self._mcap.add_metadata(name, data)

    def size(self) -> int:
        """Bytes written to the file so far plus those still in the open chunk (about)."""
        return self._file.tell() + self._mcap.pending

    def flush(self) -> None:
        """Close the current chunk and push it to disk (bounded loss on SIGKILL)."""
        self._mcap.flush()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            try:
                self._mcap.finish()
            except OSError:
                self._closed = False
                self.abandon()
                raise
            self._file.close()

    def abandon(self) -> bool:
        """After a write failed: cut the file back to where it was whole, end it there (a
        valid log of what was written before; at an earlier whole point where the short end
        does not fit at the last) and close it; False if no short end could be written (the
        file then ends at a whole record: patrol log recover reads it)."""
        if self._closed:
            return True
        self._closed = True
        self.count = self._mcap.written  # those of the open chunk are lost
        ended = False
        for at, count, end in self._mcap.ends():
            self.count = count
            try:
                self._file.truncate(at)
                self._file.seek(at)
                write_all(self._file, end)
            except OSError:
                with contextlib.suppress(OSError):
                    self._file.truncate(at)  # whole again: the next try cuts further back
                continue
            ended = True
            break
        with contextlib.suppress(OSError):
            self._file.close()
        return ended

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
