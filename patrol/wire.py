"""Wire format: message types and key expressions shared by every process.

Every message is a msgspec Struct, JSON encoded. Positions are [m] in a local
north-east-down frame (x north, y east; 2-D, the UAVs fly at one altitude),
headings are [rad] from north towards east, stamps are sim time [s].

Bounds on every float reject NaN and infinities at the edge (a NaN fails
every comparison, so ``ge``/``le`` reject it). New fields get defaults so that
old logs still decode.

Key expressions are built here and nowhere else.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

import msgspec

# |coordinate| bound [m]: far beyond any indoor testbed, small enough to reject garbage.
Coord = Annotated[float, msgspec.Meta(ge=-1.0e5, le=1.0e5)]
Angle = Annotated[float, msgspec.Meta(ge=-100.0, le=100.0)]  # [rad], not necessarily wrapped
Speed = Annotated[float, msgspec.Meta(ge=0.0, le=1.0e3)]  # [m/s]
Stamp = Annotated[float, msgspec.Meta(ge=0.0, le=1.0e9)]  # sim time [s]
Weight = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]
UavId = Annotated[str, msgspec.Meta(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_-]+$")]
Point = tuple[Coord, Coord]

Mode = Literal["transit", "yield", "emergency", "hold"]
MODES: tuple[str, ...] = ("transit", "yield", "emergency", "hold")

PREFIX = "patrol"


class Pose(msgspec.Struct, frozen=True, kw_only=True):
    """A vehicle's state: published by the sim (vehicle link) and by each onboard process."""

    stamp: Stamp
    uav: UavId
    x: Coord  # [m] north
    y: Coord  # [m] east
    heading: Angle  # [rad]
    speed: Speed  # [m/s]


class Command(msgspec.Struct, frozen=True, kw_only=True):
    """Onboard -> vehicle: commanded heading and speed (eqs 1-3 inputs)."""

    stamp: Stamp
    uav: UavId
    heading: Angle  # [rad]
    speed: Speed  # [m/s]; 0 = hover (hold)


class Status(msgspec.Struct, frozen=True, kw_only=True):
    """Onboard -> everyone: the flight mode the UAV is in and what it tracks."""

    stamp: Stamp
    uav: UavId
    mode: Mode
    target: Point | None = None
    sector: int | None = None
    reason: str = ""  # why the mode was entered (e.g. "peer stale", "planner silent")


class Target(msgspec.Struct, frozen=True, kw_only=True):
    """Planner -> onboard: the point to fly to."""

    stamp: Stamp
    uav: UavId
    target: Point
    sector: int | None = None
    mode: Mode = "transit"
    leader: UavId | None = None


class Assignment(msgspec.Struct, frozen=True, kw_only=True):
    """Planner event: a roulette draw (eqs 5-7) gave `uav` the sector `sector`."""

    stamp: Stamp
    uav: UavId
    sector: int  # index into the scenario's sector list
    waypoint: Point
    draw: Annotated[float, msgspec.Meta(ge=0.0, lt=1.0)]  # the uniform w of the roulette
    weights_before: list[Weight]
    weights_after: list[Weight]


class Conflict(msgspec.Struct, frozen=True, kw_only=True):
    """Planner event: a deconfliction (eqs 23-31) started or was released."""

    stamp: Stamp
    leader: UavId
    follower: UavId
    intersection: Point
    event: Literal["start", "release"] = "start"
    kind: str = "intersection"  # intersection | cpa | head-on
    reason: str = ""


class Clock(msgspec.Struct, frozen=True, kw_only=True):
    """Sim -> everyone: the sim time and speed-up that all processes follow."""

    stamp: Stamp
    speedup: Annotated[float, msgspec.Meta(gt=0.0, le=1.0e6)] = 1.0


# --- key expressions -------------------------------------------------------


def pose_key(uav: str) -> str:
    return f"{PREFIX}/uav/{uav}/pose"


def status_key(uav: str) -> str:
    return f"{PREFIX}/uav/{uav}/status"


def target_key(uav: str) -> str:
    return f"{PREFIX}/uav/{uav}/target"


def state_key(uav: str) -> str:
    """Sim -> onboard vehicle link: the vehicle's true state."""
    return f"{PREFIX}/sim/{uav}/state"


def command_key(uav: str) -> str:
    """Onboard -> sim vehicle link: heading and speed command."""
    return f"{PREFIX}/sim/{uav}/cmd"


