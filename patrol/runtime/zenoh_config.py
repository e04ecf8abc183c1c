"""The bus configuration of a process, and the Zenoh session config it gives.

``add_args`` adds the shared flags (as zenoh-python's ``examples/common/common.py``);
``from_args`` turns the flags and the environment into a ``BusConfig``, once, at the
edge; ``config(bus, identity, listen_default)`` turns that into a ``zenoh.Config``.
Nothing below the edge sees a Namespace.

The embedded default needs no router: peer mode on loopback, multicast
scouting off, explicit endpoints. Every process listens on an ephemeral
loopback port and connects to the hub endpoint ``tcp/127.0.0.1:7447`` (the
sim listens there by default); gossip then links the peers directly, so the
loss of any one process (the sim included) does not cut the others apart.
A process that starts before its hub or router retries for ever: each
connect attempt times out after 1 s (``connect/timeout_ms``); a peer session
opens anyway and keeps connecting in the background, a client session is
re-opened in a loop by ``patrol.runtime.lifecycle.open_session`` (a Python loop, so
SIGTERM still stops a process that is waiting).

To join a router on another machine: ``--mode client --connect tcp/HOST:7447``,
or a Zenoh config file with ``--zenoh-config``; the environment variables
PATROL_ZENOH_MODE, PATROL_ZENOH_CONNECT, PATROL_ZENOH_LISTEN (comma separated)
and PATROL_ZENOH_CONFIG give the same defaults (for a companion computer).

The secure profile (``--secure DIR``, or PATROL_SECURE; patrol.runtime.secure):
the process opens its session with the config of its own identity from the
directory ``patrol secure init`` wrote: a TLS client of the router with its
certificate, nothing else. ``--connect`` still overrides where the router is
(a TLS endpoint); ``--mode peer``, ``--listen`` and ``--zenoh-config`` are
refused with it, since a peer or a listener would let others reach the process
around the router's access control.
"""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import dataclass
from typing import Any

from patrol.errors import UserError

HUB = "tcp/127.0.0.1:7447"
ENDPOINT_PROTOCOLS = ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream", "serial")


@dataclass(frozen=True)
class BusConfig:
    """How a process joins the bus, as given (by flags or environment); unset fields take
    the defaults of ``settings``."""

    mode: str | None = None  # "peer" or "client" (None: peer; the router's is "router")
    connect: tuple[str, ...] = ()  # endpoints to connect to (none: the hub)
    listen: tuple[str, ...] = ()  # endpoints to listen on (none: the process's default)
    secure: str | None = None  # secure profile directory (patrol secure init)
    file: str | None = None  # Zenoh JSON5 config file, the base the fields override
    multicast: bool | None = False  # multicast scouting (None: the file's or zenoh's)


def env_list(name: str) -> tuple[str, ...]:
    """A comma-separated environment variable, as endpoints."""
    raw = os.environ.get(name, "")
    return tuple(e.strip() for e in raw.split(",") if e.strip())


def add_args(parser: argparse.ArgumentParser) -> None:
    """The shared flags: --zenoh-config, --secure, --mode, --connect, --listen."""
    g = parser.add_argument_group("zenoh")
    g.add_argument(
        "--zenoh-config",
        default=os.environ.get("PATROL_ZENOH_CONFIG"),
        help="Zenoh JSON5 config file (flags below override it)",
    )
    g.add_argument(
        "--secure",
        default=os.environ.get("PATROL_SECURE"),
        metavar="DIR",
        help="secure profile: this process's identity from DIR (patrol secure init DIR)",
    )
    g.add_argument(
        "--mode",
        dest="zenoh_mode",
        choices=("peer", "client"),
        default=os.environ.get("PATROL_ZENOH_MODE"),
        help="zenoh mode (default peer)",
    )
    g.add_argument(
        "--connect",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help=f"endpoint to connect to, repeatable (default {HUB})",
    )
    g.add_argument(
        "--listen",
        action="append",
        default=None,
        metavar="ENDPOINT",
        help="endpoint to listen on, repeatable (default an ephemeral loopback port)",
    )


def from_args(args: argparse.Namespace) -> BusConfig:
    """The bus configuration of the shared flags (``add_args``), the environment's where a
    flag is not given."""
    return BusConfig(
        mode=args.zenoh_mode,
        connect=tuple(args.connect or env_list("PATROL_ZENOH_CONNECT")),
        listen=tuple(args.listen or env_list("PATROL_ZENOH_LISTEN")),
        secure=args.secure or None,
        file=args.zenoh_config or None,
    )


def settings(bus: BusConfig, listen_default: list[str] | None = None) -> dict[str, Any]:
    """The resolved settings (mode, connect, listen, file) as plain data, for logs and tests."""
    connect = list(bus.connect) or [HUB]
    mode = bus.mode or "peer"
    # a process's default listen endpoint (the sim's hub) applies to the peer mesh only:
    # a client talks to its router and listens on nothing unless told to
    default = (listen_default or []) if mode == "peer" else []
    listen = list(bus.listen) or default
    if not listen and mode == "peer":
        listen = ["tcp/127.0.0.1:0"]
    # do not connect to ourselves
    connect = [c for c in connect if c not in listen]
    return {"mode": mode, "connect": connect, "listen": listen, "file": bus.file}


