"""The onboard process of one UAV: OnboardCore between its vehicle link and the bus.

Driven by the vehicle: on each state from the link (stamp = sim time t) it
takes every peer pose heard since the last step (``patrol/uav/*/pose``, and the
vehicles' own telemetry ``patrol/sim/*/state``, a pose source that does not die
with a peer's onboard: patrol.runtime.pose_sources), the peers' statuses (one
saying it landed), the planner's removals (``patrol/planner/removed``), the
planner's latest target (``patrol/uav/{id}/target``)
and liveliness changes (a peer's token gone -> ``on_peer_left``), steps the
core at t, sends the command to the link, then publishes its own pose
(``patrol/uav/{id}/pose``, at the control rate) and its status when it
changed (or once a second).

With ``--link mavlink`` the vehicle is a flight controller (onboard/mavlink_link.py):
while the link does not command it (``link.fault``: no autopilot heartbeat, no
fresh pose, disarmed, not in GUIDED, ...) the pose is still published for the
peers, and the status is ``hold`` with the link's reason. Take-off and landing
requests (``patrol op takeoff|land UAV``) are answered on
``patrol/uav/{id}/vehicle`` between two steps (onboard/vehicle_ops.py).

Every stamp is checked against the sim clock (patrol.runtime.clock, through
the inbox). The MAVLink link stamps its poses with the team clock and reads
the clock ticks itself, through the same inbox, so the onboard does not read
them a second time (``VehicleLink.reads_clock``).

Emergency avoidance runs here from peer poses alone: with no planner the UAV
still escapes (eqs 18-22). Staleness bounds are the core's (scenario
``peer_timeout``: a peer pose older than that makes the UAV hold;
``target_timeout``: no target that long means hold, a hover in place).
"""

from __future__ import annotations

import argparse
import math
import os
from typing import Any

import msgspec

from onboard import mavlink_link
from onboard.core import OnboardCore, params_from
from onboard.link import LINKS, SimLink, VehicleLink
from onboard.vehicle_ops import VehiclePort
from patrol import wire
from patrol.errors import UserError
from patrol.runtime import process, zenoh_config
from patrol.runtime.pose_sources import ONBOARD, TELEMETRY, PoseSources


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m onboard", description=__doc__.splitlines()[0])
    p.add_argument(
        "--uav",
        default=os.environ.get("PATROL_UAV"),
        help="this vehicle's id in the scenario (default $PATROL_UAV)",
    )
    process.scenario_args(p)
    process.run_args(p)
    p.add_argument(
        "--link",
        choices=sorted(LINKS),
        default=os.environ.get("PATROL_LINK", "sim"),
        help="vehicle link (default $PATROL_LINK or sim)",
    )
    mavlink_link.add_args(p)
    zenoh_config.add_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    sc = process.load_or_exit("onboard", args)
    if isinstance(sc, int):
        return sc
    ids = sc.vehicle_ids()
    if args.uav not in ids:
        process.say("onboard", f"error: --uav {args.uav!r} is not a vehicle of the scenario {ids}")
        return 2
    if args.link not in LINKS:
        process.say("onboard", f"error: --link {args.link!r}: known links {sorted(LINKS)}")
        return 2
    uav = args.uav
    name = f"onboard {uav}"
    if args.link == "mavlink":
        problem = _mavlink_problem(args)
        if problem is not None:
            process.say(name, f"error: {problem}")
            return 2
    process.install_stop()
    import zenoh

    clock = process.follower(name, sc, args)
    inbox = process.Inbox(name, ids, clock)  # every stamp is checked against the sim clock
    core = OnboardCore(uav, params_from(sc, uav, sc.mode))
    now = 0.0
    steps = 0
    link_failed = False
    cfg = zenoh_config.config_or_exit(name, args, identity=uav)
    if isinstance(cfg, int):
        return cfg
    session = process.open_or_exit(name, cfg)
    if isinstance(session, int):
        return session
    try:
        n = len(ids)
        peers = session.declare_subscriber(wire.ALL_POSES, zenoh.handlers.RingChannel(8 * n))
        # silent peers (onboard.core): their telemetry, their statuses, the operator's removals;
        # rings, never FIFOs: a flood on a status key must not block Zenoh's thread (a FIFO
        # that is full blocks it), and a status is re-sent at least once a second
        telemetry = session.declare_subscriber(wire.ALL_STATES, zenoh.handlers.RingChannel(8 * n))
        news = [
            session.declare_subscriber(key, zenoh.handlers.RingChannel(64 * n))
            for key in (wire.ALL_STATUS, wire.REMOVED_KEY)
        ]
        sources = PoseSources()
        targets = session.declare_subscriber(wire.target_key(uav), zenoh.handlers.RingChannel(8))
        alive = session.liveliness().declare_subscriber(
            wire.alive_key("onboard", "*"), zenoh.handlers.FifoChannel(1024), history=True
        )
        pose_pub = session.declare_publisher(wire.pose_key(uav), **zenoh_config.control_qos())
        status_pub = session.declare_publisher(wire.status_key(uav), **zenoh_config.event_qos())
        try:
            link = _open_link(args, sc, session, uav, inbox)
        except (OSError, ImportError) as exc:  # no such serial port, UDP port taken, no pyserial
            process.say(name, f"error: cannot open the vehicle link {args.device!r}: {exc}")
            link_failed = True
            return 2
        # the sim clock, every tick through the inbox's ClockFollower; a link that reads the
        # clock itself (MAVLink: its pose stamps are the team clock) does it through the inbox
        ticks = (
            None
            if link.reads_clock
            else session.declare_subscriber(wire.CLOCK_KEY, zenoh.handlers.FifoChannel(256))
        )
        port = VehiclePort(session, uav)
        token = session.liveliness().declare_token(wire.alive_key("onboard", uav))
        last_fault: str | None = None
        fault_status_at = -math.inf
        try:
            while True:
                own = link.recv_state()
                port.drain(link)
                now = own.stamp
                for s in process.drain(ticks) if ticks is not None else ():
                    inbox.decode(s)  # moves the clock, or is rejected and counted
                _peer_news(core, inbox, sources, now, peers, telemetry, news)
                for _role, peer, is_alive in process.liveliness_events(alive):
                    if not is_alive and peer != uav:
                        core.on_peer_left(peer, now)
                for s in process.drain(targets):
                    msg = inbox.decode(s)
                    if isinstance(msg, wire.Target):
                        why = core.on_target(msg, now)
                        if why is not None:
                            inbox.reject(str(s.key_expr), why)
                cmd, status = core.step(now, own)
                link.send(cmd, core.mode)
                fault = link.fault
                if fault is not None:
                    # not commanding: say why instead of the core's mode (the vehicle is
                    # left to its autopilot, whose guided timeout stops it)
                    if fault != last_fault or now - fault_status_at >= 1.0:
                        status = wire.Status(
                            stamp=now,
                            uav=uav,
                            mode="hold",
                            reason=f"vehicle link: {fault}",
                            landed=link.landed,
                        )
                        fault_status_at = now
                    else:
                        status = None
                elif last_fault is not None and status is None and core.last_status is not None:
                    status = msgspec.structs.replace(core.last_status, stamp=now)
                last_fault = fault
                pose_pub.put(wire.encode(own))
                if status is not None:
                    status_pub.put(wire.encode(status))
                steps += 1
        finally:
            token.undeclare()
            port.close()
            link.close()
    except process.Stopped:
        return 0
    finally:
        process.quiet_stop()
        session.close()
        if not link_failed:  # else the error was its one line
            process.say(
                name,
                f"stopped at t={now:.2f} s after {steps} steps; {core.emergencies} emergencies; "
                f"{core.rejected_targets} targets and {core.rejected_peers} peer poses failed the "
                f"input checks; dropped {inbox.dropped} bad messages",
            )
            process.say_drops(name, inbox)


