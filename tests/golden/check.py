"""Replay a recorded log through the pure cores and compare with what was recorded.

Generic: nothing here knows what a particular golden log contains. From the
log alone (its ``patrol.scenario`` metadata and its messages) it rebuilds

- the PlannerCore (planner params of the logged scenario and mode, seeded
  with the logged seed), stepped at every tick on the poses logged at that
  tick; its outputs must equal the logged targets, assignments and conflicts
  of that tick, in order (assignments and draws exactly, points to 1e-9);
- one OnboardCore per UAV, given the targets *logged* for it at that tick,
  its peers' logged poses and its own; its status must equal the logged
  status (mode, sector, reason exactly, target to 1e-9), and no status where
  none was logged;
- the SimCore, driven by the onboard commands; its poses at the next tick
  must equal the logged poses to 1e-9 (the commands are not in an in-process
  log; this checks them through their effect).

This is exact for ``patrol simulate`` logs without perturbations, where each
tick is: poses at t, planner step on them, targets to onboard at t, onboard
steps, sim steps by dt. See docs/logs.md for why a distributed log is not a
deterministic function of its records.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import msgspec

from onboard.core import OnboardCore
from onboard.core import params_from as onboard_params
from patrol import wire
from patrol.log import reader
from patrol.wire import scenario as scen
from planner.core import PlannerCore
from planner.core import params_from as planner_params
from sim.core import SimCore

TOL = 1e-9
GOLDEN_DIR = Path(__file__).resolve().parent


class Mismatch(AssertionError):
    pass


@dataclass
class Tick:
    t: float
    poses: dict[str, wire.Pose] = field(default_factory=dict)
    planner: list[msgspec.Struct] = field(default_factory=list)  # targets, assignments, conflicts
    status: dict[str, wire.Status] = field(default_factory=dict)


@dataclass
class Counts:
    ticks: int = 0
    planner_outputs: int = 0
    assignments: int = 0
    conflicts: int = 0
    statuses: int = 0
    poses: int = 0
    modes: set[str] = field(default_factory=set)


def ticks_of(log: reader.Log) -> list[Tick]:
    by_t: dict[float, Tick] = {}
    order: list[float] = []
    for r in log.records:
        m = r.msg
        stamp = float(getattr(m, "stamp", r.log_time))
        if stamp not in by_t:
            by_t[stamp] = Tick(stamp)
            order.append(stamp)
        tick = by_t[stamp]
        if isinstance(m, wire.Pose) and r.topic == wire.pose_key(m.uav):
            tick.poses[m.uav] = m
        elif isinstance(m, wire.Target | wire.Assignment | wire.Conflict):
            tick.planner.append(m)
        elif isinstance(m, wire.Status):
            if m.uav in tick.status:
                raise Mismatch(f"t={stamp}: two statuses of {m.uav} in one tick")
            tick.status[m.uav] = m
    return [by_t[t] for t in sorted(order)]


def _close(a: object, b: object) -> bool:
    if a is None or b is None:
        return a is b
    assert isinstance(a, tuple | list) and isinstance(b, tuple | list)
    return len(a) == len(b) and all(
        abs(float(x) - float(y)) <= TOL for x, y in zip(a, b, strict=True)
    )


def same_planner_output(got: msgspec.Struct, want: msgspec.Struct) -> str | None:
    """None if equal under the golden rule, else a one-line difference."""
    if type(got) is not type(want):
        return f"got a {type(got).__name__}, logged a {type(want).__name__}"
    if isinstance(got, wire.Assignment):
        return None if got == want else f"assignment differs: {got} != {want}"
    if isinstance(got, wire.Target):
        assert isinstance(want, wire.Target)
        exact = (got.uav, got.mode, got.sector, got.leader, got.stamp)
        if exact != (want.uav, want.mode, want.sector, want.leader, want.stamp) or not _close(
            got.target, want.target
        ):
            return f"target differs: {got} != {want}"
        return None
    if isinstance(got, wire.Conflict):
        assert isinstance(want, wire.Conflict)
        g = msgspec.structs.replace(got, intersection=(0.0, 0.0))
        w = msgspec.structs.replace(want, intersection=(0.0, 0.0))
        if g != w or not _close(got.intersection, want.intersection):
            return f"conflict differs: {got} != {want}"
        return None
    return None if got == want else f"{got} != {want}"


def same_status(got: wire.Status | None, want: wire.Status | None) -> str | None:
    if got is None or want is None:
        return None if got is want else f"status {got} != logged {want}"
    exact = (got.uav, got.mode, got.sector, got.reason, got.stamp)
    if exact != (want.uav, want.mode, want.sector, want.reason, want.stamp) or not _close(
        got.target, want.target
    ):
        return f"status differs: {got} != {want}"
    return None


def replay(path: str | Path) -> Counts:
    """Replay one log through the cores; raises Mismatch at the first difference."""
    log = reader.read(path)
    sc = scen.from_json(log.scenario_json)
    mode = sc.mode
    ids = sc.vehicle_ids()
    planner = PlannerCore(ids, planner_params(sc, mode), sc.seed)
    onboard = {u: OnboardCore(u, onboard_params(sc, u, mode)) for u in ids}
    sim = SimCore(sc)
    counts = Counts()
    ticks = ticks_of(log)
    for tick in ticks:
        if not tick.poses and (tick.planner or tick.status):
            raise Mismatch(
                f"{path}: t={tick.t}: planner or onboard output with no poses at that time"
            )
    ticks = [t for t in ticks if t.poses]
    if not ticks:
        raise Mismatch(f"{path}: no pose ticks")
    for tick in ticks:
        t = tick.t
        where = f"{Path(path).name} t={t}"
        if set(tick.poses) != set(ids):
            raise Mismatch(f"{where}: poses of {sorted(tick.poses)}, scenario has {ids}")
        # sim: its poses at t from the commands of the previous tick
        for u, p in sim.poses(t).items():
            q = tick.poses[u]
            if not _close((p.x, p.y, p.heading, p.speed), (q.x, q.y, q.heading, q.speed)):
                raise Mismatch(f"{where}: sim pose of {u} {p} != logged {q}")
            counts.poses += 1
        # planner
        out = planner.step(t, tick.poses)
        if len(out) != len(tick.planner):
            raise Mismatch(
                f"{where}: planner gave {len(out)} outputs, logged {len(tick.planner)}:\n"
                f"  got    {out}\n  logged {tick.planner}"
            )
        for got, want in zip(out, tick.planner, strict=True):
            diff = same_planner_output(got, want)
            if diff is not None:
                raise Mismatch(f"{where}: planner {diff}")
            counts.planner_outputs += 1
            counts.assignments += isinstance(want, wire.Assignment)
            counts.conflicts += isinstance(want, wire.Conflict)
        # onboard: the logged targets, the logged peer poses
        commands: dict[str, wire.Command] = {}
        for u in ids:
            ob = onboard[u]
            for m in tick.planner:
                if isinstance(m, wire.Target) and m.uav == u:
                    ob.on_target(m, t)
            for v in ids:
                if v != u:
                    ob.on_peer(tick.poses[v])
            cmd, status = ob.step(t, tick.poses[u])
            commands[u] = cmd
            diff = same_status(status, tick.status.get(u))
            if diff is not None:
                raise Mismatch(f"{where}: onboard {u} {diff}")
            if status is not None:
                counts.statuses += 1
                counts.modes.add(status.mode)
        sim.step(sc.dt, commands)
        counts.ticks += 1
    return counts


def golden_logs() -> list[Path]:
    return sorted(GOLDEN_DIR.glob("*.mcap"))
