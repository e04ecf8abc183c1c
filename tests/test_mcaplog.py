"""LogWriter's write path (patrol.log.writer on patrol.log.mcapfile): the file is byte for
byte what mcap's own ``Writer`` writes, across chunk boundaries, flushes, channels and
metadata added mid-chunk, raw payloads and the scene channels."""

from __future__ import annotations

import io
from pathlib import Path
from typing import IO, Any

import msgspec
import pytest
from mcap.writer import CompressionType, Writer

from patrol import wire
from patrol.harness.inprocess import simulate
from patrol.log import reader, writer
from patrol.wire import scenario as scen


class _Collect:
    """Stands in for the LogWriter during one simulation: keeps what would be written."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, msgspec.Struct]] = []

    def write(self, key: str, msg: msgspec.Struct, stamp: float | None = None) -> None:
        self.calls.append((key, msg))

    def write_all(self, keys: list[str], msgs: list[msgspec.Struct], stamp: float) -> None:
        self.calls.extend(zip(keys, msgs, strict=True))


class _McapWriter:
    """mcap's own Writer in place of patrol.log.mcapfile.McapFile (with the data-section CRC,
    which every patrol log carries). The log's file is unbuffered, and mcap's Writer wraps
    such a file in a buffer of its own that its finish does not flush: flushed here."""

    def __init__(self, stream: IO[bytes], chunk_size: int) -> None:
        self._buffer = io.BufferedWriter(stream)  # type: ignore[arg-type]
        self._writer = Writer(
            self._buffer,
            chunk_size=chunk_size,
            compression=CompressionType.ZSTD,
            enable_data_crcs=True,
        )

    def __getattr__(self, name: str) -> Any:
        return getattr(self._writer, name)

    def finish(self) -> None:
        self._writer.finish()
        self._buffer.flush()


def _mcap_writer(stream: IO[bytes], chunk_size: int) -> _McapWriter:
    return _McapWriter(stream, chunk_size)


def _write(
    path: Path, calls: list[tuple[str, msgspec.Struct]], chunk_size: int, scene: bool = True
) -> None:
    sc_json = scen.to_json(scen.paper())
    with writer.LogWriter(path, sc_json, chunk_size=chunk_size, scene=scene) as log:
        for i, (key, msg) in enumerate(calls):
            if i % 7 == 3:  # the recorder's path: raw payload, type from the key
                log.write_raw(key, wire.encode(msg), int(msg.stamp * 1e9))  # type: ignore[attr-defined]
            else:
                log.write(key, msg)
            if i == len(calls) // 3:  # a schemaless channel registered mid-chunk
                log.write_raw("patrol/alive/uav1", b'{"alive":true}', int(msg.stamp * 1e9))  # type: ignore[attr-defined]
            if i % 500 == 250:
                log.flush()
            if i == len(calls) // 2:  # metadata while a chunk is open
                log.metadata("patrol.test", {"i": str(i)})


@pytest.mark.parametrize(
    ("chunk_size", "scene"), [(4 * 1024, True), (64 * 1024, True), (4 * 1024, False)]
)
def test_write_path_is_byte_identical_to_mcap_writer(
    tmp_path: Path, chunk_size: int, scene: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    sink = _Collect()
    simulate(scen.paper(), duration=30.0, log=sink)  # type: ignore[arg-type]
    assert len(sink.calls) > 500
    ours = tmp_path / "ours.mcap"
    _write(ours, sink.calls, chunk_size, scene)
    monkeypatch.setattr(writer, "McapFile", _mcap_writer)
    public = tmp_path / "public.mcap"
    _write(public, sink.calls, chunk_size, scene)
    data = ours.read_bytes()
    assert data == public.read_bytes()
    log = reader.read(ours)
    assert log.bad == 0 and len(log.records) == len(sink.calls)


@pytest.mark.parametrize("scene", [True, False])
def test_empty_log_is_byte_identical_to_mcap_writer(
    tmp_path: Path, scene: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """No message: the schema and channel records never leave the open chunk."""
    ours, public = tmp_path / "ours.mcap", tmp_path / "public.mcap"
    _write(ours, [], 4 * 1024, scene)
    monkeypatch.setattr(writer, "McapFile", _mcap_writer)
    _write(public, [], 4 * 1024, scene)
    assert ours.read_bytes() == public.read_bytes()


@pytest.mark.parametrize("chunk_size", [2 * 1024, 64 * 1024])
def test_write_all_is_byte_identical_to_one_write_each(tmp_path: Path, chunk_size: int) -> None:
    """The simulator's per-tick pose batch (LogWriter.write_all) against write() per pose,
    with the scene on, chunk boundaries inside a batch and channels registered in one."""
    sc = scen.load("team8")
    sink = _Collect()
    simulate(sc, duration=20.0, log=sink)  # type: ignore[arg-type]
    paths = {name: tmp_path / f"{name}.mcap" for name in ("batched", "single")}
    for name, path in paths.items():
        with writer.LogWriter(path, scen.to_json(sc), chunk_size=chunk_size) as log:
            i = 0
            calls = sink.calls
            while i < len(calls):
                key, msg = calls[i]
                j = i
                if name == "batched" and key.endswith("/pose"):
                    while (
                        j < len(calls)
                        and calls[j][0].endswith("/pose")
                        and calls[j][1].stamp == msg.stamp  # type: ignore[attr-defined]
                    ):
                        j += 1
                    keys, msgs = zip(*calls[i:j], strict=True)
                    log.write_all(list(keys), list(msgs), msg.stamp)  # type: ignore[attr-defined]
                    i = j
                else:
                    log.write(key, msg)
                    i += 1
    assert paths["batched"].read_bytes() == paths["single"].read_bytes()
