"""Time cannot be forged: the clock follower, the stamp check, and cores that survive a jump."""

from __future__ import annotations

import itertools
import math

from onboard.core import OnboardCore, params_from
from patrol import wire
from patrol.runtime.clock import RESYNC_TICKS, ClockFollower, OwnClock
from patrol.runtime.edge import Inbox
from patrol.wire import scenario as scen
from planner.core import PlannerCore
from planner.core import params_from as planner_params


class Wall:
    """A wall clock the test moves by hand [s]."""

    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def _tick(stamp: float, speedup: float = 1.0, run: str = "r") -> wire.Clock:
    return wire.Clock(stamp=stamp, speedup=speedup, run=run)


def test_a_far_future_clock_tick_is_rejected_and_the_clock_goes_on() -> None:
    wall = Wall()
    said: list[str] = []
    c = ClockFollower(2.0, run="r", wall=wall, say=said.append)
    for k in range(20):
        assert c.on_tick(_tick(0.1 * k)) is None
        wall.t += 0.1
    why = c.on_tick(_tick(1e8))
    assert why is not None and "ahead of the clock" in why
    assert c.latest < 2.1
    assert c.on_tick(_tick(2.0)) is None  # the real clock is still followed
    assert c.check(1e8) is not None and "ahead" in c.check(1e8)  # type: ignore[operator]
    assert c.check(0.0) is None  # 2 s behind: within max_skew + wall jitter
    assert c.check(2.1) is None
    assert said == []


def test_a_late_sim_is_never_ahead_and_a_slow_reader_keeps_up() -> None:
    wall = Wall()
    c = ClockFollower(2.0, run="r", wall=wall)
    assert c.on_tick(_tick(0.0, speedup=10.0)) is None
    wall.t += 5.0  # the reader stalled 5 s of wall: 50 s of sim were published meanwhile
    for k in range(1, 501):
        assert c.on_tick(_tick(0.1 * k, speedup=10.0)) is None  # read in one burst


def test_a_restarted_sim_is_followed_after_agreeing_ticks_said_once() -> None:
    wall = Wall()
    said: list[str] = []
    c = ClockFollower(2.0, run="r", wall=wall, say=said.append)
    for k in range(100):
        c.on_tick(_tick(0.1 * k))
        wall.t += 0.1
    rejected = 0
    for k in range(RESYNC_TICKS):
        rejected += c.on_tick(_tick(0.1 * k)) is not None
        wall.t += 0.1
    assert rejected == RESYNC_TICKS - 1
    assert c.latest < 1.0 and c.resyncs == 1
    assert len(said) == 1 and "went back" in said[0]


def test_a_forged_first_tick_is_outvoted_by_the_real_clock() -> None:
    wall = Wall()
    c = ClockFollower(2.0, run="r", wall=wall)
    assert c.on_tick(_tick(1e8)) is None  # nothing to compare with yet
    for k in range(RESYNC_TICKS):
        c.on_tick(_tick(0.1 * k))
        wall.t += 0.1
    assert c.latest < 1.0


def test_a_foreign_clock_is_refused_and_the_first_run_is_locked_in() -> None:
    said: list[str] = []
    c = ClockFollower(2.0, run=None, wall=Wall(), say=said.append)
    assert c.on_tick(_tick(0.0, run="a")) is None
    why = c.on_tick(_tick(0.1, run="b"))
    assert why is not None and "foreign clock of run 'b'" in why
    assert c.foreign == 1 and len(said) == 1
    own = OwnClock(2.0, 1.0, "a")
    assert own.on_tick(_tick(0.0, run="a")) is None
    assert own.on_tick(_tick(0.0, run="b")) is not None and own.foreign == 1