def _peer_news(
    core: OnboardCore,
    inbox: process.Inbox,
    sources: PoseSources,
    now: float,
    peers: Any,
    telemetry: Any,
    news: list[Any],
) -> None:
    """Peer poses from both sources (a late copy of one is skipped), statuses and removals."""
    uav = core.uav
    for sub, source in ((peers, ONBOARD), (telemetry, TELEMETRY)):
        for s in process.drain(sub):
            msg = inbox.decode(s)
            if isinstance(msg, wire.Pose) and msg.uav != uav:
                last = core.peers.get(msg.uav)
                if sources.late_copy(source, msg, None if last is None else last.stamp):
                    continue
                why = core.on_peer(msg, now)
                if why is not None:
                    inbox.reject(str(s.key_expr), why)
    for sub in news:
        for s in process.drain(sub):
            msg = inbox.decode(s)
            if isinstance(msg, wire.Status):
                core.on_status(msg)
            elif isinstance(msg, wire.Removed):
                core.on_removed(msg.uav, msg.stamp)


def _mavlink_problem(args: argparse.Namespace) -> str | None:
    """A one-line reason why the MAVLink options cannot work, or None."""
    try:
        import pymavlink  # noqa: F401
    except ImportError:
        return "--link mavlink needs pymavlink: pip install 'patrol[mavlink]'"
    if args.origin is not None:
        try:
            mavlink_link.parse_origin(args.origin)
        except UserError as exc:
            return str(exc)
    if not (math.isfinite(args.altitude) and 0.2 <= args.altitude <= 100.0):
        return f"--altitude: {args.altitude} is not in [0.2, 100] m"
    if not (math.isfinite(args.pose_timeout) and 0.0 < args.pose_timeout <= 10.0):
        return f"--pose-timeout: {args.pose_timeout} is not in (0, 10] s"
    if args.baud <= 0:
        return f"--baud: {args.baud} is not > 0"
    return None


def _open_link(
    args: argparse.Namespace, sc: Any, session: Any, uav: str, inbox: Any
) -> VehicleLink:
    if args.link == "sim":
        return SimLink(session, uav, inbox)
    veh = next(v for v in sc.vehicles if v.id == uav)
    origin = (
        mavlink_link.parse_origin(args.origin)
        if args.origin is not None
        else (float(veh.start[0]), float(veh.start[1]))
    )
    frame = mavlink_link.Frame(origin[0], origin[1], args.altitude)
    return mavlink_link.MavlinkLink(
        session,
        uav,
        inbox,
        device=args.device,
        baud=args.baud,
        frame=frame,
        control_rate=sc.control_rate,
        takeoff=args.takeoff,
        pose_timeout=args.pose_timeout,
    )
