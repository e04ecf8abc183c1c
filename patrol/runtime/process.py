"""What every distributed process shares: stopping on signals, decoding at the edge, draining.

The processes (``python -m sim``, ``-m onboard``, ``-m planner``,
``-m recorder``) are thin shells over the pure cores. Each one:

- turns SIGTERM and SIGINT into a ``Stopped`` exception (``install_stop``),
  which also interrupts a blocking ``recv()`` on a Zenoh channel, so the
  ``finally:`` around the session always runs and closes it;
- hands every sample to a Zenoh channel (``RingChannel`` for latest-value
  topics, ``FifoChannel`` where nothing may be lost) and pulls from it in its
  main loop: no logic and no Zenoh calls in callbacks. The one exception is
  the onboard's reaction path (onboard/node.py): it decodes each vehicle state,
  steps its core and puts the command inside the state subscriber's callback,
  as z_pong answers a ping, with its other inputs decoded in their own callbacks
  and one short lock around the core (never held for a wait);
- decodes every payload through ``patrol.wire.decode`` (``Inbox.decode``): a
  message that fails (malformed JSON, a missing field, NaN or infinite or
  out-of-range numbers, a uav field that does not match the key, a UAV that is
  not in the scenario) is dropped, counted and reported on stderr as one line
  naming the key and the reason. Nothing acts on it.

Zenoh is imported inside functions only.
"""

from __future__ import annotations

import argparse
import re
import signal
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterable, Iterator
from typing import TYPE_CHECKING, Any, Protocol

import msgspec

from patrol import wire
from patrol.errors import UserError
from patrol.wire import scenario as scen

if TYPE_CHECKING:
    from patrol.runtime.clock import OwnClock

# A process prints the first MAX_REPORTS rejections one per line, then the 200th, 500th,
# 1000th, 2000th, ... (a flood of a million is a few dozen lines, not thousands).
MAX_REPORTS = 100


def _milestone(n: int) -> bool:
    while n >= 10 and n % 10 == 0:
        n //= 10
    return n in (1, 2, 5)


class Stopped(Exception):
    """Raised in the main thread by SIGTERM / SIGINT (see install_stop)."""


def install_stop() -> None:
    """SIGTERM and SIGINT raise Stopped in the main thread (interrupting a blocking recv).

    Only the first signal raises; later ones (Ctrl-C, then the launcher's SIGTERM)
    are ignored so that they cannot interrupt the ``finally:`` that closes up.
    """
    raised: list[int] = []

    def _handler(signum: int, _frame: object) -> None:
        if raised:
            return
        raised.append(signum)
        raise Stopped(signal.Signals(signum).name)

    signal.signal(signal.SIGTERM, _handler)
    signal.signal(signal.SIGINT, _handler)


def quiet_stop() -> None:
    """After a stop: ignore further signals while the process finishes its log and session."""
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def say(name: str, text: str) -> None:
    # One write of the whole line: print() writes the text and the newline separately,
    # and Python's stderr is write-through, so two processes sharing one stderr (patrol
    # up's children) could interleave as "a: ...b: ...\n\n".
    sys.stderr.write(f"{name}: {text}\n")
    sys.stderr.flush()


class StampCheck(Protocol):
    """A process's clock as the inbox sees it (patrol.runtime.clock)."""

    def on_tick(self, tick: wire.Clock, wall: float | None = None) -> str | None: ...

    def check(self, stamp: float, wall: float | None = None) -> str | None: ...


