"""The record of a flight (recorder/node.py's promises, docs/reliability.md), with real
processes: a recorder frozen past Zenoh's lease hears the run again and says what it
missed; a restart never truncates the log; a full disk is one line and the flight goes
on; an unwritable --log is refused before anything flies; what is in flight when the
recorder is stopped is recorded."""

from __future__ import annotations

import json
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from patrol import wire
from patrol.log import reader, recover
from patrol.log.recover import read_complete
from tests.procs import (
    DEADLINE,
    Proc,
    bus,
    free_port,
    hub,
    node_args,
    recorded_sim,
    wait_for,
)

LEASE = 10.0  # [s] wall: Zenoh's default lease, after which a silent peer's link is closed


def _clocks(path: Path) -> list[float]:
    return sorted(round(t, 1) for k, t, _ in read_complete(path) if k == wire.CLOCK_KEY)


def test_a_recorder_frozen_past_the_lease_hears_the_run_again_and_says_what_it_missed(
    tmp_path: Path,
) -> None:
    """The issue's probe: a recorder SIGSTOPped past Zenoh's 10 s lease never heard the run
    again (or, rejoining, dropped the present clock as 'ahead'), and said "dropped 0"."""
    port = free_port()
    log = tmp_path / "frozen.mcap"
    run = ["--run", "r1", "--speedup", "5", "--duration", "100000"]
    sim, rec = recorded_sim(tmp_path, port, log, *run)
    try:
        with bus(port) as b:
            b.until(lambda: b.t >= 5.0, "5 s of sim time")
            rec.p.send_signal(signal.SIGSTOP)
            frozen = time.monotonic()
            b.until(lambda: time.monotonic() - frozen > LEASE + 2.0, "the lease to expire")
            rec.p.send_signal(signal.SIGCONT)
            t_cont = b.t
            b.until(lambda: b.t >= t_cont + 10.0, "10 s of sim time after the stall")
            wait_for(lambda: _clocks(log)[-1] >= t_cont + 5.0, "the recorder to hear the run")
    finally:
        assert rec.stop() == 0
        sim.stop()
    err = rec.stderr()
    assert "stalled for" in err, err
    got = reader.read(log)
    assert len(got.missing) == 1, (got.missing, err)
    gap = got.missing[0]
    assert gap.start is not None and gap.end is not None and 4.0 < gap.start < gap.end
    assert f"missed {gap.end - gap.start:.2f} s of the run: t={gap.start:.2f} s" in err
    # every tick outside the window is in the log, and none inside it
    clocks = sorted(round(r.log_time, 1) for r in got.records if r.topic == wire.CLOCK_KEY)
    last = clocks[-1]
    expected = [round(0.1 * k, 1) for k in range(round(last * 10) + 1)]
    outside = [t for t in expected if t <= round(gap.start, 1) or t >= round(gap.end, 1)]
    assert clocks == outside, err
    # the states of the two edge ticks may be in part: a tick's clock and its states
    # arrive apart, and the stop (or the return) can fall between them (recorder.gaps)
    edges = {round(gap.start, 1), round(gap.end, 1)}
    for u in ("uav1", "uav2"):
        states = {round(r.log_time, 1) for r in got.records if r.topic == wire.state_key(u)}
        assert set(outside) - edges <= states <= set(outside), sorted(set(outside) ^ states)
    proc = subprocess.run(
        [sys.executable, "-m", "patrol.cli", "report", str(log)],
        capture_output=True,
        text=True,
        timeout=DEADLINE,
    )
    assert f"missing            t={gap.start:.2f}..{gap.end:.2f} s" in proc.stdout, proc.stdout


