"""patrol replay: a real subscriber process on its own loopback port receives the log's
messages, byte for byte, in order and no faster than the recorded timing; --topics
filters; --loop repeats until SIGTERM; bad input is one line and exit 2."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import pytest

from patrol import wire
from patrol.harness.inprocess import simulate
from patrol.log import reader
from patrol.log.writer import LogWriter
from patrol.wire import scenario as scen
from tests.procs import free_port

DEADLINE = 120.0


@pytest.fixture(scope="module")
def short_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("replay") / "short.mcap"
    sc = scen.paper()
    with LogWriter(path, scen.to_json(sc)) as log:
        simulate(sc, duration=3.0, log=log)
    return path


def _contract(path: Path) -> list[tuple[str, float, bytes]]:
    """(key, log time, payload) of every contract message, in log-time order."""
    from mcap.reader import make_reader

    out = []
    with open(path, "rb") as f:
        for _s, ch, m in make_reader(f).iter_messages(log_time_order=True):
            if wire.type_of_key(ch.topic) is not None:
                out.append((ch.topic, m.log_time / 1e9, bytes(m.data)))
    return out


class Sink:
    def __init__(self, tmp: Path, n: int) -> None:
        self.port = free_port()
        self.out = tmp / f"sink_{self.port}.jsonl"
        self._f = open(self.out, "wb")  # noqa: SIM115 - closed in lines()
        self.p = subprocess.Popen(
            [sys.executable, "-m", "tests.replay_sink", str(self.port), str(n)],
            stdout=self._f,
            stderr=subprocess.PIPE,
        )

    def lines(self) -> list[dict[str, Any]]:
        rc = self.p.wait(DEADLINE)
        self._f.close()
        rows = [json.loads(x) for x in self.out.read_text().splitlines() if x.startswith("{")]
        assert rc == 0, (
            f"sink got {len(rows)} samples: {self.p.stderr.read() if self.p.stderr else ''}"
        )
        return rows


def _replay(log: Path, port: int, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [
            sys.executable,
            "-m",
            "patrol.cli",
            "replay",
            str(log),
            "--connect",
            f"tcp/127.0.0.1:{port}",
            "--listen",
            "tcp/127.0.0.1:0",
            "--wait",
            str(DEADLINE),
            *extra,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_replay_delivers_every_message_in_order_with_timing(
    short_log: Path, tmp_path: Path
) -> None:
    want = _contract(short_log)
    stamps = sorted({t for _k, t, _p in want})
    speed = 4.0
    sink = Sink(tmp_path, len(want) + len(stamps))  # + one synthesised clock per stamp
    rp = _replay(short_log, sink.port, "--speed", str(speed))
    rows = sink.lines()
    out, err = rp.communicate(timeout=DEADLINE)
    assert rp.returncode == 0, err
    assert "replayed" in out
    got_clock = [r for r in rows if r["key"] == wire.CLOCK_KEY]
    clocks = [wire.decode(wire.CLOCK_KEY, r["payload"].encode()) for r in got_clock]
    assert [c.stamp for c in clocks] == stamps  # type: ignore[attr-defined]
    assert all(c.speedup == speed for c in clocks)  # type: ignore[attr-defined]
    per_key_got: dict[str, list[bytes]] = defaultdict(list)
    for r in rows:
        if r["key"] != wire.CLOCK_KEY:
            per_key_got[r["key"]].append(r["payload"].encode())
    per_key_want: dict[str, list[bytes]] = defaultdict(list)
    for k, _t, p in want:
        per_key_want[k].append(p)
    assert per_key_got == per_key_want  # every message, byte for byte, in order per key
    # original timing: the replay cannot run ahead of the log (lateness is allowed under load)
    span_log = (stamps[-1] - stamps[0]) / speed
    span_got = rows[-1]["t"] - rows[0]["t"]
    assert span_got >= 0.9 * span_log
    t_first = rows[0]["t"]
    key_t = {(r["key"], r["payload"]): r["t"] for r in rows}
    for k, t, p in want[:: max(1, len(want) // 20)]:
        assert key_t[(k, p.decode())] >= t_first + (t - stamps[0]) / speed - 0.1


def test_topics_filter(short_log: Path, tmp_path: Path) -> None:
    poses = [x for x in _contract(short_log) if x[0].endswith("/pose")]
    sink = Sink(tmp_path, len(poses))
    rp = _replay(short_log, sink.port, "--speed", "20", "--topics", "patrol/uav/*/pose")
    rows = sink.lines()
    rp.communicate(timeout=DEADLINE)
    assert rp.returncode == 0
    # everything published before the last pose has arrived by then: nothing else was sent
    assert [r["key"] for r in rows] == [k for k, _t, _p in poses]


def test_loop_repeats_until_sigterm(short_log: Path, tmp_path: Path) -> None:
    poses = [x for x in _contract(short_log) if x[0] == wire.pose_key("uav1")]
    n = len(poses)
    sink = Sink(tmp_path, 2 * n + 3)
    rp = _replay(short_log, sink.port, "--speed", "30", "--loop", "--topics", wire.pose_key("uav1"))
    rows = sink.lines()
    rp.send_signal(signal.SIGTERM)
    _out, err = rp.communicate(timeout=DEADLINE)
    assert rp.returncode == 0, err
    assert "Traceback" not in err
    payloads = [r["payload"] for r in rows]
    assert payloads[:n] == payloads[n : 2 * n] == [p.decode() for _k, _t, p in poses]


def test_bad_input(tmp_path: Path, short_log: Path) -> None:
    text = tmp_path / "x.mcap"
    text.write_text("hello\n")
    nocontract = tmp_path / "nc.mcap"
    with LogWriter(nocontract, scen.to_json(scen.paper())) as log:
        log.write_raw("other/topic", b"{}", 0)
    cases = [
        [str(tmp_path / "missing.mcap")],
        [str(text)],
        [str(nocontract)],
        [str(short_log), "--speed", "0"],
        [str(short_log), "--topics", "other/**"],
    ]
    for args in cases:
        proc = subprocess.run(
            [sys.executable, "-m", "patrol.cli", "replay", *args, "--wait", "0"],
            capture_output=True,
            text=True,
            timeout=DEADLINE,
        )
        assert proc.returncode == 2, (args, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("patrol: error:"), (args, proc.stderr)
    with pytest.raises(reader.LogError):
        reader.read(text)