class Inbox:
    """Decodes samples at the edge and counts what it drops, per key.

    ``known`` is the set of UAV ids of the scenario; a message naming any
    other UAV (``uav``, ``leader`` or ``follower``) is rejected as unknown.
    With a ``clock`` (patrol.runtime.clock), a clock tick that is not the
    clock and a message stamped too far from it are rejected too. With
    ``sectors`` (the length of the sector list), a sector index outside it is.
    Each rejection is one line through ``report`` (default: stderr at once; a
    process that decodes in Zenoh callbacks queues the lines for its main loop).
    """

    def __init__(
        self,
        name: str,
        known: Iterable[str],
        clock: StampCheck | None = None,
        sectors: int | None = None,
        report: Callable[[str], None] | None = None,
    ) -> None:
        self.name = name
        self.report = report if report is not None else (lambda text: say(name, text))
        self.known = frozenset(known)
        self.clock = clock
        self.sectors = sectors
        self.dropped = 0
        self.by_key: Counter[str] = Counter()  # rejections per key

    def reject(self, key: str, reason: str) -> None:
        self.dropped += 1
        self.by_key[key] += 1
        if self.dropped <= MAX_REPORTS or _milestone(self.dropped):
            tail = "" if self.dropped <= MAX_REPORTS else f" ({self.dropped} dropped so far)"
            self.report(f"dropped {key}: {reason}{tail}")

    def decode(self, sample: Any) -> msgspec.Struct | None:
        """The message carried by a Zenoh sample, or None (rejected and counted)."""
        return self.decode_payload(str(sample.key_expr), sample.payload.to_bytes())

    def decode_payload(
        self, key: str, payload: bytes, wall: float | None = None
    ) -> msgspec.Struct | None:
        """The message of `payload` received on `key`, or None (rejected and counted);
        `wall` [s, monotonic]: when it arrived, if it was queued (the clock check's
        reference, patrol.runtime.clock; default now)."""
        try:
            msg = wire.decode(key, payload)
        except wire.DecodeError as exc:
            # wire.decode's message already starts with the key
            self.reject(key, str(exc).removeprefix(f"{key}: "))
            return None
        for field in ("uav", "leader", "follower"):
            uav = getattr(msg, field, None)
            if uav is not None and uav not in self.known:
                self.reject(key, f"unknown UAV {uav!r} in field {field!r} (not in the scenario)")
                return None
        return self.admit(key, msg, wall)

    def decoder_for(self, key: str) -> Callable[[bytes], msgspec.Struct | None]:
        """``decode_payload`` for one concrete `key`, with its per-key work (the message
        type, the UAV of the key, that it is a known one) done here once: a hot
        subscriber's decode. Anything a plain decode of a valid message would not give
        (a decoding failure, another uav field) goes the whole way, ``decode_payload``,
        so it is rejected, counted and reported exactly as there."""
        kind = wire.type_of_key(key)
        key_uav = wire.uav_of_key(key)
        if (
            kind is None
            or key_uav is None
            or key_uav not in self.known
            or set(kind.__struct_fields__) & {"leader", "follower"}
        ):
            return lambda payload: self.decode_payload(key, payload)
        dec = wire.decoder(kind)
        errors = (msgspec.ValidationError, msgspec.DecodeError)

        def decode(payload: bytes) -> msgspec.Struct | None:
            try:
                msg = dec.decode(payload)
            except errors:
                return self.decode_payload(key, payload)  # the reason, counted
            if getattr(msg, "uav", None) != key_uav:
                return self.decode_payload(key, payload)
            return self.admit(key, msg)

        return decode

    def admit(
        self, key: str, msg: msgspec.Struct, wall: float | None = None
    ) -> msgspec.Struct | None:
        """The clock and sector checks of a decoded message: it, or None (rejected, counted)."""
        clk = self.clock
        if clk is not None:
            if isinstance(msg, wire.Clock):
                why = clk.on_tick(msg, wall)
            else:
                stamp = getattr(msg, "stamp", None)
                why = clk.check(stamp, wall) if isinstance(stamp, float) else None
            if why is not None:
                self.reject(key, why)
                return None
        if self.sectors is not None:
            sector = getattr(msg, "sector", None)
            if isinstance(sector, int) and sector >= self.sectors:
                self.reject(key, f"sector {sector} is not one of the {self.sectors} sectors")
                return None
        return msg

    def worst_keys(self, n: int = 3) -> str:
        """The keys with the most rejections, for a process's summary line."""
        return ", ".join(f"{k} {c}" for k, c in self.by_key.most_common(n))


def say_drops(name: str, inbox: Inbox) -> None:
    """After a process's summary line: where its rejections came from, if any."""
    if inbox.dropped:
        say(name, f"dropped by key: {inbox.worst_keys(5)}")


