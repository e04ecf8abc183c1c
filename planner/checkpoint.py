"""The planner's state on disk, so that it survives a SIGKILL and a restart.

What a restarted planner must not lose: the shared weights (eqs 5-6), the
excluded sectors and the sector list (the operator's changes), every UAV's
plan (sector, waypoint, script left, hold / pause / home), the active
conflicts and release cool-downs, the Generator's state (so the draws
go on as one seeded stream), and for a strategy other than the paper's
(planner.strategies) the operator's long-run shares and the strategy's
last visits, sightings and visit counts (its draws depend on them).
``snapshot`` takes them from a PlannerCore (``PlannerCore.snapshot``, a
planner.state.Snapshot) into the on-disk ``Checkpoint``, ``restore`` puts them back
(``PlannerCore.restore``); the JSON round trip of a float is exact, so the weights
after a restart are bit for bit those before.

``save`` is atomic: the file is written beside the target, fsync'ed, renamed
over it and the directory fsync'ed, so a kill at any instant leaves either
the previous checkpoint or the new one, never a torn file. The planner
process saves whenever the state changed, before it publishes or answers
anything that follows from the change (planner.node).

A checkpoint names its scenario (a hash of the resolved scenario) and run:
one of another scenario is an error, one of another run is ignored (a new
run starts afresh).

``load`` checks the file as it decodes it (sizes within the wire's bounds, every number
finite), and ``validate`` checks it against the scenario before anything is restored:
one weight per sector, weights >= 0 summing to 1 over the visitable sectors (0 on the
excluded ones, eq 8), at least as many visitable sectors as UAVs, plans, conflicts,
speeds and silences of the scenario's UAVs only, sectors that exist, points within the
wire's bounds, the Generator's state one a Generator takes. A checkpoint that fails is
one line and exit status 2 at start: never a planner that draws nothing or crashes
mid-flight.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Iterable, Sequence
from pathlib import Path

import msgspec
from numpy.random import PCG64, Generator

from patrol import wire
from patrol.errors import UserError
from patrol.geometry import Vec
from planner.core import PlannerCore
from planner.state import SavedConflict, SavedPlan, Snapshot
from planner.strategies import StrategyMemory

VERSION = 1
WEIGHT_SUM = 1e-6  # |sum of the visitable weights - 1| a checkpoint may have (eq 8)
OPERATOR_MODES = ("", "pause", "home")  # planner.state.Plan.operator


class CheckpointError(UserError):
    """A checkpoint that cannot be used; str() is one line naming the file."""


class PlanState(msgspec.Struct, frozen=True, kw_only=True):
    uav: str
    sector: int | None
    waypoint: Vec | None
    script: list[Vec]
    holding: bool
    visits: int
    operator: str


class ConflictState(msgspec.Struct, frozen=True, kw_only=True):
    leader: str
    follower: str
    r_int: Vec
    kind: str
    started: float
    r_l0: Vec
    r_f0: Vec
    wp_l: Vec


class StrategyState(msgspec.Struct, frozen=True, kw_only=True):
    """planner.strategies.StrategyMemory (the geometry follows from the sector list)."""

    name: str
    last_visit: list[float]
    last_seen: list[float]
    visits: list[int]
    share_key: list[float]  # the shares its visit counts were started for


class Checkpoint(msgspec.Struct, frozen=True, kw_only=True):
    version: int = VERSION
    scenario: str  # sha256 of the resolved scenario JSON
    run: str
    stamp: float  # [s] sim time of the state
    sectors: list[Vec]
    initial_weights: list[float]
    weights: list[float]
    excluded: list[int]
    plans: list[PlanState]
    conflicts: list[ConflictState]
    released_at: list[tuple[str, str, float]]
    rng: str  # the bit generator's state, JSON (its 128-bit integers as JSON numbers)
    conflicts_started: int
    undefined_geometry: int
    speeds: dict[str, float]
    share: list[float] | None = None  # the operator's long-run shares (planner.state.Snapshot)
    strategy: StrategyState | None = None  # None: the paper's rule (no state but the weights)
    # silent UAVs (planner.silence): uav -> sim time [s] it fell silent; a restarted planner
    # keeps their sectors reserved until they are heard again
    silent: dict[str, float] = {}


def scenario_hash(scenario_json: bytes) -> str:
    return hashlib.sha256(scenario_json).hexdigest()


def snapshot(core: PlannerCore, now: float, scenario: str, run: str) -> Checkpoint:
    """The checkpoint of `core`'s state at sim time `now` [s] (PlannerCore.snapshot)."""
    s = core.snapshot()
    return Checkpoint(
        scenario=scenario,
        run=run,
        stamp=now,
        sectors=[tuple(p) for p in s.sectors],  # type: ignore[misc]
        initial_weights=list(s.initial_weights),
        weights=list(s.weights),
        excluded=list(s.excluded),
        plans=[
            PlanState(
                uav=p.uav,
                sector=p.sector,
                waypoint=p.waypoint,
                script=list(p.script),
                holding=p.holding,
                visits=p.visits,
                operator=p.operator,
            )
            for p in s.plans
        ],
        conflicts=[
            ConflictState(
                leader=c.leader,
                follower=c.follower,
                r_int=c.r_int,
                kind=c.kind,
                started=c.started,
                r_l0=c.r_l0,
                r_f0=c.r_f0,
                wp_l=c.wp_l,
            )
            for c in s.conflicts
        ],
        released_at=list(s.released_at),
        rng=json.dumps(s.rng, sort_keys=True),  # its 128-bit integers as JSON numbers
        conflicts_started=s.conflicts_started,
        undefined_geometry=s.undefined_geometry,
        speeds=dict(s.speeds),
        share=list(s.share) if s.share is not None else None,
        strategy=_strategy_state(s.strategy),
        silent=dict(s.silent),
    )


