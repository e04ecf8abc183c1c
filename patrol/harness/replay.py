"""``patrol replay LOG``: republish a recorded log onto Zenoh with its original timing.

Every message of the log contract (``patrol/...`` channels with a wire type)
is put on its own key, with the recorded payload bytes unchanged, at wall time
``start + (log_time - first_log_time) / speed``. A planner or onboard process
started against the same Zenoh network then runs on recorded traffic.

- ``--topics PATTERN ...``: only keys matching one of these Zenoh key
  expressions (``patrol/uav/*/pose``, ``patrol/planner/**``); default all.
- ``--speed X``: X times the recorded rate (default 1).
- ``--loop``: start again at the end, until Ctrl-C / SIGTERM.
- Sim time: the processes follow ``patrol/sim/clock``. A log that has no
  clock messages (``patrol simulate`` logs) gets a synthesised ``Clock`` at
  each new stamp (speedup = --speed), unless the clock key is filtered out
  or ``--no-clock`` is given.
- Where it publishes: with no endpoint given, the replay stands in for the sim and
  listens on the hub a sim started by hand listens on (``tcp/127.0.0.1:7447``), and
  registers itself as a run on this machine (patrol.runtime.runs) with the log's
  scenario: ``python -m live`` or ``python -m recorder`` started before or after it,
  with no flags, hear it, and a recorder writes the log's scenario into its own.
  ``--connect`` / ``--listen`` / ``--secure`` put it elsewhere.
- ``--wait S``: before the first message, wait up to S seconds of wall time for a
  subscriber matching one of the replayed keys (so nothing is lost while routes are set
  up); nobody by then is one line and exit status 1, nothing published. 0 = wait for
  ever.

The Foxglove scene channels (``foxglove/scene``, ``foxglove/region``) and other non-contract
channels are never published. Publishers use congestion control BLOCK: a
replay is faithful rather than lossy.
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import secrets
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, NamedTuple

from patrol import wire
from patrol.errors import UserError
from patrol.log import reader, writer
from patrol.runtime import zenoh_config

NS = writer.NS


class Item(NamedTuple):
    log_time: int  # [ns]
    key: str
    payload: bytes


def load_items(
    path: str | Path, patterns: list[str] | None, clock: bool, speed: float
) -> list[Item]:
    """The messages to publish, in log-time order (with synthesised clocks if needed)."""
    import zenoh

    log = reader.read(path)  # LogError: missing, damaged, not MCAP, not a patrol log
    if not any(isinstance(r.msg, wire.Pose) for r in log.records):
        raise reader.LogError(f"{path}: no channels of the log contract; nothing to replay")
    exprs = []
    for p in patterns or []:
        try:
            exprs.append(zenoh.KeyExpr(p))
        except Exception as exc:  # zenoh raises ZError for a bad expression
            raise UserError(f"--topics: {p!r} is not a valid key expression: {exc}") from None

    cache: dict[str, bool] = {}

    def wanted(key: str) -> bool:
        ok = cache.get(key)
        if ok is None:
            ok = wire.type_of_key(key) is not None and (
                not exprs or any(e.intersects(zenoh.KeyExpr(key)) for e in exprs)
            )
            cache[key] = ok
        return ok

    items: list[Item] = []
    has_clock = False
    for topic, log_time, data in reader.verified(path).messages:  # every CRC checked
        if topic == wire.CLOCK_KEY:
            has_clock = True
        if wanted(topic):
            items.append(Item(log_time, topic, bytes(data)))
    if clock and not has_clock and wanted(wire.CLOCK_KEY):
        withclock: list[Item] = []
        last: int | None = None
        for it in items:
            if it.log_time != last:
                last = it.log_time
                c = wire.Clock(stamp=it.log_time / NS, speedup=speed)
                withclock.append(Item(it.log_time, wire.CLOCK_KEY, wire.encode(c)))
            withclock.append(it)
        items = withclock
    if not items:
        raise UserError(f"{path}: no message matches --topics {' '.join(patterns or [])}")
    return items


def run(session: Any, items: list[Item], speed: float, loop: bool = False) -> int:
    """Publish `items` with their timing once somebody listens (``listened``); returns the
    number of messages put."""
    pubs = publishers(session, items)
    t0 = items[0].log_time
    span = (items[-1].log_time - t0) / NS / speed
    gap = 0.0
    if len(items) > 1:
        steps = sorted({b.log_time - a.log_time for a, b in itertools.pairwise(items)} - {0})
        gap = (steps[0] / NS / speed) if steps else 0.0
    n = 0
    start = time.monotonic()
    while True:
        for it in items:
            due = start + (it.log_time - t0) / NS / speed
            delay = due - time.monotonic()
            if delay > 0:
                time.sleep(delay)  # pacing to the recorded timing
            pubs[it.key].put(it.payload)
            n += 1
        if not loop:
            return n
        start += span + gap


def publishers(session: Any, items: list[Item]) -> dict[str, Any]:
    """One publisher per key of `items`, congestion control BLOCK (faithful, not lossy)."""
    import zenoh

    pubs: dict[str, Any] = {}
    for it in items:
        if it.key not in pubs:
            pubs[it.key] = session.declare_publisher(
                it.key, congestion_control=zenoh.CongestionControl.BLOCK
            )
    return pubs


def listened(session: Any, items: list[Item], wait: float) -> bool:
    """Whether a subscriber of one of the keys of `items` appears within `wait` [s] of wall
    time (0: for ever)."""
    from patrol.runtime import lifecycle

    pubs = publishers(session, items)
    found = lifecycle.wait_until(
        lambda: any(p.matching_status.matching for p in pubs.values()), wait
    )
    for p in pubs.values():
        p.undeclare()
    return found


def cmd_replay(args: argparse.Namespace) -> int:
    """``patrol replay LOG``: check, register, wait for a listener, publish (module docstring)."""
    from patrol.runtime import lifecycle, runs

    if not (math.isfinite(args.speed) and args.speed > 0):
        raise UserError(f"--speed: {args.speed} is not a finite number > 0")
    if not (math.isfinite(args.wait) and args.wait >= 0):
        raise UserError(f"--wait: {args.wait} is not a finite number >= 0")
    bus = where(zenoh_config.from_args(args))
    # a bad endpoint or profile is a UserError, before the log is read
    cfg = zenoh_config.config(bus, identity="replay")
    items = load_items(args.log, args.topics, not args.no_clock, args.speed)
    log = reader.read(args.log)
    hub = (bus.listen or bus.connect or (zenoh_config.HUB,))[0]  # where a listener joins it
    entry = runs.Run(
        run=_run_of(items) or secrets.token_hex(4),
        hub=hub,
        pid=os.getpid(),
        kind="replay",
        scenario=log.scenario.name,
        scenario_json=log.scenario_json.decode(),
        secure=bool(bus.secure),
        started=time.time(),
    )
    lifecycle.install_stop()
    t_wall, n = time.monotonic(), 0
    try:
        session = _open(cfg)
        with session, runs.registered(entry):
            if not listened(session, items, args.wait):
                raise lifecycle.NotReady(
                    f"nobody subscribed to the log's keys on {hub} within {args.wait:g} s: "
                    "start the listener first (python -m live, python -m recorder), or give "
                    "--wait 0 to wait for it"
                )
            n = run(session, items, args.speed, args.loop)
    except lifecycle.Stopped:
        lifecycle.quiet_stop()
    span = (items[-1].log_time - items[0].log_time) / NS
    print(
        f"replayed {n} messages ({span:.1f} s of log per pass, {len(items)} per pass) "
        f"on {hub} in {time.monotonic() - t_wall:.1f} s wall"
    )
    return 0


def _open(cfg: Any) -> Any:
    """The replay's session; a session that cannot open is the user's mistake, one line."""
    from patrol.runtime import lifecycle

    try:
        return lifecycle.open_session("patrol replay", cfg)
    except lifecycle.SessionError as exc:
        raise UserError(str(exc)) from None


def where(bus: zenoh_config.BusConfig) -> zenoh_config.BusConfig:
    """Where a replay publishes: the bus as given, or, with no endpoint, profile or config
    file, listening on the hub a sim started by hand listens on (module docstring)."""
    if bus.connect or bus.listen or bus.file or bus.secure:
        return bus
    return replace(bus, listen=(zenoh_config.HUB,))


def _run_of(items: list[Item]) -> str:
    """The run id the log's clock carries (what processes following it see), or ""."""
    for it in items:
        if it.key == wire.CLOCK_KEY:
            tick = wire.decode(it.key, it.payload)
            return tick.run if isinstance(tick, wire.Clock) else ""
    return ""