def drain(handler: Any) -> Iterator[Any]:
    """Every sample waiting in a Zenoh channel, without blocking."""
    while True:
        s = handler.try_recv()
        if s is None:
            return
        yield s


def liveliness_events(handler: Any) -> Iterator[tuple[str, str, bool]]:
    """(role, name, alive) for every waiting liveliness sample on ``patrol/alive/{role}/{name}``."""
    for s in drain(handler):
        ev = liveliness_event(s)
        if ev is not None:
            yield ev


def liveliness_event(sample: Any) -> tuple[str, str, bool] | None:
    """(role, name, alive) of one liveliness sample on ``patrol/alive/{role}/{name}``, or None."""
    import zenoh

    parts = str(sample.key_expr).split("/")
    if len(parts) != 4 or parts[0] != wire.PREFIX or parts[1] != "alive":
        return None
    return parts[2], parts[3], sample.kind == zenoh.SampleKind.PUT


TOKEN_NAME = re.compile(r"[A-Za-z0-9_.-]+/[A-Za-z0-9_.-]+")


def token_name(text: str) -> str:
    """argparse type of ``--wait ROLE/NAME``: two plain key chunks (no wildcards)."""
    if not TOKEN_NAME.fullmatch(text):
        raise argparse.ArgumentTypeError(f"{text!r} is not ROLE/NAME (e.g. recorder/recorder)")
    return text


def wait_args(parser: Any, before: str) -> None:
    """--wait ROLE/NAME (repeatable) and --wait-timeout S: the liveliness tokens a process
    waits for `before` (what it then does: "starting the clock", ...)."""
    parser.add_argument(
        "--wait",
        action="append",
        type=token_name,
        default=[],
        metavar="ROLE/NAME",
        help=f"liveliness token patrol/alive/ROLE/NAME to wait for before {before}",
    )
    parser.add_argument(
        "--wait-timeout",
        type=float,
        default=60.0,
        help="wall seconds to wait for --wait tokens (0 = for ever; default 60)",
    )


def wait_for_tokens(
    session: Any,
    names: list[str],
    timeout: float,
    also: Callable[[], bool] | None = None,
    also_what: str = "",
) -> list[str]:
    """Wait up to `timeout` [s] wall (<= 0: for ever) until this session sees the liveliness
    tokens ``patrol/alive/ROLE/NAME`` of `names` and then `also` holds; what it did not see
    (the names, or `also_what`), [] when it saw it all."""
    import zenoh

    want, seen = set(names), set[str]()
    if not want:
        return []
    # one subscriber per token, on its own key: what the secure profile's access control
    # grants (patrol.runtime.secure), where a planner may not watch every token
    subs = [
        session.liveliness().declare_subscriber(
            f"{wire.PREFIX}/alive/{n}", zenoh.handlers.FifoChannel(16), history=True
        )
        for n in sorted(want)
    ]

    def ready() -> bool:
        for sub in subs:
            for role, name, alive in liveliness_events(sub):
                (seen.add if alive else seen.discard)(f"{role}/{name}")
        return want <= seen and (also is None or also())

    ok = wait_until(ready, timeout)
    for sub in subs:
        sub.undeclare()
    return [] if ok else sorted(want - seen) or [also_what]


def wait_until(pred: Callable[[], bool], timeout: float, poll: float = 0.005) -> bool:
    """Poll `pred` until it holds or `timeout` [s] of wall time passed (timeout <= 0: for ever)."""
    deadline = time.monotonic() + timeout
    while not pred():
        if timeout > 0 and time.monotonic() > deadline:
            return False
        time.sleep(poll)
    return True


class SessionError(RuntimeError):
    """The Zenoh session could not be opened (e.g. the listen port is taken)."""