def secure_config(bus: BusConfig, identity: str | None) -> Any:
    """The zenoh.Config of `identity` from ``--secure DIR`` (module docstring)."""
    import zenoh

    from patrol.runtime.secure import SecureError
    from patrol.runtime.secure.profile import identity_config

    if identity is None:
        raise SecureError("--secure: this command has no identity in the secure profile")
    if bus.mode not in (None, "client"):
        raise SecureError("--secure: processes are clients of the router; --mode peer is refused")
    if bus.listen:
        raise SecureError("--secure: a process listens on nothing; --listen is refused")
    if bus.file:
        raise SecureError("--secure and --zenoh-config: give one of them")
    assert bus.secure is not None
    path = identity_config(bus.secure, identity)
    for ep in bus.connect:
        if not ep.startswith("tls/"):
            raise SecureError(f"--connect: {ep!r} is not a TLS endpoint (tls/HOST:PORT)")
    try:
        cfg = zenoh.Config.from_file(str(path))
    except zenoh.ZError as exc:
        raise SecureError(f"--secure: {path}: not a valid Zenoh config: {exc}") from None
    if bus.connect:
        cfg.insert_json5("connect/endpoints", json.dumps(list(bus.connect)))
    cfg.insert_json5("connect/timeout_ms", "1000")  # [ms] per attempt; see the module docstring
    return cfg


def config(
    bus: BusConfig, identity: str | None = None, listen_default: list[str] | None = None
) -> Any:
    """The zenoh.Config of `bus` (zenoh is imported here, not at module import).

    `identity` is the process's name in the secure profile (``sim``, ``planner``,
    ``recorder``, ``operator``, ``replay`` or the UAV id), used with ``--secure``;
    `listen_default` its listen endpoints in the peer mesh when none are given (the sim's
    hub). UserError for an endpoint that does not parse or a config zenoh refuses.
    """
    import zenoh

    if bus.secure:
        return secure_config(bus, identity)
    s = settings(bus, listen_default)
    for flag in ("connect", "listen"):
        for ep in s[flag]:
            proto, _, addr = ep.partition("/")
            if not (proto and addr) or proto not in ENDPOINT_PROTOCOLS:
                raise UserError(
                    f"--{flag}: {ep!r} is not a Zenoh endpoint such as tcp/127.0.0.1:7447"
                )
    try:
        cfg = zenoh.Config.from_file(s["file"]) if s["file"] else zenoh.Config()
        cfg.insert_json5("mode", json.dumps(s["mode"]))
        if bus.multicast is not None:
            cfg.insert_json5("scouting/multicast/enabled", json.dumps(bus.multicast))
        cfg.insert_json5("connect/endpoints", json.dumps(s["connect"]))
        cfg.insert_json5("connect/timeout_ms", "1000")  # [ms] per attempt; module docstring
        if s["mode"] == "peer" or s["listen"]:
            cfg.insert_json5("listen/endpoints", json.dumps(s["listen"]))
    except zenoh.ZError as exc:
        first = str(exc).split(" at /", 1)[0]
        raise UserError(f"zenoh configuration: {first}") from None
    return cfg


def control_qos() -> dict[str, Any]:
    """Publisher options of the control loop (clock, vehicle state, command): express,
    reliable, and a priority above the default, so that bulk or junk traffic at the default
    priority queues behind them on every link and cannot make them drop. The sim's clock and
    states are the log's truth (the report's separation): under a junk flood the recorder
    must get every one (tests/test_faults.py), so they wait for room (BLOCK) rather than
    drop, which best effort would (``stream_qos``)."""
    import zenoh

    return {
        "express": True,
        "priority": zenoh.Priority.INTERACTIVE_HIGH,
        "congestion_control": zenoh.CongestionControl.BLOCK,
    }


def stream_qos() -> dict[str, Any]:
    """Publisher options of the real-time streams that cross the radio, the onboards' poses
    and the planner's targets: those of the control loop, but best effort. Each sample is
    superseded by the next one a control period later (a target is re-sent every
    ``target_period`` as a heartbeat), so a lost one is not worth waiting for: over TCP a
    lost segment holds back every sample behind it (head-of-line blocking, then
    retransmission back-off), so on a lossy radio poses would reach the planner seconds
    old and it would hold the UAVs as silent. Zenoh puts best-effort samples on a
    best-effort link where the session has one (a UDP link beside the TCP one: README
    "Reliability", "Network faults"), else on the reliable link, where nothing is lost to
    the network (loopback, a wired vehicle bus, the secure profile's TLS:
    patrol.runtime.secure.profile).

    Best effort is droppable in Zenoh's queues (``is_droppable``: a full queue drops the
    sample after ``wait_before_drop`` instead of blocking), whatever the congestion control
    says: DROP says so. Under a junk flood the recorder may therefore miss poses and
    targets (never clock ticks or states: ``control_qos``)."""
    import zenoh

    return {
        "express": True,
        "priority": zenoh.Priority.INTERACTIVE_HIGH,
        "congestion_control": zenoh.CongestionControl.DROP,
        "reliability": zenoh.Reliability.BEST_EFFORT,
    }


def event_qos() -> dict[str, Any]:
    """Publisher options of the run's events (status, assignment, conflict): above default."""
    import zenoh

    return {"priority": zenoh.Priority.DATA_HIGH}


def record_qos() -> dict[str, Any]:
    """Publisher options of the one-shot events the record must hold (the planner's
    assignments, conflicts and removals, the operator log): those of ``event_qos``, and
    they wait for room rather than drop (BLOCK; Zenoh's default drops a sample its queue
    has no room for, so a burst of operator requests lost events). They are few and small,
    and published from the planner's main loop, never from a control loop's callback."""
    import zenoh

    return {**event_qos(), "congestion_control": zenoh.CongestionControl.BLOCK}
