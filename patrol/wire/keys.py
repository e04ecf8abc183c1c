"""Key expressions of the bus, and the key -> message type router.

Every key is built here and nowhere else; ``type_of_key`` is the one mapping
from a concrete key to the message type it carries (decoders, the recorder,
the log contract and the in-process simulator all use it).
"""

from __future__ import annotations

import msgspec

from patrol.wire.messages import (
    Assignment,
    Clock,
    Command,
    Conflict,
    Pose,
    Removed,
    Status,
    Target,
)
from patrol.wire.operator import OperatorEvent

PREFIX = "patrol"


def pose_key(uav: str) -> str:
    return f"{PREFIX}/uav/{uav}/pose"


def status_key(uav: str) -> str:
    return f"{PREFIX}/uav/{uav}/status"


def target_key(uav: str) -> str:
    return f"{PREFIX}/uav/{uav}/target"


def state_key(uav: str) -> str:
    """Sim -> onboard vehicle link: the vehicle's true state. Its peers and the planner
    read it too: a pose source that does not die with the vehicle's onboard process (in a
    real deployment, motion capture or the flight controller's telemetry, README)."""
    return f"{PREFIX}/sim/{uav}/state"


def command_key(uav: str) -> str:
    """Onboard -> sim vehicle link: heading and speed command."""
    return f"{PREFIX}/sim/{uav}/cmd"


def vehicle_key(uav: str) -> str:
    """Operator -> onboard queryable: vehicle life-cycle requests (take-off, land)."""
    return f"{PREFIX}/uav/{uav}/vehicle"


def alive_key(role: str, name: str) -> str:
    """Liveliness token of a process: role is onboard | planner | sim | recorder."""
    return f"{PREFIX}/alive/{role}/{name}"


ASSIGNMENT_KEY = f"{PREFIX}/planner/assignment"
CONFLICT_KEY = f"{PREFIX}/planner/conflict"
REMOVED_KEY = f"{PREFIX}/planner/removed"  # the operator removed a vehicle (Removed)
ALL_STATES = f"{PREFIX}/sim/*/state"
CLOCK_KEY = f"{PREFIX}/sim/clock"
ALL_POSES = f"{PREFIX}/uav/*/pose"
ALL_TARGETS = f"{PREFIX}/uav/*/target"
ALL_STATUS = f"{PREFIX}/uav/*/status"
ALL_KEYS = f"{PREFIX}/**"
ALL_ALIVE = f"{PREFIX}/alive/**"
# Operator in the loop (types in patrol.wire.operator): the planner's queryable
# answers requests on OPERATOR_REQUEST_KEY and publishes every request + reply on OPERATOR_LOG_KEY.
OPERATOR_REQUEST_KEY = f"{PREFIX}/operator/request"
OPERATOR_LOG_KEY = f"{PREFIX}/operator/log"


def uav_of_key(key: str) -> str | None:
    """The UAV id in ``patrol/uav/{id}/...`` or ``patrol/sim/{id}/...``, else None."""
    parts = key.split("/")
    if len(parts) == 4 and parts[0] == PREFIX and parts[1] in ("uav", "sim"):
        return parts[2]
    return None


# (group, leaf) of a per-UAV key ``patrol/{group}/{uav}/{leaf}`` -> its message type
_PER_UAV: dict[tuple[str, str], type[msgspec.Struct]] = {
    ("uav", "pose"): Pose,
    ("uav", "status"): Status,
    ("uav", "target"): Target,
    ("sim", "state"): Pose,
    ("sim", "cmd"): Command,
}


def type_of_key(key: str) -> type[msgspec.Struct] | None:
    """The message type carried on a concrete key, or None for an unknown key."""
    parts = key.split("/")
    if key == ASSIGNMENT_KEY:
        return Assignment
    if key == CONFLICT_KEY:
        return Conflict
    if key == REMOVED_KEY:
        return Removed
    if key == CLOCK_KEY:
        return Clock
    if key == OPERATOR_LOG_KEY:
        return OperatorEvent
    if len(parts) == 4 and parts[0] == PREFIX:
        return _PER_UAV.get((parts[1], parts[3]))
    return None


def planner_key(msg: msgspec.Struct) -> str:
    """The key a planner output (Target, Assignment, Conflict, Removed) is published on."""
    if isinstance(msg, Target):
        return target_key(msg.uav)
    if isinstance(msg, Assignment):
        return ASSIGNMENT_KEY
    if isinstance(msg, Conflict):
        return CONFLICT_KEY
    if isinstance(msg, Removed):
        return REMOVED_KEY
    raise TypeError(f"{type(msg).__name__} is not a planner output")
