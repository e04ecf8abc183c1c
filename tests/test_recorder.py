"""The recorder: self-contained rotated parts, at most a second of sim time lost on SIGKILL."""

from __future__ import annotations

from pathlib import Path

import zenoh
from mcap.reader import make_reader

from patrol import wire
from patrol.log import reader
from patrol.log.recover import read_complete
from patrol.log.rotate import PART_METADATA, part_path
from patrol.log.writer import SCENARIO_METADATA
from patrol.runtime.clock import ClockFollower
from patrol.runtime.edge import Inbox
from patrol.wire import scenario as scen
from recorder.intake import Intake
from tests.procs import DEADLINE, bus, free_port, recorded_sim


class Wall:
    """A wall clock the test moves by hand [s]."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_intake_keeps_a_flooded_key_from_crowding_out_the_others() -> None:
    intake = Intake(per_key=10)
    for _ in range(1000):
        intake.offer(wire.status_key("uav1"), b"junk")
    intake.offer(wire.CLOCK_KEY, b"tick")
    intake.offer("patrol/not/a/key", b"?")
    assert intake.drops.by_reason["queue full"] == {wire.status_key("uav1"): 990}
    assert intake.drops.by_reason["no message type"] == {"patrol/not/a/key": 1}
    first_round = list(intake.take(batch=3))
    assert first_round[0] == (wire.CLOCK_KEY, b"tick", None)  # first, not after junk
    assert len(first_round) == 4
    assert "dropped 990 (queue full): patrol/uav/uav1/status 990" in intake.drops.lines()


def test_junk_keys_cannot_crowd_out_the_scenario_s_keys() -> None:
    """The issue's probe: 4200 distinct junk keys filled the recorder's key table (4096),
    and the typed events that followed (the operator log) were dropped as "other keys".
    The scenario's keys have their queues from the start; other keys are bounded per
    message type, and the drop counts per key are bounded too."""
    from recorder.node import known_keys

    sc = scen.load("paper")
    intake = Intake(known_keys(sc))
    for k in range(4200):
        intake.offer(f"patrol/junk/{k}", b"{}")  # no message type
        intake.offer(wire.pose_key(f"ghost{k}"), b"{}")  # a type, a vehicle not in the run
    assert intake.offer(wire.OPERATOR_LOG_KEY, b"{}")
    assert intake.offer(wire.ASSIGNMENT_KEY, b"{}")
    assert intake.offer(wire.pose_key("uav2"), b"{}")
    taken = {key for key, _p, _w in intake.take()}
    assert {wire.OPERATOR_LOG_KEY, wire.ASSIGNMENT_KEY, wire.pose_key("uav2")} <= taken
    assert len(taken) <= 3 + 64
    drops = intake.drops
    assert drops.total() == 4200 + 4200 - 64
    assert all(len(keys) <= 257 for keys in drops.by_reason.values())  # bounded tables
    # a payload larger than its type allows is dropped before it is queued
    assert not intake.offer(wire.status_key("uav1"), b"x" * 10_000_000)
    assert drops.total("larger than its type allows") == 1


def test_a_backlog_behind_a_flood_is_judged_by_the_clock_at_arrival() -> None:
    """The junk-flood flake (299 of 300 states): a state queued behind a backlog was
    checked against the clock when the recorder got to it, seconds of sim time later, and
    fell out of the skew tolerance. Each message is now checked against the clock as it
    was when it arrived (the callback's time, queued with it)."""
    wall = Wall()
    sc = scen.load("paper")
    speedup = 5.0
    clock = ClockFollower(sc.max_skew, run="r", wall=wall)
    inbox = Inbox("recorder", sc.vehicle_ids(), clock)
    intake = Intake()
    tol = clock.tolerance(speedup)
    # 4 s of wall = 20 s of sim at 5x: ticks and states arrive together, every 0.1 s of sim
    n = 200
    for k in range(n):
        t = round(0.1 * k, 1)
        tick = wire.Clock(stamp=t, speedup=speedup, run="r")
        state = wire.Pose(stamp=t, uav="uav1", x=1.0, y=1.0, heading=0.0, speed=0.5)
        intake.offer(wire.CLOCK_KEY, wire.encode(tick), wall=wall.t)
        intake.offer(wire.state_key("uav1"), wire.encode(state), wall=wall.t)
        wall.t += 0.1 / speedup
    assert 0.1 * n > 2 * tol  # the backlog spans more than the tolerance
    # the recorder was stalled: it now reads every clock tick first (round robin with a big
    # batch), then the states, far behind the clock
    got = {wire.CLOCK_KEY: 0, wire.state_key("uav1"): 0}
    order = sorted(intake.take(batch=n), key=lambda kpw: kpw[0] != wire.CLOCK_KEY)
    for key, payload, arrived in order:
        if inbox.decode_payload(key, payload, arrived) is not None:
            got[key] += 1
    assert got == {wire.CLOCK_KEY: n, wire.state_key("uav1"): n}, inbox.worst_keys()
    # checked at processing time instead, the early states would have been rejected
    late = wire.Pose(stamp=0.0, uav="uav1", x=1.0, y=1.0, heading=0.0, speed=0.5)
    assert inbox.decode_payload(wire.state_key("uav1"), wire.encode(late)) is None
    # and a forged far stamp is still rejected whenever it arrived
    far = wire.Pose(stamp=1e8, uav="uav1", x=1.0, y=1.0, heading=0.0, speed=0.5)
    assert inbox.decode_payload(wire.state_key("uav1"), wire.encode(far), 100.0) is None


def test_rotated_parts_are_each_a_complete_log(tmp_path: Path) -> None:
    port = free_port()
    log = tmp_path / "rot.mcap"
    sim, rec = recorded_sim(
        tmp_path,
        port,
        log,
        "--speedup",
        "20",
        "--duration",
        "30",
        rec_extra=["--rotate-time", "10"],
    )
    try:
        assert sim.wait(DEADLINE * 2) == 0, sim.stderr()
    finally:
        assert rec.stop() == 0
        sim.stop()
    parts = sorted(tmp_path.glob("rot.*.mcap"))
    assert parts == [part_path(log, i) for i in range(len(parts))] and len(parts) >= 3
    ticks: list[float] = []
    for i, part in enumerate(parts):
        with open(part, "rb") as f:
            r = make_reader(f)
            md = {m.name: m.metadata for m in r.iter_metadata()}
            summary = r.get_summary()
        assert summary is not None  # finalised: summary and index
        assert SCENARIO_METADATA in md and md[PART_METADATA]["index"] == str(i)
        topics = {ch.topic for ch in summary.channels.values()}
        assert wire.CLOCK_KEY in topics  # its own channels and schemas
        assert all(
            ch.schema_id in summary.schemas for ch in summary.channels.values() if ch.schema_id
        )
        part_ticks = [
            rec.log_time for rec in reader.read(part).records if rec.topic == wire.CLOCK_KEY
        ]
        assert part_ticks and max(part_ticks) - min(part_ticks) < 10.0
        ticks += part_ticks
    assert sorted(round(t, 1) for t in ticks) == [round(0.1 * k, 1) for k in range(300)]
    assert f"in {len(parts)} parts" in rec.stderr()


def test_sigkill_loses_at_most_a_second_of_sim_time_at_speedup_20(tmp_path: Path) -> None:
    """At 20x, one second of wall time is 20 s of sim: the recorder flushes every second of
    sim time too, so a SIGKILL costs at most about one second of the run."""
    port = free_port()
    log = tmp_path / "killed.mcap"
    sim, rec = recorded_sim(tmp_path, port, log, "--speedup", "20", "--duration", "600")
    try:
        with bus(port) as b:
            clock = b.session.declare_subscriber(wire.CLOCK_KEY, zenoh.handlers.RingChannel(1))
            b.until(lambda: b.t >= 15.0, "15 s of sim time")
            # the newest tick heard just before the kill: read after it, the clock would
            # also count the sim time that passed while the kill was delivered and the
            # process reaped (at 20x, 5 ms of wall time is a tick; once 1.3 s against the
            # 1.2 s bound at a load of ~10)
            last = clock.try_recv()
            rec.kill()
            assert last is not None
            t_kill = wire.decode(wire.CLOCK_KEY, last.payload.to_bytes()).stamp  # type: ignore[attr-defined]
    finally:
        sim.stop()
        rec.stop()
    clocks = [t for k, t, _ in read_complete(log) if k == wire.CLOCK_KEY]
    assert clocks
    lost = t_kill - max(clocks)
    # one second of sim time, plus the ticks in flight when the kill landed (two periods);
    # the stamps are multiples of 0.1 s, so their difference is compared at 1 us (a full
    # run at a load of ~5 failed on 1.2000000000000001 s against 1.2)
    assert round(lost, 6) <= 1.0 + 0.2, (t_kill, max(clocks))
