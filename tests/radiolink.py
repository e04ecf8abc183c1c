"""A radio between two network namespaces in user space: netem's loss and delay, by hand.

``python -m tests.radiolink NS_A DEV_A NS_B DEV_B [--seed S]`` (root) makes a TUN
device DEV_A in namespace NS_A and DEV_B in NS_B and forwards every IP packet
between them, as a veth pair would, with ``tc netem``'s two faults applied to each
direction on its own: independent loss with probability ``loss`` per packet and a
constant ``delay`` [s] of wall time. It exists because the kernel this project is
tested on has no ``sch_netem`` (``tc qdisc ... netem`` answers "Specified qdisc
kind is unknown"); where it does, the two are the same experiment.

Control on stdin, one command a line, each answered with one JSON line on stdout:

- ``set LOSS DELAY``: loss in [0, 1] (1 is a cut: every packet vanishes, the sockets
  at both ends stay open, as when a vehicle flies out of radio range), delay [s];
- ``stats``: the counters.

The first line on stdout is ``{"ready": ...}`` once both devices exist. End of
stdin (the test is gone) ends the process, and the devices go with it.
The loss draw is a seeded ``random.Random`` (``--seed``): the same packets in the
same order are dropped alike; the timing of real processes is not repeatable.
"""

from __future__ import annotations

import argparse
import ctypes
import fcntl
import heapq
import json
import os
import random
import select
import struct
import sys
import time

CLONE_NEWNET = 0x40000000
TUNSETIFF = 0x400454CA
IFF_TUN = 0x0001
IFF_NO_PI = 0x1000
MAX_PACKET = 65536  # [bytes]
MAX_QUEUE = 10_000  # packets in flight per direction before tail drop (netem's limit 1000)


def enter(ns: str) -> None:
    """Move this (single-threaded) process into network namespace `ns`."""
    libc = ctypes.CDLL(None, use_errno=True)
    fd = os.open(f"/run/netns/{ns}", os.O_RDONLY)
    try:
        if libc.setns(fd, CLONE_NEWNET) != 0:
            err = ctypes.get_errno()
            raise OSError(err, f"setns {ns}: {os.strerror(err)}")
    finally:
        os.close(fd)


def open_tun(name: str) -> int:
    """A TUN device `name` in the current namespace (gone when the fd closes)."""
    fd = os.open("/dev/net/tun", os.O_RDWR)
    fcntl.ioctl(fd, TUNSETIFF, struct.pack("16sH", name.encode(), IFF_TUN | IFF_NO_PI))
    os.set_blocking(fd, False)
    return fd


class Direction:
    """One way of the link: packets read from `src`, written to `dst` after the faults."""

    def __init__(self, name: str, src: int, dst: int) -> None:
        self.name = name
        self.src = src
        self.dst = dst
        self.received = 0
        self.dropped = 0  # by the loss draw
        self.overflow = 0  # queue full
        self.delivered = 0

    def counters(self) -> dict[str, int]:
        return {
            "received": self.received,
            "dropped": self.dropped,
            "overflow": self.overflow,
            "delivered": self.delivered,
        }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m tests.radiolink", description=__doc__)
    p.add_argument("ns_a")
    p.add_argument("dev_a")
    p.add_argument("ns_b")
    p.add_argument("dev_b")
    p.add_argument("--seed", type=int, default=1)
    args = p.parse_args(argv)
    enter(args.ns_a)
    fd_a = open_tun(args.dev_a)
    enter(args.ns_b)
    fd_b = open_tun(args.dev_b)
    rng = random.Random(args.seed)
    loss, delay = 0.0, 0.0
    ways = {fd_a: Direction("a->b", fd_a, fd_b), fd_b: Direction("b->a", fd_b, fd_a)}
    queue: list[tuple[float, int, int, bytes]] = []  # (due [s], seq, dst fd, packet)
    seq = 0
    stdin = sys.stdin.fileno()

    def say(obj: object) -> None:
        sys.stdout.write(json.dumps(obj) + "\n")
        sys.stdout.flush()

    def stats() -> dict[str, object]:
        return {
            "loss": loss,
            "delay": delay,
            "queued": len(queue),
            **{w.name: w.counters() for w in ways.values()},
        }

    say({"ready": [args.dev_a, args.dev_b]})
    while True:
        now = time.monotonic()
        while queue and queue[0][0] <= now:
            _, _, dst, pkt = heapq.heappop(queue)
            try:
                os.write(dst, pkt)
                ways[fd_a if dst == fd_b else fd_b].delivered += 1
            except OSError:
                pass  # the device is down (a namespace going away): a lost packet
        timeout = max(0.0, queue[0][0] - now) if queue else 1.0
        ready, _, _ = select.select([fd_a, fd_b, stdin], [], [], timeout)
        for fd in ready:
            if fd == stdin:
                line = sys.stdin.readline()
                if not line:
                    return 0
                words = line.split()
                if words[:1] == ["set"] and len(words) == 3:
                    loss, delay = float(words[1]), float(words[2])
                    say(stats())
                elif words == ["stats"]:
                    say(stats())
                else:
                    say({"error": f"unknown command {line.strip()!r}"})
                continue
            way = ways[fd]
            while True:
                try:
                    pkt = os.read(fd, MAX_PACKET)
                except BlockingIOError:
                    break
                except OSError:
                    break
                way.received += 1
                if loss > 0.0 and rng.random() < loss:
                    way.dropped += 1
                elif len(queue) >= MAX_QUEUE:
                    way.overflow += 1
                else:
                    heapq.heappush(queue, (time.monotonic() + delay, seq, way.dst, pkt))
                    seq += 1


if __name__ == "__main__":
    sys.exit(main())
