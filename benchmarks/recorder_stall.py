"""A long `patrol up` with its recorder frozen (SIGSTOP) for a while, more than once.

    .venv/bin/python benchmarks/recorder_stall.py --duration 600 --speedup 1 \\
        --stall 15 --at 120 --at 360 [--log logs/stall.mcap]

Flies ``patrol up`` (the paper scenario) for ``--duration`` s of sim time and freezes its
recorder for ``--stall`` s of wall time at each ``--at`` s of sim time (past Zenoh's 10 s
lease when the stall is longer). Then reads the log and checks what the recorder
promises (docs/reliability.md): every vehicle state the sim published outside the
spans the recorder says it missed is in the log, and those spans, one per stall, are in
its ``patrol.missing`` metadata. Prints one JSON object: the spans, the states expected
outside them and the states missing there (0 when the promise holds), and the exit
status of ``patrol up``; exit status 0 when the promise holds.
tests/test_record_integrity.py has the small version (one stall, sim and recorder only).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import zenoh

from patrol import wire
from patrol.log import reader
from patrol.runtime import lifecycle, zenoh_config
from patrol.wire import scenario as scen


def _args() -> argparse.Namespace:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", type=float, default=600.0, help="[s] of sim time")
    ap.add_argument("--speedup", type=float, default=1.0)
    ap.add_argument("--stall", type=float, default=15.0, help="[s] of wall time, each")
    ap.add_argument("--at", type=float, action="append", help="[s] of sim time, repeatable")
    ap.add_argument("--log", default="logs/stall.mcap")
    return ap.parse_args()


def _recorder_pid(up: subprocess.Popen[bytes]) -> int:
    """The pid of `patrol up`'s recorder (its child running ``-m recorder``)."""
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline:
        kids = Path(f"/proc/{up.pid}/task/{up.pid}/children").read_text().split()
        for pid in kids:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
            if b"recorder" in cmd and b"-m" in cmd:
                return int(pid)
        time.sleep(0.1)
    raise SystemExit("no recorder under patrol up")


def _fly(args: argparse.Namespace, hub: str) -> tuple[int, list[tuple[float, float]]]:
    """Run patrol up, freezing its recorder at each --at; its exit status and the stalls
    as (sim time frozen, sim time continued) [s] as the bus saw them."""
    cmd = [sys.executable, "-m", "patrol.cli", "up", "--duration", repr(args.duration)]
    cmd += ["--speedup", repr(args.speedup), "--log", args.log, "--hub", hub, "--no-status"]
    up = subprocess.Popen(cmd, stdin=subprocess.DEVNULL)
    rec = _recorder_pid(up)
    bus = zenoh_config.BusConfig(mode="peer", connect=(hub,))
    stalls: list[tuple[float, float]] = []
    with zenoh.open(zenoh_config.config(bus)) as s:
        clock = s.declare_subscriber(wire.CLOCK_KEY, zenoh.handlers.RingChannel(1))
        t = 0.0

        def now() -> float:
            nonlocal t
            for smp in lifecycle.drain(clock):
                t = wire.decode(wire.CLOCK_KEY, smp.payload.to_bytes()).stamp  # type: ignore[attr-defined]
            return t

        for at in sorted(args.at or [120.0, 360.0]):
            while now() < at and up.poll() is None:
                time.sleep(0.05)
            os.kill(rec, signal.SIGSTOP)
            frozen_at, start = now(), time.monotonic()
            while time.monotonic() - start < args.stall:
                now()
                time.sleep(0.05)
            os.kill(rec, signal.SIGCONT)
            stalls.append((frozen_at, now()))
    return up.wait(), stalls


def main() -> int:
    args = _args()
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        hub = f"tcp/127.0.0.1:{sock.getsockname()[1]}"
    Path(args.log).parent.mkdir(parents=True, exist_ok=True)
    rc, stalls = _fly(args, hub)
    log = reader.read(args.log)
    spans = [(m.start, m.end) for m in log.missing]
    dt = scen.load("paper").dt
    ends = {u: 0.0 for u in log.scenario.vehicle_ids()}
    seen: dict[str, set[int]] = {u: set() for u in ends}
    for r in log.records:
        u = wire.uav_of_key(r.topic)
        if u in seen and r.topic == wire.state_key(u):
            seen[u].add(round(r.log_time / dt))
            ends[u] = max(ends[u], r.log_time)

    def outside(k: int) -> bool:
        t = k * dt
        return all(not (a is not None and b is not None and a < t < b) for a, b in spans)

    expected = missing = 0
    for u, ks in seen.items():
        want = [k for k in range(round(ends[u] / dt) + 1) if outside(k)]
        expected += len(want)
        missing += sum(1 for k in want if k not in ks)
    ok = rc == 0 and missing == 0 and len(spans) >= len(stalls)
    print(
        json.dumps(
            {
                "patrol_up_exit": rc,
                "stalls_seen_on_the_bus": stalls,
                "spans_reported": spans,
                "states_expected_outside": expected,
                "states_missing_outside": missing,
                "holds": ok,
            }
        )
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
