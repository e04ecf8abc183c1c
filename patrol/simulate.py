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

import msgspec
import numpy as np

from onboard.core import OnboardCore
from onboard.core import params_from as onboard_params
from patrol import wire
from patrol.mcaplog import LogWriter
from patrol.scenario import Scenario
from patrol.wire import Pose, Target
from planner.core import PlannerCore
from planner.core import params_from as planner_params
from sim.core import SimCore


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
        self.prng = np.random.Generator(np.random.PCG64(perturb_seed))
        self.delay = max(0, round(self.perturb.latency / self.dt))
        self.queue: deque[list[tuple[str, msgspec.Struct]]] = deque()
        self.k = 0
        self.stats = RunStats(path={u: 0.0 for u in self.ids})
        self.commands: dict[str, wire.Command] = {}
        self.last_poses: dict[str, Pose] = {}

    @property
    def now(self) -> float:
        return self.k / self.sc.control_rate

    def _log(self, key: str, msg: msgspec.Struct) -> None:
        if self.log is not None:
            self.log.write(key, msg)

    def _perceive(self, pose: Pose) -> Pose:
        n = self.perturb.pose_noise
        if n <= 0.0:
            return pose
        dx, dy = self.prng.normal(0.0, n, 2)
        return msgspec.structs.replace(pose, x=pose.x + float(dx), y=pose.y + float(dy))

    def _deliver(self, msgs: list[tuple[str, msgspec.Struct]]) -> list[tuple[str, msgspec.Struct]]:
        """Messages crossing a process boundary this tick, after latency and drop."""
        if not self.perturb.active:
            return msgs
        if self.perturb.drop > 0.0:
            keep = self.prng.random(len(msgs)) >= self.perturb.drop
            msgs = [m for m, k in zip(msgs, keep, strict=True) if k]
        self.queue.append(msgs)
        if len(self.queue) > self.delay:
            return self.queue.popleft()
        return []

    def tick(self) -> None:
        now = self.now
        poses = self.sim.poses(now)
        ids = self.ids
        # true separation (the safety metric), over every pair
        st = self.stats
        for i, a in enumerate(ids):
            pa = poses[a]
            for b in ids[i + 1 :]:
                pb = poses[b]
                d = math.hypot(pa.x - pb.x, pa.y - pb.y)
                if d < st.min_sep:
                    st.min_sep, st.min_sep_time = d, now
        for u in ids:
            self._log(wire.pose_key(u), poses[u])
        perceived = {u: self._perceive(p) for u, p in poses.items()} if self.perturb.active else poses
        # planner: poses in, targets and events out
        if self.perturb.active:
            for _key, m in self._deliver([(wire.pose_key(u), p) for u, p in perceived.items()]):
                if isinstance(m, Pose):
                    self.last_poses[m.uav] = m
            planner_in = self.last_poses
        else:
            planner_in = poses
        out = self.planner.step(now, planner_in)
        for m in out:
            if isinstance(m, Target):
                self._log(wire.target_key(m.uav), m)
                self.onboard[m.uav].on_target(m, now)
            elif isinstance(m, wire.Assignment):
                self._log(wire.ASSIGNMENT_KEY, m)
            else:
                self._log(wire.CONFLICT_KEY, m)
        # onboard: own pose from the vehicle link, peer poses from the bus
        for u in ids:
            ob = self.onboard[u]
            for v in ids:
                if v != u:
                    ob.on_peer(perceived[v])
            cmd, status = ob.step(now, poses[u])
            self.commands[u] = cmd
            if status is not None:
                self._log(wire.status_key(u), status)
        before = {u: (s.x, s.y) for u, s in self.sim.states.items()}
        self.sim.step(self.dt, self.commands)
        for u, s in self.sim.states.items():
            st.path[u] += math.hypot(s.x - before[u][0], s.y - before[u][1])
        self.k += 1
        st.ticks = self.k
        st.t_end = self.k / self.sc.control_rate

    def finish(self) -> RunStats:
        st = self.stats
        st.emergencies = sum(ob.emergencies for ob in self.onboard.values())
        st.conflicts = self.planner.conflicts_started
        st.undefined_geometry = self.planner.undefined_geometry
        return st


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
    n = int(round((duration if duration is not None else sc.duration) / sc.dt))
    for _ in range(n):
        run.tick()
        if progress is not None and run.k % 1000 == 0:
            progress(run.now)
    return run.finish()
