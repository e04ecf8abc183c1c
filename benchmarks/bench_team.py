"""Benchmark: the team's hot paths, each with a same-process baseline. Not a test.

1. Planner step, 100 UAVs on a 20x20 grid of 2 m cells (400 sectors), default mode
   (pairwise deconfliction off beyond two UAVs, PlannerParams.pairwise_max), UAVs
   flying to their waypoints; baseline: the same with pairwise deconfliction on for
   every team size (the per-step O(N^2) conflict monitor). Target p99 <= 10 ms.
2. Onboard step with 15 peers, all within the velocity filter's reach (the filter
   builds 15 half-planes and solves the linear program), and the same in emergency
   (the escape search); baseline: the step without the filter (``emergency``
   configuration, no emergency). Target p99 <= 200 us.
3. ``patrol simulate`` of scenarios/team16.toml for 600 s with the log (and the
   Foxglove scene), with the log but no scene, and without a log (baseline). Target
   >= 1000x real time.

    .venv/bin/python benchmarks/bench_team.py [--runs 3] [--cpu] [--no-simulate]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import msgspec
import numpy as np

from onboard.core import OnboardCore
from onboard.core import params_from as onboard_params
from patrol.harness.inprocess import simulate, simulate_to_log
from patrol.wire import Pose, Target, scenario
from planner.core import PlannerCore
from planner.core import params_from as planner_params

# the step timer: wall time (perf_counter) or, with --cpu, this thread's CPU time, which
# leaves out the time the OS gave other processes (a shared, loaded 2-core machine)
CLOCK: Callable[[], float] = time.perf_counter


def pct(xs: list[float], q: float) -> float:
    return float(np.percentile(np.array(xs), q))


def planner_case(pairwise: bool, steps: int = 300) -> list[float]:
    grid = scenario.Grid(rows=20, cols=20, cell=2.0)
    rng = np.random.Generator(np.random.PCG64(1))
    cells = rng.permutation(400)[:100]
    vehicles = [
        scenario.Vehicle(
            id=f"uav{i:03d}",
            start=(2.0 * (c // 20) + 1.3, 2.0 * (c % 20) + 0.7),
            speed=0.5,
            turn_rate=3.0,
        )
        for i, c in enumerate(cells)
    ]
    sc = scenario.validate(
        scenario.Scenario(region=scenario.Region(grid=grid), vehicles=vehicles, seed=1)
    )
    params = planner_params(sc, "default")
    if pairwise:
        params = dataclasses.replace(params, pairwise_max=1 << 30)
    core = PlannerCore(sc.vehicle_ids(), params, sc.seed)
    pos = {v.id: (float(v.start[0]), float(v.start[1])) for v in vehicles}
    times = []
    dt = 0.1
    for k in range(steps):
        now = k * dt
        poses = {}
        for u, (x, y) in pos.items():
            wp = core.plans[u].waypoint
            h = math.atan2(wp[1] - y, wp[0] - x) if wp is not None else 0.0
            poses[u] = Pose(stamp=now, uav=u, x=x, y=y, heading=h, speed=0.5)
        t0 = CLOCK()
        core.step(now, poses)
        times.append(CLOCK() - t0)
        for u, p in poses.items():  # fly straight to the waypoint
            pos[u] = (p.x + 0.05 * math.cos(p.heading), p.y + 0.05 * math.sin(p.heading))
    return times[10:]


def onboard_case(mode: str, dense: bool, emergency: bool, steps: int = 3000) -> list[float]:
    sc = scenario.load("team16")
    core = OnboardCore("uav1", onboard_params(sc, "uav1", mode))
    rng = np.random.Generator(np.random.PCG64(2))
    spread = 2.5 if dense else 12.0
    times = []
    for k in range(steps):
        now = k * 0.1
        core.on_target(Target(stamp=now, uav="uav1", target=(8.0, 8.0), sector=3), now)
        for j in range(2, 17):
            a = 2.0 * math.pi * j / 15 + 0.01 * k
            r = 0.9 + (spread - 0.9) * ((j * 7) % 15) / 14
            if emergency and j == 2:
                r = 0.45
            core.on_peer(
                Pose(
                    stamp=now,
                    uav=f"uav{j}",
                    x=r * math.cos(a),
                    y=r * math.sin(a),
                    heading=float(rng.uniform(-math.pi, math.pi)),
                    speed=0.5,
                )
            )
        own = Pose(stamp=now, uav="uav1", x=0.0, y=0.0, heading=0.3, speed=0.5)
        t0 = CLOCK()
        core.step(now, own)
        times.append(CLOCK() - t0)
        if not emergency:
            core.mode = "transit"
    return times[100:]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--cpu", action="store_true", help="time steps in thread CPU time")
    ap.add_argument("--no-simulate", action="store_true", help="skip part 3")
    args = ap.parse_args()
    global CLOCK
    if args.cpu:
        CLOCK = time.thread_time
    print("1. planner step, 100 UAVs, 20x20 grid (p50 / p99 over 290 steps; median of runs)")
    for name, pw in (("default (no pairwise for N>2)", False), ("baseline: pairwise on", True)):
        runs = [planner_case(pw) for _ in range(args.runs)]
        p50 = statistics.median(pct(r, 50) for r in runs) * 1e3
        p99 = statistics.median(pct(r, 99) for r in runs) * 1e3
        print(f"   {name:<34} p50 {p50:7.3f} ms  p99 {p99:7.3f} ms")
    print("2. onboard step with 15 peers (p50 / p99 over 2900 steps; median of runs)")
    cases: list[tuple[str, Callable[[], list[float]]]] = [
        ("default, 15 peers within reach", lambda: onboard_case("default", True, False)),
        ("default, peers spread out", lambda: onboard_case("default", False, False)),
        ("default, emergency (escape search)", lambda: onboard_case("default", True, True)),
        ("baseline: no filter (emergency cfg)", lambda: onboard_case("emergency", True, False)),
    ]
    for name, fn in cases:
        runs = [fn() for _ in range(args.runs)]
        p50 = statistics.median(pct(r, 50) for r in runs) * 1e6
        p99 = statistics.median(pct(r, 99) for r in runs) * 1e6
        print(f"   {name:<38} p50 {p50:6.1f} us  p99 {p99:6.1f} us")
    if args.no_simulate:
        return
    print("3. patrol simulate, scenarios/team16.toml, 600 s (median wall of runs)")
    sc = msgspec.structs.replace(scenario.load("team16"), duration=600.0)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "t16.mcap"
        sims: dict[str, Callable[[], object]] = {
            "with the log (patrol simulate --log)": lambda: simulate_to_log(sc, path),
            "the log without the Foxglove scene": lambda: simulate_to_log(sc, path, scene=False),
            "baseline: no log": lambda: simulate(sc),
        }
        walls: dict[str, list[float]] = {k: [] for k in sims}
        for _ in range(args.runs):
            for name, fn in sims.items():
                t0 = time.perf_counter()
                fn()
                walls[name].append(time.perf_counter() - t0)
    for name, w in walls.items():
        m = statistics.median(w)
        print(f"   {name:<38} {m:6.2f} s = {sc.duration / m:5.0f}x real time")


if __name__ == "__main__":
    main()
