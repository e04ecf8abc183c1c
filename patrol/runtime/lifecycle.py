"""A process's life: start, wait for its peers, stop on a signal, close what it opened.

The processes (``python -m sim``, ``-m onboard``, ``-m planner``, ``-m recorder``,
``-m live``, the router) are thin shells over the pure cores, all of one shape
(zenoh-python's ``examples/z_pong.py``): ``main(argv)`` is ``run(NAME, serve, argv)``,
and ``serve`` sets up (parse, load, check: a mistake raises ``UserError``), opens its
session through the ``Shell`` and loops; what it opened is closed by ``run``.

- ``run`` is the one runner: a ``UserError`` becomes one line ``NAME: error: ...`` and
  exit status 2 (``NotReady``: 1), said *before* the close, so a process's summary
  line comes last; a stop signal (``Stopped``) is status 0; anything else is a bug and
  a traceback, after the close.
- ``Shell.stop_on_signals`` turns SIGTERM and SIGINT into ``Stopped``, which also
  interrupts a blocking ``recv()`` on a Zenoh channel, so the close always runs.
- Samples go to Zenoh channels (``RingChannel`` for latest-value topics,
  ``FifoChannel`` where nothing may be lost), pulled by the main loop (``drain``): no
  logic and no Zenoh calls in callbacks. The one exception is the onboard's reaction
  path (onboard/node.py): it decodes each vehicle state, steps its core and puts the
  command inside the state subscriber's callback, as z_pong answers a ping, with its
  other inputs decoded in their own callbacks and one short lock around the core
  (never held for a wait).

Zenoh is imported inside functions only.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

from patrol import wire
from patrol.errors import UserError

A = TypeVar("A")


class Stopped(Exception):
    """Raised in the main thread by SIGTERM / SIGINT (see install_stop)."""


class NotReady(UserError):
    """The processes a run waits for did not come in time: one line, exit status 1."""


class SessionError(UserError):
    """The Zenoh session could not be opened (e.g. the listen port is taken); said as
    ``NAME: cannot open the Zenoh session: ...``."""


def install_stop() -> None:
    """SIGTERM and SIGINT raise Stopped in the main thread (interrupting a blocking recv).

    Only the first signal raises; later ones (Ctrl-C, then the launcher's SIGTERM)
    are ignored so that they cannot interrupt the close.
    """
    raised: list[int] = []

    def _handler(signum: int, _frame: object) -> None:
        if raised:
            return
        raised.append(signum)
        raise Stopped(signal.Signals(signum).name)

    signal.signal(signal.SIGTERM, _handler)
    signal.signal(signal.SIGINT, _handler)


def stop_flag() -> threading.Event:
    """From now on SIGTERM and SIGINT set the returned flag instead of raising Stopped: for
    a loop that polls and must never be interrupted half way through a write (the
    recorder's: an exception between two updates of a file's index and its records leaves
    them out of step)."""
    flag = threading.Event()

    def _handler(_signum: int, _frame: object) -> None:
        flag.set()

    signal.signal(signal.SIGTERM, _handler)
    signal.signal(signal.SIGINT, _handler)
    return flag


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


def wait_for_tokens(
    session: Any,
    names: list[str],
    timeout: float,
    also: Callable[[], bool] | None = None,
    also_what: str = "",
) -> None:
    """Wait up to `timeout` [s] wall (<= 0: for ever) until this session sees the liveliness
    tokens ``patrol/alive/ROLE/NAME`` of `names` and then `also` holds; NotReady naming
    what it did not see (the names, or `also_what`)."""
    import zenoh

    want, seen = set(names), set[str]()
    if not want:
        return
    # one subscriber per token, on its own key: what the secure profile's access control
    # grants (patrol.runtime.secure.acl), where a planner may not watch every token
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
    if not ok:
        missing = sorted(want - seen) or [also_what]
        raise NotReady(f"gave up after {timeout} s waiting for {missing}")


def wait_until(pred: Callable[[], bool], timeout: float, poll: float = 0.005) -> bool:
    """Poll `pred` until it holds or `timeout` [s] of wall time passed (timeout <= 0: for ever)."""
    deadline = time.monotonic() + timeout
    while not pred():
        if timeout > 0 and time.monotonic() > deadline:
            return False
        time.sleep(poll)
    return True


UNREACHABLE_SAY = 3.0  # [s] wall: how long a router may be away before a process says so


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

    since = time.monotonic()
    said = False
    while True:
        try:
            return zenoh.open(cfg)
        except zenoh.ZError as exc:
            if "Unable to connect" not in str(exc):
                first = str(exc).split(" at /", 1)[0]  # the rest is the Rust source location
                raise SessionError(f"cannot open the Zenoh session: {first}") from None
            # a router that is still starting (patrol up starts it with the others) is not
            # worth a line; one that stays away is
            waited = time.monotonic() - since
            if not said and waited >= UNREACHABLE_SAY:
                say(name, f"router unreachable for {waited:.0f} s; retrying every second")
                said = True


class Shell:
    """One process's name and what it opened, closed by ``run`` in reverse order."""

    def __init__(self, name: str) -> None:
        self.name = name  # the prefix of its stderr lines
        self._stops = False
        self._closers: list[Callable[[], object]] = []

    def say(self, text: str) -> None:
        say(self.name, text)

    def stop_on_signals(self) -> None:
        """From now on SIGTERM / SIGINT raise Stopped; the close ignores them."""
        install_stop()
        self._stops = True

    def on_close(self, close: Callable[[], object]) -> None:
        """Run `close` at the end, before what was registered earlier."""
        self._closers.append(close)

    def open_session(self, cfg: Any, then: Callable[[], object] | None = None) -> Any:
        """The Zenoh session of `cfg` (open_session), closed at the end; `then` runs right
        after it is closed (the process's summary line)."""
        session = open_session(self.name, cfg)

        def close() -> None:
            session.close()
            if then is not None:
                then()

        self.on_close(close)
        return session

    def close(self) -> None:
        if self._stops:
            quiet_stop()
        while self._closers:
            self._closers.pop()()


def run(name: str, serve: Callable[[Shell, A], int | None], argv: A) -> int:
    """The exit status of ``serve(shell, argv)`` (None: 0), the one runner (module docstring)."""
    shell = Shell(name)
    try:
        status = serve(shell, argv)
        return 0 if status is None else status
    except Stopped:
        return 0
    except UserError as exc:
        shell.say(str(exc) if isinstance(exc, SessionError) else f"error: {exc}")
        return 1 if isinstance(exc, NotReady) else 2
    except KeyboardInterrupt:  # SIGINT where no stop is installed (the patrol command)
        shell.say("interrupted")
        return 130
    except BrokenPipeError:  # the reader of stdout went away (`| head`): nobody to tell
        _drop_stdout()
        return 0
    finally:
        shell.close()


def _drop_stdout() -> None:
    """Point stdout at /dev/null, so the interpreter's last flush cannot fail again."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)