def test_inbox_rejects_far_stamps_and_unknown_sectors_and_counts_per_key() -> None:
    wall = Wall()
    c = ClockFollower(2.0, run="r", wall=wall)
    inbox = Inbox("t", ["uav1", "uav2"], c, sectors=8)
    assert inbox.decode_payload(wire.CLOCK_KEY, wire.encode(_tick(5.0))) is not None
    far = wire.Pose(stamp=1e8, uav="uav2", x=1, y=1, heading=0, speed=0)
    assert inbox.decode_payload(wire.pose_key("uav2"), wire.encode(far)) is None
    tgt = wire.Target(stamp=5.0, uav="uav1", target=(1, 1), sector=8)
    assert inbox.decode_payload(wire.target_key("uav1"), wire.encode(tgt)) is None
    ok = wire.Target(stamp=5.0, uav="uav1", target=(1, 1), sector=7)
    assert inbox.decode_payload(wire.target_key("uav1"), wire.encode(ok)) == ok
    assert inbox.by_key == {wire.pose_key("uav2"): 1, wire.target_key("uav1"): 1}
    huge = b'{"stamp":5.0,"uav":"uav1","target":[1,1],"sector":' + b"1" + b"0" * 30 + b"}"
    assert inbox.decode_payload(wire.target_key("uav1"), huge) is None  # the wire's bound


def test_onboard_emergency_ends_after_a_forged_jump_of_its_own_time() -> None:
    """The issue's probe: one own state stamped 1e8 at the peer's position. Even if it got
    past the inbox, the emergency it starts must end when time comes back."""
    sc = scen.load("paper")
    core = OnboardCore("uav1", params_from(sc, "uav1", "default"))
    peer = wire.Pose(stamp=1.0, uav="uav2", x=5.0, y=5.0, heading=0.0, speed=0.0)
    core.on_peer(peer)
    core.on_target(wire.Target(stamp=1.0, uav="uav1", target=(1.0, 5.0)), 1.0)
    forged = wire.Pose(stamp=1e8, uav="uav1", x=5.0, y=5.0, heading=0.0, speed=0.5)
    core.step(1e8, forged)
    assert core.mode == "emergency"
    t = 1.1
    for _ in range(30):
        own = wire.Pose(stamp=t, uav="uav1", x=1.0, y=1.0, heading=0.0, speed=0.5)
        core.on_peer(wire.Pose(stamp=t, uav="uav2", x=5.0, y=5.0, heading=0.0, speed=0.0))
        core.on_target(wire.Target(stamp=t, uav="uav1", target=(1.0, 5.0)), t)
        core.step(t, own)
        t += 0.1
    assert core.mode == "transit"


def test_the_escape_search_takes_a_pose_from_the_future_as_a_stale_one() -> None:
    """A peer pose stamped beyond peer_timeout ahead of the onboard's time is suspect (step
    counts it stale); the escape search (onboard.escape) then uses its last position only,
    as for a stale pose, and not the velocity it claims."""
    sc = scen.load("paper")
    own = wire.Pose(stamp=10.0, uav="uav1", x=3.0, y=3.0, heading=0.0, speed=0.5)

    def command(peer_speed: float) -> wire.Command:
        core = OnboardCore("uav1", params_from(sc, "uav1", "default"))
        core.on_target(wire.Target(stamp=10.0, uav="uav1", target=(5.0, 3.0)), 10.0)
        ahead = 10.0 + 10.0 * sc.peer_timeout
        peer = wire.Pose(stamp=ahead, uav="uav2", x=3.3, y=3.0, heading=-1.5, speed=peer_speed)
        core.on_peer(peer)
        cmd, _ = core.step(10.0, own)
        assert core.mode == "emergency"
        return cmd

    assert command(0.5) == command(0.0)