def open_session(name: str, cfg: Any) -> Any:
    """zenoh.open, retrying while the router or hub cannot be reached.

    zenoh_config gives every session a finite connect timeout (1 s): a peer opens
    anyway and keeps connecting in the background; a client cannot open
    without its router, so zenoh.open raises and we try again. The retry loop
    runs in Python, so SIGTERM / Ctrl-C stop a process that is still waiting
    (inside one blocking zenoh.open, signal handlers would never run). Any
    other failure (e.g. the listen port is taken) is a one-line SessionError.
    """
    import zenoh

    waiting = False
    while True:
        try:
            return zenoh.open(cfg)
        except zenoh.ZError as exc:
            if "Unable to connect" not in str(exc):
                first = str(exc).split(" at /", 1)[0]  # the rest is the Rust source location
                raise SessionError(f"{name}: cannot open the Zenoh session: {first}") from None
            if not waiting:
                say(name, "router unreachable; retrying every second until it answers")
                waiting = True


def open_or_exit(name: str, cfg: Any) -> Any:
    """open_session for a process's main(): the session, or the exit status to return.

    A session that cannot open is one line on stderr and status 2; a SIGTERM /
    Ctrl-C while still waiting for the router is status 0 (nothing to close).
    """
    try:
        return open_session(name, cfg() if callable(cfg) else cfg)
    except SessionError as exc:
        print(exc, file=sys.stderr, flush=True)
        return 2
    except UserError as exc:  # a bad endpoint or Zenoh config file
        say(name, f"error: {exc}")
        return 2
    except Stopped:
        return 0


def run_args(parser: Any) -> None:
    """--run: the run id every process of one run shares (a clock of another run is refused)."""
    import os

    parser.add_argument(
        "--run",
        default=os.environ.get("PATROL_RUN", ""),
        help="this run's id (default $PATROL_RUN; empty: follow the first clock heard)",
    )


def follower(
    name: str, sc: scen.Scenario, args: Any, report: Callable[[str], None] | None = None
) -> Any:
    """The ClockFollower of a process (patrol.runtime.clock) for its scenario and --run; its
    lines go to stderr at once, or through `report` (as ``Inbox``'s)."""
    from patrol.runtime.clock import ClockFollower

    return ClockFollower(
        sc.max_skew,
        run=getattr(args, "run", "") or None,
        say=report if report is not None else (lambda t: say(name, t)),
    )


def scenario_args(parser: Any, env: bool = True) -> None:
    """--scenario (default $PATROL_SCENARIO or paper), --seed and --strategy, shared by every
    process (the recorder keeps the strategy in the log's metadata)."""
    import os

    parser.add_argument(
        "--scenario",
        default=os.environ.get("PATROL_SCENARIO", "paper") if env else "paper",
        help="built-in name or TOML/JSON file (default $PATROL_SCENARIO or paper)",
    )
    parser.add_argument("--seed", type=int, help="override the scenario's seed")
    parser.add_argument(
        "--strategy",
        choices=scen.STRATEGIES,
        help="override the scenario's strategy (planner draws)",
    )


def scenario_from_args(args: Any) -> scen.Scenario:
    """``--scenario`` with the overrides a command line may give (--seed, --duration, --mode,
    --strategy)."""
    return scen.override(
        scen.load(args.scenario),
        seed=getattr(args, "seed", None),
        duration=getattr(args, "duration", None),
        mode=getattr(args, "mode", None),
        strategy=getattr(args, "strategy", None),
    )


def load_or_exit(name: str, args: Any) -> scen.Scenario | int:
    """The scenario with the command-line overrides (seed, duration), or exit status 2.

    A wrong scenario file or override is one line on stderr, never a traceback.
    """
    try:
        return scenario_from_args(args)
    except UserError as exc:
        say(name, f"error: {exc}")
        return 2


def foreign_clock(name: str, own: OwnClock, other_clocks: Any, inbox: Inbox) -> bool:
    """The sim's check that it is alone on its bus: decode every clock tick heard (the inbox
    hands each to ``own``); True, after one line on stderr, once another run's tick came."""
    for s in drain(other_clocks):
        inbox.decode(s)
    if not own.foreign:
        return False
    say(
        name,
        f"error: another run's clock is on this bus ({own.foreign} ticks); "
        "two runs must not share a hub: stopping",
    )
    return True
