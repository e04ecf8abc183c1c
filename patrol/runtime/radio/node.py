"""One side of a UAV's radio bridge: its local router's samples to sealed datagrams and back.

``python -m patrol.runtime.radio`` (theory of operation: the package docstring)::

    python -m patrol.runtime.radio --side uav --uav uav1 --secure DIR \\
        --bind 10.0.1.2:7450 --peer 10.0.1.1:7450 --connect tls/localhost:7447

A client of its local router with its identity (the UAV's on the UAV, ``bridge-UAV`` on
the ground) and the UAV's radio key from that identity's directory; a UDP socket bound
to ``--bind`` and sending to ``--peer``. The peer is then the address of the newest
datagram that passed every check (a UAV's address may change; a refused datagram never
moves it). Samples are sealed and sent from the Zenoh callback that hears them (a
microsecond's work; a full socket buffer drops the datagram, counted); datagrams are
received, checked and published by the main loop. A refused datagram is one line (the
first ``LINES`` of each reason, then counted only) and nothing else; the exit line has
every count.
"""

from __future__ import annotations

import argparse
import secrets
import select
import socket
import sys
import threading
import time
from collections import Counter
from collections.abc import Sequence
from typing import Any

from patrol.errors import UserError
from patrol.runtime import cli_args, lifecycle, zenoh_config
from patrol.runtime.lifecycle import Shell
from patrol.runtime.radio import channel, frame, keys, routes
from patrol.runtime.secure.profile import identity_config

LINES = 10  # refusal lines per reason before they are counted only
POLL = 0.5  # [s] the receive loop's wait, between stop checks


def build_parser() -> argparse.ArgumentParser:
    p = cli_args.parser("python -m patrol.runtime.radio", __doc__)
    p.add_argument("--side", choices=routes.SIDES, required=True, help="which end of the radio")
    p.add_argument("--uav", required=True, help="the UAV whose radio this is")
    p.add_argument("--bind", required=True, metavar="HOST:PORT", help="UDP address to receive on")
    p.add_argument(
        "--peer",
        metavar="HOST:PORT",
        help="the other end (default: where the first good datagram came from)",
    )
    zenoh_config.add_args(p)
    return p


def address(text: str, flag: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise UserError(f"{flag}: {text!r} is not HOST:PORT")
    return host.strip("[]"), int(port)


def now_us() -> int:
    return time.time_ns() // 1000


class Bridge:
    """The socket, the sender and the receiver of one side, and what they counted."""

    def __init__(self, shell: Shell, key: keys.RadioKey, side: str, sock: socket.socket) -> None:
        self.shell, self.side, self.sock = shell, side, sock
        self.sender = channel.Sender(key, side, secrets.randbelow(frame.SESSIONS))
        self.receiver = channel.Receiver(key, side)
        self.peer: tuple[str, int] | None = None
        self.sent: Counter[str] = Counter()
        self._lock = threading.Lock()  # the sequence numbers: Zenoh calls back on its threads

    def send(self, sample: Any) -> None:
        """A Zenoh callback: seal the sample and send it, never waiting."""
        key = str(sample.key_expr)
        if not routes.sends(self.side, self.receiver.key.uav, key):
            return
        with self._lock:
            datagram = self.sender.seal(key, sample.payload.to_bytes(), now_us())
            peer = self.peer
        if peer is None:
            self.sent["no peer yet"] += 1
            return
        try:
            self.sock.sendto(datagram, peer)
            self.sent["sent"] += 1
        except (BlockingIOError, OSError):
            self.sent["dropped by the socket"] += 1

    def serve(self, publish: Any) -> None:
        """Receive, check and publish until stopped."""
        while True:
            ready, _, _ = select.select([self.sock], [], [], POLL)
            if not ready:
                continue
            try:
                datagram, addr = self.sock.recvfrom(65536)
            except (BlockingIOError, OSError):
                continue
            out = self.receiver.take(datagram, now_us())
            if isinstance(out, channel.Sample):
                with self._lock:
                    self.peer = addr[:2]
                publish(out.key_expr, out.payload)
            elif out.reason != channel.REORDERED:
                n = self.receiver.refused[out.reason]
                if n <= LINES:
                    more = "; further ones counted only" if n == LINES else ""
                    why = f"{out.reason}: {out.detail}{more}"
                    self.shell.say(f"refused a datagram from {addr[0]}: {why}")

    def summary(self) -> str:
        r = self.receiver
        refused = ", ".join(f"{k} {v}" for k, v in sorted(r.refused.items())) or "none"
        sent = ", ".join(f"{k} {v}" for k, v in sorted(self.sent.items())) or "none"
        return f"delivered {r.delivered}; refused: {refused}; sending: {sent}"


def serve(shell: Shell, argv: Sequence[str] | None) -> None:
    args = build_parser().parse_args(argv)
    bus = zenoh_config.from_args(args)
    if not bus.secure:
        raise UserError("--secure DIR is required: the bridge seals with the profile's radio key")
    identity = args.uav if args.side == routes.UAV else f"bridge-{args.uav}"
    key = keys.load(identity_config(bus.secure, identity).parent)
    if key.uav != args.uav:
        raise UserError(f"the radio key of {identity} is {key.uav}'s, not {args.uav}'s")
    cfg = zenoh_config.config(bus, identity)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    shell.on_close(sock.close)
    try:
        sock.bind(address(args.bind, "--bind"))
    except OSError as exc:
        raise UserError(f"--bind {args.bind}: {exc.strerror}") from None
    sock.setblocking(False)
    bridge = Bridge(shell, key, args.side, sock)
    if args.peer:
        bridge.peer = address(args.peer, "--peer")
    shell.stop_on_signals()
    session = shell.open_session(cfg, then=lambda: shell.say(bridge.summary()))
    for k in routes.subscriptions(args.side, args.uav):
        session.declare_subscriber(k, bridge.send)
    pubs: dict[str, Any] = {}

    def publish(key_expr: str, payload: bytes) -> None:
        if key_expr not in pubs:
            pubs[key_expr] = session.declare_publisher(key_expr, **zenoh_config.stream_qos())
        pubs[key_expr].put(payload)

    shell.say(f"{args.side} side of {args.uav}'s radio on udp/{args.bind}, key id {key.key_id}")
    bridge.serve(publish)


def main(argv: Sequence[str] | None = None) -> int:
    return lifecycle.run("radio", serve, argv)


if __name__ == "__main__":
    sys.exit(main())
