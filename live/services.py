"""Operator requests as Foxglove services: the calls' types and their decoding (pure).

One service per ``patrol op`` verb, named ``patrol/operator/{verb}``; the
request is a small JSON object (its schema is advertised, so Foxglove's
Service Call panel shows what to type), the response the planner's
``OperatorReply`` (patrol.wire.operator), exactly what ``patrol op --json``
prints. The bridge (live/node.py) turns a decoded call into the same request
``patrol op`` sends (patrol.runtime.operator_link.make_request), with the
bridge's operator name: a Foxglove client does not choose who it is.

service (``patrol/operator/...``), request body, and the ``patrol op`` it equals:

- ``exclude`` / ``include``: ``{"sector": 3}`` (``patrol op exclude 3``)
- ``weights``: ``{"weights": [0.125, ...]}`` (``patrol op weights ...``)
- ``region``: ``{"sectors": [[x, y], ...], "weights": [...]}`` (``patrol op region FILE``)
- ``pause`` / ``resume`` / ``home`` / ``remove``: ``{"uav": "uav1"}`` (``patrol op pause uav1``)
- ``status``: ``{}`` or empty (``patrol op status``)
"""

from __future__ import annotations

import json
from typing import Any, NamedTuple

import msgspec

from patrol.wire.messages import Point, UavId
from patrol.wire.operator import OperatorReply, SectorIndex, Weights

PREFIX = "patrol/operator/"


class SectorCall(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    sector: SectorIndex  # index into the planner's current sector list


class WeightsCall(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    weights: Weights  # one per sector, sum 1 (eq 8)


class RegionCall(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    sectors: list[Point]  # [m] the new sector waypoints
    weights: Weights | None = None  # default 1/N (eq 4)


class UavCall(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    uav: UavId


class StatusCall(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    pass


# verb -> the request body type
CALLS: dict[str, type[msgspec.Struct]] = {
    "exclude": SectorCall,
    "include": SectorCall,
    "weights": WeightsCall,
    "region": RegionCall,
    "pause": UavCall,
    "resume": UavCall,
    "home": UavCall,
    "remove": UavCall,
    "status": StatusCall,
}
_DECODERS = {verb: msgspec.json.Decoder(kind) for verb, kind in CALLS.items()}


class CallError(ValueError):
    """A service call that does not decode; str() is one line naming the service."""


class ServiceDef(NamedTuple):
    name: str  # the Foxglove service name
    verb: str  # the patrol op verb
    type_name: str  # the service type Foxglove shows
    request_schema: bytes  # jsonschema of the request body
    response_schema: bytes  # jsonschema of OperatorReply


def _schema(kind: type[msgspec.Struct]) -> bytes:
    """A self-contained JSON schema with an object root (as patrol.wire.json_schema)."""
    from patrol import wire

    return json.dumps(wire.json_schema(kind)).encode()


def definitions() -> list[ServiceDef]:
    reply = _schema(OperatorReply)
    return [
        ServiceDef(PREFIX + verb, verb, f"patrol.operator.{verb}", _schema(kind), reply)
        for verb, kind in CALLS.items()
    ]


def decode_call(verb: str, payload: bytes) -> dict[str, Any]:
    """The keyword arguments of operator_link.make_request for one call's JSON body.

    An empty body is ``{}``. Raises CallError (one line) for a body that is not
    JSON, has an unknown or missing field, or a value of the wrong type.
    """
    name = PREFIX + verb
    dec = _DECODERS.get(verb)
    if dec is None:
        raise CallError(f"{name}: no such service")
    try:
        call = dec.decode(payload.strip() or b"{}")
    except msgspec.ValidationError as exc:
        raise CallError(f"{name}: invalid request: {exc}") from None
    except msgspec.DecodeError as exc:
        raise CallError(f"{name}: malformed request: {exc}") from None
    if isinstance(call, SectorCall):
        return {"sector": call.sector}
    if isinstance(call, WeightsCall):
        return {"weights": list(call.weights)}
    if isinstance(call, RegionCall):
        return {
            "sectors": list(call.sectors),
            "weights": None if call.weights is None else list(call.weights),
        }
    if isinstance(call, UavCall):
        return {"uav": call.uav}
    return {}