def test_a_restarted_recorder_never_truncates_its_log(tmp_path: Path) -> None:
    """The issue's probe: a recorder restarted with the same --log (after a crash, by
    systemd) truncated the file it was writing, which patrol log recover could have saved."""
    port = free_port()
    log = tmp_path / "run.mcap"
    sim, rec = recorded_sim(tmp_path, port, log, "--speedup", "10", "--duration", "100000")
    rec2 = None
    try:
        wait_for(lambda: log.exists() and len(_clocks(log)) >= 30, "3 s of clock in the log")
        rec.kill()  # a crash: no close, no summary
        crashed = log.read_bytes()
        rec2 = Proc(tmp_path, "recorder2", "recorder", *node_args(port, "paper", "--log", str(log)))
        part = tmp_path / "run.0001.mcap"
        wait_for(lambda: part.exists() and len(_clocks(part)) >= 30, "the restart's clock")
    finally:
        assert rec2 is not None and rec2.stop() == 0
        rec.stop()
        sim.stop()
    assert log.read_bytes() == crashed  # untouched
    assert f"{log} exists (a log is never overwritten): writing {part}" in rec2.stderr()
    saved = recover.recover(log, tmp_path / "saved.mcap")
    assert len(saved.messages) > 0
    later = reader.read(part)
    assert min(r.log_time for r in later.records if r.topic == wire.CLOCK_KEY) > 3.0
    # a third start writes the part after those there are
    rec3 = Proc(tmp_path, "recorder3", "recorder", *node_args(port, "paper", "--log", str(log)))
    wait_for(lambda: "run.0002.mcap" in rec3.stderr(), "the third recorder's part")
    assert rec3.stop() == 0


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[tuple[Path, dict[str, object]]]:
    """A folder on a 200 KB file system (a tmpfs, as root), or, without root, a file size
    limit of 200 KB on the processes (the same failed writes: a log that cannot grow)."""
    folder = tmp_path / "small"
    folder.mkdir()
    if os.geteuid() == 0 and shutil.which("mount"):
        subprocess.run(
            ["mount", "-t", "tmpfs", "-o", "size=200k", "tmpfs", str(folder)], check=True
        )
        try:
            yield folder, {}
        finally:
            subprocess.run(["umount", str(folder)], check=False)
        return

    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))

    yield folder, {"preexec_fn": limit}


def test_a_full_disk_is_one_line_and_the_flight_goes_on(
    tmp_path: Path, small_disk: tuple[Path, dict[str, object]]
) -> None:
    """The issue's probe: a 200 KB tmpfs under the recorder: an ENOSPC traceback, `patrol
    up` aborted the flight, and `patrol report` could not read the log."""
    folder, extra = small_disk
    log = folder / "run.mcap"
    cmd = [sys.executable, "-m", "patrol.cli", "up", "--scenario", "paper", "--duration", "100"]
    cmd += ["--speedup", "20", "--log", str(log), "--hub", hub(free_port()), "--no-status"]
    proc = subprocess.run(
        cmd,
        capture_output=True,
        text=True,
        timeout=DEADLINE * 3,
        **extra,  # type: ignore[call-overload]
    )
    err, out = proc.stderr, proc.stdout
    assert "Traceback" not in err, err
    assert proc.returncode == 0, err
    lines = [ln for ln in err.splitlines() if ln.startswith("recorder: cannot write")]
    assert len(lines) == 1 and "the flight goes on" in lines[0], err
    assert "reached t=99.9 s of 100.0 s" in out, out  # the flight went on to its end
    assert "min separation" in out, out  # patrol up's report read the log
    assert "not written: the log could not be written" in err
    got = reader.read(log)  # closed as a valid log of what it holds
    assert got.records and max(r.log_time for r in got.records) < 99.0


def test_patrol_up_refuses_an_unwritable_log_before_anything_flies(tmp_path: Path) -> None:
    """The issue's probe: `patrol up --log logs` (a directory) was a 29-line traceback,
    after the team had started."""
    folder = tmp_path / "logs"
    folder.mkdir()
    blocked = tmp_path / "file"
    blocked.write_text("a file where a folder should be\n")
    for bad, why in ((folder, "is a directory"), (blocked / "run.mcap", "cannot make")):
        proc = subprocess.run(
            [sys.executable, "-m", "patrol.cli", "up", "--duration", "5", "--log", str(bad)],
            capture_output=True,
            text=True,
            timeout=DEADLINE,
        )
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1, proc.stderr
        assert lines[0].startswith("patrol: error: --log ") and why in lines[0], lines
    rec = subprocess.run(
        [sys.executable, "-m", "recorder", "--log", str(folder), "--connect", hub(free_port())],
        capture_output=True,
        text=True,
        timeout=DEADLINE,
    )
    assert rec.returncode == 2 and len(rec.stderr.strip().splitlines()) == 1, rec.stderr


