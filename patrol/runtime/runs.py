"""The runs on this machine: which ``patrol up`` (or ``patrol replay``) is on which hub.

Each ``patrol up`` flies on a hub of its own (a free loopback port), so two runs on one
machine never meet. It writes one small file here while it runs, naming its run id, hub
endpoint, process id and scenario; the commands that join a run from outside
(``patrol op``, ``python -m live``, ``python -m recorder``) read them to find the run the
user means: the one named by ``--run`` (an id or its prefix), else the only one running.
With none running they keep the default hub (``tcp/127.0.0.1:7447``, where a sim started
by hand listens); with several and none named, a one-line error lists them.

The folder is ``$PATROL_RUNS_DIR``, else ``$XDG_RUNTIME_DIR/patrol/runs``, else
``patrol-UID/runs`` in the temporary directory, created private (0700). A file whose
process is gone is stale: it is ignored and removed.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import msgspec

from patrol.errors import UserError
from patrol.runtime.zenoh_config import BusConfig


class Run(msgspec.Struct, frozen=True, kw_only=True):
    """One run on this machine, as its launcher registered it."""

    run: str  # the run id every process of the run carries (Clock.run)
    hub: str  # the endpoint its processes meet on
    pid: int  # the launcher's process (patrol up, patrol replay)
    kind: str = "up"  # up | replay
    scenario: str = ""  # its scenario's name
    scenario_json: str = ""  # its resolved scenario (patrol.wire.scenario.to_json)
    secure: bool = False  # a TLS hub: join with --secure DIR
    started: float = 0.0  # [s] wall, time.time()

    def describe(self) -> str:
        what = f"{self.kind} of {self.scenario!r}" if self.scenario else self.kind
        return f"{self.run} ({what} on {self.hub}, pid {self.pid})"


class RunsError(UserError):
    """No run, or not the one run, the user means."""


def folder() -> Path:
    """Where the run files are (module docstring), created if missing."""
    base = os.environ.get("PATROL_RUNS_DIR")
    if base:
        path = Path(base)
    elif os.environ.get("XDG_RUNTIME_DIR"):
        path = Path(os.environ["XDG_RUNTIME_DIR"]) / "patrol" / "runs"
    else:
        path = Path(tempfile.gettempdir()) / f"patrol-{os.getuid()}" / "runs"
    path.mkdir(parents=True, exist_ok=True, mode=0o700)
    return path


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # another user's process: alive, not ours to judge
    return True


@contextmanager
def registered(run: Run) -> Iterator[Path]:
    """Register `run` for as long as the block runs (written atomically, removed after)."""
    path = folder() / f"{run.run}.json"
    tmp = path.with_suffix(".tmp")
    tmp.write_bytes(msgspec.json.encode(run))
    tmp.replace(path)
    try:
        yield path
    finally:
        path.unlink(missing_ok=True)


def running() -> list[Run]:
    """The runs registered on this machine whose launcher is alive, oldest first."""
    out = []
    for path in sorted(folder().glob("*.json")):
        try:
            run = msgspec.json.decode(path.read_bytes(), type=Run)
        except (OSError, msgspec.DecodeError, msgspec.ValidationError):
            continue  # being written, or not ours: not a run
        if _alive(run.pid):
            out.append(run)
        else:
            path.unlink(missing_ok=True)  # its launcher died without removing it
    return sorted(out, key=lambda r: r.started)


def find(name: str | None) -> Run | None:
    """The run the user means: `name` (a run id or a prefix of one), else the only one
    running; None when none runs and none was named. Raises RunsError otherwise."""
    runs = running()
    if name:
        hits = [r for r in runs if r.run == name] or [r for r in runs if r.run.startswith(name)]
        if len(hits) == 1:
            return hits[0]
        listing = "; ".join(r.describe() for r in runs) or "none"
        if not hits:
            raise RunsError(f"--run {name}: no such run on this machine (running: {listing})")
        raise RunsError(f"--run {name}: names {len(hits)} runs ({listing}); give more of its id")
    if len(runs) > 1:
        listing = "; ".join(r.describe() for r in runs)
        raise RunsError(f"{len(runs)} runs on this machine: {listing}; name one with --run ID")
    return runs[0] if runs else None


def join(bus: BusConfig, name: str | None, named: bool = True) -> tuple[BusConfig, Run | None]:
    """How a process that joins a run from outside (``patrol op``, ``python -m live``,
    ``python -m recorder``) reaches it: the bus as given where it names endpoints (to
    connect to or to listen on) or a Zenoh config file; else the run `name` names, or the
    only one running, on its hub; else the bus as given (the default hub).

    A bus with a secure profile never joins a run without one (the profile's endpoints).
    RunsError for several runs and none named, a secure run joined without ``--secure``,
    and, with `named` (``patrol op --run``), a name that is no run here; without it (the
    processes' ``--run``, which also selects the clock to follow) such a name is a run
    elsewhere, reached by the bus as given."""
    if bus.connect or bus.listen or bus.file:
        return bus, None
    try:
        run = find(name)
    except RunsError:
        if named or not name:
            raise
        return bus, None
    if run is None:
        return bus, None
    if bus.secure and not run.secure:
        # a process of a secure profile connects as its profile says, never in plain TCP
        # to a development run's hub
        return bus, None
    if run.secure and not bus.secure:
        raise RunsError(f"run {run.run} is secure (hub {run.hub}): join it with --secure DIR")
    return replace(bus, connect=(run.hub,)), run
