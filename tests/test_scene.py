"""The Foxglove scene channel that LogWriter adds: schema, rate, content, and that every
channel of a log is what Foxglove opens without conversion (json + jsonschema object root)."""

from __future__ import annotations

import itertools
import json
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

from patrol import wire
from patrol.harness.inprocess import simulate
from patrol.log import scene
from patrol.log.writer import LogWriter
from patrol.wire import scenario as scen


def _validate(value: Any, schema: dict[str, Any], where: str = "$") -> None:
    """A small JSON-schema check (type, properties, required, items, enum): enough for ours."""
    kind = schema.get("type")
    checks = {
        "object": lambda v: isinstance(v, dict),
        "array": lambda v: isinstance(v, list),
        "number": lambda v: isinstance(v, int | float) and not isinstance(v, bool),
        "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
        "string": lambda v: isinstance(v, str),
        "boolean": lambda v: isinstance(v, bool),
    }
    if kind is not None:
        assert checks[kind](value), f"{where}: {value!r} is not {kind}"
    if "enum" in schema:
        assert value in schema["enum"], where
    if "minimum" in schema:
        assert value >= schema["minimum"], where
    if kind == "object":
        for req in schema.get("required", []):
            assert req in value, f"{where}: missing {req}"
        for name, sub in schema.get("properties", {}).items():
            if name in value:
                _validate(value[name], sub, f"{where}.{name}")
    if kind == "array" and "items" in schema:
        for i, item in enumerate(value):
            _validate(item, schema["items"], f"{where}[{i}]")


def _run(tmp_path: Path, duration: float, scene_on: bool = True) -> Path:
    sc = scen.paper()
    path = tmp_path / "run.mcap"
    with LogWriter(path, scen.to_json(sc), scene=scene_on) as log:
        simulate(sc, duration=duration, log=log)
    return path


def test_scene_channels_schema_rate_and_content(tmp_path: Path) -> None:
    path = _run(tmp_path, 25.0)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        chans = {c.topic: c for c in summary.channels.values()}
        schema = None
        for topic in (scene.SCENE_TOPIC, scene.REGION_TOPIC):
            ch = chans[topic]
            sch = summary.schemas[ch.schema_id]
            assert (ch.message_encoding, sch.encoding, sch.name) == (
                "json",
                "jsonschema",
                "foxglove.SceneUpdate",
            )
            schema = json.loads(sch.data)
            assert schema["type"] == "object"
        assert schema is not None
        poses: dict[int, dict[str, wire.Pose]] = {}
        updates, regions = [], []
        for _s, c, m in reader.iter_messages():
            if c.topic == scene.SCENE_TOPIC:
                updates.append((m.log_time, json.loads(m.data)))
            elif c.topic == scene.REGION_TOPIC:
                regions.append((m.log_time, json.loads(m.data)))
            elif c.topic.endswith("/pose"):
                p = wire.decode(c.topic, m.data)
                assert isinstance(p, wire.Pose)
                poses.setdefault(m.log_time, {})[p.uav] = p
    # 2 Hz of sim time: one update per 0.5 s (the last one needs a later message)
    assert 48 <= len(updates) <= 50
    times = [t for t, _ in updates]
    assert all(b - a == 500_000_000 for a, b in itertools.pairwise(times))
    for t, doc in updates:
        _validate(doc, schema)
        ids = [e["id"] for e in doc["entities"]]
        assert ids == ["uav/uav1", "uav/uav2"]
        for e in doc["entities"]:
            assert e["frame_id"] == scene.SCENE_FRAME
            assert e["timestamp"]["sec"] * 10**9 + e["timestamp"]["nsec"] == t
            p = poses[t][e["id"].split("/")[1]]
            pos = e["spheres"][0]["pose"]["position"]
            # ENU display frame: X east = NED y, Y north = NED x
            assert abs(pos["x"] - p.y) < 1e-4 and abs(pos["y"] - p.x) < 1e-4
            radii = sorted(c["size"]["x"] / 2 for c in e["cylinders"][:2])
            assert radii == [0.5, 1.0]  # r_s and r_a of the paper scenario
    # the static region: with the first update, then every 10 s of sim time, so a player
    # that shows the latest message of each topic after a seek has the whole picture
    assert [t for t, _ in regions] == [times[0], times[20], times[40]]
    for t, doc in regions:
        _validate(doc, schema)
        (region,) = doc["entities"]
        assert region["id"] == "region" and region["frame_id"] == scene.SCENE_FRAME
        assert region["timestamp"]["sec"] * 10**9 + region["timestamp"]["nsec"] == t
        assert len(region["cylinders"]) == 8 and len(region["cubes"]) == 1  # sectors, base
        assert [x["text"] for x in region["texts"]] == [f"sector {k}" for k in range(8)]


def test_every_channel_opens_in_foxglove_without_conversion(tmp_path: Path) -> None:
    path = _run(tmp_path, 5.0)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    for ch in summary.channels.values():
        sch = summary.schemas[ch.schema_id]
        assert ch.message_encoding == "json" and sch.encoding == "jsonschema", ch.topic
        assert json.loads(sch.data)["type"] == "object", ch.topic


def test_scene_can_be_switched_off(tmp_path: Path) -> None:
    path = _run(tmp_path, 5.0, scene_on=False)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    topics = {c.topic for c in summary.channels.values()}
    assert scene.SCENE_TOPIC not in topics and scene.REGION_TOPIC not in topics
