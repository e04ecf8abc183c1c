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
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import msgspec
from numpy.random import PCG64, Generator  # at import: numpy loads numpy.random lazily

from onboard.avoidance import trigger_separation
from onboard.core import OnboardCore
from onboard.core import params_from as onboard_params
from patrol import wire
from patrol.log.writer import LogWriter
from patrol.wire import Pose, Target
from patrol.wire.scenario import Scenario
from patrol.wire.scenario import to_json as scenario_json
from planner import deconfliction as dc
from planner.core import PlannerCore
from planner.core import params_from as planner_params
from sim.core import SimCore
from sim.unicycle import step, wrap

_M = TypeVar("_M", bound=msgspec.Struct)

# [bytes] MCAP chunk size for a simulation's log. The LogWriter default (64 KiB) bounds
# what a killed recorder loses; a simulation is re-run exactly from its seed, so the
# chunk can be bigger: each chunk has a fixed cost (a zstd context, its index records),
# and 256 KiB chunks make `patrol simulate --log` ~6 % faster than 64 KiB ones
# (benchmarks/bench_simulate.py; 1 MiB is no faster).
LOG_CHUNK_SIZE = 256 * 1024

Vec = tuple[float, float]


@dataclass(frozen=True, slots=True)
class Perturb:
    pose_noise: float = 0.0  # std of position noise on every pose received [m]
    latency: float = 0.0  # delay of every message between processes [s]
    drop: float = 0.0  # probability that a message between processes is lost

    @property
    def active(self) -> bool:
        return self.pose_noise > 0 or self.latency > 0 or self.drop > 0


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


