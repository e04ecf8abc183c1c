"""In-process simulation: the sim, planner and onboard cores in one loop.

The same cores run in the distributed processes; here the bus is replaced by
direct calls, in a fixed order each control period k (t = k dt):

1. the sim core gives every vehicle's pose at t;
2. the planner core steps on those poses; its targets reach the onboard cores;
3. each onboard core hears its peers' poses, steps, and returns a command;
4. the sim core integrates the commands over dt (eqs 1-3).

Everything a distributed run would put on the bus is written to the log with
the same keys and types, so every log tool works on both. Deterministic from
the scenario and its seed. Perturbations (pose noise, message latency and
drop, for the Monte Carlo harness) use their own seeded generator.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, TypeVar

import msgspec
from numpy.random import PCG64, Generator  # at import: numpy loads numpy.random lazily

from onboard.core import OnboardCore
from onboard.core import params_from as onboard_params
from onboard.neighbours import team_view
from patrol import wire
from patrol.errors import UserError
from patrol.log.writer import LogWriter
from patrol.wire import Pose, Target
from patrol.wire.scenario import Scenario
from patrol.wire.scenario import to_json as scenario_json
from planner.core import PlannerCore
from planner.core import params_from as planner_params
from sim.core import SimCore
from sim.unicycle import State

_M = TypeVar("_M", bound=msgspec.Struct)

# [bytes] MCAP chunk size for a simulation's log. The LogWriter default (64 KiB) bounds
# what a killed recorder loses; a simulation is re-run exactly from its seed, so the
# chunk can be bigger: each chunk has a fixed cost (a zstd context, its index records),
# and 256 KiB chunks make `patrol simulate --log` ~6 % faster than 64 KiB ones
# (benchmarks/bench_simulate.py; 1 MiB is no faster).
LOG_CHUNK_SIZE = 256 * 1024


# From this many UAVs an unperturbed tick builds an onboard.neighbours.TeamView (one numpy
# pass over all pairs, each onboard then visits only the peers in its reach); below, the
# pass costs more than the few peer visits it saves. Instructions per tick with the log
# (valgrind): 4 UAVs 578k with the view, 512k without; 8 UAVs 1215k against 1297k.
TEAM_VIEW_MIN = 6


@dataclass(frozen=True, slots=True)
class Perturb:
    pose_noise: float = 0.0  # std of position noise on every pose received [m]
    latency: float = 0.0  # delay of every message between processes [s]
    drop: float = 0.0  # probability that a message between processes is lost

    @property
    def active(self) -> bool:
        return self.pose_noise > 0 or self.latency > 0 or self.drop > 0

    def __reduce__(self) -> tuple[type[Perturb], tuple[float, float, float]]:
        # pickled (to batch's worker processes) through the constructor: compiled by mypyc
        # (patrol.runtime.native) the default unpickling sets fields, which frozen refuses
        return (Perturb, (self.pose_noise, self.latency, self.drop))

    @classmethod
    def from_args(cls, args: Any) -> Perturb:
        """--pose-noise, --latency, --drop of a command line; UserError naming a bad one."""
        if not (math.isfinite(args.pose_noise) and args.pose_noise >= 0.0):
            raise UserError(f"--pose-noise: {args.pose_noise} is not a number >= 0")
        if not (math.isfinite(args.latency) and 0.0 <= args.latency <= 10.0):
            raise UserError(f"--latency: {args.latency} is not within [0, 10] s")
        if not (0.0 <= args.drop < 1.0):
            raise UserError(f"--drop: {args.drop} is not within [0, 1)")
        return cls(pose_noise=args.pose_noise, latency=args.latency, drop=args.drop)


@dataclass(slots=True)
class RunStats:
    t_end: float = 0.0  # [s] sim time at the end of the run
    min_sep: float = math.inf  # [m] minimum true separation of any pair
    min_sep_time: float = 0.0  # [s]
    emergencies: int = 0  # emergency activations, summed over UAVs
    conflicts: int = 0
    undefined_geometry: int = 0
    path: dict[str, float] = field(default_factory=dict)  # [m] flown per UAV
    ticks: int = 0
    stopped_early: bool = False


class LogSink(Protocol):
    """Where a run writes what it would publish: a LogWriter, or a test's stand-in.

    A Protocol, not LogWriter: compiled by mypyc (patrol.runtime.native) the run checks
    a parameter's class at the call, and takes any object with these methods only for a
    Protocol, as Python does.
    """

    def write(self, key: str, msg: msgspec.Struct, stamp: float | None = None) -> None: ...

    def write_all(
        self, keys: Sequence[str], msgs: Sequence[msgspec.Struct], stamp: float
    ) -> None: ...


class InProcess:
    """One run's cores and bus; ``tick()`` advances one control period."""

    def __init__(
        self,
        sc: Scenario,
        mode: str = "default",
        log: LogSink | None = None,
        perturb: Perturb | None = None,
        after_script: str = "patrol",
        perturb_seed: int = 0,
    ) -> None:
        self.sc = sc
        self.mode = mode
        self.dt = sc.dt
        self.ids = sc.vehicle_ids()
        self.sim = SimCore(sc)
        self.planner = PlannerCore(self.ids, planner_params(sc, mode, after_script), sc.seed)
        self.onboard = {u: OnboardCore(u, onboard_params(sc, u, mode)) for u in self.ids}
        self.log = log
        self.perturb = perturb or Perturb()
        self.prng = Generator(PCG64(perturb_seed))
        self.delay = max(0, round(self.perturb.latency / self.dt))
        self.queues: dict[str, deque[list[Any]]] = {}
        self.k = 0
        # the sim's odometer is the stats' path: fast_forward adds its skipped steps to it
        self.stats = RunStats(path=self.sim.odometer)
        self._perturbed = self.perturb.active
        self.commands: dict[str, wire.Command] = {}
        self.last_poses: dict[str, Pose] = {}
        # key expressions per UAV, built once: (pose, status)
        self._keys = {u: (wire.pose_key(u), wire.status_key(u)) for u in self.ids}
        self._pose_keys = [self._keys[u][0] for u in self.ids]
        # the fixed team, built once: every pair (id order), and each UAV's peers
        self._pairs = [(a, b) for i, a in enumerate(self.ids) for b in self.ids[i + 1 :]]
        self._peers = {u: [v for v in self.ids if v != u] for u in self.ids}
        # a TeamView's order (onboard.neighbours); one tuple, so each view's ids are it and the
        # cores see the same peers by identity (OnboardCore.on_team)
        self._sorted = tuple(sorted(self.ids))
        self._index = {u: i for i, u in enumerate(self._sorted)}
        # the team view pays for its numpy pass from TEAM_VIEW_MIN UAVs; perturbed runs
        # hear delayed, dropped, noisy poses one by one
        self._use_view = len(self.ids) >= TEAM_VIEW_MIN and not self._perturbed

    @property
    def now(self) -> float:
        return self.k / self.sc.control_rate

    def _perceive(self, pose: Pose) -> Pose:
        n = self.perturb.pose_noise
        if n <= 0.0:
            return pose
        dx, dy = self.prng.normal(0.0, n, 2)
        return msgspec.structs.replace(pose, x=pose.x + float(dx), y=pose.y + float(dy))

    def _deliver(self, channel: str, msgs: list[_M]) -> list[_M]:
        """Messages crossing one process boundary this tick, after drop and latency.

        Each channel (poses to the planner, poses to each onboard, targets to the
        onboard processes) loses messages independently and delays them by the
        same whole number of ticks, in order.
        """
        if self.perturb.drop > 0.0:
            keep = self.prng.random(len(msgs)) >= self.perturb.drop
            msgs = [m for m, k in zip(msgs, keep, strict=True) if k]
        q = self.queues.setdefault(channel, deque())
        q.append(msgs)
        if len(q) > self.delay:
            return q.popleft()
        return []

    def _separation(self, poses: Mapping[str, Pose | State], now: float) -> None:
        """The true separation (the safety metric) over every pair, into the stats."""
        st = self.stats
        for a, b in self._pairs:
            pa, pb = poses[a], poses[b]
            d = math.hypot(pa.x - pb.x, pa.y - pb.y)
            if d < st.min_sep:
                st.min_sep, st.min_sep_time = d, now

    def tick(self) -> None:
        now = self.k / self.sc.control_rate
        sim = self.sim
        poses = sim.poses(now)
        ids = self.ids
        log = self.log
        keys = self._keys
        perturbed = self._perturbed
        # unperturbed, every onboard hears every pose of this tick: the team's distances
        # once, in numpy, for the separation and the onboard cores' neighbour pruning
        view = team_view(self._sorted, self._index, poses, now) if self._use_view else None
        if view is None:
            self._separation(poses, now)
        else:
            st = self.stats
            # the pairs that may beat the running minimum, then their exact separation
            for i, j in view.pairs_below(st.min_sep * st.min_sep):
                pa, pb = poses[view.ids[i]], poses[view.ids[j]]
                d = math.hypot(pa.x - pb.x, pa.y - pb.y)
                if d < st.min_sep:
                    st.min_sep, st.min_sep_time = d, now
        st = self.stats
        if log is not None:
            log.write_all(self._pose_keys, [poses[u] for u in ids], now)
        perceived = {u: self._perceive(p) for u, p in poses.items()} if perturbed else poses
        # planner: poses in, targets and events out
        if perturbed:
            for pose in self._deliver("planner", list(perceived.values())):
                self.last_poses[pose.uav] = pose
            planner_in = self.last_poses
        else:
            planner_in = poses
        out = self.planner.step(now, planner_in)
        onboard = self.onboard
        targets: list[Target] = []
        for m in out:
            if log is not None:
                log.write(wire.planner_key(m), m)
            if isinstance(m, Target):
                targets.append(m)
        if perturbed:
            targets = self._deliver("targets", targets)
        for t in targets:
            onboard[t.uav].on_target(t, now)
        # onboard: own pose from the vehicle link, peer poses from the bus
        commands = self.commands
        peers_of = self._peers
        for u in ids:
            ob = onboard[u]
            if perturbed:
                peers = [perceived[v] for v in peers_of[u]]
                for peer in self._deliver("peers:" + u, peers):
                    ob.on_peer(peer)
            elif view is not None:
                ob.on_team(view)
            else:
                for v in peers_of[u]:
                    ob.on_peer(perceived[v])
            cmd, status = ob.step(now, poses[u])
            commands[u] = cmd
            if status is not None and log is not None:
                log.write(keys[u][1], status)
        sim.step(self.dt, commands)  # and its odometer: the stats' path
        self.k += 1
        st.ticks = self.k
        st.t_end = self.k / self.sc.control_rate

    # --- batch runs: run to rest, with the exact early stop ----------------------
    def at_rest(self) -> bool:
        """Every UAV has reached its last scripted waypoint and hovers (after_script="hold")."""
        return all(p.holding for p in self.planner.plans.values()) and all(
            ob.mode == "hold" for ob in self.onboard.values()
        )

    def run_to_rest(self, limit: float, early_stop: bool = True) -> bool:
        """Tick until at rest or ``limit`` [s] of sim time; True if at rest.

        With ``early_stop`` the quiet stretches between events are skipped
        exactly (``fast_forward``); the result is the same as ticking through.
        """
        n_max = round(limit / self.dt)
        while self.k < n_max:
            self.tick()
            if self.at_rest():
                return True
            if early_stop:
                self.fast_forward(n_max)
        return False

    def fast_forward(self, n_max: int) -> bool:
        """Skip ticks in which provably nothing but steady flight happens; True if it did.

        The cores say how long they stay quiet (``PlannerCore.quiet_until``,
        ``OnboardCore.quiet_until``: each from its own rules, assuming every UAV
        keeps its velocity, which each of them checks for itself). The ticks before
        the earliest of those times, less one tick of margin, are stepped without
        the planner (each onboard core is first handed the peer poses of this tick,
        as ``tick`` would): each vehicle takes its onboard core's ``steady_control`` (the
        control its step would give) and the sim core integrates it, so positions
        are bit-identical to ticking through. Only runs with no log and no
        perturbation skip (a log wants every message; perturbations draw random
        numbers every tick). Each skipped tick's separation goes into the stats.
        """
        if self.log is not None or self._perturbed:
            return False
        sim, dt, rate = self.sim, self.dt, self.sc.control_rate
        now = self.k / rate
        poses = sim.poses(now)
        until = self.planner.quiet_until(now, poses)
        for u, ob in self.onboard.items():
            if until <= now:
                return False
            for v in self._peers[u]:  # what tick `now` would hand it first (idempotent)
                ob.on_peer(poses[v])
            until = min(until, ob.quiet_until(now, poses[u]))
        n = min(n_max - self.k, math.floor((until - now) / dt) - 1)  # one tick of margin
        if n <= 0:
            return False
        states, advance, separation = sim.states, sim.advance, self._separation
        controls = [(u, ob.steady_control) for u, ob in self.onboard.items()]
        for i in range(n):
            separation(states, (self.k + i) / rate)
            for u, control in controls:
                s = states[u]
                advance(u, *control(s.x, s.y, s.psi), dt)
        self.k += n
        st = self.stats
        st.ticks = self.k
        st.t_end = self.k / rate
        st.stopped_early = True
        return True

    def finish(self) -> RunStats:
        st = self.stats
        st.emergencies = sum(ob.emergencies for ob in self.onboard.values())
        st.conflicts = self.planner.conflicts_started
        st.undefined_geometry = self.planner.undefined_geometry
        return st


def simulate_to_log(
    sc: Scenario,
    path: str | Path,
    scene: bool = True,
    progress: Callable[[float], None] | None = None,
) -> RunStats:
    """``patrol simulate --log PATH``: run the scenario, writing its log (with the Foxglove
    scene unless ``scene`` is False) in LOG_CHUNK_SIZE chunks; ``progress`` as in simulate."""
    log = LogWriter(path, scenario_json(sc), LOG_CHUNK_SIZE, scene=scene)
    try:
        return simulate(sc, log=log, progress=progress)
    finally:
        log.close()


def simulate(
    sc: Scenario,
    mode: str | None = None,
    duration: float | None = None,
    log: LogSink | None = None,
    perturb: Perturb | None = None,
    progress: Callable[[float], None] | None = None,
) -> RunStats:
    """Run the scenario for `duration` [s] (default: the scenario's) and return its stats.

    ``progress(now)`` is called with the sim time [s] every 1000 ticks.
    """
    run = InProcess(sc, mode or sc.mode, log, perturb, perturb_seed=sc.seed)
    n = round((duration if duration is not None else sc.duration) / sc.dt)
    for _ in range(n):
        run.tick()
        if progress is not None and run.k % 1000 == 0:
            progress(run.now)
    return run.finish()
