"""The live bridge's pure parts and its edges, without a Foxglove client.

- live.view: fed a log's messages in log order, it gives the log's own scene,
  byte for byte; separation and weights are what the poses and draws say.
- live.services: calls decode to the arguments of ``patrol op``'s requests;
  a bad call is one line naming the service and the problem.
- patrol.runtime.operator_link: the checks ``patrol op`` and the bridge share.
- python -m live: a taken port or a bad flag is one line and exit 2.
"""

from __future__ import annotations

import json
import math
import socket
import subprocess
import sys
from pathlib import Path

import msgspec
import pytest
from mcap.reader import make_reader

from live import services
from live.view import SEPARATION_TOPIC, WEIGHTS_TOPIC, LiveView, topics
from patrol import wire
from patrol.errors import UserError
from patrol.harness.inprocess import simulate
from patrol.log import reader, scene
from patrol.log.writer import LogWriter
from patrol.runtime import operator_link
from patrol.wire import scenario as scen
from patrol.wire.operator import Exclude, OperatorEvent, OperatorReply, PlannerState, SetRegion


def _log(tmp_path: Path, duration: float = 30.0) -> Path:
    sc = scen.paper()
    path = tmp_path / "run.mcap"
    with LogWriter(path, scen.to_json(sc)) as log:
        simulate(sc, duration=duration, log=log)
    return path


def test_live_scene_is_the_logs_scene(tmp_path: Path) -> None:
    path = _log(tmp_path)
    log = reader.read(path)
    sc = scen.paper()
    view = LiveView(scen.to_json(sc), sc.vehicle_ids())
    out: dict[str, list[tuple[int, bytes]]] = {}
    for r in log.records:  # log time order; the order within one time does not change a scene
        for topic, payload, t in view.feed(r.topic, r.msg):
            out.setdefault(topic, []).append((t, payload))
    with open(path, "rb") as f:
        logged: dict[str, list[tuple[int, bytes]]] = {}
        for _s, ch, m in make_reader(f).iter_messages(log_time_order=True):
            logged.setdefault(ch.topic, []).append((m.log_time, m.data))
    for topic in (scene.SCENE_TOPIC, scene.REGION_TOPIC):
        # the log's last update is written on close, when no later message moves time on
        assert out[topic] == logged[topic][: len(out[topic])]
        assert len(out[topic]) >= len(logged[topic]) - 1 >= 1
    # and every message itself, on its key, as the log has it
    for key in (wire.pose_key("uav1"), wire.ASSIGNMENT_KEY, wire.target_key("uav2")):
        assert [(t, msgspec.json.decode(p)) for t, p in out[key]] == [
            (t, msgspec.json.decode(p)) for t, p in logged[key]
        ]


def test_separation_and_weights_topics(tmp_path: Path) -> None:
    log = reader.read(_log(tmp_path, 20.0))
    sc = scen.paper()
    view = LiveView(scen.to_json(sc), sc.vehicle_ids())
    seps, weights = [], []
    for r in log.records:
        for topic, payload, _t in view.feed(r.topic, r.msg):
            if topic == SEPARATION_TOPIC:
                seps.append(json.loads(payload))
            elif topic == WEIGHTS_TOPIC:
                weights.append(json.loads(payload))
    poses: dict[tuple[str, float], wire.Pose] = {
        (r.msg.uav, r.msg.stamp): r.msg  # type: ignore[attr-defined]
        for r in log.records
        if r.topic.endswith("/pose")
    }
    stamps = sorted({s for _u, s in poses})
    assert [d["stamp"] for d in seps] == stamps  # one per tick with both poses
    for d in seps:
        a, b = poses["uav1", d["stamp"]], poses["uav2", d["stamp"]]
        assert d["pairs"] == [
            {"a": "uav1", "b": "uav2", "distance": math.hypot(a.x - b.x, a.y - b.y)}
        ]
        assert d["min"] == d["pairs"][0]["distance"]
        assert (d["r_s"], d["r_a"]) == (sc.r_s, sc.r_a)
    draws = [r.msg for r in log.records if r.topic == wire.ASSIGNMENT_KEY]
    assert len(weights) == len(draws) > 0
    for w, a in zip(weights, draws, strict=True):
        assert w["weights"] == a.weights_after and w["sector"] == a.sector  # type: ignore[attr-defined]
        assert math.isclose(sum(w["weights"]), 1.0)