class InProcess:
    """One run's cores and bus; ``tick()`` advances one control period."""

    def __init__(
        self,
        sc: Scenario,
        mode: str = "default",
        log: LogWriter | None = None,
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
        # key expressions per UAV, built once: (pose, target, status)
        self._keys = {
            u: (wire.pose_key(u), wire.target_key(u), wire.status_key(u)) for u in self.ids
        }
        # the fixed team, built once: every pair (id order), and each UAV's peers
        self._pairs = [(a, b) for i, a in enumerate(self.ids) for b in self.ids[i + 1 :]]
        self._peers = {u: [v for v in self.ids if v != u] for u in self.ids}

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

    def tick(self) -> None:
        now = self.k / self.sc.control_rate
        sim = self.sim
        poses = sim.poses(now)
        ids = self.ids
        log = self.log
        keys = self._keys
        # true separation (the safety metric), over every pair
        st = self.stats
        for a, b in self._pairs:
            pa, pb = poses[a], poses[b]
            d = math.hypot(pa.x - pb.x, pa.y - pb.y)
            if d < st.min_sep:
                st.min_sep, st.min_sep_time = d, now
        if log is not None:
            for u in ids:
                log.write(keys[u][0], poses[u])
        perturbed = self._perturbed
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
            if isinstance(m, Target):
                if log is not None:
                    log.write(keys[m.uav][1], m)
                targets.append(m)
            elif log is not None:
                log.write(
                    wire.ASSIGNMENT_KEY if isinstance(m, wire.Assignment) else wire.CONFLICT_KEY, m
                )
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
            else:
                for v in peers_of[u]:
                    ob.on_peer(perceived[v])
            cmd, status = ob.step(now, poses[u])
            commands[u] = cmd
            if status is not None and log is not None:
                log.write(keys[u][2], status)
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
        """Skip ticks in which provably nothing but straight flight happens; True if it did.

        Quiet means: no log, no perturbation, no active conflict, no UAV in
        emergency or yield, every UAV either hovers at its reached waypoint or
        flies straight at it (heading already on the line). The skipped ticks
        are then stepped with the same unicycle arithmetic as ``tick`` (so
        positions are bit-identical), stopping before the first tick at which
        a core could decide anything, which is then ticked for real:

        - an arrival: a mover within the waypoint tolerance (the planner's
          event), or within r_a + tolerance of a hovering UAV that sits within
          r_a of its waypoint (default mode's occupied-waypoint rule);
        - emergency (eq 18): a separation <= r_s, tested as the onboard core
          tests it (onboard.avoidance.trigger_separation, with its look-ahead);
        - default mode's per-step conflict monitor: the skip is taken only if
          the straight-line CPA of each pair is >= r_a over a horizon that
          covers every check of the skipped ticks (for two movers the
          planner's horizon has a fixed end, so later checks see a
          sub-interval; for a mover and a hovering UAV the union of the
          rolling horizons is checked).

        Each skipped tick's separation and path length go into the stats.
        """
        pl = self.planner
        if self.log is not None or self.perturb.active or pl.conflicts:
            return False
        dt = self.dt
        r_a = self.sc.r_a
        tol = pl.p.waypoint_tolerance
        movers: list[tuple[str, Vec, float, float | None]] = []  # id, waypoint, V, turn rate
        static: list[tuple[str, float, float]] = []
        states = self.sim.states
        for u in self.ids:
            ob = self.onboard[u]
            plan = pl.plans.get(u)
            s = states[u]
            if plan is None or plan.waypoint is None or pl.p.target_period >= ob.p.target_timeout:
                return False
            if plan.holding:
                if ob.mode != "hold" or s.v != 0.0:
                    return False
                static.append((u, s.x, s.y))
                continue
            tgt = ob.target
            if ob.mode != "transit" or tgt is None or tgt.mode != "transit":
                return False
            wp = plan.waypoint
            if tgt.target[0] != wp[0] or tgt.target[1] != wp[1] or s.v != ob.p.speed:
                return False
            if abs(wrap(math.atan2(wp[1] - s.y, wp[0] - s.x) - s.psi)) > 1e-9:
                return False  # still turning (turn-rate limit)
            movers.append((u, wp, ob.p.speed, self.sim.turn_rate[u]))
        if not movers:
            return False
        default = pl.p.mode == "default"
        n_left = n_max - self.k
        if default:
            tracks: list[tuple[str, float, float, Vec | None, float]] = [
                (u, states[u].x, states[u].y, wp, v) for u, wp, v, _ in movers
            ]
            tracks += [(u, x, y, None, 0.0) for u, x, y in static]
            for i, a in enumerate(tracks):
                for b in tracks[i + 1 :]:
                    if not self._quiet_pair(a, b, n_left * dt):
                        return False
        emergency = any(ob.p.emergency_enabled for ob in self.onboard.values())
        lookahead = max(ob.p.reaction_time for ob in self.onboard.values())
        r_s = self.sc.r_s
        stop_at = max(tol, max(ob.p.arrive_tolerance for ob in self.onboard.values()))
        occupied = [
            (u, h)
            for u, wp, _v, _tr in movers
            for h in static
            if default and math.hypot(wp[0] - h[1], wp[1] - h[2]) < r_a
        ]
        ids = self.ids
        st = self.stats
        path = st.path
        n = 0
        while n < n_left:
            # tick k + n would sample these positions: is it quiet?
            for u, wp, _v, _tr in movers:
                s = states[u]
                if math.hypot(s.x - wp[0], s.y - wp[1]) <= stop_at:
                    break
            else:
                for u, h in occupied:
                    s = states[u]
                    if math.hypot(s.x - h[1], s.y - h[2]) <= r_a + tol:
                        break
                else:
                    sep = math.inf
                    for i, ua in enumerate(ids):
                        sa = states[ua]
                        for ub in ids[i + 1 :]:
                            sb = states[ub]
                            d = math.hypot(sa.x - sb.x, sa.y - sb.y)
                            sep = min(sep, d)
                    # eq 18 as each onboard core tests it (with its reaction-time look-ahead)
                    trigger = sep
                    if emergency and lookahead:
                        for ua in ids:
                            sa = states[ua]
                            me = (sa.x, sa.y, sa.psi, sa.v)
                            for ub in ids:
                                if ub != ua:
                                    sb = states[ub]
                                    them = (sb.x, sb.y, sb.psi, sb.v)
                                    trigger = min(trigger, trigger_separation(me, them, lookahead))
                    if not (emergency and trigger <= r_s):
                        if sep < st.min_sep:
                            st.min_sep, st.min_sep_time = sep, (self.k + n) / self.sc.control_rate
                        for u, wp, v, tr in movers:  # the onboard heading, then eqs 1-3
                            s = states[u]
                            psi = math.atan2(wp[1] - s.y, wp[0] - s.x)
                            ns = states[u] = step(s, psi, v, dt, tr)
                            path[u] += math.hypot(ns.x - s.x, ns.y - s.y)
                        n += 1
                        continue
            break
        if n == 0:
            return False
        self.k += n
        st.ticks = self.k
        st.t_end = self.k / self.sc.control_rate
        st.stopped_early = True
        return True

    def _quiet_pair(
        self,
        a: tuple[str, float, float, Vec | None, float],
        b: tuple[str, float, float, Vec | None, float],
        span: float,
    ) -> bool:
        """Default mode: the planner's conflict monitor cannot fire for this pair in ``span`` [s].

        ``a``, ``b``: (id, x, y, waypoint or None if hovering, speed).
        """
        pl = self.planner
        r_a = self.sc.r_a
        if a[3] is not None and b[3] is not None:
            sa, sb = pl.speeds.get(a[0], 0.0), pl.speeds.get(b[0], 0.0)
            apr = dc.straight_cpa((a[1], a[2]), a[3], sa, (b[1], b[2]), b[3], sb, r_a)
            return apr.sep >= r_a + 1e-9
        if a[3] is None and b[3] is None:
            return math.hypot(a[1] - b[1], a[2] - b[2]) >= r_a + 1e-9
        m, h = (a, b) if a[3] is not None else (b, a)
        assert m[3] is not None
        sm = pl.speeds.get(m[0], 0.0)
        if sm <= 0.0:
            return False
        vm = dc.velocity_to((m[1], m[2]), m[3], sm)
        dist = math.hypot(m[3][0] - m[1], m[3][1] - m[2])
        horizon = min(span, dist / sm) + r_a / sm  # the skip ends before m arrives
        apr = dc.closest_approach((m[1], m[2]), vm, (h[1], h[2]), (0.0, 0.0), horizon)
        return apr.sep >= r_a + 1e-9

    def finish(self) -> RunStats:
        st = self.stats
        st.emergencies = sum(ob.emergencies for ob in self.onboard.values())
        st.conflicts = self.planner.conflicts_started
        st.undefined_geometry = self.planner.undefined_geometry
        return st


def simulate_to_log(sc: Scenario, path: str | Path, scene: bool = True) -> RunStats:
    """``patrol simulate --log PATH``: run the scenario, writing its log (with the Foxglove
    scene unless ``scene`` is False) in LOG_CHUNK_SIZE chunks."""
    log = LogWriter(path, scenario_json(sc), LOG_CHUNK_SIZE, scene=scene)
    try:
        return simulate(sc, log=log)
    finally:
        log.close()


def simulate(
    sc: Scenario,
    mode: str | None = None,
    duration: float | None = None,
    log: LogWriter | None = None,
    perturb: Perturb | None = None,
    progress: Callable[[float], None] | None = None,
) -> RunStats:
    """Run the scenario for `duration` [s] (default: the scenario's) and return its stats."""
    run = InProcess(sc, mode or sc.mode, log, perturb, perturb_seed=sc.seed)
    n = round((duration if duration is not None else sc.duration) / sc.dt)
    for _ in range(n):
        run.tick()
        if progress is not None and run.k % 1000 == 0:
            progress(run.now)
    return run.finish()