def test_a_restarted_sim_s_peer_poses_pass_the_input_checks() -> None:
    """onboard/guard.py drops a peer pose older than the last one heard, or farther from it
    than a vehicle flies: after the clock went back (a restarted sim) every new pose would
    be both until the new time caught up, and the UAV would hold on a stale peer. The
    old-timeline pose is not compared with the new ones; the UAV patrols on."""
    sc = scen.load("paper")
    core = OnboardCore("uav1", params_from(sc, "uav1", "default"))
    t = 100.0
    for _ in range(5):
        assert core.on_peer(wire.Pose(stamp=t, uav="uav2", x=5, y=5, heading=0, speed=0), t) is None
        core.on_target(wire.Target(stamp=t, uav="uav1", target=(1.0, 5.0)), t)
        core.step(t, wire.Pose(stamp=t, uav="uav1", x=1.0, y=1.0, heading=0.0, speed=0.5))
        t += 0.1
    t = 0.5  # the sim restarted: uav2 back at its start, far from where it was
    for _ in range(5):
        why = core.on_peer(wire.Pose(stamp=t, uav="uav2", x=0.2, y=3.8, heading=0, speed=0), t)
        assert why is None
        core.on_target(wire.Target(stamp=t, uav="uav1", target=(1.0, 5.0)), t)
        core.step(t, wire.Pose(stamp=t, uav="uav1", x=1.0, y=1.0, heading=0.0, speed=0.5))
        t += 0.1
    assert core.mode == "transit" and core.rejected_peers == 0


def test_planner_heartbeats_go_on_after_a_forged_clock_tick() -> None:
    """The issue's probe: a clock tick at 1e8 froze the target heartbeat (uav1 held with
    'planner silent'); after time comes back the targets are sent every target_period."""
    sc = scen.load("paper")
    core = PlannerCore(["uav1", "uav2"], planner_params(sc, "default"), sc.seed)
    poses = {
        v.id: wire.Pose(stamp=0.0, uav=v.id, x=v.start[0], y=v.start[1], heading=0.0, speed=0.0)
        for v in sc.vehicles
    }
    core.step(0.0, poses)
    core.step(1e8, poses)
    sent = [
        m.stamp
        for k in range(1, 40)
        for m in core.step(0.1 * k, poses)
        if isinstance(m, wire.Target) and m.uav == "uav1"
    ]
    assert len(sent) >= 6 and max(b - a for a, b in itertools.pairwise(sent)) <= 0.61
    assert not math.isinf(core.last_now)


def test_a_ratchet_of_forged_ticks_inside_the_tolerance_cannot_drag_time() -> None:
    """The issue's probe: forged ticks of the run, each just inside the skew tolerance
    of the last one, took every follower from t = 15 to 1080 s in 6 s and real states were
    dropped meanwhile. A jump ahead of the clock's reference spends credit (half the
    tolerance) that only the real clock earns back: time stays with the real clock."""
    wall = Wall()
    speedup = 5.0
    c = ClockFollower(2.0, run="r", wall=wall)
    tol = c.tolerance(speedup)
    t = 0.0
    for _ in range(150):  # 15 s of the real clock
        assert c.on_tick(_tick(t, speedup)) is None
        wall.t += 0.1 / speedup
        t = round(t + 0.1, 6)
    forged = c.latest
    worst = 0.0
    for _ in range(300):  # 6 s of wall: a forged tick every 10 ms, each a tolerance on
        for _ in range(2):
            forged = max(forged, c.latest) + 0.99 * tol
            c.on_tick(_tick(forged, speedup))
            wall.t += 0.1 / speedup / 2
        assert c.on_tick(_tick(t, speedup)) is None or c.latest > t
        state = wire.Pose(stamp=t, uav="uav1", x=1.0, y=1.0, heading=0.0, speed=0.5)
        assert c.check(state.stamp) is None, (t, c.latest)  # the real states pass
        worst = max(worst, c.latest - t)
        t = round(t + 0.1, 6)
    assert worst <= 0.5 * tol + 0.1, worst
    assert c.latest < t + tol


