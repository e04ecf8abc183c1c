"""Encoding and decoding at the edge: one JSON encoder, one decoder per message type.

``decode`` checks the payload against the type its key carries (patrol.wire.keys)
and that a message's uav field matches its key; every failure is a one-line
DecodeError naming the key.

Every type has a largest payload (``max_payload``): a few times the largest message a
process sends, with its lists at their bounds. A peer cannot make anyone decode, queue or
record more (a status with a 10 MB reason is refused before it is decoded), which bounds
every string field of the wire without a bound in each schema.
"""

from __future__ import annotations

from typing import Any

import msgspec

from patrol.wire.keys import type_of_key, uav_of_key
from patrol.wire.messages import Assignment
from patrol.wire.operator import OperatorEvent

_ENCODER = msgspec.json.Encoder()
_DECODERS: dict[type[Any], msgspec.json.Decoder[Any]] = {}
# [bytes] the largest payload of a type (module docstring): an assignment's three weight
# lists of SECTORS_MAX weights, an operator event's region and state of as many sectors;
# every other message a few hundred bytes
PAYLOAD_MAX: dict[type[Any], int] = {Assignment: 1 << 20, OperatorEvent: 4 << 20}
PAYLOAD_SMALL = 4096


def max_payload(kind: type[Any]) -> int:
    """[bytes] the largest payload a message of `kind` may have."""
    return PAYLOAD_MAX.get(kind, PAYLOAD_SMALL)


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
    if len(payload) > max_payload(kind):
        raise DecodeError(
            f"{key}: a payload of {len(payload)} bytes, more than a {kind.__name__} may have "
            f"({max_payload(kind)})"
        )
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
