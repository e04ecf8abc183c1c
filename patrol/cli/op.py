"""``patrol op ...``: send one operator request to the running planner and print its answer.

Exit status: 0 accepted, 1 rejected by the planner, 2 a usage mistake
(``patrol: error: ...``), 3 no planner answered within ``--timeout``.
``patrol op takeoff|land UAV`` go to that UAV's onboard process instead (its
vehicle link: onboard/vehicle_ops.py), with the same exit statuses.
"""

from __future__ import annotations

import argparse
import getpass
import json
import math
import re
import sys
import time
from typing import Any

import msgspec

from patrol.errors import UserError
from patrol.runtime import zenoh_config
from patrol.wire import scenario as scen
from patrol.wire.operator import (
    DEFAULT_OPERATOR,
    Exclude,
    GetStatus,
    Home,
    Include,
    OperatorReply,
    Pause,
    PlannerState,
    Request,
    RequestError,
    Resume,
    SetRegion,
    SetWeights,
    decode_reply,
)

EXIT_REJECTED = 1
EXIT_NO_PLANNER = 3
_NAME = re.compile(r"^[A-Za-z0-9_.@-]{1,64}$")


def _operator(args: argparse.Namespace) -> str:
    name = args.operator
    if name is None:
        try:
            name = getpass.getuser()
        except Exception:  # no user name in the environment
            name = DEFAULT_OPERATOR
    if not _NAME.match(name):
        raise UserError(f"--operator: {name!r} is not 1-64 of letters, digits, _ . @ -")
    return str(name)


def build_request(args: argparse.Namespace) -> Request:
    """The request of a parsed ``patrol op`` command line (wall-clock stamp)."""
    who, stamp = _operator(args), time.time()
    verb = args.op_verb
    if verb == "weights":
        for i, w in enumerate(args.weights):
            if not math.isfinite(w):
                raise UserError(f"weights[{i}]: {w} is not a finite number")
        return SetWeights(weights=list(args.weights), operator=who, stamp=stamp)
    if verb == "exclude":
        return Exclude(sector=args.sector, operator=who, stamp=stamp)
    if verb == "include":
        return Include(sector=args.sector, operator=who, stamp=stamp)
    if verb == "region":
        sectors, weights = scen.load_region(args.file)
        return SetRegion(sectors=sectors, weights=weights, operator=who, stamp=stamp)
    if verb == "pause":
        return Pause(uav=args.uav, operator=who, stamp=stamp)
    if verb == "resume":
        return Resume(uav=args.uav, operator=who, stamp=stamp)
    if verb == "home":
        return Home(uav=args.uav, operator=who, stamp=stamp)
    return GetStatus(operator=who, stamp=stamp)


def ask(session: Any, request: Request, timeout: float) -> tuple[OperatorReply | None, str | None]:
    """Send `request` and wait for the planner's reply until `timeout` [s] has passed.

    Returns (reply, replier zid); (None, None) when no planner answered in time.
    """
    import zenoh

    from patrol import wire

    deadline = time.monotonic() + timeout
    querier = session.declare_querier(wire.OPERATOR_REQUEST_KEY, timeout=timeout)
    try:
        # A fresh session learns of the planner's queryable shortly after it connects.
        while not querier.matching_status.matching:
            if time.monotonic() >= deadline:
                return None, None
            time.sleep(0.01)
        left = max(0.05, deadline - time.monotonic())
        try:
            info: Any = zenoh.SourceInfo(session.id, 1)
        except Exception:  # unstable API
            info = None
        replies = session.get(
            wire.OPERATOR_REQUEST_KEY,
            payload=wire.encode(request),
            timeout=left,
            source_info=info,
        )
        for r in replies:
            if r.ok is not None:
                rid = r.replier_id
                return decode_reply(r.ok.payload.to_bytes()), (
                    str(rid.zid) if rid is not None else None
                )
        return None, None
    finally:
        querier.undeclare()


def format_state(st: PlannerState) -> str:
    lines = [f"t={st.stamp:.2f} s  {len(st.sectors)} sectors, excluded {st.excluded or 'none'}"]
    for i, (p, w) in enumerate(zip(st.sectors, st.weights, strict=True)):
        mark = "  excluded" if i in st.excluded else ""
        lines.append(f"  sector {i:3d} ({p[0]:7.2f}, {p[1]:7.2f})  W={w:.4f}{mark}")
    for u in st.uavs:
        pos = f"({u.position[0]:.2f}, {u.position[1]:.2f})" if u.position else "unknown"
        sector = "-" if u.sector is None else str(u.sector)
        extra = f" {u.role}" if u.role else ""
        lines.append(
            f"  {u.uav}: {u.mode}, sector {sector}, target {u.target_mode or '-'}{extra}, "
            f"at {pos}, {u.visits} visits"
        )
    return "\n".join(lines)


