"""Checks that a log honours the log contract; the same checks for in-process and distributed runs.

``check(path)`` returns a list of one-line problems (empty when the log is good):
the ``patrol.scenario`` metadata and its required keys, json messages with
jsonschema schemas whose root is an object (what Foxglove needs), the
per-vehicle pose/status/target channels and the planner's assignment channel,
every message decoding into its wire type, and the patrol invariant (the
weights of every assignment sum to 1 within 1e-9, eq 14).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from mcap.reader import make_reader

from patrol import wire
from patrol.log import reader
from patrol.wire import Assignment

SCENARIO_KEYS = ("r_a", "r_s", "d_collision", "sectors", "weights", "seed", "vehicles")


def check(path: str | Path) -> list[str]:
    problems: list[str] = []
    log = reader.read(path)  # raises LogError for a missing / non-MCAP / non-patrol file
    doc = json.loads(log.scenario_json)
    for key in SCENARIO_KEYS:
        if key not in doc:
            problems.append(f"patrol.scenario metadata lacks {key!r}")
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    if summary is None:
        return [*problems, "no summary section (file not finalised?)"]
    topics = set()
    for ch in summary.channels.values():
        topics.add(ch.topic)
        kind = wire.type_of_key(ch.topic)
        if kind is None:
            continue  # extra channels (scene, liveliness) are welcome
        if ch.message_encoding != "json":
            problems.append(f"{ch.topic}: message encoding {ch.message_encoding!r}, not json")
        schema = summary.schemas.get(ch.schema_id)
        if schema is None:
            problems.append(f"{ch.topic}: no schema")
            continue
        if schema.encoding != "jsonschema":
            problems.append(f"{ch.topic}: schema encoding {schema.encoding!r}, not jsonschema")
        elif json.loads(schema.data).get("type") != "object":
            problems.append(f"{ch.topic}: schema root is not an object")
    for uav in log.scenario.vehicle_ids():
        for key in (wire.pose_key(uav), wire.status_key(uav), wire.target_key(uav)):
            if key not in topics:
                problems.append(f"no channel {key}")
    if wire.ASSIGNMENT_KEY not in topics:
        problems.append(f"no channel {wire.ASSIGNMENT_KEY}")
    if log.bad:
        problems.append(f"{log.bad} messages do not decode into their wire types")
    for rec in log.records:
        if isinstance(rec.msg, Assignment):
            total = math.fsum(rec.msg.weights_after)
            if abs(total - 1.0) > 1e-9:
                problems.append(f"assignment at {rec.log_time:.3f} s: weights sum to {total!r}")
                break
    return problems
