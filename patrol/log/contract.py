"""Checks that a log honours the log contract; the same checks for in-process and distributed runs.

``check(path)`` returns a list of one-line problems (empty when the log is good):
the ``patrol.scenario`` metadata and its required keys, json messages with
jsonschema schemas whose root is an object (what Foxglove needs), the
per-vehicle pose/status/target channels and the planner's assignment channel,
every message decoding into its wire type, every message on a UAV's channel naming
that UAV (a channel ``patrol/uav/uav1/pose`` that carries another vehicle's poses hides
that vehicle from every figure), and the patrol invariant (the weights of every
assignment sum to 1 within 1e-9, eq 14). A log that is damaged or cut is a LogError
(patrol.log.reader), as for every reader.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from patrol import wire
from patrol.log import reader
from patrol.wire import Assignment

SCENARIO_KEYS = ("r_a", "r_s", "d_collision", "sectors", "weights", "seed", "vehicles")


def check(path: str | Path) -> list[str]:
    log = reader.read(path)  # raises LogError for a missing / damaged / non-patrol file
    raw = reader.verified(path)
    problems = _scenario(log.scenario_json)
    problems += _channels(raw)
    topics = {ch.topic for ch in raw.channels.values()}
    for uav in log.scenario.vehicle_ids():
        for key in (wire.pose_key(uav), wire.status_key(uav), wire.target_key(uav)):
            if key not in topics:
                problems.append(f"no channel {key}")
    if wire.ASSIGNMENT_KEY not in topics:
        problems.append(f"no channel {wire.ASSIGNMENT_KEY}")
    if log.bad:
        problems.append(f"{log.bad} messages do not decode into their wire types")
    problems += mismatched_uavs(log)
    for rec in log.records:
        if isinstance(rec.msg, Assignment):
            total = math.fsum(rec.msg.weights_after)
            if abs(total - 1.0) > 1e-9:
                problems.append(f"assignment at {rec.log_time:.3f} s: weights sum to {total!r}")
                break
    return problems


def _scenario(scenario_json: bytes) -> list[str]:
    try:
        doc = json.loads(scenario_json)
    except ValueError as exc:
        return [f"patrol.scenario metadata is not JSON: {exc}"]
    if not isinstance(doc, dict):
        return ["patrol.scenario metadata is not a JSON object"]
    return [f"patrol.scenario metadata lacks {key!r}" for key in SCENARIO_KEYS if key not in doc]


def _channels(raw: reader.Raw) -> list[str]:
    """The encodings and schemas of the contract's channels."""
    problems: list[str] = []
    for ch in raw.channels.values():
        kind = wire.type_of_key(ch.topic)
        if kind is None:
            continue  # extra channels (scene, liveliness) are welcome
        if ch.message_encoding != "json":
            problems.append(f"{ch.topic}: message encoding {ch.message_encoding!r}, not json")
        schema = raw.schemas.get(ch.schema_id)
        if schema is None:
            problems.append(f"{ch.topic}: no schema")
            continue
        if schema.encoding != "jsonschema":
            problems.append(f"{ch.topic}: schema encoding {schema.encoding!r}, not jsonschema")
            continue
        try:
            root = json.loads(schema.data)
        except ValueError as exc:
            problems.append(f"{ch.topic}: schema {schema.name!r} is not JSON: {exc}")
            continue
        if not isinstance(root, dict) or root.get("type") != "object":
            problems.append(f"{ch.topic}: schema root is not an object")
    return problems


def mismatched_uavs(log: reader.Log) -> list[str]:
    """One line per UAV channel that carries messages naming another UAV (how many, whose)."""
    wrong: dict[str, dict[str, int]] = {}
    for rec in log.records:
        key_uav = wire.uav_of_key(rec.topic)
        msg_uav = getattr(rec.msg, "uav", None)
        if key_uav is not None and msg_uav != key_uav:
            counts = wrong.setdefault(rec.topic, {})
            counts[str(msg_uav)] = counts.get(str(msg_uav), 0) + 1
    return [
        f"{topic}: {sum(c.values())} messages of another UAV "
        f"({', '.join(f'{u} {n}' for u, n in sorted(c.items()))})"
        for topic, c in sorted(wrong.items())
    ]