def _strategy_state(memory: StrategyMemory | None) -> StrategyState | None:
    if memory is None:
        return None
    return StrategyState(
        name=memory.name,
        last_visit=list(memory.last_visit),
        last_seen=list(memory.last_seen),
        visits=list(memory.visits),
        share_key=list(memory.share_key),
    )


def restore(core: PlannerCore, cp: Checkpoint) -> None:
    """Put the state of `cp` into `core` (PlannerCore.restore)."""
    core.restore(_snapshot_of(cp))


def _snapshot_of(cp: Checkpoint) -> Snapshot:
    return Snapshot(
        sectors=tuple(cp.sectors),
        initial_weights=tuple(cp.initial_weights),
        weights=tuple(cp.weights),
        excluded=tuple(cp.excluded),
        plans=tuple(
            SavedPlan(
                uav=p.uav,
                sector=p.sector,
                waypoint=p.waypoint,
                script=tuple(p.script),
                holding=p.holding,
                visits=p.visits,
                operator=p.operator,
            )
            for p in cp.plans
        ),
        conflicts=tuple(
            SavedConflict(c.leader, c.follower, c.r_int, c.kind, c.started, c.r_l0, c.r_f0, c.wp_l)
            for c in cp.conflicts
        ),
        released_at=tuple(cp.released_at),
        rng=json.loads(cp.rng),
        conflicts_started=cp.conflicts_started,
        undefined_geometry=cp.undefined_geometry,
        speeds=dict(cp.speeds),
        share=tuple(cp.share) if cp.share is not None else None,
        strategy=_memory_of(cp.strategy),
        silent=dict(cp.silent),
    )


def _memory_of(saved: StrategyState | None) -> StrategyMemory | None:
    if saved is None:
        return None
    return StrategyMemory(
        name=saved.name,
        last_visit=tuple(saved.last_visit),
        last_seen=tuple(saved.last_seen),
        visits=tuple(saved.visits),
        share_key=tuple(saved.share_key),
    )


def fingerprint(core: PlannerCore) -> tuple[object, ...]:
    """What a checkpoint holds, cheaply comparable: a change means a new checkpoint is due."""
    return core.fingerprint()


def save(path: Path, cp: Checkpoint) -> None:
    """Write `cp` to `path` atomically (write, fsync, rename, fsync the directory)."""
    tmp = path.with_name(f".{path.name}.tmp")
    data = msgspec.json.encode(cp)
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        os.write(fd, data)
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, path)
    dfd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dfd)
    finally:
        os.close(dfd)