def test_operator_changes_are_plotted_but_status_is_not() -> None:
    sc = scen.paper()
    view = LiveView(scen.to_json(sc), sc.vehicle_ids())
    n = len(sc.sectors())
    state = PlannerState(stamp=3.0, sectors=sc.sectors(), weights=[1.0 / n] * n)
    req = Exclude(sector=1, operator="me", stamp=1.0)

    def event(op: str, accepted: bool) -> OperatorEvent:
        rep = OperatorReply(stamp=3.0, op=op, accepted=accepted, reason="r", state=state)
        return OperatorEvent(stamp=3.0, operator="me", request=req, reply=rep)

    def plotted(ev: OperatorEvent) -> list[str]:
        return [o.topic for o in view.feed(wire.OPERATOR_LOG_KEY, ev) if o.topic == WEIGHTS_TOPIC]

    assert plotted(event("exclude", True)) == [WEIGHTS_TOPIC]
    assert plotted(event("exclude", False)) == []
    assert plotted(event("status", True)) == []


def test_topics_have_object_root_json_schemas() -> None:
    ts = topics(["uav1", "uav2"])
    names = [t.topic for t in ts]
    assert len(names) == len(set(names))
    assert {scene.SCENE_TOPIC, scene.REGION_TOPIC, SEPARATION_TOPIC, WEIGHTS_TOPIC} <= set(names)
    assert wire.pose_key("uav2") in names and wire.CONFLICT_KEY in names
    for t in ts:
        doc = json.loads(t.schema)
        assert doc["type"] == "object" and t.schema_name, t.topic


# --- services ----------------------------------------------------------------------


def test_service_calls_decode_to_patrol_op_arguments() -> None:
    assert services.decode_call("exclude", b'{"sector": 3}') == {"sector": 3}
    assert services.decode_call("status", b"") == {}
    assert services.decode_call("status", b" {} ") == {}
    assert services.decode_call("pause", b'{"uav": "uav1"}') == {"uav": "uav1"}
    assert services.decode_call("region", b'{"sectors": [[1, 2]]}') == {
        "sectors": [(1.0, 2.0)],
        "weights": None,
    }
    names = [d.name for d in services.definitions()]
    assert sorted(names) == sorted(f"patrol/operator/{v}" for v in operator_link.VERBS)
    for d in services.definitions():
        assert json.loads(d.request_schema)["type"] == "object"
        assert json.loads(d.response_schema)["title"] == "OperatorReply"


@pytest.mark.parametrize(
    ("verb", "body", "words"),
    [
        ("exclude", b'{"sector": -1}', "invalid request"),
        ("exclude", b'{"sector": "a"}', "Expected `int`"),
        ("exclude", b"{}", "missing required field `sector`"),
        ("exclude", b"{nope", "malformed request"),
        ("status", b'{"x": 1}', "unknown field `x`"),
        ("pause", b'{"uav": "no spaces"}', "invalid request"),
        ("weights", b'{"weights": "x"}', "Expected `array`"),
        ("launch", b"{}", "no such service"),
    ],
)
def test_bad_service_calls_are_one_line(verb: str, body: bytes, words: str) -> None:
    with pytest.raises(services.CallError) as exc:
        services.decode_call(verb, body)
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(f"patrol/operator/{verb}") and words in msg, msg


