"""The recorder process: everything on ``patrol/**`` and every liveliness change, into MCAP.

``python -m recorder --scenario S --log PATH`` writes the log contract
of patrol.log.writer (channel = key, JSON messages, jsonschema schemas, the
resolved scenario as metadata); log_time is the message's sim-time stamp.
Liveliness changes go on their own key (``patrol/alive/{role}/{name}``) as
``Liveliness`` messages stamped with the latest sim time heard on the clock.

Durability: the writer's chunk is flushed to the file at least once per
second of wall time, so SIGKILL loses at most about the last second; SIGTERM
or SIGINT drains what is queued and finalises the file (summary, index).
Payloads that fail to decode are dropped and counted, not recorded.
"""

from __future__ import annotations

import argparse
import sys
import time

from patrol import wire
from patrol.log.writer import LogWriter
from patrol.runtime import process, zenoh_config
from patrol.wire import scenario as scen

NAME = "recorder"
FLUSH_PERIOD = 1.0  # [s] wall
POLL = 0.01  # [s] wall sleep when both channels are empty


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m recorder", description=__doc__.splitlines()[0])
    process.scenario_args(p)
    p.add_argument("--duration", type=float, help="as given to the sim (kept in the metadata)")
    p.add_argument("--log", required=True, help="MCAP file to write")
    zenoh_config.add_args(p)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    sc = process.load_or_exit(NAME, args)
    if isinstance(sc, int):
        return sc
    process.install_stop()
    import zenoh

    inbox = process.Inbox(NAME, sc.vehicle_ids())
    log = LogWriter(args.log, scen.to_json(sc))
    last_stamp = 0.0
    cfg = zenoh_config.config_or_exit(NAME, args, identity="recorder")
    session = cfg if isinstance(cfg, int) else process.open_or_exit(NAME, cfg)
    if isinstance(session, int):
        log.close()  # an empty, valid log
        return session
    try:
        data = session.declare_subscriber(wire.ALL_KEYS, zenoh.handlers.FifoChannel(1 << 16))
        alive = session.liveliness().declare_subscriber(
            wire.ALL_ALIVE, zenoh.handlers.FifoChannel(1024), history=True
        )
        token = session.liveliness().declare_token(wire.alive_key("recorder", "recorder"))

        def record() -> int:
            nonlocal last_stamp
            n = 0
            for s in process.drain(data):
                n += 1
                if s.kind != zenoh.SampleKind.PUT:
                    continue
                msg = inbox.decode(s)
                if msg is None:
                    continue
                if isinstance(msg, wire.Clock):
                    last_stamp = msg.stamp
                log.write(str(s.key_expr), msg)
            for role, name, is_alive in process.liveliness_events(alive):
                n += 1
                key = wire.alive_key(role, name)
                ev = wire.Liveliness(
                    stamp=last_stamp, key=key, role=role, name=name, alive=is_alive
                )
                log.write(key, ev)
            return n

        try:
            flushed = time.monotonic()
            while True:
                if record() == 0:
                    time.sleep(POLL)
                if time.monotonic() - flushed >= FLUSH_PERIOD:
                    log.flush()
                    flushed = time.monotonic()
        except process.Stopped:
            process.quiet_stop()
            record()
        finally:
            token.undeclare()
    except process.Stopped:
        pass
    finally:
        process.quiet_stop()
        session.close()
        log.close()
        process.say(
            NAME,
            f"stopped at t={last_stamp:.2f} s; wrote {log.count} messages to {args.log}; "
            f"dropped {inbox.dropped} bad messages",
        )
    return 0


if __name__ == "__main__":
    import sys

    sys.exit(main())