def test_after_a_stall_the_backlog_and_the_present_clock_are_both_taken() -> None:
    """A recorder frozen for 14 s (SIGSTOP) past Zenoh's lease: when it runs again it first
    reads what its socket held (ticks and states from before the stall), then the run's
    present clock, 70 s of sim time later. Both are the clock: the old ticks must not pin
    the timeline to the moment they were read, or the present would be 'ahead' of it (and
    the recorder would drop a second of the run until the clock 'resynced')."""
    wall = Wall()
    speedup = 5.0
    said: list[str] = []
    c = ClockFollower(2.0, run="r", wall=wall, say=said.append)
    k = 0
    for k in range(100):  # 0 .. 9.9 s, read as they come
        assert c.on_tick(_tick(0.1 * k, speedup)) is None
        wall.t += 0.02
    wall.t += 14.0  # frozen; the sim went on at 5x
    backlog = [round(0.1 * j, 6) for j in range(95, 111)]  # 9.5 .. 11.0 s, sent before
    present = [round(80.1 + 0.1 * j, 6) for j in range(50)]
    rejected = []
    for stamp in backlog:  # all at once
        rejected += [stamp] if c.on_tick(_tick(stamp, speedup), wall.t) is not None else []
        st = wire.Pose(stamp=stamp, uav="uav1", x=1.0, y=1.0, heading=0.0, speed=0.5)
        rejected += [stamp] if c.check(st.stamp, wall.t) is not None else []
        wall.t += 1e-5
    for stamp in present:  # then at the clock's pace
        rejected += [stamp] if c.on_tick(_tick(stamp, speedup), wall.t) is not None else []
        rejected += [stamp] if c.check(stamp, wall.t) is not None else []
        wall.t += 0.02
    assert rejected == [] and said == [] and c.latest == present[-1]


def test_a_burst_of_forged_ticks_between_two_real_ones_is_not_a_restarted_sim() -> None:
    """RESYNC_TICKS agreeing ticks of another timeline make it the clock (a restarted
    sim). A flood of that many forged ticks between two real ticks took the clock over;
    the candidate must now also span about as much wall time as the real clock needs for
    that many ticks."""
    wall = Wall()
    c = ClockFollower(2.0, run="r", wall=wall)
    t = 0.0
    for _ in range(50):
        assert c.on_tick(_tick(t, 5.0)) is None
        wall.t += 0.02
        t = round(t + 0.1, 6)
    for _ in range(20):
        for j in range(3 * RESYNC_TICKS):  # a forged timeline at 1000 s, ticking densely
            c.on_tick(_tick(1000.0 + 0.001 * j, 5.0))
            wall.t += 0.0005
        c.on_tick(_tick(t, 5.0))
        wall.t += 0.005
        t = round(t + 0.1, 6)
    assert c.latest < 100.0 and c.resyncs == 0


def test_a_reader_starved_for_a_while_takes_the_present_clock_when_it_catches_up() -> None:
    """Under load (the attack tests at 10x) a reader reads the ticks slower than they come:
    they arrive late because the reader is, not the sim. Its reference must not sink below
    the present clock by more than its credit, or every tick of the present is 'ahead'
    and refused, and the onboards hover with no command."""
    wall = Wall()
    speedup = 10.0
    c = ClockFollower(2.0, run="r", wall=wall)
    for k in range(100):  # 0 .. 9.9 s at the clock's pace
        assert c.on_tick(_tick(round(0.1 * k, 6), speedup)) is None
        wall.t += 0.01
    start = wall.t
    for k in range(100, 150):  # starved: it reads the ticks a third as fast as they come
        c.on_tick(_tick(round(0.1 * k, 6), speedup))
        wall.t += 0.03
    now = round(10.0 + (wall.t - start) * speedup, 1)  # where the sim is by now [s]
    refused = []
    for j in range(50):  # caught up: the present clock, at its pace
        stamp = round(now + 0.1 * j, 6)
        if c.on_tick(_tick(stamp, speedup)) is not None:
            refused.append(stamp)
        wall.t += 0.01
    assert refused == [] and c.latest == round(now + 4.9, 6)
