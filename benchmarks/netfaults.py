"""The issue's long network-fault run: lossy, delayed radios for a whole patrol.

    sudo .venv/bin/python benchmarks/netfaults.py --duration 600 --loss 0.3 --delay 0.2
    sudo .venv/bin/python benchmarks/netfaults.py --scenario FILE ...   # e.g. other timeouts
    sudo .venv/bin/python benchmarks/netfaults.py --secure ...   # the secure profile
    sudo .venv/bin/python benchmarks/netfaults.py --secure --topology flat --link quic ...

Root (network namespaces). The same set-up as tests/test_netfaults.py (tests/netns.py:
the ground's router, planner, recorder and sim; a namespace per UAV with its router and
onboard; radios with netem's loss and delay in user space) for the built-in
``three_uavs`` scenario at speed-up 1 (the radio's delay is wall time). Prints one JSON
object: minimum separation and time below r_s (from the MCAP log, patrol.analysis.report),
assignments per UAV and the last one's time, time in hold per UAV, and each radio's
packet counters (received, dropped by the loss draw, delivered; a->b is ground to UAV).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import tempfile
import time
from contextlib import AbstractContextManager
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from patrol import wire
from patrol.analysis import report
from tests import netns
from tests.test_netfaults import (
    SCENARIO,
    SECURE_LINKS,
    TOPOLOGIES,
    UAVS,
    Team,
    secure_team,
    separation,
    team,
    until,
)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=600.0, help="sim = wall seconds")
    p.add_argument("--loss", type=float, default=0.3, help="per packet, each way, in [0, 1]")
    p.add_argument("--delay", type=float, default=0.2, help="[s] wall, each way")
    p.add_argument(
        "--scenario", default=SCENARIO, help="built-in name or file (vehicles uav1..uav3)"
    )
    p.add_argument(
        "--tcp-only",
        action="store_true",
        help="the radios without their UDP link (the set-up of before, for comparison)",
    )
    p.add_argument(
        "--secure",
        action="store_true",
        help="the secure profile (mTLS, the router's ACL; every process a client of the "
        "ground's router, the onboards over their radios) instead of the insecure one",
    )
    p.add_argument(
        "--topology",
        choices=TOPOLOGIES,
        default="bridge",
        help="with --secure: bridge (a router per UAV joined to the ground's over TLS, and the "
        "radio bridge's datagrams beside it) or flat (every process a client of the ground's "
        "router, the onboards over their radios)",
    )
    p.add_argument(
        "--link",
        choices=sorted(SECURE_LINKS),
        default="tls",
        help="with --secure --topology flat: the link (tls: as patrol secure init writes it)",
    )
    p.add_argument("--keep", help="directory for the log and the processes' stderr")
    return p


def main() -> int:
    args = build_parser().parse_args()
    # SIGTERM unwinds like Ctrl-C, so the processes stop and the namespaces are deleted
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(1))
    tmp = Path(args.keep or tempfile.mkdtemp(prefix="netfaults-"))
    tmp.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    with netns.net(UAVS) as net, run(args, tmp, net) as t:
        until(
            t,
            lambda: t.procs["sim"].p.poll() is not None,
            "the sim to run its duration",
            timeout=args.duration * 2 + 120.0,
            may_end="sim",
        )
        counters = {u: net.radio_counters(u) for u in UAVS}
    rep = separation(t.log_path)
    recs = [x.msg for x in report.load(t.log_path).records if isinstance(x.msg, wire.Assignment)]
    out = {
        "scenario": args.scenario,
        "duration": args.duration,
        "loss": args.loss,
        "delay": args.delay,
        "profile": profile(args),
        "radio": radio(args),
        "wall": round(time.monotonic() - t0, 1),
        "min_separation": rep.min_separation,
        "min_separation_pair": rep.min_separation_pair,
        "time_below_r_s": rep.time_below_r_s,
        "assignments": {u: len([a for a in recs if a.uav == u]) for u in UAVS},
        "last_assignment": {
            u: max((a.stamp for a in recs if a.uav == u), default=None) for u in UAVS
        },
        "hold": rep.idle_time,
        "radios": {u: {k: c[k] for k in ("a->b", "b->a")} for u, c in counters.items()},
        "log": str(t.log_path),
    }
    print(json.dumps(out, indent=1))
    return 0


def run(args: argparse.Namespace, tmp: Path, net: netns.Net) -> AbstractContextManager[Team]:
    """The team of the flags, on the namespaces `net`, its files in `tmp`."""
    faults = (args.loss, args.delay)
    if args.secure:
        return secure_team(tmp, net, args.duration, args.scenario, args.link, faults, args.topology)
    return team(tmp, net, args.duration, args.scenario, udp=not args.tcp_only, faults=faults)


def profile(args: argparse.Namespace) -> str:
    if not args.secure:
        return "insecure"
    return f"secure ({args.topology}{', ' + args.link if args.topology == 'flat' else ''})"


def radio(args: argparse.Namespace) -> str:
    """What crosses each radio: the links of the profile."""
    if args.secure and args.topology == "bridge":
        return "tls+bridge datagrams"
    if args.secure:
        return "+".join(proto for proto, _ in SECURE_LINKS[args.link])
    return "tcp" if args.tcp_only else "tcp+udp"


if __name__ == "__main__":
    sys.exit(main())
