"""The onboard's MAVLink link on the wire: a real onboard process, the test as its autopilot.

The test speaks MAVLink 2 over a real UDP socket on loopback (pymavlink, as an
autopilot's telemetry port: it sends to the onboard's ``udpin`` port), runs the
team clock on Zenoh, and decodes with pymavlink everything the onboard sends.
"""

from __future__ import annotations

import math
import os
import socket
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from onboard import mavlink_link as ml
from patrol import wire
from tests import localrouter
from tests.procs import Proc, bus, hub, wait_for

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil

START = (0.2, 0.2)  # uav1's start in the paper scenario: the EKF origin by default


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Autopilot:
    """A minimal ArduCopter telemetry port in a thread: in GUIDED, armed, hovering at 1 m."""

    conn: Any
    clock_pub: Any
    local: tuple[float, float] = (0.5, 0.5)
    heartbeats: bool = True
    clock_offset: float = 0.0  # [s] added to the team clock it publishes (a jump, a restart)
    received: list[tuple[float, Any]] = field(default_factory=list)  # (monotonic, msg)
    intervals: dict[int, float] = field(default_factory=dict)
    stop: threading.Event = field(default_factory=threading.Event)

    def run(self) -> None:
        t0 = time.monotonic()
        beat = -math.inf
        sent: dict[int, float] = {}
        while not self.stop.is_set():
            now = time.monotonic()
            if self.heartbeats and now - beat >= 0.5:
                beat = now
                self.conn.mav.heartbeat_send(4, 3, 1 | 8 | 16 | 128, 4, 4)  # heli, ArduPilot
            tick = wire.Clock(stamp=now - t0 + self.clock_offset, speedup=1.0)
            self.clock_pub.put(wire.encode(tick))
            ms = int((now - t0) * 1000)
            for msg_id, period in list(self.intervals.items()):
                if now - sent.get(msg_id, -math.inf) >= period:
                    sent[msg_id] = now
                    if msg_id == 32:
                        self.conn.mav.local_position_ned_send(ms, *self.local, -1.0, 0, 0, 0)
                    elif msg_id == 30:
                        self.conn.mav.attitude_send(ms, 0, 0, 0.3, 0, 0, 0)
            while (m := self.conn.recv_match(blocking=False)) is not None:
                self.received.append((time.monotonic(), m))
                if m.get_type() == "COMMAND_LONG":
                    if m.command == ml.MAV_CMD_SET_MESSAGE_INTERVAL:
                        self.intervals[int(m.param1)] = m.param2 / 1e6
                    self.conn.mav.command_ack_send(m.command, 0)
            time.sleep(0.005)  # the port's own pace, not a synchronisation

    def of(self, kind: str) -> list[Any]:
        return [m for _t, m in list(self.received) if m.get_type() == kind]


@pytest.fixture
def rig(tmp_path: Path) -> Iterator[tuple[Autopilot, Any, Proc]]:
    port, udp = localrouter.free_port(), free_udp_port()
    with localrouter.router(port) as router:
        onboard = Proc(
            tmp_path,
            "onboard uav1",
            "onboard",
            *("--uav", "uav1", "--scenario", "paper", "--connect", hub(port)),
            *("--link", "mavlink", "--device", f"udpin:127.0.0.1:{udp}"),
        )
        conn = mavutil.mavlink_connection(
            f"udpout:127.0.0.1:{udp}", source_system=1, source_component=1
        )
        ap = Autopilot(conn, router.declare_publisher(wire.CLOCK_KEY))
        thread = threading.Thread(target=ap.run, daemon=True)
        thread.start()
        try:
            with bus(port) as b:
                yield ap, b, onboard
        finally:
            ap.stop.set()
            thread.join(10)
            rc = onboard.stop()
            conn.close()
        assert rc == 0, onboard.stderr()


