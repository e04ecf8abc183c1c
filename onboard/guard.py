"""Input checks of the onboard: a stale, future or impossible message cannot steer the UAV.

The router's access control (patrol.runtime.secure) decides *who* may publish a
target or a pose; these checks bound *what* an accepted message can do, so that a
replayed, delayed or corrupted one is dropped (counted and reported by the caller):

- a target whose stamp is older than ``target_timeout`` would be treated as fresh
  (the core times the planner out from when a target *arrives*); one stamped more
  than ``clock_skew`` ahead of the UAV's own sim time cannot have been sent yet;
- a peer pose stamped more than ``clock_skew`` ahead, or older than the last one
  heard from that peer (one publisher through one router arrives in order), or
  farther from the last one than the fastest vehicle of the scenario flies in the
  time between their stamps (plus ``jump_margin`` for pose noise), is not that peer.

Pure: ``now`` [s] is the UAV's sim time; the functions return None (accept) or the
reason, one line.
"""

from __future__ import annotations

from typing import Protocol

from patrol.wire import Pose, Target


class Bounds(Protocol):
    """The bounds the checks use (onboard.core.OnboardParams has them)."""

    @property
    def target_timeout(self) -> float: ...  # [s]
    @property
    def clock_skew(self) -> float: ...  # [s]
    @property
    def peer_speed(self) -> float: ...  # [m/s] the fastest vehicle
    @property
    def jump_margin(self) -> float: ...  # [m]


def target_problem(target: Target, now: float, p: Bounds) -> str | None:
    """Why `target` must be dropped at sim time `now` [s], or None."""
    age = now - target.stamp
    if age > p.target_timeout:
        return f"target stamped t={target.stamp:.2f} s is {age:.2f} s old (> target_timeout)"
    if -age > p.clock_skew:
        return f"target stamped t={target.stamp:.2f} s is {-age:.2f} s in the future"
    return None


def peer_problem(last: Pose | None, pose: Pose, now: float, p: Bounds) -> str | None:
    """Why peer `pose` must be dropped, given the last pose accepted from that peer, or None."""
    if pose.stamp - now > p.clock_skew:
        return f"pose stamped t={pose.stamp:.2f} s is {pose.stamp - now:.2f} s in the future"
    if last is None:
        return None
    dt = pose.stamp - last.stamp  # [s]
    if dt < 0.0:
        return f"pose stamped t={pose.stamp:.2f} s is older than the last (t={last.stamp:.2f} s)"
    dx, dy = pose.x - last.x, pose.y - last.y
    reach = p.peer_speed * dt + p.jump_margin  # [m] farthest a vehicle can have flown
    if dx * dx + dy * dy > reach * reach:
        return (
            f"pose jumped {(dx * dx + dy * dy) ** 0.5:.2f} m in {dt:.2f} s "
            f"(a vehicle flies at most {reach:.2f} m)"
        )
    return None
