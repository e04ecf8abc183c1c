"""The live bridge: a Foxglove protocol client against a running ``patrol up --foxglove``.

The client (tests/foxglove_client.py, written from the protocol spec) checks
what a Foxglove app gets: the scene and a pose channel whose messages match
the recorder's log of the same run, and the operator services, whose
``exclude`` changes what the planner assigns.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import msgspec
from mcap.reader import make_reader

from patrol import wire
from patrol.log import reader
from patrol.runtime import operator_link
from patrol.wire.operator import OperatorReply
from tests import procs
from tests.foxglove_client import SUBPROTOCOL, FoxgloveClient

SCENE = "foxglove/scene"
POSE = wire.pose_key("uav1")
EXCLUDED = 6  # a sector of the paper scenario


def _log_topic(path: Path, topic: str) -> list[tuple[int, bytes]]:
    with open(path, "rb") as f:
        return [
            (m.log_time, m.data)
            for _s, _c, m in make_reader(f).iter_messages(topics=[topic], log_time_order=True)
        ]


def test_patrol_up_foxglove_serves_the_log_and_the_operator(tmp_path: Path) -> None:
    hub, port = procs.free_port(), procs.free_port()
    log = tmp_path / "up.mcap"
    err = open(tmp_path / "up.stderr", "wb")  # noqa: SIM115 - closed below
    up = subprocess.Popen(
        [
            *(sys.executable, "-m", "patrol.cli", "up", "--duration", "80", "--speedup", "8"),
            *("--log", str(log), "--no-status", "--hub", procs.hub(hub), "--foxglove", str(port)),
        ],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=err,
    )
    client = None
    try:
        client = FoxgloveClient(f"ws://127.0.0.1:{port}")
        assert client.subprotocol == SUBPROTOCOL
        client.wait(lambda: client.server_info is not None, "serverInfo")
        assert client.server_info is not None
        assert {"services", "time"} <= set(client.server_info["capabilities"])
        for topic in (SCENE, POSE, wire.ASSIGNMENT_KEY):
            client.subscribe(topic)
        # the schemas are those of the log
        assert client.channels[POSE]["schemaEncoding"] == "jsonschema"
        assert json.loads(client.channels[POSE]["schema"]) == wire.json_schema(wire.Pose)
        assert client.channels[SCENE]["schemaName"] == "foxglove.SceneUpdate"

        # a first assignment: the patrol runs; then exclude a sector from Foxglove
        client.wait(lambda: len(client.received(wire.ASSIGNMENT_KEY)) >= 2, "assignments")
        kind, body = client.call(
            "patrol/operator/exclude", json.dumps({"sector": EXCLUDED}).encode()
        )
        assert kind == "ok", body
        reply = msgspec.json.decode(body, type=OperatorReply)
        assert reply.accepted and reply.op == "exclude"
        assert reply.state is not None and EXCLUDED in reply.state.excluded
        assert reply.state.weights[EXCLUDED] == 0.0
        # rejected and malformed calls fail with their reason, as `patrol op` prints it
        kind, msg = client.call("patrol/operator/exclude", b'{"sector": 99}')
        assert kind == "fail" and "Rejected: exclude: sector 99" in msg, msg
        kind, msg = client.call("patrol/operator/include", b'{"sectr": 1}')
        assert kind == "fail" and "unknown field `sectr`" in msg, msg
        kind, body = client.call("patrol/operator/status", b"")
        assert kind == "ok" and msgspec.json.decode(body, type=OperatorReply).accepted

        out, _err = up.communicate(timeout=procs.DEADLINE * 2)
        assert up.returncode == 0, (tmp_path / "up.stderr").read_text()
        assert b"min separation" in out  # patrol up's report
        scene_live = client.received(SCENE)
        pose_live = client.received(POSE)
        assign_live = client.received(wire.ASSIGNMENT_KEY)
    finally:
        if client is not None:
            client.close()
        if up.poll() is None:
            up.terminate()
            up.wait(30)
        err.close()

    # poses: from the first second on (a process may miss the very first messages of a run:
    # the sim starts on liveliness, a publisher may learn of a subscriber a moment later),
    # every pose the client got that the log has is the log's, unchanged. Zenoh's default
    # congestion control drops a sample rather than block a publisher, so on a loaded machine
    # the recorder or the bridge may each miss one now and then: allow 2 % either way.
    pose_log = _log_topic(log, POSE)
    assert len(pose_live) > 100
    start = max(pose_live[0][0], 10**9)
    live = {t: msgspec.json.decode(p) for t, p in pose_live if t >= start}
    logged_poses = {t: msgspec.json.decode(p) for t, p in pose_log if t >= start}
    assert len(live) == len([t for t, _ in pose_live if t >= start]), "a pose sent twice"
    common = live.keys() & logged_poses.keys()
    assert all(live[t] == logged_poses[t] for t in common)
    assert len(common) >= 0.98 * max(len(live), len(logged_poses)), (
        f"{len(live) - len(common)} poses only live, {len(logged_poses) - len(common)} only logged"
    )

    # scene: each live update shows every UAV where the log has it. Exact equality with the
    # log's update of the same time is not guaranteed: the bridge and the recorder each build
    # the scene from the bus in their own arrival order (and a process started late misses a
    # first message), so a UAV may be drawn from a pose one tick older in one than in the other.
    scene_log = dict(_log_topic(log, SCENE))
    assert len(scene_live) > 20
    logged: dict[str, list[tuple[int, tuple[float, float]]]] = {}
    for uav in ("uav1", "uav2"):
        for t, p in _log_topic(log, wire.pose_key(uav)):
            pose = msgspec.json.decode(p, type=wire.Pose)
            # the scene draws ENU (east, north) rounded to 0.1 mm
            logged.setdefault(uav, []).append((t, (round(pose.y, 4), round(pose.x, 4))))
    shown_at_logged, drawn = 0, 0
    for t, p in scene_live:
        if t < start:
            continue  # as for the poses: the very first messages of a run may be missed
        entities = {e["id"]: e for e in json.loads(p)["entities"]}
        assert set(entities) == {"uav/uav1", "uav/uav2"}, t
        for uav in ("uav1", "uav2"):
            at = entities[f"uav/{uav}"]["arrows"][0]["pose"]["position"]
            recent = [xy for k, xy in logged[uav] if t - 10**9 <= k <= t]  # the last second
            drawn += 1
            shown_at_logged += (at["x"], at["y"]) in recent
    # (a pose the recorder missed, as above, is drawn live but is not in the log)
    assert shown_at_logged >= 0.98 * drawn, f"{drawn - shown_at_logged} of {drawn} UAVs"
    same = sum(t in scene_log and json.loads(p) == json.loads(scene_log[t]) for t, p in scene_live)
    print(f"scene updates byte-equal to the log's of the same time: {same} of {len(scene_live)}")

    # the exclusion, seen live and in the log: no later draw gives that sector weight or a visit
    after = [
        msgspec.json.decode(p, type=wire.Assignment)
        for t, p in assign_live
        if t > int(reply.stamp * 1e9)
    ]
    assert len(after) >= 3
    assert all(a.sector != EXCLUDED and a.weights_after[EXCLUDED] == 0.0 for a in after)
    logged = reader.read(log)
    events = [r.msg for r in reader.iter_topic(logged, wire.OPERATOR_LOG_KEY)]
    ops = [(e.reply.op, e.reply.accepted) for e in events]  # type: ignore[attr-defined]
    assert ops == [("exclude", True), ("exclude", False), ("status", True)]
    # the requests carry the bridge's operator name (the login name, as `patrol op`'s default)
    assert {e.operator for e in events} == {operator_link.operator_name(None)}  # type: ignore[attr-defined]


def test_the_bridge_follows_its_runs_clock_and_refuses_forged_and_foreign_ticks(
    tmp_path: Path,
) -> None:
    """As the recorder does (patrol.runtime.clock): a tick stamped 1e8 s and a tick of another
    run are rejected and counted, and the server's time never jumps to them."""
    hub, port = procs.free_port(), procs.free_port()
    live = procs.Proc(
        tmp_path,
        "live",
        "live",
        *("--listen", procs.hub(hub), "--port", str(port), "--run", "r1"),
    )
    client = None
    try:
        client = FoxgloveClient(f"ws://127.0.0.1:{port}")
        with procs.bus(hub) as b:
            pub = b.session.declare_publisher(wire.CLOCK_KEY)
            t0 = time.monotonic()

            def tick(stamp: float | None = None, run: str = "r1") -> None:
                now = time.monotonic() - t0 if stamp is None else stamp
                pub.put(wire.encode(wire.Clock(stamp=now, speedup=1.0, run=run)))

            def served() -> bool:
                tick()
                return client is not None and bool(client.times)

            procs.wait_for(served, "the server's time from the real clock")
            bad = [(1.0e8, "r1", "clock stamp 1e+08 s"), (1.0, "other", "foreign clock")]
            for stamp, run, says in bad:

                def rejected(stamp: float = stamp, run: str = run, says: str = says) -> bool:
                    tick(stamp, run)
                    tick()
                    return f"dropped patrol/sim/clock: {says}" in live.stderr()

                procs.wait_for(rejected, f"the bridge to reject a tick ({says})")
            n = len(client.times)
            procs.wait_for(lambda: (tick(), len(client.times) > n + 5)[1], "more real ticks")
            pub.undeclare()
    finally:
        if client is not None:
            client.close()
        rc = live.stop()
    assert rc == 0, live.stderr()
    assert client is not None and max(client.times) < 1e3 * 1e9, max(client.times)
    assert "refusing a foreign clock: run 'other', this run is 'r1'" in live.stderr()
    assert "Traceback" not in live.stderr()