def load(path: Path) -> Checkpoint | None:
    """The checkpoint at `path`, None if there is none; CheckpointError if unreadable."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return None
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot read the planner checkpoint: {exc}") from None
    try:
        cp = msgspec.json.decode(data, type=Checkpoint)
    except (msgspec.ValidationError, msgspec.DecodeError) as exc:
        raise CheckpointError(f"{path}: not a planner checkpoint: {exc}") from None
    if cp.version != VERSION:
        raise CheckpointError(f"{path}: checkpoint version {cp.version}, expected {VERSION}")
    return cp


def validate(cp: Checkpoint, uavs: Iterable[str]) -> None:
    """CheckpointError (one line, no file name: the caller's) unless `cp` can be the state
    of a planner of a scenario with the UAVs `uavs` (module docstring)."""
    ids = set(uavs)
    n = len(cp.sectors)
    if not 1 <= n <= wire.SECTORS_MAX:
        raise CheckpointError(f"{n} sectors (1 to {wire.SECTORS_MAX} are possible)")
    _finite("stamp", [cp.stamp], 0.0, wire.STAMP_MAX)
    _finite("sectors", [c for p in cp.sectors for c in p], -wire.COORD_MAX, wire.COORD_MAX)
    excluded = set(cp.excluded)
    if len(excluded) != len(cp.excluded) or not excluded <= set(range(n)):
        raise CheckpointError(f"excluded {cp.excluded}: not distinct sectors of the {n}")
    if n - len(excluded) < len(ids):
        raise CheckpointError(f"{n - len(excluded)} visitable sectors for {len(ids)} UAVs")
    _weights("initial_weights", cp.initial_weights, n, set())
    _weights("weights", cp.weights, n, excluded)
    if cp.share is not None:
        _weights("share", cp.share, n, set())
    _plans(cp, ids, n)
    _others(cp, ids, n)
    try:
        Generator(PCG64()).bit_generator.state = json.loads(cp.rng)
    except (ValueError, TypeError, KeyError) as exc:
        raise CheckpointError(f"rng: not a Generator's state ({type(exc).__name__})") from None


def _finite(what: str, xs: Iterable[float], lo: float, hi: float) -> None:
    for x in xs:
        if not (math.isfinite(x) and lo <= x <= hi):
            raise CheckpointError(f"{what}: {x!r} is not a finite number in [{lo:g}, {hi:g}]")


def _weights(what: str, ws: Sequence[float], n: int, excluded: set[int]) -> None:
    """One weight per sector, each in [0, 1], 0 on the excluded, the rest summing to 1."""
    if len(ws) != n:
        raise CheckpointError(f"{what}: {len(ws)} weights for {n} sectors")
    _finite(what, ws, 0.0, 1.0)
    if any(ws[i] != 0.0 for i in excluded):
        raise CheckpointError(f"{what}: an excluded sector has a weight")
    total = math.fsum(w for i, w in enumerate(ws) if i not in excluded)
    if abs(total - 1.0) > WEIGHT_SUM:
        raise CheckpointError(f"{what}: the visitable weights sum to {total!r}, not 1 (eq 8)")


def _plans(cp: Checkpoint, ids: set[str], n: int) -> None:
    seen: set[str] = set()
    for p in cp.plans:
        if p.uav not in ids or p.uav in seen:
            raise CheckpointError(f"a plan of {p.uav!r}: not a UAV of the scenario, or twice")
        seen.add(p.uav)
        if p.sector is not None and not 0 <= p.sector < n:
            raise CheckpointError(f"{p.uav}: sector {p.sector} is not one of the {n}")
        pts = [c for q in [*([p.waypoint] if p.waypoint else []), *p.script] for c in q]
        _finite(f"{p.uav}: waypoints", pts, -wire.COORD_MAX, wire.COORD_MAX)
        if p.visits < 0 or p.operator not in OPERATOR_MODES:
            raise CheckpointError(f"{p.uav}: visits {p.visits}, operator {p.operator!r}")


def _others(cp: Checkpoint, ids: set[str], n: int) -> None:
    """Conflicts, releases, speeds, silences and the strategy's memory."""
    for c in cp.conflicts:
        if c.leader not in ids or c.follower not in ids or c.leader == c.follower:
            raise CheckpointError(f"a conflict of {c.leader!r} and {c.follower!r}")
        pts = [x for q in (c.r_int, c.r_l0, c.r_f0, c.wp_l) for x in q]
        _finite("conflict points", pts, -wire.COORD_MAX, wire.COORD_MAX)
        _finite("conflict start", [c.started], 0.0, wire.STAMP_MAX)
    for a, b, t in cp.released_at:
        if a not in ids or b not in ids:
            raise CheckpointError(f"a release of {a!r} and {b!r}")
        _finite("release time", [t], 0.0, wire.STAMP_MAX)
    if not set(cp.speeds) <= ids or not set(cp.silent) <= ids:
        raise CheckpointError("speeds or silences of a UAV that is not the scenario's")
    _finite("speeds", cp.speeds.values(), 0.0, wire.SPEED_MAX)
    _finite("silences", cp.silent.values(), 0.0, wire.STAMP_MAX)
    m = cp.strategy
    if m is not None:
        lists = (m.last_visit, m.last_seen, m.visits, m.share_key)
        if any(len(xs) != n for xs in lists[:3]) or len(m.share_key) not in (0, n):
            raise CheckpointError(f"strategy {m.name!r}: its memory is not of {n} sectors")
        _finite("strategy memory", [x for xs in lists for x in xs], -wire.STAMP_MAX, wire.STAMP_MAX)