def cmd_vehicle(args: argparse.Namespace) -> int:
    """``patrol op takeoff|land UAV``: asks that UAV's onboard process (onboard/vehicle_ops.py)."""
    if not args.timeout > 0:
        raise UserError(f"--timeout: {args.timeout} is not > 0")
    who = _operator(args)
    import zenoh

    from onboard.vehicle_ops import ask as ask_vehicle

    with zenoh.open(zenoh_config.config(args)) as session:
        rep = ask_vehicle(session, args.uav, args.op_verb, who, args.timeout)
    if rep is None:
        msg = f"no onboard process of {args.uav!r} answered within {args.timeout:g} s"
        if args.json:
            print(json.dumps({"accepted": False, "error": msg}))
        print(f"patrol op: {msg}", file=sys.stderr)
        return EXIT_NO_PLANNER
    if args.json:
        print(json.dumps(msgspec.to_builtins(rep)))
    else:
        verdict = "accepted" if rep.accepted else "rejected"
        print(f"{rep.uav} {rep.action}: {verdict}: {rep.reason}")
    return 0 if rep.accepted else EXIT_REJECTED


def cmd_op(args: argparse.Namespace) -> int:
    if args.op_verb in ("takeoff", "land"):
        return cmd_vehicle(args)
    if not args.timeout > 0:
        raise UserError(f"--timeout: {args.timeout} is not > 0")
    request = build_request(args)
    import zenoh

    with zenoh.open(zenoh_config.config(args)) as session:
        try:
            rep, replier = ask(session, request, args.timeout)
        except RequestError as exc:
            print(f"patrol op: {exc}", file=sys.stderr)
            return EXIT_NO_PLANNER
    if rep is None:
        msg = f"no planner answered within {args.timeout:g} s"
        if args.json:
            print(json.dumps({"accepted": False, "error": msg}))
        print(f"patrol op: {msg}", file=sys.stderr)
        return EXIT_NO_PLANNER
    if args.json:
        doc = msgspec.to_builtins(rep)
        doc["replier"] = replier
        print(json.dumps(doc))
    else:
        verdict = "accepted" if rep.accepted else "rejected"
        print(f"{rep.op}: {verdict}: {rep.reason}")
        if rep.state is not None and (rep.op == "status" or args.verbose):
            print(format_state(rep.state))
    return 0 if rep.accepted else EXIT_REJECTED


def register(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "op",
        help="operator in the loop: send one request to the running planner",
        description=__doc__.splitlines()[0] + " " + " ".join(__doc__.splitlines()[2:4]),
    )
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--operator", help="your name in the log (default $USER)")
    common.add_argument(
        "--timeout", type=float, default=5.0, help="seconds to wait for the planner (default 5)"
    )
    common.add_argument("--json", action="store_true", help="print the reply as one JSON line")
    common.add_argument(
        "-v", "--verbose", action="store_true", help="print the resulting state too"
    )
    zenoh_config.add_args(common)
    verbs = p.add_subparsers(dest="op_verb", required=True)
    s = verbs.add_parser("weights", parents=[common], help="set the sector weights (sum 1)")
    s.add_argument("weights", nargs="+", type=float, metavar="W", help="one per sector")
    s = verbs.add_parser("exclude", parents=[common], help="stop visiting a sector")
    s.add_argument("sector", type=int)
    s = verbs.add_parser("include", parents=[common], help="visit an excluded sector again")
    s.add_argument("sector", type=int)
    s = verbs.add_parser("region", parents=[common], help="replace the region (TOML/JSON file)")
    s.add_argument("file", help="file with [region] (grid or waypoints) and optional weights")
    for verb, what in (
        ("pause", "hold a UAV in place"),
        ("resume", "let a paused or homed UAV patrol again"),
        ("home", "send a UAV to its start, then hold"),
    ):
        s = verbs.add_parser(verb, parents=[common], help=what)
        s.add_argument("uav")
    verbs.add_parser("status", parents=[common], help="print the planner's state")
    for verb, what in (
        ("takeoff", "ask a UAV's onboard (MAVLink link) to set GUIDED/OFFBOARD, arm, take off"),
        ("land", "ask a UAV's onboard (MAVLink link) to land"),
    ):
        s = verbs.add_parser(verb, parents=[common], help=what)
        s.add_argument("uav")
    p.set_defaults(func=cmd_op)