def test_what_is_in_flight_when_the_recorder_stops_is_recorded(tmp_path: Path) -> None:
    """tests/test_startup.py's flake (the log without the first draws the bus had heard):
    stopped, the recorder undeclared its subscriber at once, and what was still on its way
    to it was lost. It listens on until the bus is quiet (at most a second)."""
    port = free_port()
    log = tmp_path / "stop.mcap"
    rec = Proc(
        tmp_path,
        "recorder",
        "recorder",
        *node_args(port, "paper", "--log", str(log), "--listen", hub(port)),
    )
    n = 2000
    try:
        _burst_then_stop(port, rec, n)
    finally:
        rec.stop()
    got = [r for r in reader.read(log).records if r.topic == wire.ASSIGNMENT_KEY]
    assert len(got) == n, rec.stderr()


def _burst_then_stop(port: int, rec: Proc, n: int) -> None:
    """`n` assignments as fast as they go, then SIGTERM to the recorder at once."""
    with bus(port) as b:
        b.until(lambda: "recorder/recorder" in b.alive, "the recorder")
        block = zenoh.CongestionControl.BLOCK  # the planner's (record_qos): none dropped
        pub = b.session.declare_publisher(wire.ASSIGNMENT_KEY, congestion_control=block)
        wait_for(lambda: pub.matching_status.matching, "the recorder's subscription")
        for k in range(n):
            a = wire.Assignment(
                stamp=0.001 * k,
                uav="uav1",
                sector=k % 8,
                waypoint=(1.0, 1.0),
                draw=0.5,
                weights_before=[0.125] * 8,
                weights_after=[0.125] * 8,
            )
            pub.put(wire.encode(a))
        rec.p.send_signal(signal.SIGTERM)  # at once, with the last ones on their way
        assert rec.wait() == 0


def test_junk_keys_and_huge_statuses_neither_crowd_out_nor_fill_the_record(
    tmp_path: Path,
) -> None:
    """The issue's probes, insecure profile: 4200 distinct junk keys filled the recorder's
    key table and the operator log that followed was dropped as "other keys"; five
    statuses with a 10 MB reason each were recorded (a way to fill the disk)."""
    from patrol.wire.operator import OperatorEvent

    port = free_port()
    log = tmp_path / "junk.mcap"
    rec = Proc(
        tmp_path,
        "recorder",
        "recorder",
        *node_args(port, "paper", "--log", str(log), "--listen", hub(port)),
    )
    try:
        _junk_and_huge(port, log, zenoh.CongestionControl.BLOCK)
    finally:
        assert rec.stop() == 0
    err = rec.stderr()
    got = reader.read(log).records
    assert [r.topic for r in got if isinstance(r.msg, OperatorEvent)] == [wire.OPERATOR_LOG_KEY]
    statuses = [r.msg for r in got if isinstance(r.msg, wire.Status)]
    assert statuses == [_OK_STATUS], err[-2000:]
    assert log.stat().st_size < 1_000_000
    assert "dropped 5 (larger than its type allows): patrol/uav/uav1/status 5" in err, err
    assert "(no message type)" in err and "(more than 64 keys of Pose)" in err, err


def _junk_and_huge(port: int, log: Path, block: zenoh.CongestionControl) -> None:
    """4200 junk keys, 4200 keys of vehicles the run does not have, five 10 MB statuses,
    then an operator event and a status of the run, until the event is in the log."""
    from patrol.wire.operator import GetStatus, OperatorEvent, OperatorReply

    with bus(port) as b:
        b.until(lambda: "recorder/recorder" in b.alive, "the recorder")
        for k in range(4200):
            b.session.put(f"patrol/junk/{k}", b"{}", congestion_control=block)
            b.session.put(wire.pose_key(f"ghost{k}"), b"{}", congestion_control=block)
        huge = wire.Status(stamp=1.0, uav="uav1", mode="transit", reason="x" * 10_000_000)
        for _ in range(5):
            b.session.put(wire.status_key("uav1"), wire.encode(huge), congestion_control=block)
        reply = OperatorReply(stamp=1.0, op="status", accepted=True, reason="ok")
        ev = OperatorEvent(
            stamp=1.0, operator="t", request=GetStatus(operator="t", stamp=1.0), reply=reply
        )
        b.put_matched(wire.OPERATOR_LOG_KEY, wire.encode(ev))
        b.put_matched(wire.status_key("uav1"), wire.encode(_OK_STATUS))
        wait_for(
            lambda: any(k == wire.OPERATOR_LOG_KEY for k, _t, _d in read_complete(log)),
            "the operator event in the log",
        )


_OK_STATUS = wire.Status(stamp=1.0, uav="uav1", mode="transit", reason="a reason")