def alive_key(role: str, name: str) -> str:
    """Liveliness token of a process: role is onboard | planner | sim | recorder."""
    return f"{PREFIX}/alive/{role}/{name}"


ASSIGNMENT_KEY = f"{PREFIX}/planner/assignment"
CONFLICT_KEY = f"{PREFIX}/planner/conflict"
CLOCK_KEY = f"{PREFIX}/sim/clock"
ALL_POSES = f"{PREFIX}/uav/*/pose"
ALL_TARGETS = f"{PREFIX}/uav/*/target"
ALL_STATUS = f"{PREFIX}/uav/*/status"
ALL_KEYS = f"{PREFIX}/**"
ALL_ALIVE = f"{PREFIX}/alive/**"
# Operator in the loop (issue 6; types in patrol.operator_wire): the planner's queryable
# answers requests on OPERATOR_REQUEST_KEY and publishes every request + reply on OPERATOR_LOG_KEY.
OPERATOR_KEYS = f"{PREFIX}/operator/**"
OPERATOR_REQUEST_KEY = f"{PREFIX}/operator/request"
OPERATOR_LOG_KEY = f"{PREFIX}/operator/log"


def uav_of_key(key: str) -> str | None:
    """The UAV id in ``patrol/uav/{id}/...`` or ``patrol/sim/{id}/...``, else None."""
    parts = key.split("/")
    if len(parts) == 4 and parts[0] == PREFIX and parts[1] in ("uav", "sim"):
        return parts[2]
    return None


# --- topics: key -> message type, for decoders and the log contract ------------


def type_of_key(key: str) -> type[msgspec.Struct] | None:
    """The message type carried on a concrete key, or None for an unknown key."""
    parts = key.split("/")
    if key == ASSIGNMENT_KEY:
        return Assignment
    if key == CONFLICT_KEY:
        return Conflict
    if key == CLOCK_KEY:
        return Clock
    if key == OPERATOR_LOG_KEY:  # operator in the loop (issue 6); lazy: it builds on this module
        from patrol.operator_wire import OperatorEvent

        return OperatorEvent
    if len(parts) == 4 and parts[0] == PREFIX:
        table: dict[tuple[str, str], type[msgspec.Struct]] = {
            ("uav", "pose"): Pose,
            ("uav", "status"): Status,
            ("uav", "target"): Target,
            ("sim", "state"): Pose,
            ("sim", "cmd"): Command,
        }
        return table.get((parts[1], parts[3]))
    return None


_ENCODER = msgspec.json.Encoder()
_DECODERS: dict[type[Any], msgspec.json.Decoder[Any]] = {}


def encode(msg: msgspec.Struct) -> bytes:
    return _ENCODER.encode(msg)


def decoder(kind: type[Any]) -> msgspec.json.Decoder[Any]:
    """One decoder per message type, built once and reused."""
    dec = _DECODERS.get(kind)
    if dec is None:
        dec = _DECODERS[kind] = msgspec.json.Decoder(kind)
    return dec


class DecodeError(ValueError):
    """A payload that failed to decode or validate; the message names the key and the problem."""


def decode(key: str, payload: bytes) -> msgspec.Struct:
    """Decode a payload received on `key`, checking that its uav field matches the key.

    Raises DecodeError with a one-line reason naming the key.
    """
    kind = type_of_key(key)
    if kind is None:
        raise DecodeError(f"{key}: no message type for this key")
    try:
        msg = decoder(kind).decode(payload)
    except msgspec.ValidationError as exc:
        raise DecodeError(f"{key}: invalid {kind.__name__}: {exc}") from None
    except msgspec.DecodeError as exc:
        raise DecodeError(f"{key}: malformed JSON: {exc}") from None
    key_uav = uav_of_key(key)
    msg_uav = getattr(msg, "uav", None)
    if key_uav is not None and msg_uav != key_uav:
        raise DecodeError(f"{key}: uav field {msg_uav!r} does not match the key")
    return msg


def json_schema(kind: type[msgspec.Struct]) -> dict[str, Any]:
    """A self-contained JSON schema with an object root (what Foxglove needs)."""
    _, components = msgspec.json.schema_components([kind], ref_template="#/$defs/{name}")
    root = dict(components[kind.__name__])
    others = {k: v for k, v in components.items() if k != kind.__name__}
    if others:
        root["$defs"] = others
    root["title"] = kind.__name__
    return root
