"""Checks of a distributed run's log, as deploy/compose-test applies them to ``docker compose up``.

``python -m patrol.harness.runcheck wait LOG [--timeout S]`` waits until the log, while the
recorder still writes it, shows the sim's liveliness token withdrawn (the sim ends at its
``--duration`` and exits): the run is over and the recorder heard it. It reads only the
complete records (``read_complete``; the recorder flushes once per second), so it can
watch a file from another container.

``python -m patrol.harness.runcheck verify LOG`` checks the finalised log: the log contract
(``patrol.contract.check``), at least one assignment for every UAV of the scenario, and a
minimum separation of at least r_s (no time below it). Each failure is one line; the exit
status is 1 if there is any, 0 otherwise.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import msgspec

from patrol import wire
from patrol.analysis import report
from patrol.log import contract, reader
from patrol.log.recover import read_complete

POLL = 0.5  # [s] wall between two reads of the log being written
SIM_TOKEN = wire.alive_key("sim", "sim")


def sim_finished(path: str | Path) -> bool:
    """Whether the complete part of the log records the sim's token going away."""
    try:
        for topic, _t, data in read_complete(path):
            if topic == SIM_TOKEN and not msgspec.json.decode(data, type=wire.Liveliness).alive:
                return True
    except (OSError, msgspec.DecodeError):
        return False  # not created yet, or a record we cannot read: not finished
    return False


def problems(path: str | Path) -> list[str]:
    """Everything wrong with a finalised run log, one line each (empty: it passes)."""
    found = [f"contract: {p}" for p in contract.check(path)]
    log = reader.read(path)
    uavs = log.scenario.vehicle_ids()
    assigned: dict[str, int] = dict.fromkeys(uavs, 0)
    for r in log.records:
        if isinstance(r.msg, wire.Assignment):
            assigned[r.msg.uav] = assigned.get(r.msg.uav, 0) + 1
    found += [f"no assignment for {u}" for u, n in assigned.items() if n == 0]
    rep = report.analyse(log, path)
    if rep.min_separation is None:
        found.append("no separation: fewer than two UAVs in the log")
    elif rep.min_separation < rep.r_s or rep.time_below_r_s > 0:
        found.append(
            f"separation {rep.min_separation:.3f} m below r_s = {rep.r_s} m "
            f"(for {rep.time_below_r_s:.2f} s)"
        )
    return found


def summary(path: str | Path) -> str:
    """One line: what the checks looked at."""
    log = reader.read(path)
    per_uav: dict[str, int] = {}
    for r in log.records:
        if isinstance(r.msg, wire.Assignment):
            per_uav[r.msg.uav] = per_uav.get(r.msg.uav, 0) + 1
    rep = report.analyse(log, path)
    sep = "none" if rep.min_separation is None else f"{rep.min_separation:.3f} m"
    return (
        f"{path}: {len(log.records)} messages, t = {rep.start:.1f} .. {rep.end:.1f} s; "
        f"assignments {dict(sorted(per_uav.items()))}; min separation {sep} (r_s = {rep.r_s} m)"
    )


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m patrol.harness.runcheck", description=__doc__)
    sub = p.add_subparsers(dest="what", required=True)
    w = sub.add_parser("wait", help="wait until the log shows the sim's end")
    w.add_argument("log")
    w.add_argument("--timeout", type=float, default=300.0, help="[s] wall (default 300)")
    v = sub.add_parser("verify", help="check a finalised log")
    v.add_argument("log")
    args = p.parse_args(argv)
    if args.what == "wait":
        deadline = time.monotonic() + args.timeout
        while not sim_finished(args.log):
            if time.monotonic() > deadline:
                print(f"runcheck: {args.log}: no end of the sim after {args.timeout} s", flush=True)
                return 1
            time.sleep(POLL)
        print(f"runcheck: {args.log}: the sim's token went away: the run is over", flush=True)
        return 0
    try:
        found = problems(args.log)
        print(f"runcheck: {summary(args.log)}")
    except reader.LogError as exc:
        found = [str(exc)]
    for line in found:
        print(f"runcheck: FAIL {line}")
    if not found:
        print("runcheck: pass (contract, both UAVs assigned, no separation below r_s)")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
