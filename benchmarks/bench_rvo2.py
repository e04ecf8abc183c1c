"""Benchmark: the onboard step against RVO2 on the same antipodal-swap inputs. Not a test.

RVO2 (the C++ library ``onboard/orca.py`` ports, through its Python binding pyrvo, a
benchmark-only dependency: ``pip install --no-deps pyrvo``) flies the antipodal swap of
N agents on the circle ``patrol batch --team N`` uses (``patrol.harness.team``), each
agent's preferred velocity towards its goal at V with a seeded random perturbation of up
to V / 10 (as RVO2's own examples perturb theirs: without one the symmetric swap jams for
good). The run ends when every agent is home. Each tick, the agents' positions
and velocities are the inputs of three timed pieces of work, interleaved (their order
alternates from tick to tick), in this thread's CPU time:

- ``rvo2``: RVO2's ``doStep`` for every agent (its k-d tree, neighbours, ORCA lines,
  linear programs, the update), which then moves the agents to the next tick's inputs;
- ``filter``: the project's ORCA only, ``orca.orca_lines`` and ``orca.solve`` for every
  UAV against its peers within the filter's reach (found untimed);
- ``step``: the full ``OnboardCore.step`` of every UAV, with its peers' poses handed as
  the in-process simulator hands them (``on_team`` with one ``TeamView`` for the tick,
  whose numpy pass is timed too, or ``on_peer`` per peer for small teams).

The per-tick medians and the ratios to RVO2 are printed per N, once per build: the pure
sources (``PATROL_PURE=1``) and, where the tree is compiled (``PATROL_MYPYC=1 pip
install -e .``), the compiled cores, each in a process of its own. With ``--runs K`` the
builds' processes run K times, interleaved, and each figure is the median over the runs,
the step ratio with its range.

How the two differ: RVO2 steers a holonomic disc (any velocity in one step) in single
precision (pyrvo's build); the project's UAV is a unicycle with a turn-rate limit
(3 rad/s here) in double precision, whose step also keeps the emergency rule (eq 18),
the mode table, the silent-peer bookkeeping and the status.

    .venv/bin/python benchmarks/bench_rvo2.py [--sizes 4,16,50,100] [--runs 5] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from typing import Any

import numpy as np

R_A = 1.0  # [m] the paper scenario's avoidance radius (the swap circle's scale)
V = 0.5  # [m/s]
DT = 0.1  # [s] the control period
TURN_RATE = 3.0  # [rad/s] the project's vehicle
PERTURB = 0.1 * V  # [m/s] largest random perturbation of RVO2's preferred velocities


def _rvo2(n: int, reach: float, radius: float, horizon: float) -> tuple[Any, list[Any]]:
    """RVO2 with n agents on the swap circle; (simulator, goals)."""
    import pyrvo

    from patrol.harness import team

    enc = team.swap(n, R_A)
    sim = pyrvo.RVOSimulator(DT, reach, n, horizon, horizon, 0.5 * radius, V)
    for leg in enc.legs:
        sim.add_agent((float(leg.start[0]), float(leg.start[1])))
    return sim, [leg.goal for leg in enc.legs]


def _states(sim: Any, n: int) -> list[tuple[float, float, float, float]]:
    out = []
    for i in range(n):
        p, v = sim.get_agent_position(i), sim.get_agent_velocity(i)
        out.append((float(p.x), float(p.y), float(v.x), float(v.y)))
    return out


def _prefs(sim: Any, states: list[Any], goals: list[Any], rng: np.random.Generator) -> None:
    for i, ((x, y, _, _), (gx, gy)) in enumerate(zip(states, goals, strict=True)):
        dx, dy = gx - x, gy - y
        d = math.hypot(dx, dy)
        s = V / d if d > V * DT else 1.0 / DT
        a, m = rng.uniform(0.0, 2.0 * math.pi), rng.uniform(0.0, PERTURB)
        sim.set_agent_pref_velocity(i, (dx * s + m * math.cos(a), dy * s + m * math.sin(a)))


class Team:
    """The project's side: one OnboardCore per UAV, fed the tick's states as poses."""

    def __init__(self, n: int) -> None:
        from onboard.core import OnboardCore
        from onboard.core import params_from as onboard_params
        from patrol.harness import inprocess, team
        from patrol.wire import scenario

        paper = scenario.load("paper")
        enc = team.swap(n, R_A)
        sc = team.team_scenario(paper, enc, "default", 1, TURN_RATE)
        self.ids = [v.id for v in sc.vehicles]
        self.sorted = tuple(sorted(self.ids))  # as patrol.harness.inprocess keeps it
        self.index = {u: i for i, u in enumerate(self.sorted)}
        self.cores = {u: OnboardCore(u, onboard_params(sc, u, "default")) for u in self.ids}
        self.goals = {u: leg.goal for u, leg in zip(self.ids, enc.legs, strict=True)}
        self.use_view = n >= inprocess.TEAM_VIEW_MIN
        p = self.cores[self.ids[0]].p
        self.p = p
        self.reach = p.orca_radius + p.orca_horizon * 2.0 * p.speed

    def poses(self, now: float, states: list[Any]) -> dict[str, Any]:
        from patrol.wire import Pose

        out = {}
        for u, (x, y, vx, vy) in zip(self.ids, states, strict=True):
            out[u] = Pose(
                stamp=now, uav=u, x=x, y=y, heading=math.atan2(vy, vx), speed=math.hypot(vx, vy)
            )
        return out

    def targets(self, now: float) -> None:
        from patrol.wire import Target

        for u, core in self.cores.items():
            core.on_target(Target(stamp=now, uav=u, target=self.goals[u], sector=0), now)

    def step(self, now: float, poses: dict[str, Any]) -> None:
        """Every UAV's full onboard step, as patrol.harness.inprocess.InProcess.tick does."""
        from onboard.neighbours import team_view

        view = team_view(self.sorted, self.index, poses, now) if self.use_view else None
        for u in self.ids:
            core = self.cores[u]
            if view is not None:
                core.on_team(view)
            else:
                for v in self.ids:
                    if v != u:
                        core.on_peer(poses[v])
            core.step(now, poses[u])

    def filter_inputs(self, states: list[Any]) -> list[Any]:
        """Per UAV: (near, own_xy, own_v, pref) for the ORCA-only timing; the peers as
        orca's records (``orca.Line``), or tuples in a tree whose orca takes those."""
        from onboard import orca

        record = getattr(orca, "Line", None)
        out = []
        r2 = self.reach * self.reach
        for i, (x, y, vx, vy) in enumerate(states):
            near: list[Any] = [
                q for j, q in enumerate(states) if j != i and (q[0] - x) ** 2 + (q[1] - y) ** 2 < r2
            ]
            if isinstance(record, type):
                near = [record(x=qx, y=qy, vx=qvx, vy=qvy) for qx, qy, qvx, qvy in near]
            gx, gy = self.goals[self.ids[i]]
            d = math.hypot(gx - x, gy - y)
            pref = ((gx - x) / d * V, (gy - y) / d * V) if d > 1e-9 else (0.0, 0.0)
            out.append((near, (x, y), (vx, vy), pref))
        return out

    def filter(self, inputs: list[Any]) -> None:
        from onboard import orca

        p = self.p
        r, tau = p.orca_radius, p.orca_horizon
        for near, own_xy, own_v, pref in inputs:
            if near:
                orca.solve(orca.orca_lines(near, own_xy, own_v, r, tau, DT), V, pref)


