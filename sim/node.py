"""The sim process: every vehicle's unicycle (SimCore) and the clock, over Zenoh.

Each control period k the sim publishes the clock (``patrol/sim/clock``,
stamp t_k = k dt) and every vehicle's state on ``patrol/sim/{uav}/state``,
then waits until the wall-clock deadline of period k+1, takes the latest
command received from each onboard process on ``patrol/sim/{uav}/cmd`` and
integrates eqs 1-3 over dt. Sim time runs at ``--speedup`` x wall time.

Falling behind
--------------
- The sim never waits for anyone once the clock runs. A command that arrives
  after the deadline of the period it answers is applied from the next
  step; until then the previous command stays in force (a vehicle with no
  command yet hovers at its start). A vehicle whose latest command is older
  than ``--command-timeout`` (1 s of sim time) hovers, as a flight
  controller's failsafe would (its onboard died or is far behind). Onboard
  and planner follow sim time from the stamps, so a late process sees older
  stamps, never a skipped one.
- If the sim itself is more than one period late (an overloaded machine),
  it does not run steps back to back to catch up: it re-bases its schedule, so
  sim time slows down instead of jumping. Each such slip is counted and
  reported at exit.

Before the clock starts the sim waits (``--wait ROLE/NAME``, repeatable) for
the liveliness tokens of the processes it needs, and for a subscriber on
every vehicle's state key when an onboard is waited for.

``--mavlink``: the vehicles are simulated autopilots over MAVLink/UDP instead
(sim/mavlink_vehicle.py); ``--clock-only``: the team clock alone.
"""

from __future__ import annotations

import argparse
import math
import secrets
import time

import msgspec

from patrol import wire
from patrol.runtime import process, zenoh_config
from patrol.runtime.clock import OwnClock
from sim import mavlink_vehicle
from sim.core import SimCore

NAME = "sim"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m sim", description=__doc__.splitlines()[0])
    process.scenario_args(p)
    process.run_args(p)
    p.add_argument(
        "--speedup", type=float, default=1.0, help="sim time per wall time (1 = real time)"
    )
    p.add_argument("--duration", type=float, help="sim time to run [s] (default: the scenario's)")
    process.wait_args(p, "starting the clock")
    p.add_argument(
        "--command-timeout",
        type=float,
        default=1.0,
        help="sim seconds without a fresh command after which a vehicle hovers "
        "(the flight controller's failsafe; 0 = never; default 1)",
    )
    mavlink_vehicle.add_args(p)
    zenoh_config.add_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if not (math.isfinite(args.speedup) and 0 < args.speedup <= wire.SPEEDUP_MAX):
        process.say(NAME, f"error: --speedup {args.speedup} is not in (0, {wire.SPEEDUP_MAX:g}]")
        return 2
    for flag, v in (
        ("--command-timeout", args.command_timeout),
        ("--wait-timeout", args.wait_timeout),
    ):
        if not (math.isfinite(v) and v >= 0):
            process.say(NAME, f"error: {flag} {v} is not a finite number >= 0")
            return 2
    sc = process.load_or_exit(NAME, args)
    if isinstance(sc, int):
        return sc
    if args.mavlink or args.clock_only:
        return mavlink_vehicle.run(args, sc, _wait_for)
    process.install_stop()
    import zenoh

    ids = sc.vehicle_ids()
    run = args.run or secrets.token_hex(4)  # the clock's run id (patrol.runtime.clock)
    own = OwnClock(sc.max_skew, args.speedup, run)
    inbox = process.Inbox(NAME, ids, own)
    core = SimCore(sc)
    dt = sc.dt
    n_steps = round(sc.duration / dt)
    period = dt / args.speedup
    k = 0
    slips = 0
    failsafes = 0
    cfg = zenoh_config.config_or_exit(NAME, args, "sim", listen_default=[zenoh_config.HUB])
    if isinstance(cfg, int):
        return cfg
    session = process.open_or_exit(NAME, cfg)
    if isinstance(session, int):
        return session
    try:
        token = session.liveliness().declare_token(wire.alive_key("sim", "sim"))
        cmd_sub = session.declare_subscriber(
            wire.command_key("*"), zenoh.handlers.RingChannel(16 * len(ids))
        )
        state_pub = {
            u: session.declare_publisher(wire.state_key(u), **zenoh_config.control_qos())
            for u in ids
        }
        clock_pub = session.declare_publisher(wire.CLOCK_KEY, **zenoh_config.control_qos())
        # another sim's clock on this bus: two runs would mix (refused, patrol.runtime.clock)
        other_clocks = session.declare_subscriber(wire.CLOCK_KEY, zenoh.handlers.FifoChannel(1024))
        if not _wait_for(session, args.wait, args.wait_timeout, state_pub):
            return 1
        process.say(
            NAME,
            f"clock started: {len(ids)} vehicles, dt {dt} s, speedup {args.speedup}, run {run}",
        )
        commands: dict[str, wire.Command] = {}
        t0 = time.perf_counter()
        while k < n_steps:
            now = own.now = k * dt
            if process.foreign_clock(NAME, own, other_clocks, inbox):
                return 2
            clock_pub.put(wire.encode(wire.Clock(stamp=now, speedup=args.speedup, run=run)))
            for u, pose in core.poses(now).items():
                state_pub[u].put(wire.encode(pose))
            deadline = t0 + (k + 1) * period
            delay = deadline - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
            elif -delay > period:
                t0 += -delay  # re-base: sim time slows down, it never jumps
                slips += 1
            for s in process.drain(cmd_sub):
                msg = inbox.decode(s)
                if isinstance(msg, wire.Command):
                    commands[msg.uav] = msg
            if args.command_timeout > 0:
                for u, c in commands.items():
                    if c.speed > 0.0 and now - c.stamp > args.command_timeout:
                        # the flight controller's failsafe: no fresh command -> hover
                        commands[u] = msgspec.structs.replace(c, speed=0.0)
                        failsafes += 1
                        process.say(NAME, f"{u}: no command since t={c.stamp:.2f} s, hovering")
            clamped = sum(core.clamps.values())
            core.step(dt, commands)
            if sum(core.clamps.values()) > clamped and not clamped:
                process.say(NAME, "clamping commands to the vehicles' limits (speed, turn rate)")
            k += 1
        token.undeclare()
        return 0
    except process.Stopped:
        return 0
    finally:
        process.quiet_stop()
        session.close()
        process.say(
            NAME,
            f"stopped at t={k * dt:.2f} s after {k} steps; {slips} schedule slips; "
            f"{failsafes} command-timeout hovers; {sum(core.clamps.values())} clamped commands; "
            f"dropped {inbox.dropped} bad messages",
        )
        process.say_drops(NAME, inbox)


def _wait_for(session: object, names: list[str], timeout: float, state_pub: dict) -> bool:
    """Wait for the --wait liveliness tokens and, if onboards are awaited, state subscribers."""
    onboards = any(w.startswith("onboard/") for w in names)
    missing = process.wait_for_tokens(
        session,
        names,
        timeout,
        (lambda: all(p.matching_status.matching for p in state_pub.values())) if onboards else None,
        "the onboards' state subscribers",
    )
    if missing:
        process.say(NAME, f"error: gave up after {timeout} s waiting for {missing}")
    return not missing
