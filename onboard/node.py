"""The onboard process of one UAV: OnboardCore between its vehicle link and the bus.

Driven by the vehicle: on each state from the link (stamp = sim time t) it
takes every peer pose heard since the last step (``patrol/uav/*/pose``, the
latest per peer), the planner's latest target (``patrol/uav/{id}/target``)
and liveliness changes (a peer's token gone -> ``on_peer_left``), steps the
core at t, sends the command to the link, then publishes its own pose
(``patrol/uav/{id}/pose``, at the control rate) and its status when it
changed (or once a second).

Emergency avoidance runs here from peer poses alone: with no planner the UAV
still escapes (eqs 18-22). Staleness bounds are the core's (scenario
``peer_timeout``: a peer pose older than that makes the UAV hold;
``target_timeout``: no target that long means hold, a hover in place).
"""

from __future__ import annotations

import argparse
import os

from onboard.core import OnboardCore, params_from
from onboard.link import LINKS
from patrol import wire
from patrol.runtime import process, zenoh_config


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m onboard", description=__doc__.splitlines()[0])
    p.add_argument(
        "--uav",
        default=os.environ.get("PATROL_UAV"),
        help="this vehicle's id in the scenario (default $PATROL_UAV)",
    )
    process.scenario_args(p)
    p.add_argument(
        "--link",
        choices=sorted(LINKS),
        default=os.environ.get("PATROL_LINK", "sim"),
        help="vehicle link (default $PATROL_LINK or sim)",
    )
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
    process.install_stop()
    import zenoh

    inbox = process.Inbox(name, ids)
    core = OnboardCore(uav, params_from(sc, uav, sc.mode))
    now = 0.0
    steps = 0
    session = process.open_or_exit(name, zenoh_config.config(args))
    if isinstance(session, int):
        return session
    try:
        n = len(ids)
        peers = session.declare_subscriber(wire.ALL_POSES, zenoh.handlers.RingChannel(8 * n))
        targets = session.declare_subscriber(wire.target_key(uav), zenoh.handlers.RingChannel(8))
        alive = session.liveliness().declare_subscriber(
            wire.alive_key("onboard", "*"), zenoh.handlers.FifoChannel(1024), history=True
        )
        pose_pub = session.declare_publisher(wire.pose_key(uav), express=True)
        status_pub = session.declare_publisher(wire.status_key(uav))
        link = LINKS[args.link](session, uav, inbox)  # type: ignore[call-arg]
        token = session.liveliness().declare_token(wire.alive_key("onboard", uav))
        try:
            while True:
                own = link.recv_state()
                now = own.stamp
                for s in process.drain(peers):
                    msg = inbox.decode(s)
                    if isinstance(msg, wire.Pose) and msg.uav != uav:
                        core.on_peer(msg)
                for _role, peer, is_alive in process.liveliness_events(alive):
                    if not is_alive and peer != uav:
                        core.on_peer_left(peer, now)
                for s in process.drain(targets):
                    msg = inbox.decode(s)
                    if isinstance(msg, wire.Target):
                        core.on_target(msg, now)
                cmd, status = core.step(now, own)
                link.send(cmd)
                pose_pub.put(wire.encode(own))
                if status is not None:
                    status_pub.put(wire.encode(status))
                steps += 1
        finally:
            token.undeclare()
            link.close()
    except process.Stopped:
        return 0
    finally:
        process.quiet_stop()
        session.close()
        process.say(
            name,
            f"stopped at t={now:.2f} s after {steps} steps; {core.emergencies} emergencies; "
            f"dropped {inbox.dropped} bad messages",
        )