def measure(n: int, max_ticks: int, seed: int) -> dict[str, Any]:
    """One swap of n: per-tick CPU times [us] of the three pieces of work (module docstring)."""
    clock = time.thread_time
    ours = Team(n)
    p = ours.p
    sim, goals = _rvo2(n, ours.reach, p.orca_radius, p.orca_horizon)
    rng = np.random.Generator(np.random.PCG64(seed))
    t: dict[str, list[float]] = {"rvo2": [], "filter": [], "step": []}
    for k in range(max_ticks):
        now = k * DT
        states = _states(sim, n)
        if all(math.dist(s[:2], g) < 0.05 for s, g in zip(states, goals, strict=True)):
            break
        _prefs(sim, states, goals, rng)
        poses = ours.poses(now, states)
        ours.targets(now)
        inputs = ours.filter_inputs(states)
        order = ("rvo2", "filter", "step") if k % 2 == 0 else ("step", "filter", "rvo2")
        for name in order:
            t0 = clock()
            if name == "rvo2":
                sim.do_step()
            elif name == "filter":
                ours.filter(inputs)
            else:
                ours.step(now, poses)
            t[name].append((clock() - t0) * 1e6)
    med = {k: statistics.median(v) for k, v in t.items()}
    return {
        "n": n,
        "ticks": len(t["rvo2"]),
        "us": med,
        "filter_ratio": med["filter"] / med["rvo2"],
        "step_ratio": med["step"] / med["rvo2"],
    }


