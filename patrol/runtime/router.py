"""``patrol router``: a Zenoh router in Python, where zenohd or its official image cannot be had.

A zenoh-python session opened in ``router`` mode routes between clients and peers as
zenohd does: the same Rust core at the version of the eclipse-zenoh package, so the
same protocol as the ``eclipse/zenoh`` image compose.yaml names. It is the fallback for
an air-gapped site (no image registry, no zenohd binary): the patrol image already
holds it (``deploy/compose.airgap.yaml``).

The flags are zenohd's, with zenohd's meaning:

- ``--listen EP`` (repeatable): endpoints to listen on (default: the config file's, else
  zenoh's router default ``tcp/[::]:7447``);
- ``--connect EP`` (repeatable): other routers to join;
- ``--no-multicast-scouting``: no multicast scouting (without it the config file or
  zenoh's default decides, as with zenohd);
- ``--zenoh-config FILE`` (also zenohd's ``--config FILE`` and ``-c FILE``, so that
  compose.yaml's router command runs unchanged on either): a Zenoh JSON5 config, the
  flags override it. Its ``mode`` is forced to ``router``.

``RUST_LOG`` (e.g. ``info``) turns on zenoh's own log on stderr, as for zenohd.
``python -m patrol.runtime.router [CONFIG] ...`` is the same command, with the config
file also accepted as the first argument. SIGTERM or SIGINT closes the session and
exits with status 0; an endpoint that does not parse, a port that is taken or a config
file that does not load is one line on stderr and status 2.
"""

from __future__ import annotations

import argparse
import json
import re
import signal
import sys
from collections.abc import Sequence
from typing import Any

from patrol.errors import UserError
from patrol.runtime import process as node

NAME = "router"


def settings(args: argparse.Namespace) -> dict[str, Any]:
    """The config keys the flags set (on top of the file), as plain data."""
    keys: dict[str, Any] = {"mode": "router"}
    if args.listen:
        keys["listen/endpoints"] = list(args.listen)
    if args.connect:
        keys["connect/endpoints"] = list(args.connect)
    if args.no_multicast_scouting:
        keys["scouting/multicast/enabled"] = False
    return keys


def config(args: argparse.Namespace) -> Any:
    """The zenoh.Config of the router; zenoh's errors become one-line UserErrors."""
    import zenoh

    try:
        cfg = zenoh.Config.from_file(args.zenoh_config) if args.zenoh_config else zenoh.Config()
    except zenoh.ZError as exc:
        raise UserError(f"--zenoh-config {args.zenoh_config}: {_line(exc)}") from None
    for key, value in settings(args).items():
        try:
            cfg.insert_json5(key, json.dumps(value))
        except zenoh.ZError as exc:
            raise UserError(f"{key} = {json.dumps(value)}: {_line(exc)}") from None
    return cfg


def _line(exc: BaseException) -> str:
    """zenoh's error text on one line, without the Rust source locations it appends."""
    text = " ".join(str(exc).split())
    if m := re.search(r'msg: "((?:[^"\\]|\\.)*)"', text):  # Json5Err(Message { msg: "..." })
        text = m.group(1)
    return re.sub(r"\s+at \S+\.rs:\d+\.?", "", text).strip()


def listening(cfg: Any) -> list[str]:
    """The router's listen endpoints as the config resolves them (per-mode defaults included)."""
    eps = json.loads(cfg.get_json("listen/endpoints"))
    return list(eps.get("router", []) if isinstance(eps, dict) else eps)


def run(args: argparse.Namespace) -> int:
    """Open the router, serve until SIGTERM / SIGINT, close it: exit status 0."""
    import zenoh

    cfg = config(args)
    zenoh.try_init_log_from_env()  # RUST_LOG, as zenohd reads it
    node.install_stop()
    try:
        session = zenoh.open(cfg)
    except zenoh.ZError as exc:
        raise UserError(f"cannot start the router: {_line(exc)}") from None
    except node.Stopped:
        return 0
    try:
        node.say(NAME, f"zid {session.zid()} listening on {', '.join(listening(cfg))}")
        while True:
            signal.pause()  # the SIGTERM / SIGINT handler raises Stopped
    except node.Stopped:
        node.quiet_stop()
    finally:
        session.close()
    node.say(NAME, "stopped")
    return 0


def add_args(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help="endpoint to listen on, repeatable (default: the config's, else tcp/[::]:7447)",
    )
    p.add_argument(
        "--connect", action="append", metavar="ENDPOINT", help="router to join, repeatable"
    )
    p.add_argument(
        "--no-multicast-scouting",
        action="store_true",
        help="disable multicast scouting (as zenohd's flag)",
    )
    p.add_argument(
        "--zenoh-config",
        "--config",
        "-c",
        dest="zenoh_config",
        metavar="FILE",
        help="Zenoh JSON5 config file (the flags override it); --config and -c as for zenohd",
    )


def register(sub: Any) -> None:
    p = sub.add_parser(
        "router", help="a Zenoh router in Python (zenohd's flags), where zenohd is not available"
    )
    add_args(p)
    p.set_defaults(func=run)


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m patrol.runtime.router``: the same as ``patrol router``."""
    p = argparse.ArgumentParser(
        prog="python -m patrol.runtime.router", description=__doc__.splitlines()[0]
    )
    p.add_argument("config", nargs="?", help="Zenoh JSON5 config file: the same as --zenoh-config")
    add_args(p)
    args = p.parse_args(argv)
    if args.config:
        if args.zenoh_config:
            p.error("give the config file once: CONFIG or --zenoh-config")
        args.zenoh_config = args.config
    try:
        return run(args)
    except UserError as exc:
        print(f"patrol router: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
