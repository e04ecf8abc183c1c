"""The Foxglove scene channel that LogWriter adds: schema, rate, content, and that every
channel of a log is what Foxglove opens without conversion (json + jsonschema object root)."""

from __future__ import annotations

import itertools
import json
import math
from pathlib import Path
from typing import Any

from hypothesis import given, settings
from hypothesis import strategies as st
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


# --- the UAV entity's template against the readable dicts it stands for --------------


def readable_uav_entity(
    b: scene.SceneBuilder, t_ns: int, p: wire.Pose, s: wire.Status | None, tg: wire.Target | None
) -> dict[str, Any]:
    """The UAV entity as plain dicts: what SceneBuilder._uav_entity's template must encode."""
    mode = s.mode if s is not None else (tg.mode if tg is not None else "hold")
    r, g, bl, _a = scene.MODE_COLOURS.get(mode) or scene.MODE_COLOURS["hold"]
    col, half = {"r": r, "g": g, "b": bl, "a": 1.0}, {"r": r, "g": g, "b": bl, "a": 0.5}
    yaw = math.pi / 2.0 - p.heading

    def disc(radius: float, rgba: dict[str, float]) -> dict[str, Any]:
        size = {"x": 2.0 * radius, "y": 2.0 * radius, "z": 0.01}
        return {"pose": scene._pose(p.x, p.y, 0.005), "size": size, "bottom_scale": 1.0,
                "top_scale": 1.0, "color": rgba}  # fmt: skip

    cylinders = [
        disc(b.r_a, {"r": 1.0, "g": 0.65, "b": 0.1, "a": 0.15}),
        disc(b.r_s, {"r": 0.9, "g": 0.1, "b": 0.1, "a": 0.35}),
    ]
    if tg is not None and tg.mode != "yield":
        cylinders.append({"pose": scene._pose(tg.target[0], tg.target[1], 0.03),
                          "size": {"x": 0.3, "y": 0.3, "z": 0.04}, "bottom_scale": 1.0,
                          "top_scale": 1.0, "color": half})  # fmt: skip
    track = s.target if s is not None and s.target is not None else None
    if track is None and tg is not None:
        track = tg.target
    lines = []
    if track is not None:
        pts = [scene._enu(p.x, p.y, 0.1), scene._enu(track[0], track[1], 0.1)]
        lines.append({"type": 0, "pose": scene._pose(0.0, 0.0), "thickness": 0.02,
                      "scale_invariant": False, "points": pts, "color": half, "colors": [],
                      "indices": []})  # fmt: skip
    label = f"{p.uav} {mode}"
    if tg is not None and tg.sector is not None:
        label += f" -> sector {tg.sector}"
    q = {"x": 0.0, "y": 0.0, "z": round(math.sin(yaw / 2.0), 6), "w": round(math.cos(yaw / 2.0), 6)}
    arrow = {"pose": {"position": scene._enu(p.x, p.y, 0.1), "orientation": q},
             "shaft_length": 0.25, "shaft_diameter": 0.04, "head_length": 0.1,
             "head_diameter": 0.1, "color": col}  # fmt: skip
    airframe = {"pose": scene._pose(p.x, p.y, 0.1),
                "size": {"x": b.d_collision, "y": b.d_collision, "z": 0.1},
                "color": col}  # fmt: skip
    return scene._entity(f"uav/{p.uav}", t_ns, arrows=[arrow], spheres=[airframe],
                         cylinders=cylinders, lines=lines,
                         texts=[scene._text(p.x, p.y, 0.4, label)])  # fmt: skip


coord = st.floats(min_value=-100.0, max_value=100.0)
maybe_point = st.one_of(st.none(), st.tuples(coord, coord))
mode = st.sampled_from(wire.MODES)


@given(
    pose=st.builds(wire.Pose, stamp=st.just(1.0), uav=st.sampled_from(["uav1", "a-b_7"]),
                   x=coord, y=coord, heading=st.floats(-7.0, 7.0), speed=st.just(0.5)),
    status=st.one_of(st.none(), st.builds(wire.Status, stamp=st.just(1.0), uav=st.just("u"),
                                          mode=mode, target=maybe_point)),
    target=st.one_of(st.none(), st.builds(wire.Target, stamp=st.just(1.0), uav=st.just("u"),
                                          target=st.tuples(coord, coord), mode=mode,
                                          sector=st.one_of(st.none(), st.integers(0, 99)))),
    t_ns=st.integers(0, 10**15),
)  # fmt: skip
@settings(max_examples=300)
def test_uav_entity_template_is_the_readable_json(
    pose: wire.Pose, status: wire.Status | None, target: wire.Target | None, t_ns: int
) -> None:
    b = scene.SceneBuilder(scen.to_json(scen.load("paper")))
    fast = b._uav_entity(scene._timestamp(t_ns), pose, status, target)
    assert json.loads(fast) == readable_uav_entity(b, t_ns, pose, status, target)
