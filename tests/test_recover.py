"""patrol log recover: a log cut at many byte offsets, and a writer killed with SIGKILL,
give a valid indexed MCAP file holding every complete record and nothing else."""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk

from patrol import cli
from patrol.harness.inprocess import simulate
from patrol.log import reader, recover
from patrol.log.writer import LogWriter
from patrol.wire import scenario as scen

Msg = tuple[str, int, bytes]


def _messages_in_file_order(path: Path) -> list[Msg]:
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, "not an indexed file"
        topics = {c.id: c.topic for c in summary.channels.values()}
    out: list[Msg] = []
    with open(path, "rb") as f:
        for rec in StreamReader(f).records:
            if isinstance(rec, Message):
                out.append((topics[rec.channel_id], rec.log_time, rec.data))
    return out


def _whole_chunks_before(path: Path, cut: int) -> int:
    """Messages in the chunks of `path` that end at or before byte `cut` (from its index)."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None
        n = 0
        for ci in summary.chunk_indexes:
            if ci.chunk_start_offset + ci.chunk_length <= cut:
                f.seek(ci.chunk_start_offset)
                body = f.read(ci.chunk_length)
                assert body[0] == Opcode.CHUNK
                chunk = Chunk.read(ReadDataStream(io.BytesIO(body[9:])))
                n += sum(1 for r in breakup_chunk(chunk) if isinstance(r, Message))
    return n


def _check_valid(path: Path) -> None:
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        count = sum(1 for _ in reader.iter_messages())
        assert summary.statistics.message_count == count
        if count:
            assert summary.chunk_indexes


@pytest.fixture(scope="module")
def original(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("rec") / "full.mcap"
    sc = scen.paper()
    with LogWriter(path, scen.to_json(sc), chunk_size=16 * 1024) as log:
        simulate(sc, duration=30.0, log=log)
    return path


def test_truncated_at_many_offsets(original: Path, tmp_path: Path) -> None:
    data = original.read_bytes()
    full = _messages_in_file_order(original)
    size = len(data)
    cuts = sorted({9, 40, 200, 1000, *range(2000, size, size // 23), size - 30, size - 1, size})
    previous = -1
    for cut in cuts:
        cut_path = tmp_path / "cut.mcap"
        cut_path.write_bytes(data[:cut])
        out = tmp_path / f"rec_{cut}.mcap"
        try:
            s = recover.recover(cut_path, out)
        except recover.RecoverError as exc:
            assert cut < 50, f"cut {cut}: {exc}"  # only a cut inside the header is hopeless
            continue
        _check_valid(out)
        got = _messages_in_file_order(out)
        assert got == full[: len(got)], f"cut {cut}: not a prefix of the original"
        assert len(got) >= _whole_chunks_before(original, cut), f"cut {cut}: lost a whole chunk"
        assert len(got) >= previous
        previous = len(got)
        if cut == size:
            assert s.complete and got == full
        if len(got):
            log = reader.read(out)  # the metadata and the schemas survived
            assert log.bad == 0 and log.records


def test_cli_recover_and_bad_input(
    original: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(original.read_bytes()[: original.stat().st_size // 2])
    out = tmp_path / "out.mcap"
    assert cli.main(["log", "recover", str(cut), str(out)]) == 0
    assert "salvaged" in capsys.readouterr().out
    _check_valid(out)
    text = tmp_path / "text.mcap"
    text.write_text("not mcap\n")
    for bad in (tmp_path / "missing.mcap", text, tmp_path):
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "patrol.cli",
                "log",
                "recover",
                str(bad),
                str(tmp_path / "o.mcap"),
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
        assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr


WRITER = textwrap.dedent(
    """
    import sys
    from patrol.wire import scenario as scen
    from patrol import wire
    from patrol.log.writer import LogWriter
    from patrol.wire import Pose
    log = LogWriter(sys.argv[1], scen.to_json(scen.paper()), chunk_size=8 * 1024)
    i = 0
    while True:
        for u in ("uav1", "uav2"):
            p = Pose(stamp=i / 10, uav=u, x=i * 1e-3, y=1.0, heading=0.0, speed=0.5)
            log.write(wire.pose_key(u), p)
        i += 1
        if i % 50 == 0:
            log.flush()
            print(2 * i, flush=True)  # messages on disk
    """
)


def test_sigkilled_writer(tmp_path: Path) -> None:
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(path)], stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout is not None
    durable = 0
    try:
        while durable < 3000:
            line = proc.stdout.readline()
            assert line, "writer died"
            durable = int(line)
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    with pytest.raises(reader.LogError):  # the killed file is not readable as it is
        reader.read(path)
    out = tmp_path / "recovered.mcap"
    s = recover.recover(path, out)
    assert not s.complete
    _check_valid(out)
    log = reader.read(out)
    poses = [r.msg for r in log.records if r.topic.endswith("/pose")]
    assert len(poses) >= durable  # everything flushed before the kill is back
    # ... and exactly the sequence that was written, with nothing invented
    for j, p in enumerate(poses):
        assert p.uav == ("uav1", "uav2")[j % 2]  # type: ignore[attr-defined]
        assert p.stamp == (j // 2) / 10  # type: ignore[attr-defined]


def _chunk_spans(path: Path) -> list[tuple[int, int, int]]:
    """(offset, length, messages) of every chunk of an indexed log."""
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None
        out = []
        for ci in summary.chunk_indexes:
            f.seek(ci.chunk_start_offset)
            chunk = Chunk.read(ReadDataStream(io.BytesIO(f.read(ci.chunk_length)[9:])))
            n = sum(1 for r in breakup_chunk(chunk) if isinstance(r, Message))
            out.append((ci.chunk_start_offset, ci.chunk_length, n))
    return out


def test_a_flipped_bit_in_a_chunk_is_reported_not_absorbed(original: Path, tmp_path: Path) -> None:
    """The issue's probe: one flipped bit inside a chunk, and `patrol report` reported a
    different flight (fewer assignments, a larger minimum separation) with no error, and
    `patrol log recover` said "complete file" while hundreds of messages were missing."""
    offset, length, n = _chunk_spans(original)[len(_chunk_spans(original)) // 2]
    data = bytearray(original.read_bytes())
    data[offset + length - 100] ^= 0x10  # in the compressed records
    bad = tmp_path / "flipped.mcap"
    bad.write_bytes(bytes(data))
    for cmd in (["report", str(bad)], ["replay", str(bad), "--wait", "1"]):
        proc = subprocess.run(
            [sys.executable, "-m", "patrol.cli", *cmd], capture_output=True, text=True, timeout=60
        )
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1, (cmd, proc.stderr, proc.stdout)
        assert f"byte {offset}: damaged chunk" in lines[0] and f"({n} messages, t=" in lines[0]
        assert "patrol log recover" in lines[0] and proc.stdout == ""
    out = tmp_path / "saved.mcap"
    proc = subprocess.run(
        [sys.executable, "-m", "patrol.cli", "log", "recover", str(bad), str(out)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    assert "complete" not in proc.stdout and f"({n} messages, t=" in proc.stdout, proc.stdout
    full = _messages_in_file_order(original)
    assert len(_messages_in_file_order(out)) == len(full) - n  # all but the damaged chunk
    rep = subprocess.run(
        [sys.executable, "-m", "patrol.cli", "report", str(out)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert rep.returncode == 0 and f"({n} messages, t=" in rep.stdout, rep.stdout + rep.stderr


def test_recover_never_claims_completeness_it_lacks(tmp_path: Path) -> None:
    """A log cut at 100 offsets and with a byte damaged at 100 others: recover says
    "complete" only when every message came back as it was, never invents one, and when
    it lost messages says so (and the report of what it wrote says it too)."""
    path = tmp_path / "small.mcap"
    sc = scen.paper()
    with LogWriter(path, scen.to_json(sc), chunk_size=2 * 1024) as log:
        simulate(sc, duration=8.0, log=log)
    data = path.read_bytes()
    full = _messages_in_file_order(path)
    size = len(data)
    step = max(1, size // 100)
    cases = [("cut", k, data[:k]) for k in range(step // 2, size, step)]
    for k in range(step // 3, size, step):
        damaged = bytearray(data)
        damaged[k] ^= 0xFF
        cases.append(("byte", k, bytes(damaged)))
    assert len(cases) >= 200
    claims = 0
    for kind, k, content in cases:
        src = tmp_path / "in.mcap"
        src.write_bytes(content)
        out = tmp_path / "out.mcap"
        try:
            s = recover.recover(src, out)
        except recover.RecoverError:
            assert k < 64, (kind, k)  # only a damaged or cut header is hopeless
            continue
        got = _messages_in_file_order(out)
        kept = set(got)
        assert kept <= set(full), (kind, k, "invented a message")
        if s.complete:
            claims += 1
            assert got == full, (kind, k, "claimed complete, lost messages")
        elif got != full:
            assert s.problems(), (kind, k)
            with open(out, "rb") as f:
                names = {md.name for md in make_reader(f).iter_metadata()}
            assert recover.MISSING_METADATA in names, (kind, k)
    assert claims >= 1  # the damage that touches no message (the summary's) is complete
