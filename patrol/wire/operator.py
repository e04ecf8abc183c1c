"""Operator in the loop: the typed requests, replies and log events of the operator link.

The operator (``patrol op ...``) sends one request per Zenoh query to the
planner's queryable on ``patrol/operator/request`` (key expressions are built
in patrol.wire.keys). The payload is a JSON ``Request``: a tagged union whose tag
field ``op`` names the request. The planner answers every query with exactly
one ``OperatorReply`` and publishes an ``OperatorEvent`` (request + reply +
who + when) on ``patrol/operator/log``, so a recorder of ``patrol/**`` logs it.

Every request carries ``operator`` (a name, not an authentication) and
``stamp``: the operator's wall-clock time [s since the Unix epoch]. Planner
stamps (``OperatorReply.stamp``, ``OperatorEvent.stamp``) are sim time [s],
like every other message of the log. Sector numbers are indices into the
planner's current sector list (the scenario's until a ``set_region``).

Weights are plain floats on the wire, not bounded ones: the planner, not the
decoder, rejects a negative or non-summing weight, with a reason the operator
can read.
"""

from __future__ import annotations

from typing import Annotated, Literal

import msgspec

from patrol.wire.messages import Mode, Point, Stamp, UavId

OperatorName = Annotated[
    str, msgspec.Meta(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.@-]+$")
]
WallStamp = Annotated[float, msgspec.Meta(ge=0.0, le=1.0e11)]  # [s] since the Unix epoch
SectorIndex = Annotated[int, msgspec.Meta(ge=0, le=1_000_000)]
MAX_SECTORS = 10_000  # a 100 x 100 grid
Weights = Annotated[list[float], msgspec.Meta(max_length=MAX_SECTORS)]
Reason = Annotated[str, msgspec.Meta(max_length=2000)]

DEFAULT_OPERATOR = "operator"


class _Request(msgspec.Struct, frozen=True, kw_only=True, tag_field="op"):
    operator: OperatorName
    stamp: WallStamp


class SetWeights(_Request, frozen=True, kw_only=True, tag="set_weights"):
    """New sector weights, one per sector of the current list (excluded ones 0), sum 1 (eq 8)."""

    weights: Weights


class Exclude(_Request, frozen=True, kw_only=True, tag="exclude"):
    """Stop visiting a sector; its weight is spread over the other visitable sectors (eq 5)."""

    sector: SectorIndex


class Include(_Request, frozen=True, kw_only=True, tag="include"):
    """Visit an excluded sector again; it comes back with weight 0 (as if just visited, eq 6)."""

    sector: SectorIndex


class SetRegion(_Request, frozen=True, kw_only=True, tag="set_region"):
    """Replace the sector list [m]; weights 1/N (eq 4) unless given; exclusions are cleared."""

    sectors: Annotated[list[Point], msgspec.Meta(min_length=1, max_length=MAX_SECTORS)]
    weights: Weights | None = None


class Pause(_Request, frozen=True, kw_only=True, tag="pause"):
    """Hold one UAV in place (Target mode hold at its last known position)."""

    uav: UavId


class Resume(_Request, frozen=True, kw_only=True, tag="resume"):
    """Let a paused or homed UAV patrol again: it gets a new sector at once."""

    uav: UavId


class Home(_Request, frozen=True, kw_only=True, tag="home"):
    """Send one UAV to its start position, then hold it there."""

    uav: UavId


class Remove(_Request, frozen=True, kw_only=True, tag="remove"):
    """A silent UAV (no pose from its onboard) is known to be gone (landed, carried away):
    its sector is freed and every onboard stops treating it as an obstacle (``Removed``)."""

    uav: UavId


class GetStatus(_Request, frozen=True, kw_only=True, tag="status"):
    """Ask for the planner's state; changes nothing."""


Request = SetWeights | Exclude | Include | SetRegion | Pause | Resume | Home | Remove | GetStatus

UavMode = Literal["patrol", "paused", "homing", "home", "scripted", "holding", "silent"]


class UavState(msgspec.Struct, frozen=True, kw_only=True):
    """One UAV as the planner sees it."""

    uav: UavId
    # operator-level state: patrol | paused | homing | home | scripted | holding | silent (its
    # onboard is not heard: sector and position reserved until it is, or it lands or is removed)
    mode: UavMode
    sector: int | None = None  # the sector it is assigned, None between sectors
    waypoint: Point | None = None  # [m] where the planner sends it
    target_mode: Mode | None = None  # the mode of the last Target sent (transit/yield/hold)
    role: Literal["leader", "follower"] | None = None  # in an active deconfliction
    position: Point | None = None  # [m] last known, None before its first pose
    visits: int = 0  # waypoints reached


class PlannerState(msgspec.Struct, frozen=True, kw_only=True):
    """The planner's patrol state after a request (every reply carries it)."""

    stamp: Stamp  # sim time [s]
    sectors: list[Point]  # [m] the current sector list; sector numbers index it
    weights: list[float]  # one per sector; excluded ones are 0, the visitable sum to 1
    excluded: list[int] = []
    uavs: list[UavState] = []  # every UAV the planner knows (alive on the bus), by id


class OperatorReply(msgspec.Struct, frozen=True, kw_only=True):
    """The planner's answer to one request."""

    stamp: Stamp  # sim time [s] at which the planner handled it
    op: str  # the request's tag ("?" for an undecodable request)
    accepted: bool
    reason: Reason  # one line: why rejected, or what was done
    state: PlannerState | None = None


class OperatorEvent(msgspec.Struct, frozen=True, kw_only=True):
    """Log record on ``patrol/operator/log``: one request and its outcome."""

    stamp: Stamp  # when: planner sim time [s] (the log time)
    operator: str  # the request's operator name ("" if undecodable)
    querier: str | None = None  # Zenoh session id (zid, hex) of the querier, if Zenoh gave it
    wall: WallStamp | None = None  # planner wall-clock time [s since epoch] at handling
    request: Request | None = None  # None when the payload did not decode
    raw: Reason = ""  # the start of an undecodable payload
    reply: OperatorReply


_REQUEST_DECODER: msgspec.json.Decoder[Request] = msgspec.json.Decoder(Request)
_REPLY_DECODER = msgspec.json.Decoder(OperatorReply)


class RequestError(ValueError):
    """A request payload that does not decode; str() is one line."""


def decode_request(payload: bytes) -> Request:
    try:
        return _REQUEST_DECODER.decode(payload)
    except msgspec.ValidationError as exc:
        raise RequestError(f"invalid request: {exc}") from None
    except msgspec.DecodeError as exc:
        raise RequestError(f"malformed request: {exc}") from None


def decode_reply(payload: bytes) -> OperatorReply:
    try:
        return _REPLY_DECODER.decode(payload)
    except (msgspec.ValidationError, msgspec.DecodeError) as exc:
        raise RequestError(f"invalid reply: {exc}") from None


def op_of(request: Request) -> str:
    return str(type(request).__struct_config__.tag)
