"""The live view's pure part: bus messages in, Foxglove channel messages out.

``LiveView.feed(key, msg)`` takes every decoded message of ``patrol/**`` in
arrival order (as the recorder writes them) and returns the channel messages
to send, each ``(topic, JSON payload, log time [ns])``:

- the message itself on its key, encoded as the log encodes it, log time =
  its sim-time stamp (the log contract, README "Log contract");
- the Foxglove 3D scene on ``foxglove/scene`` and ``foxglove/region`` from a
  patrol.log.scene.SceneBuilder fed exactly as the LogWriter feeds it (time
  advances before the message is kept), so a live update equals the log's
  update of the same time when both saw the messages in the same order;
- plot-friendly topics that the log does not have: ``foxglove/separation``
  (every pair's distance [m] once every UAV has a pose of the same stamp,
  with r_s and r_a to plot as reference lines) and ``foxglove/weights`` (the
  sector weights after each roulette draw, eqs 5-6, and after each accepted
  operator request that changed them).

No I/O, no clock: the shell (live/node.py) does Zenoh and the WebSocket.
"""

from __future__ import annotations

import functools
import json
import math
from typing import Literal, NamedTuple

import msgspec

from patrol import wire
from patrol.log.scene import REGION_TOPIC, SCENE_SCHEMA, SCENE_TOPIC, SceneBuilder
from patrol.log.scene import schema_bytes as scene_schema_bytes
from patrol.wire.operator import OperatorEvent

NS = 1_000_000_000
SEPARATION_TOPIC = "foxglove/separation"  # outside patrol/**, like the scene
WEIGHTS_TOPIC = "foxglove/weights"


class PairSeparation(msgspec.Struct, frozen=True, kw_only=True):
    a: str
    b: str
    distance: float  # [m]


class Separation(msgspec.Struct, frozen=True, kw_only=True):
    """Distances between the UAVs' poses of one stamp (what Fig 5b plots)."""

    stamp: float  # sim time [s]
    min: float  # [m] the smallest pair distance
    r_s: float  # [m] safe radius (eq 18)
    r_a: float  # [m] avoidance radius
    pairs: list[PairSeparation]  # every pair, in id order


class Weights(msgspec.Struct, frozen=True, kw_only=True):
    """The shared sector weight vector (eqs 4-8) after a change."""

    stamp: float  # sim time [s]
    weights: list[float]  # one per sector, in the scenario's sector order
    source: Literal["assignment", "operator"]
    uav: str | None = None  # the UAV that drew (assignment)
    sector: int | None = None  # the sector it drew


class Out(NamedTuple):
    topic: str
    payload: bytes  # JSON
    log_time: int  # [ns] sim time


@functools.cache
def schema_of(kind: type[msgspec.Struct]) -> bytes:
    """The jsonschema of a message type, as the log registers it."""
    return json.dumps(wire.json_schema(kind)).encode()


class Topic(NamedTuple):
    topic: str
    schema_name: str
    schema: bytes  # jsonschema


def topics(ids: list[str]) -> list[Topic]:
    """The channels a live view of a scenario with these UAV ids serves from the start."""
    out = [Topic(SCENE_TOPIC, SCENE_SCHEMA, scene_schema_bytes())]
    out.append(Topic(REGION_TOPIC, SCENE_SCHEMA, scene_schema_bytes()))
    out.append(Topic(SEPARATION_TOPIC, "Separation", schema_of(Separation)))
    out.append(Topic(WEIGHTS_TOPIC, "Weights", schema_of(Weights)))
    keys = [f(u) for u in ids for f in (wire.pose_key, wire.status_key, wire.target_key)]
    keys += [wire.ASSIGNMENT_KEY, wire.CONFLICT_KEY, wire.OPERATOR_LOG_KEY, wire.CLOCK_KEY]
    for key in keys:
        kind = wire.type_of_key(key)
        assert kind is not None
        out.append(Topic(key, kind.__name__, schema_of(kind)))
    return out


def topic_of(key: str) -> Topic | None:
    """The channel for a key first heard on the bus, or None for a key with no type."""
    kind = wire.type_of_key(key)
    if kind is None:
        return None
    return Topic(key, kind.__name__, schema_of(kind))


class LiveView:
    """Feeds the scene builder and the plot topics from the stream of bus messages."""

    def __init__(self, scenario_json: bytes, ids: list[str]) -> None:
        self.scene = SceneBuilder(scenario_json)
        self.ids = sorted(ids)
        self._poses: dict[str, wire.Pose] = {}
        self._sep_stamp = -1.0  # [s] the last stamp whose separation was sent
        self.messages = 0

    def feed(self, key: str, msg: msgspec.Struct) -> list[Out]:
        """The channel messages caused by one bus message (module docstring)."""
        self.messages += 1
        t_ns = int(float(getattr(msg, "stamp", 0.0)) * NS)  # as LogWriter.write
        out: list[Out] = []
        sc = self.scene
        if t_ns > sc.last_ns:
            due = sc.advance(t_ns)
            if due is not None:
                t, scene, region = due
                if region is not None:
                    out.append(Out(REGION_TOPIC, region, t))
                out.append(Out(SCENE_TOPIC, scene, t))
        if sc.wants(key):
            sc.latest[key] = msg
        out.append(Out(key, wire.encode(msg), t_ns))
        if isinstance(msg, wire.Pose) and key == wire.pose_key(msg.uav):
            sep = self._separation(msg)
            if sep is not None:
                out.append(Out(SEPARATION_TOPIC, wire.encode(sep), t_ns))
        elif isinstance(msg, wire.Assignment):
            w = Weights(
                stamp=msg.stamp,
                weights=list(msg.weights_after),
                source="assignment",
                uav=msg.uav,
                sector=msg.sector,
            )
            out.append(Out(WEIGHTS_TOPIC, wire.encode(w), t_ns))
        elif isinstance(msg, OperatorEvent):
            rep = msg.reply
            if rep.accepted and rep.state is not None and rep.op != "status":
                w = Weights(stamp=msg.stamp, weights=list(rep.state.weights), source="operator")
                out.append(Out(WEIGHTS_TOPIC, wire.encode(w), t_ns))
        return out

    def _separation(self, pose: wire.Pose) -> Separation | None:
        """Every pair's distance once each UAV of the scenario has a pose stamped pose.stamp."""
        self._poses[pose.uav] = pose
        if pose.stamp <= self._sep_stamp or len(self.ids) < 2:
            return None
        ps = [self._poses.get(u) for u in self.ids]
        if any(p is None or p.stamp != pose.stamp for p in ps):
            return None
        pairs = []
        for i, p in enumerate(ps):
            for q in ps[i + 1 :]:
                assert p is not None and q is not None
                pairs.append(
                    PairSeparation(a=p.uav, b=q.uav, distance=math.hypot(p.x - q.x, p.y - q.y))
                )
        self._sep_stamp = pose.stamp
        return Separation(
            stamp=pose.stamp,
            min=min(pr.distance for pr in pairs),
            r_s=self.scene.r_s,
            r_a=self.scene.r_a,
            pairs=pairs,
        )