def test_a_ratchet_of_forged_clock_ticks_cannot_drag_a_recorder_s_time(tmp_path: Path) -> None:
    """The issue's probe: forged ticks carrying the run's id, each just inside the skew
    tolerance, took every follower from t = 15 to 1080 s in 6 s, and real states were
    dropped meanwhile."""
    port = free_port()
    log = tmp_path / "ratchet.mcap"
    run = ["--run", "r1"]
    sim, rec = recorded_sim(
        tmp_path, port, log, "--speedup", "5", "--duration", "100000", *run, rec_extra=run
    )
    tol = 2.0 + 0.5 * 5.0  # max_skew + WALL_JITTER x speed-up [s]
    try:
        with bus(port) as b:
            b.until(lambda: b.t >= 15.0, "15 s of sim time")
            pub = b.session.declare_publisher(wire.CLOCK_KEY)
            forged, start = b.t, time.monotonic()
            while time.monotonic() - start < 6.0:
                b.poll()
                forged = max(forged, b.t) + 0.99 * tol
                pub.put(wire.encode(wire.Clock(stamp=forged, speedup=5.0, run="r1")))
                time.sleep(0.01)
            t_end = b.t
            b.until(lambda: b.t >= t_end + 2.0, "2 s more")
    finally:
        sim.stop()
        assert rec.stop() == 0
    got = reader.read(log).records
    ticks = sorted(r.log_time for r in got if r.topic == wire.CLOCK_KEY)
    real = [t for t in ticks if abs(t * 10 - round(t * 10)) < 1e-6]  # the sim's: k x 0.1 s
    taken = [t for t in ticks if t not in real]
    for t in taken:  # a forged tick taken is never more than the credit ahead of the clock
        before = max(r for r in real if r <= t)
        assert t - before <= 0.5 * tol + 0.2, (t, before)
    assert [round(t, 1) for t in real] == [round(0.1 * k, 1) for k in range(len(real))]
    for u in ("uav1", "uav2"):
        states = {round(r.log_time, 1) for r in got if r.topic == wire.state_key(u)}
        expected = {round(0.1 * k, 1) for k in range(150, round(t_end * 10))}
        assert expected <= states, sorted(expected - states)[:10]


_FILLED = """
import json, resource, signal, sys
from patrol import wire
from patrol.log.writer import LogWriter
from patrol.wire import scenario
path, limit = sys.argv[1], int(sys.argv[2])
if limit:
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit: EFBIG, not death
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))
log = LogWriter(path, scenario.to_json(scenario.load("paper")), chunk_size=1500, scene=False)
try:
    for k in range(400):
        log.write(wire.pose_key("uav1"), wire.Pose(stamp=k * 0.1, uav="uav1", x=k * 0.01, y=0.0,
                                                    heading=0.0, speed=0.5))
    wholes = [at for at, _, _ in log._mcap.ends()]
    log.close()
    print(json.dumps({"wholes": wholes}))
except OSError:
    print(json.dumps({"ended": log.abandon(), "count": log.count}))
"""


@pytest.mark.parametrize("spare", [0, 10, 49])
def test_a_disk_full_to_a_few_bytes_past_a_whole_chunk_still_ends_the_log(
    tmp_path: Path, spare: int
) -> None:
    """The file may grow only ``spare`` bytes past a whole chunk (a file system full to
    within a page; here a file size limit, a real write that stops short): the short end
    (some 50 bytes) does not fit there, so the log ends at the whole point before it, a
    valid log of the messages it says it kept."""
    free = subprocess.run(
        [sys.executable, "-c", _FILLED, str(tmp_path / "free.mcap"), "0"],
        capture_output=True,
        text=True,
        check=True,
        timeout=DEADLINE,
    )
    wholes = sorted(json.loads(free.stdout)["wholes"])
    assert len(wholes) >= 3
    limit = wholes[len(wholes) // 2] + spare
    log = tmp_path / "full.mcap"
    run = subprocess.run(
        [sys.executable, "-c", _FILLED, str(log), str(limit)],
        capture_output=True,
        text=True,
        check=True,
        timeout=DEADLINE,
    )
    got = json.loads(run.stdout)
    assert got["ended"] is True, run.stderr
    kept = reader.read(log)  # a valid log, not a cut footer
    assert log.stat().st_size <= limit
    assert 0 < len([r for r in kept.records if r.topic == wire.pose_key("uav1")]) == got["count"]
