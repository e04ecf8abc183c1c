"""A vehicle's pose from two sources as one stream: its onboard's broadcast and its own telemetry.

A peer's pose comes on ``patrol/uav/{id}/pose`` (published by its onboard process)
and on ``patrol/sim/{id}/state`` (the vehicle's own state: the sim, or in a real
deployment a motion-capture or flight-controller telemetry bridge, README). The
second does not die with the onboard process, so a vehicle whose onboard is killed
or frozen is still seen where it is (onboard.core, silent peers).

Normally both carry the same state, one a little after the other; on a loaded
machine they interleave. ``late_copy`` tells a pose that is in order on its own
source but no newer than the latest accepted one from either (a late copy: skipped
without counting) from one that is out of order on its own source (a replay: it goes
to the receiver's input checks, which reject and count it).

Pure: no Zenoh, no clock.
"""

from __future__ import annotations

import math

from patrol.wire import Pose

ONBOARD = "onboard"  # patrol/uav/{id}/pose
TELEMETRY = "telemetry"  # patrol/sim/{id}/state


class PoseSources:
    def __init__(self) -> None:
        self._last: dict[tuple[str, str], float] = {}  # (uav, source) -> latest stamp [s]

    def late_copy(self, source: str, pose: Pose, accepted: float | None) -> bool:
        """True if `pose` from `source` is in order on that source but not newer than
        `accepted`, the stamp [s] of the latest pose accepted for that vehicle (None: none)."""
        key = (pose.uav, source)
        prev = self._last.get(key, -math.inf)
        if pose.stamp > prev:
            self._last[key] = pose.stamp
        return pose.stamp >= prev and accepted is not None and pose.stamp <= accepted
