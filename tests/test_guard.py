"""The onboard's input checks (onboard/guard.py): a stale, future or impossible message is
dropped and counted, and changes nothing else."""

from __future__ import annotations

import math

from onboard.core import OnboardCore, OnboardParams, params_from
from patrol.wire import Pose, Target, scenario


def core() -> OnboardCore:
    return OnboardCore("uav1", params_from(scenario.load("paper"), "uav1", "default"))


def pose(uav: str, x: float, y: float, t: float) -> Pose:
    return Pose(stamp=t, uav=uav, x=x, y=y, heading=0.0, speed=0.5)


def target(t: float, x: float = 5.0) -> Target:
    return Target(stamp=t, uav="uav1", target=(x, 1.0))


def test_paper_scenario_bounds() -> None:
    p = core().p
    assert p.peer_speed == 0.5  # the fastest vehicle of the paper scenario [m/s]
    assert p.target_timeout == 1.5
    assert p.clock_skew == 1.0


def test_target_older_than_target_timeout_is_dropped_and_changes_nothing() -> None:
    c = core()
    assert c.on_target(target(10.0), 10.0) is None
    why = c.on_target(target(8.4, x=3.0), 10.0)  # 1.6 s old > 1.5 s
    assert why is not None and "old" in why
    assert c.rejected_targets == 1
    assert c.target is not None and c.target.target == (5.0, 1.0)
    assert c.target_received == 10.0
    # at the bound it is still accepted
    assert c.on_target(target(8.5, x=3.0), 10.0) is None


def test_target_from_the_future_is_dropped() -> None:
    c = core()
    why = c.on_target(target(11.1), 10.0)  # 1.1 s ahead > clock_skew 1 s
    assert why is not None and "future" in why
    assert c.target is None and c.rejected_targets == 1
    assert c.on_target(target(11.0), 10.0) is None


def test_stale_target_cannot_keep_the_uav_out_of_hold() -> None:
    """A replayed old target does not reset the planner timeout: the UAV holds."""
    c = core()
    c.on_target(target(0.0), 0.0)
    for k in range(1, 40):
        now = k * 0.1
        c.on_target(target(0.0), now)  # the same old target, replayed every step
        cmd, _ = c.step(now, Pose(stamp=now, uav="uav1", x=1.0, y=1.0, heading=0.0, speed=0.5))
    assert c.mode == "hold" and c.reason == "planner silent"
    assert cmd.speed == 0.0
    assert c.rejected_targets > 0


def test_peer_pose_that_jumps_farther_than_a_vehicle_flies_is_dropped() -> None:
    c = core()
    assert c.on_peer(pose("uav2", 3.0, 3.0, 1.0), 1.0) is None
    # 0.1 s later at most 0.5 m/s * 0.1 s + 0.1 m = 0.15 m away
    assert c.on_peer(pose("uav2", 3.0, 3.14, 1.1), 1.1) is None
    why = c.on_peer(pose("uav2", 3.0, 1.2, 1.2), 1.2)  # the fake: 1.94 m in 0.1 s
    assert why is not None and "jumped" in why
    assert c.peers["uav2"].y == 3.14 and c.rejected_peers == 1
    # far apart in time, the same distance is possible
    assert c.on_peer(pose("uav2", 3.0, 1.2, 6.0), 6.0) is None


def test_peer_pose_older_than_the_last_or_from_the_future_is_dropped() -> None:
    c = core()
    c.on_peer(pose("uav2", 3.0, 3.0, 2.0), 2.0)
    why = c.on_peer(pose("uav2", 3.0, 3.0, 1.9), 2.0)  # a replay of an older pose
    assert why is not None and "older" in why
    why = c.on_peer(pose("uav2", 3.0, 3.0, 3.1), 2.0)
    assert why is not None and "future" in why
    assert c.peers["uav2"].stamp == 2.0 and c.rejected_peers == 2


def test_replayed_close_pose_cannot_trigger_an_emergency() -> None:
    """A fake pose 0.3 m from the UAV (a replay from another place) does not make it escape."""
    c = core()
    c.on_target(target(0.0), 0.0)
    c.on_peer(pose("uav2", 5.0, 5.0, 0.0), 0.0)
    c.step(0.0, pose("uav1", 1.0, 1.0, 0.0))
    assert c.on_peer(pose("uav2", 1.3, 1.0, 0.1), 0.1) is not None
    c.step(0.1, pose("uav1", 1.0, 1.0, 0.1))
    assert c.mode == "transit" and c.emergencies == 0


def test_without_a_speed_bound_only_stamps_are_checked() -> None:
    c = OnboardCore("uav1", OnboardParams(r_a=1.0, r_s=0.5, speed=0.5))
    assert math.isinf(c.p.peer_speed)
    c.on_peer(pose("uav2", 0.0, 0.0, 0.0), 0.0)
    assert c.on_peer(pose("uav2", 50.0, 0.0, 0.1), 0.1) is None
    assert c.on_peer(pose("uav2", 50.0, 0.0, 0.0), 0.1) is not None  # older: still checked


def test_in_process_poses_are_not_checked() -> None:
    """The in-process simulator passes no `now`: its poses come from its own sim."""
    c = core()
    c.on_peer(pose("uav2", 3.0, 3.0, 1.0))
    assert c.on_peer(pose("uav2", 9.0, 9.0, 1.1)) is None and c.rejected_peers == 0