def test_wire_messages_type_masks_and_heartbeat_failsafe(
    rig: tuple[Autopilot, Any, Proc],
) -> None:
    ap, b, onboard = rig
    # companion heartbeat, and the two streams at the control rate (paper: 10 Hz)
    wait_for(lambda: ap.of("HEARTBEAT") and len(ap.intervals) == 2, "heartbeat and intervals")
    hb = ap.of("HEARTBEAT")[0]
    assert hb.type == ml.MAV_TYPE_ONBOARD_CONTROLLER
    assert hb.get_srcComponent() == ml.MAV_COMP_ID_ONBOARD_COMPUTER
    assert ap.intervals == {32: pytest.approx(0.1), 30: pytest.approx(0.1)}

    # no planner yet: a hover, velocity zero at the latched point, at the held altitude
    wait_for(lambda: len(ap.of("SET_POSITION_TARGET_LOCAL_NED")) >= 5, "hover setpoints")
    sp = ap.of("SET_POSITION_TARGET_LOCAL_NED")[-1]
    assert sp.type_mask == ml.MASK_POSITION_VELOCITY == 2496
    assert sp.coordinate_frame == mavutil.mavlink.MAV_FRAME_LOCAL_NED
    assert (sp.x, sp.y, sp.z) == pytest.approx((0.5, 0.5, -1.0))
    assert (sp.vx, sp.vy, sp.vz) == (0.0, 0.0, 0.0)
    assert (sp.target_system, sp.target_component) == (1, 1)
    own = OwnPoses(b.session)
    wait_for(lambda: own.poll() is not None, "the onboard's own pose")

    # a peer inside r_s (east of it): the escape is velocity only, away (west), at V
    here = (START[0] + 0.5, START[1] + 0.5)
    peer = b.session.declare_publisher(wire.pose_key("uav2"))
    n0 = len(ap.of("SET_POSITION_TARGET_LOCAL_NED"))

    def escaping() -> bool:
        t = own.poll()
        if t is not None:
            p = wire.Pose(stamp=t.stamp, uav="uav2", x=here[0], y=here[1] + 0.2, heading=0, speed=0)
            peer.put(wire.encode(p))
        sps = ap.of("SET_POSITION_TARGET_LOCAL_NED")[n0:]
        return any(s.type_mask == ml.MASK_VELOCITY for s in sps)

    b.until(escaping, "a velocity-only escape setpoint")
    esc = next(
        s for s in ap.of("SET_POSITION_TARGET_LOCAL_NED")[n0:] if s.type_mask == ml.MASK_VELOCITY
    )
    assert esc.type_mask == 2503
    assert math.hypot(esc.vx, esc.vy) == pytest.approx(0.5, rel=1e-6)
    assert esc.vy < -0.4  # away from the peer in the east
    peer.undeclare()

    # the autopilot's heartbeat stops (telemetry goes on): the onboard stops commanding
    ap.heartbeats = False
    b.until(lambda: _reason(b).startswith("vehicle link: no autopilot heartbeat"), "failsafe")
    stopped_at = time.monotonic()
    n = len(ap.of("SET_POSITION_TARGET_LOCAL_NED"))
    failed_at = [st for st in b.statuses if st.uav == "uav1"][-1].stamp
    # it still runs: its own pose goes on (for the peers) for 1 s of team time past the failsafe
    wait_for(lambda: (p := own.poll()) is not None and p.stamp >= failed_at + 1.0, "1 s more")
    assert len(ap.of("SET_POSITION_TARGET_LOCAL_NED")) == n, "commanded without a heartbeat"
    last_sp = max(t for t, m in ap.received if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED")
    assert last_sp <= stopped_at
    # back: it commands again (the vehicle is still in GUIDED, armed and airborne)
    ap.heartbeats = True
    wait_for(lambda: len(ap.of("SET_POSITION_TARGET_LOCAL_NED")) > n, "setpoints again")
    # never implicit: the only commands it sent were the telemetry requests
    assert {m.command for m in ap.of("COMMAND_LONG")} == {ml.MAV_CMD_SET_MESSAGE_INTERVAL}
    assert "not commanding: no autopilot heartbeat for 2 s" in onboard.stderr()


def test_clock_ticks_and_telemetry_are_checked_on_the_mavlink_path(
    rig: tuple[Autopilot, Any, Proc],
) -> None:
    """The link's pose stamps are the team clock as the onboard's ClockFollower has it: a
    forged tick never moves them, a restarted clock (back 500 s) takes them back with it;
    a LOCAL_POSITION_NED that is not finite is one line, counted, and no pose."""
    ap, b, onboard = rig
    # commanding (so ATTITUDE is in: OwnPoses checks every pose's heading is its yaw)
    wait_for(lambda: len(ap.of("SET_POSITION_TARGET_LOCAL_NED")) >= 5, "hover setpoints")
    own = OwnPoses(b.session)
    wait_for(lambda: own.poll() is not None, "the onboard's own pose")

    # a forged tick far ahead: rejected (counted), and no pose is stamped near it
    forged = b.session.declare_publisher(wire.CLOCK_KEY)
    n0 = len(own.poses)
    forged.put(wire.encode(wire.Clock(stamp=1.0e8, speedup=1.0)))
    wait_for(lambda: "dropped patrol/sim/clock: clock stamp 1e+08" in onboard.stderr(), "reject")
    wait_for(lambda: own.poll() is not None and len(own.poses) > n0 + 5, "poses after it")
    assert all(p.stamp < 1.0e3 for p in own.poses)
    forged.undeclare()

    # the clock jumps ahead 500 s, then goes back (a restarted sim): followed both ways
    ap.clock_offset = 500.0
    wait_for(lambda: (p := own.poll()) is not None and p.stamp > 400.0, "stamps jump ahead")
    ap.clock_offset = 0.0
    wait_for(lambda: (p := own.poll()) is not None and p.stamp < 100.0, "stamps go back")
    assert "the sim clock went back" in onboard.stderr()

    # telemetry that is not a position: one line, counted, no pose from it (OwnPoses checks
    # every pose it reads is at the autopilot's real position)
    ap.local = (math.nan, 0.5)
    wait_for(lambda: "LOCAL_POSITION_NED: not finite" in onboard.stderr(), "a NaN rejected")
    ap.local = (0.5, 0.5)
    n1 = len(own.poses)
    wait_for(lambda: own.poll() is not None and len(own.poses) > n1 + 5, "poses again")


class OwnPoses:
    """The onboard's own pose broadcasts (patrol/uav/uav1/pose), checked as they come."""

    def __init__(self, session: Any) -> None:
        self._sub = session.declare_subscriber(wire.pose_key("uav1"))
        self.poses: list[wire.Pose] = []

    def poll(self) -> wire.Pose | None:
        while (s := self._sub.try_recv()) is not None:
            p = wire.decode(str(s.key_expr), s.payload.to_bytes())
            assert isinstance(p, wire.Pose)
            # the project frame: local + the EKF origin (uav1's start)
            assert (p.x, p.y) == pytest.approx((START[0] + 0.5, START[1] + 0.5))
            assert p.heading == pytest.approx(0.3)  # hovering: the yaw of ATTITUDE
            self.poses.append(p)
        return self.poses[-1] if self.poses else None


def _reason(b: Any) -> str:
    mine = [s for s in b.statuses if s.uav == "uav1"]
    return mine[-1].reason if mine else ""
