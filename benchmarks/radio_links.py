"""How late samples cross one lossy radio, per Zenoh link of the secure profile.

    sudo .venv/bin/python benchmarks/radio_links.py --loss 0.3 --delay 0.2 --duration 40
    sudo .venv/bin/python benchmarks/radio_links.py --link tls --link quic-mixed ...

Root (network namespaces: tests/netns.py, one UAV and its radio). For each link of
tests/test_netfaults.py ``SECURE_LINKS`` (the profile's TLS, and Zenoh's QUIC links with
the same certificates), the profile's router (its ACL off: this measures the link, the
attack tests the rules) runs in the ground's namespace and a client with the UAV's
identity in the UAV's; once joined, the radio gets its loss and delay (each way) and
both sides publish stamped samples at 20 Hz, express, priority interactive-high: the
ground two best-effort and two reliable streams (as targets and states), the UAV one of
each (as poses and statuses). Prints one JSON object a link: per stream, how many were
sent and received, and the latency percentiles [s] (the two namespaces share a clock).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from tests import netns
from tests.test_netfaults import SECURE_LINKS, secure_profile

# One side: argv = ROLE CONFIG DURATION; "ready" once declared, then (after a line on
# stdin: the radio's faults are on) publishes for DURATION s, waits 5 s for stragglers
# and prints its receive statistics as one JSON line.
NODE = """
import json, sys, threading, time, zenoh
role, path, duration = sys.argv[1], sys.argv[2], float(sys.argv[3])
cfg = zenoh.Config.from_file(path)
if role == "ground":
    cfg.insert_json5("access_control/enabled", "false")
mine, theirs = ("down", "up") if role == "ground" else ("up", "down")
got, lock = {}, threading.Lock()
def heard(s):
    t = time.time() - float(s.payload.to_bytes().split(b"|")[0])
    with lock:
        got.setdefault(str(s.key_expr).rsplit("/", 1)[1], []).append(t)
with zenoh.open(cfg) as s:
    s.declare_subscriber(f"probe/{theirs}/*", heard)
    kinds = {"be": zenoh.Reliability.BEST_EFFORT, "rel": zenoh.Reliability.RELIABLE}
    pubs = {
        f"{k}{i}": s.declare_publisher(
            f"probe/{mine}/{k}{i}", express=True, reliability=r,
            priority=zenoh.Priority.INTERACTIVE_HIGH,
            congestion_control=zenoh.CongestionControl.DROP if k == "be"
            else zenoh.CongestionControl.BLOCK,
        )
        for k, r in kinds.items() for i in range(2 if role == "ground" else 1)
    }
    print("ready", flush=True)
    sys.stdin.readline()
    sent, due, end = 0, time.time(), time.time() + duration
    while time.time() < end:
        for p in pubs.values():
            p.put(repr(time.time()).encode() + b"|" + b"x" * 120)
        sent += 1
        due += 0.05  # [s] 20 Hz
        time.sleep(max(0.0, due - time.time()))
    time.sleep(5.0)  # stragglers still in flight
    with lock:
        out = {k: sorted(v) for k, v in got.items()}
    print(json.dumps({"sent": sent, "got": out}), flush=True)
"""


def percentiles(lat: list[float], sent: int) -> dict[str, float | int]:
    """Received count and latency percentiles [s] of one stream; `sent` by its publisher."""
    n = len(lat)
    if not n:
        return {"sent": sent, "received": 0}
    at = lambda q: round(lat[min(n - 1, int(q * n))], 3)  # noqa: E731
    late = sum(x > 0.5 for x in lat) / n
    return {"sent": sent, "received": n, "p50": at(0.5), "p90": at(0.9), "p99": at(0.99),
            "max": round(lat[-1], 3), "late>0.5s": round(late, 3)}  # fmt: skip


def measure(link: str, loss: float, delay: float, duration: float, tmp: Path) -> dict[str, object]:
    """One link over one radio (module docstring): the statistics of every stream."""
    with netns.net(["uav1"]) as net:
        root = secure_profile(tmp / link, net, link)
        sides = {}
        for role, ns, ident in (("ground", None, "router"), ("uav", "uav1", "uav1")):
            cfg = str(root / ident / "zenoh.json5")
            cmd = [*net.exec_prefix(ns), sys.executable, "-c", NODE, role, cfg, str(duration)]
            p = subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
            assert p.stdout is not None and p.stdout.readline().strip() == "ready", role
            sides[role] = p
        net.set_radio("uav1", loss, delay)
        for p in sides.values():
            assert p.stdin is not None
            p.stdin.write("go\n")
            p.stdin.flush()
        outs = {r: json.loads(p.communicate(timeout=duration + 60)[0]) for r, p in sides.items()}
        radio = net.radio_counters("uav1")
    other = {"ground": "uav", "uav": "ground"}
    streams = {
        f"{'down' if r == 'uav' else 'up'} {k}": percentiles(v, outs[other[r]]["sent"])
        for r, o in outs.items()
        for k, v in sorted(o["got"].items())
    }
    return {"link": link, "loss": loss, "delay": delay, "duration": duration,
            "streams": streams, "radio": {k: radio[k] for k in ("a->b", "b->a")}}  # fmt: skip


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--link", action="append", choices=sorted(SECURE_LINKS), help="repeatable")
    p.add_argument("--loss", type=float, default=0.3, help="per packet, each way, in [0, 1]")
    p.add_argument("--delay", type=float, default=0.2, help="[s] wall, each way")
    p.add_argument("--duration", type=float, default=40.0, help="[s] of publishing")
    args = p.parse_args()
    with tempfile.TemporaryDirectory(prefix="radio-links-") as tmp:
        for link in args.link or list(SECURE_LINKS):
            out = measure(link, args.loss, args.delay, args.duration, Path(tmp))
            print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