def test_make_request_checks_what_patrol_op_checks(tmp_path: Path) -> None:
    r = operator_link.make_request("exclude", "alice", sector=2, stamp=5.0)
    assert r == Exclude(sector=2, operator="alice", stamp=5.0)
    with pytest.raises(UserError, match=r"weights\[1\]: nan is not a finite number"):
        operator_link.make_request("weights", "alice", weights=[0.5, float("nan")])
    with pytest.raises(UserError, match="--operator"):
        operator_link.make_request("status", "not a name")
    with pytest.raises(UserError, match="unknown operator request"):
        operator_link.make_request("launch", "alice")
    region = tmp_path / "r.toml"
    region.write_text("[region]\nwaypoints = [[1.0, 1.0], [2.0, 2.0]]\n")
    r = operator_link.make_request("region", "alice", region_file=region, stamp=1.0)
    assert isinstance(r, SetRegion) and r.sectors == [(1.0, 1.0), (2.0, 2.0)]
    r = operator_link.make_request("region", "alice", sectors=[(1.0, 1.0)], stamp=1.0)
    assert isinstance(r, SetRegion) and r.weights is None
    with pytest.raises(UserError, match="finite point"):
        operator_link.make_request("region", "alice", sectors=[(1.0, math.inf)])


# --- the process's edges -----------------------------------------------------------------


def _live(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "live", *args],
        capture_output=True,
        text=True,
        timeout=60,
        stdin=subprocess.DEVNULL,
    )


def test_live_refuses_a_taken_port_in_one_line() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        hub = socket.socket()
        hub.bind(("127.0.0.1", 0))
        hub_port = hub.getsockname()[1]
        hub.close()
        r = _live("--port", str(port), "--listen", f"tcp/127.0.0.1:{hub_port}")
    assert r.returncode == 2, r.stderr
    assert f"cannot serve on 127.0.0.1:{port}" in r.stderr
    assert "Traceback" not in r.stderr


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--port", "70000"], "--port: 70000 is not in 0..65535"),
        (["--timeout", "0"], "--timeout: 0.0 is not a finite number > 0"),
        (["--timeout", "inf"], "--timeout: inf is not a finite number > 0"),
        (["--operator", "a b"], "--operator: 'a b' is not"),
        (["--scenario", "nope.toml"], "nope.toml"),
    ],
)
def test_live_bad_flags_are_one_line(args: list[str], words: str) -> None:
    r = _live(*args)
    assert r.returncode == 2 and words in r.stderr and "Traceback" not in r.stderr, r.stderr


# --- the layout file -------------------------------------------------------------------


def _layout_paths(node: object) -> list[str]:
    """Every message path, topic and service name a layout's panels name."""
    out: list[str] = []
    if isinstance(node, dict):
        for k, v in node.items():
            if k in ("value", "topicPath", "serviceName") and isinstance(v, str):
                out.append(v)
            elif k == "topics" and isinstance(v, dict):
                out += list(v)
            else:
                out += _layout_paths(v)
    elif isinstance(node, list):
        for v in node:
            out += _layout_paths(v)
    return out


def test_layout_file_is_current_and_names_what_is_served(tmp_path: Path) -> None:
    from live import layout

    root = Path(__file__).resolve().parent.parent
    committed = (root / "docs" / "foxglove-layout.json").read_text()
    assert committed == layout.for_scenario("paper"), (
        "docs/foxglove-layout.json is stale: .venv/bin/python -m live.layout > "
        "docs/foxglove-layout.json"
    )
    doc = json.loads(committed)
    assert doc["version"] == 1
    names = _layout_paths(doc["content"])
    served = {t.topic for t in topics(["uav1", "uav2"])}
    calls = {d.name for d in services.definitions()}
    path = _log(tmp_path, 20.0)
    with open(path, "rb") as f:
        in_log = {ch.topic for ch in make_reader(f).get_summary().channels.values()}  # type: ignore[union-attr]
    panels = json.dumps(doc)
    assert '"panelType": "ThreeDee"' in panels and '"panelType": "ServiceCall"' in panels
    for name in names:
        topic = name.split(".", 1)[0]
        assert topic in served or name in calls, name
        # separation is a live topic; the operator log is in a log once an operator spoke
        if topic in served and topic not in (SEPARATION_TOPIC, wire.OPERATOR_LOG_KEY):
            assert topic in in_log, f"{topic}: the layout shows it, a recorded log lacks it"
    assert {scene.SCENE_TOPIC, scene.REGION_TOPIC, SEPARATION_TOPIC} <= {
        n.split(".", 1)[0] for n in names
    }
    assert {"patrol/operator/exclude", "patrol/operator/include"} <= set(names)
