"""Team safety and patrol figures (the long versions of tests/test_team.py). Not a test.

1. Patrol runs: scenarios/team{4,8,16}.toml for ``--duration`` s (600) over ``--seeds``
   seeds, unperturbed and with each perturbation (200 ms latency, 2 cm pose noise,
   30 % drop): minimum separation over all pairs, emergencies, sector visits.
2. Antipodal swaps of 4 to 16 UAVs (and 16 UAVs converging off-centre): every UAV
   arrives? minimum separation.
3. Coverage per team size N = 2 (the paper scenario with the team turn rate), 4, 8,
   16: a logged run of ``--duration`` s read back by ``patrol report`` (revisit gaps,
   time in yield / emergency per UAV) plus the share of control periods in which the
   onboard velocity filter changed the command.

    .venv/bin/python benchmarks/team_safety.py [--seeds 3] [--duration 600] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

import msgspec

from patrol.analysis import report
from patrol.harness import team
from patrol.harness.inprocess import InProcess, Perturb
from patrol.log.writer import LogWriter
from patrol.wire import scenario

PERTURBATIONS = {
    "none": Perturb(),
    "latency 200 ms": Perturb(latency=0.2),
    "noise 2 cm": Perturb(pose_noise=0.02),
    "drop 30 %": Perturb(drop=0.3),
}


def patrol_run(
    sc: scenario.Scenario, perturb: Perturb, log: LogWriter | None = None
) -> dict[str, Any]:
    run = InProcess(sc, sc.mode, log, perturb, perturb_seed=sc.seed)
    n = round(sc.duration / sc.dt)
    for _ in range(n):
        run.tick()
    st = run.finish()
    uav_ticks = n * len(sc.vehicles)
    return {
        "min_sep": st.min_sep,
        "below_r_s": st.min_sep < sc.r_s,
        "below_collision": st.min_sep < sc.d_collision,
        "emergencies": st.emergencies,
        "visits": sum(p.visits for p in run.planner.plans.values()),
        "filtered_share": sum(ob.filtered for ob in run.onboard.values()) / uav_ticks,
        "emergency_share": sum(ob.emergency_steps for ob in run.onboard.values()) / uav_ticks,
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    doc: dict[str, Any] = {"patrol": [], "swaps": [], "coverage": []}
    for n in (4, 8, 16):
        base = scenario.load(f"team{n}")
        for name, perturb in PERTURBATIONS.items():
            for seed in range(1, args.seeds + 1):
                sc = msgspec.structs.replace(base, seed=seed, duration=args.duration)
                t0 = time.perf_counter()
                r = patrol_run(sc, perturb)
                r.update(n=n, perturbation=name, seed=seed, wall_s=time.perf_counter() - t0)
                doc["patrol"].append(r)
                print(
                    f"patrol N={n:2d} {name:<15} seed {seed}: min sep {r['min_sep']:.3f} m, "
                    f"emergencies {r['emergencies']}, visits {r['visits']}, filter "
                    f"{100 * r['filtered_share']:.0f} % of UAV-periods ({r['wall_s']:.1f} s)",
                    flush=True,
                )
    paper = scenario.load("paper")
    for n in (4, 6, 8, 10, 12, 16):
        for enc in (team.swap(n, paper.r_a), team.swap(n, paper.r_a, 0.2, math.radians(25.0))):
            r = team.fly(paper, enc, "default", Perturb(), 1, 3.0)
            row = {"n": n, "kind": enc.kind, "min_sep": r.min_sep, "arrived": not r.stuck}
            row |= {"time_s": r.ticks * paper.dt, "extra_path": r.extra_path}
            doc["swaps"].append(row)
            print(
                f"{enc.kind:<8} N={n:2d}: every UAV arrived {not r.stuck}, in "
                f"{r.ticks * paper.dt:.1f} s, min sep {r.min_sep:.3f} m, "
                f"extra path {100 * r.extra_path:.1f} %",
                flush=True,
            )
    two = scenario.load("paper")
    two = msgspec.structs.replace(
        two, vehicles=[msgspec.structs.replace(v, turn_rate=3.0) for v in two.vehicles]
    )
    cases = {2: two} | {n: scenario.load(f"team{n}") for n in (4, 8, 16)}
    with tempfile.TemporaryDirectory() as tmp:
        for n, sc in cases.items():
            sc = msgspec.structs.replace(sc, duration=args.duration, seed=1)
            path = Path(tmp) / f"team{n}.mcap"
            with LogWriter(path, scenario.to_json(sc)) as log:
                r = patrol_run(sc, Perturb(), log)
            rep = report.analyse(report.load(path), path)
            per = rep.per_uav.values()
            row = {
                "n": n,
                "sectors": len(sc.sectors()),
                "min_sep": rep.min_separation,
                "revisit_gap_mean": rep.revisit_gap_mean,
                "revisit_gap_p99": rep.revisit_gap_p99,
                "revisit_gap_max": rep.revisit_gap_max,
                "visits_per_uav": statistics.mean(u.sector_visits for u in per),
                "yield_s_per_uav": statistics.mean(u.time_in_mode["yield"] for u in per),
                "emergency_s_per_uav": statistics.mean(u.time_in_mode["emergency"] for u in per),
                "hold_s_per_uav": statistics.mean(u.time_in_mode["hold"] for u in per),
                "filter_s_per_uav": r["filtered_share"] * sc.duration,
            }
            doc["coverage"].append(row)
            print(
                f"coverage N={n:2d} ({row['sectors']} sectors): revisit gap mean "
                f"{row['revisit_gap_mean']:.1f} s, p99 {row['revisit_gap_p99']:.1f} s, max "
                f"{row['revisit_gap_max']:.1f} s; per UAV: {row['visits_per_uav']:.1f} visits, "
                f"yield {row['yield_s_per_uav']:.1f} s, "
                f"emergency {row['emergency_s_per_uav']:.1f} s, "
                f"hold {row['hold_s_per_uav']:.1f} s, velocity filter acting "
                f"{row['filter_s_per_uav']:.1f} s of {sc.duration:.0f} s",
                flush=True,
            )
    if args.json:
        print(json.dumps(doc, indent=1))


if __name__ == "__main__":
    main()
