"""The planner process: PlannerCore on the bus, stepped by the sim clock.

On every clock tick (``patrol/sim/clock``, the control rate of sim time) the
planner applies liveliness changes (an onboard token appearing ->
``add_uav``, disappearing -> ``remove_uav``, whose conflict releases are
published), takes the latest pose of every live UAV, steps the core at the
clock's stamp and publishes what it returns: ``Target`` on
``patrol/uav/{id}/target``, ``Assignment`` on ``patrol/planner/assignment``,
``Conflict`` on ``patrol/planner/conflict``.

A planner that falls behind sees only the newest clock tick (a ring of one)
and steps once for it: it never replays missed ticks. Restarted, it begins
afresh from the scenario (weights of eq 4, seed, scripted waypoints).
"""

from __future__ import annotations

import argparse
from typing import Any

from patrol import wire
from patrol.runtime import process, zenoh_config
from patrol.wire import Pose
from planner import operator_node
from planner.core import PlannerCore, params_from

NAME = "planner"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m planner", description=__doc__.splitlines()[0])
    process.scenario_args(p)
    process.run_args(p)
    zenoh_config.add_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    sc = process.load_or_exit(NAME, args)
    if isinstance(sc, int):
        return sc
    process.install_stop()
    import zenoh

    ids = sc.vehicle_ids()
    clock_follower = process.follower(NAME, sc, args)
    inbox = process.Inbox(NAME, ids, clock_follower)
    core = PlannerCore([], params_from(sc, sc.mode), sc.seed)
    live: set[str] = set()
    poses: dict[str, Pose] = {}
    now = 0.0
    steps = 0
    cfg = zenoh_config.config_or_exit(NAME, args, identity="planner")
    if isinstance(cfg, int):
        return cfg
    session = process.open_or_exit(NAME, cfg)
    if isinstance(session, int):
        return session
    try:
        # a FIFO, not a ring of one: every tick goes through the clock check (a forged tick
        # cannot hide a real one); the planner steps once, at the newest accepted tick
        clock = session.declare_subscriber(wire.CLOCK_KEY, zenoh.handlers.FifoChannel(1024))
        pose_sub = session.declare_subscriber(
            wire.ALL_POSES, zenoh.handlers.RingChannel(8 * len(ids))
        )
        alive = session.liveliness().declare_subscriber(
            wire.alive_key("onboard", "*"), zenoh.handlers.FifoChannel(1024), history=True
        )
        pubs: dict[str, Any] = {
            wire.ASSIGNMENT_KEY: session.declare_publisher(wire.ASSIGNMENT_KEY),
            wire.CONFLICT_KEY: session.declare_publisher(wire.CONFLICT_KEY),
        }
        for u in ids:
            pubs[wire.target_key(u)] = session.declare_publisher(wire.target_key(u), express=True)

        def publish(msgs: list[Any]) -> None:
            for m in msgs:
                pubs[wire.planner_key(m)].put(wire.encode(m))

        port = operator_node.declare(session)  # operator requests (patrol op), docs/operator.md
        token = session.liveliness().declare_token(wire.alive_key("planner", "planner"))
        try:
            while True:
                tick = inbox.decode(clock.recv())
                for s in process.drain(clock):
                    tick = inbox.decode(s) or tick
                if not isinstance(tick, wire.Clock):
                    continue
                now = tick.stamp
                for _role, uav, is_alive in process.liveliness_events(alive):
                    if uav not in inbox.known:
                        inbox.reject(wire.alive_key("onboard", uav), "unknown UAV token")
                    elif is_alive and uav not in live:
                        live.add(uav)
                        core.add_uav(uav)
                        process.say(NAME, f"{uav} joined at t={now:.2f} s")
                    elif not is_alive and uav in live:
                        live.discard(uav)
                        poses.pop(uav, None)
                        publish(core.remove_uav(uav))
                        process.say(NAME, f"{uav} left at t={now:.2f} s")
                for s in process.drain(pose_sub):
                    msg = inbox.decode(s)
                    if isinstance(msg, Pose) and msg.uav in live:
                        poses[msg.uav] = msg
                publish(port.drain(core, now))
                publish(core.step(now, poses))
                steps += 1
        finally:
            token.undeclare()
    except process.Stopped:
        return 0
    finally:
        process.quiet_stop()
        session.close()
        process.say(
            NAME,
            f"stopped at t={now:.2f} s after {steps} steps; {core.conflicts_started} conflicts; "
            f"dropped {inbox.dropped} bad messages",
        )
        process.say_drops(NAME, inbox)