def child(sizes: list[int], max_ticks: int, seed: int) -> dict[str, Any]:
    from patrol.runtime import native

    native.honour_pure_env()  # before any core is imported
    rows = [measure(n, max_ticks, seed) for n in sizes]
    import onboard.core

    compiled = not onboard.core.__file__ or not onboard.core.__file__.endswith(".py")
    return {"build": "compiled" if compiled else "pure", "rows": rows}


def _builds() -> list[str]:
    from patrol.runtime import native

    return ["pure", "compiled"] if native.compiled_modules() else ["pure"]


def combine(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """One build's rows over repeated runs (each a child's): per team size the median of
    each run's medians [us] and of its ratios, and the ratios' range over the runs (the
    shared machine's speed drifts from run to run, and RVO2's C++ and the Python cores do
    not drift alike)."""
    rows = []
    for i, first in enumerate(runs[0]["rows"]):
        same = [run["rows"][i] for run in runs]
        step = [r["step_ratio"] for r in same]
        rows.append(
            {
                "n": first["n"],
                "ticks": first["ticks"],
                "runs": len(same),
                "us": {k: statistics.median(r["us"][k] for r in same) for k in first["us"]},
                "filter_ratio": statistics.median(r["filter_ratio"] for r in same),
                "step_ratio": statistics.median(step),
                "step_ratio_range": [min(step), max(step)],
            }
        )
    return {"build": runs[0]["build"], "rows": rows}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="4,16,50,100", help="team sizes, comma separated")
    ap.add_argument("--ticks", type=int, default=2500, help="at most this many ticks per swap")
    ap.add_argument("--seed", type=int, default=1, help="RVO2's perturbation")
    ap.add_argument("--runs", type=int, default=1, help="runs per build, interleaved (medians)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    if args.child:
        print(json.dumps(child(sizes, args.ticks, args.seed)))
        return
    if args.runs < 1:
        sys.exit(f"bench_rvo2: --runs {args.runs}: needs at least 1")
    try:
        import pyrvo  # noqa: F401
    except ImportError:
        sys.exit("bench_rvo2: needs pyrvo (pip install --no-deps pyrvo)")
    builds = _builds()
    runs: dict[str, list[dict[str, Any]]] = {b: [] for b in builds}
    for _ in range(args.runs):
        for build in builds:
            env = dict(os.environ)
            env.pop("PATROL_PURE", None)
            if build == "pure":
                env["PATROL_PURE"] = "1"
            cmd = [sys.executable, __file__, "--child", "--sizes", args.sizes]
            cmd += ["--ticks", str(args.ticks), "--seed", str(args.seed)]
            out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True).stdout
            runs[build].append(json.loads(out))
    docs = [combine(runs[b]) for b in builds]
    if args.json:
        print(json.dumps({"builds": docs}, indent=1))
        return
    print(
        "antipodal swap, per-tick medians [us] of thread CPU time, every agent of the team"
        f" (the median of {args.runs} run(s); the step ratio's range over them)"
    )
    for d in docs:
        for r in d["rows"]:
            us, (lo, hi) = r["us"], r["step_ratio_range"]
            print(
                f"{d['build']:<9} N={r['n']:3d} ({r['ticks']:4d} ticks): RVO2 {us['rvo2']:8.1f}"
                f"  filter {us['filter']:8.1f} ({r['filter_ratio']:4.1f}x)"
                f"  step {us['step']:8.1f} ({r['step_ratio']:4.1f}x, {lo:.1f}-{hi:.1f})"
            )


if __name__ == "__main__":
    main()
