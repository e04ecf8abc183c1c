"""Team encounters for the Monte Carlo harness: N UAVs at once (``patrol batch --team N``).

Geometry (lengths [m], NED, angles [rad]); every UAV starts and ends on a circle of
radius R = max(3 r_a, 1.5 r_a N / (2 pi)) round the origin, so the starts are at
least ~1.5 r_a apart along the circle and every path crosses the shared middle:

- ``swap``: antipodal swap, the standard test of reciprocal avoidance. The N UAVs
  sit evenly spaced on the circle (a random rotation) and each flies to the
  diametrically opposite point: every path meets at the centre at the same time.
- ``converge``: as ``swap``, but every goal is turned by one common random angle
  within +-40 deg: the paths all converge on the middle and cross there off-centre,
  a vortex rather than a point.
- ``random``: N evenly spaced slots on the circle (a random rotation), each start
  jittered by up to a quarter slot; the goals are the diametrically opposite slots
  in a random order (a random permutation), jittered alike: random crossings of
  the shared middle at random angles (a UAV whose goal falls within r_a of its start
  is redrawn).

Each UAV flies to its goal (scripted) and then hovers there; the run ends when all
hover at their goals or at the time limit: 3x the longest straight flight time
plus 20 r_a / V. A UAV not at its goal by then is a deadlock (``deadlock_rate``).

Pure generation (a seeded numpy Generator); ``fly`` runs the in-process simulator.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import msgspec
import numpy as np

from patrol.harness.encounters import Leg
from patrol.harness.workers import spawn_pool

KINDS: tuple[str, ...] = ("swap", "converge", "random")


@dataclass(frozen=True, slots=True)
class TeamEncounter:
    legs: tuple[Leg, ...]
    kind: str


@dataclass(frozen=True, slots=True)
class TeamResult:
    min_sep: float  # [m] over all pairs and ticks
    extra_path: float  # (path flown + distance left) / straight distance - 1, all UAVs
    emergencies: int
    stuck: bool  # a UAV not hovering at its goal within the limit (deadlock)
    ticks: int
    filtered: float  # share of UAV-ticks at which the velocity filter changed the command
    emergency_share: float  # share of UAV-ticks flown in emergency


def circle_radius(n: int, r_a: float) -> float:
    return max(3.0 * r_a, 1.5 * r_a * n / (2.0 * math.pi))


def _on_circle(radius: float, angle: float) -> tuple[float, float]:
    return (radius * math.cos(angle), radius * math.sin(angle))


def swap(n: int, r_a: float, rotation: float = 0.0, turn: float = 0.0) -> TeamEncounter:
    """Antipodal swap (``turn`` = 0) or convergence (goals turned by ``turn`` [rad])."""
    radius = circle_radius(n, r_a)
    legs = []
    for i in range(n):
        a = rotation + 2.0 * math.pi * i / n
        legs.append(Leg(_on_circle(radius, a), _on_circle(radius, a + math.pi + turn)))
    return TeamEncounter(tuple(legs), "swap" if turn == 0.0 else "converge")


def random_team(rng: np.random.Generator, n: int, r_a: float) -> TeamEncounter:
    radius = circle_radius(n, r_a)
    slot = 2.0 * math.pi / n
    rotation = 2.0 * math.pi * float(rng.random())
    # n evenly spaced slots, each jittered by up to +-1/4 slot (so neighbours stay apart)
    starts = rotation + slot * (np.arange(n) + 0.5 * (rng.random(n) - 0.5))
    # goals: the slots again, in a random order, across the circle (+- 1/4 slot jitter)
    order = rng.permutation(n)
    goals = rotation + math.pi + slot * (order + 0.5 * (rng.random(n) - 0.5))
    legs = tuple(
        Leg(_on_circle(radius, float(a)), _on_circle(radius, float(g)))
        for a, g in zip(starts, goals, strict=True)
    )
    if any(leg.length < r_a for leg in legs):  # a goal next to its own start: redraw
        return random_team(rng, n, r_a)
    return TeamEncounter(legs, "random")


def generate(count: int, n: int, seed: int, r_a: float) -> list[TeamEncounter]:
    """``count`` encounters of ``n`` UAVs: the kinds in turn (swap, converge, random)."""
    rng = np.random.Generator(np.random.PCG64(seed))
    out: list[TeamEncounter] = []
    for i in range(count):
        kind = KINDS[i % len(KINDS)]
        if kind == "swap":
            out.append(swap(n, r_a, rotation=2.0 * math.pi * float(rng.random())))
        elif kind == "converge":
            rot = 2.0 * math.pi * float(rng.random())
            turn = math.radians(40.0) * (2.0 * float(rng.random()) - 1.0)
            out.append(swap(n, r_a, rotation=rot, turn=turn if turn != 0.0 else 1e-3))
        else:
            out.append(random_team(rng, n, r_a))
    return out


def team_scenario(
    sc: Any, enc: TeamEncounter, config: str, seed: int, turn_rate: float | None
) -> Any:
    """The scenario that flies ``enc``: vehicles like ``sc``'s first, scripted to their goals."""
    base = sc.vehicles[0]
    n = len(enc.legs)
    vehicles = []
    scripted: dict[str, list[tuple[float, float]]] = {}
    for i, leg in enumerate(enc.legs):
        uid = f"uav{i + 1}"
        heading = math.atan2(leg.goal[1] - leg.start[1], leg.goal[0] - leg.start[0])
        vehicles.append(
            msgspec.structs.replace(
                base, id=uid, start=leg.start, heading=heading, turn_rate=turn_rate
            )
        )
        scripted[uid] = [leg.goal]
    # sectors only to satisfy the scenario's sectors >= vehicles + 1 rule: nobody patrols
    radius = circle_radius(n, sc.r_a)
    region = msgspec.structs.replace(
        sc.region,
        grid=None,
        waypoints=[_on_circle(radius + 2.0, 2.0 * math.pi * k / (n + 1)) for k in range(n + 1)],
    )
    return msgspec.structs.replace(
        sc,
        region=region,
        weights=None,
        vehicles=vehicles,
        scripted=scripted,
        mode=config,
        seed=seed,
    )


def fly(
    sc: Any, enc: TeamEncounter, config: str, perturb: Any, seed: int, turn_rate: float | None
) -> TeamResult:
    """Fly one team encounter under one configuration."""
    from patrol.harness.inprocess import InProcess

    run_sc = team_scenario(sc, enc, config, seed, turn_rate)
    v = run_sc.vehicles[0].speed
    t_straight = max(leg.length for leg in enc.legs) / v
    limit = 3.0 * t_straight + 20.0 * sc.r_a / v
    run = InProcess(run_sc, config, perturb=perturb, after_script="hold", perturb_seed=seed)
    done = run.run_to_rest(limit, early_stop=not perturb.active)
    st = run.finish()
    flown = straight = 0.0
    for i, leg in enumerate(enc.legs):
        uid = f"uav{i + 1}"
        s = run.sim.states[uid]
        flown += st.path[uid] + math.dist((s.x, s.y), leg.goal)
        straight += leg.length
    uav_ticks = max(1, st.ticks * len(enc.legs))
    return TeamResult(
        min_sep=st.min_sep,
        extra_path=flown / straight - 1.0,
        emergencies=st.emergencies,
        stuck=not done,
        ticks=st.ticks,
        filtered=sum(ob.filtered for ob in run.onboard.values()) / uav_ticks,
        emergency_share=sum(ob.emergency_steps for ob in run.onboard.values()) / uav_ticks,
    )


# --- patrol batch --team N ------------------------------------------------------

CONFIGS: tuple[str, ...] = ("none", "emergency", "default")  # paper is two-UAV only
TEAM_MAX = 100  # the largest team ``patrol batch --team N`` flies
CHUNK = 10  # encounters per task sent to a worker


def _work(
    task: tuple[Any, str, list[tuple[int, TeamEncounter]], Any, int, float | None],
) -> list[Any]:
    sc, config, items, perturb, seed, turn_rate = task
    return [
        (config, i, fly(sc, e, config, perturb, seed * 1_000_003 + i, turn_rate)) for i, e in items
    ]


def run_all(
    sc: Any,
    items: Sequence[TeamEncounter],
    perturb: Any,
    seed: int,
    workers: int,
    turn_rate: float | None,
    configs: Sequence[str] = CONFIGS,
) -> dict[str, list[TeamResult]]:
    """Fly every team encounter in every configuration; results in encounter order."""
    tasks = []
    for start in range(0, len(items), CHUNK):
        chunk = [(i, items[i]) for i in range(start, min(len(items), start + CHUNK))]
        for config in configs:
            tasks.append((sc, config, chunk, perturb, seed, turn_rate))
    out: dict[str, dict[int, TeamResult]] = {c: {} for c in configs}
    if workers <= 1 or len(tasks) <= 1:
        for batch in map(_work, tasks):
            for config, i, r in batch:
                out[config][i] = r
    else:
        with spawn_pool(min(workers, len(tasks))) as pool:
            for batch in pool.imap_unordered(_work, tasks):
                for config, i, r in batch:
                    out[config][i] = r
    return {c: [out[c][i] for i in range(len(items))] for c in configs}


def summarize(results: Sequence[TeamResult], r_s: float, d_collision: float) -> dict[str, float]:
    """``patrol batch``'s per-configuration fields, plus the team's: ``deadlock_rate`` (a
    UAV not at its goal within the limit), ``min_sep`` over all pairs and runs, and the
    shares of UAV-periods with the velocity filter acting and in emergency."""
    from patrol.analysis.stats import wilson_upper
    from patrol.harness.encounters import RunResult
    from patrol.harness.encounters import summarize as pair_summary

    as_pairs = [
        RunResult(r.min_sep, r.extra_path, r.emergencies, r.stuck, 0, 0, r.ticks) for r in results
    ]
    doc: dict[str, float] = msgspec.structs.asdict(pair_summary(as_pairs, r_s, d_collision))
    n = len(results)
    doc["deadlock_rate"] = doc["stuck_rate"]
    doc["deadlock_upper95"] = wilson_upper(sum(r.stuck for r in results), n)  # Wilson bound
    doc["min_sep"] = doc["min_sep_min"]
    doc["filter_share"] = sum(r.filtered for r in results) / n if n else 0.0
    doc["emergency_share"] = sum(r.emergency_share for r in results) / n if n else 0.0
    return doc


def batch(args: Any, sc: Any, perturb: Any, workers: int) -> dict[str, Any]:
    """``patrol batch --team N``: the JSON document (per configuration and per kind)."""
    import time

    n = args.team
    items = generate(args.encounters, n, args.seed, sc.r_a)
    turn_rate = args.turn_rate if args.turn_rate > 0.0 else None
    t0 = time.perf_counter()
    res = run_all(sc, items, perturb, args.seed, workers, turn_rate)
    wall = time.perf_counter() - t0
    doc: dict[str, Any] = {c: summarize(res[c], sc.r_s, sc.d_collision) for c in CONFIGS}
    doc["by_kind"] = {
        kind: {
            c: summarize(
                [r for r, e in zip(res[c], items, strict=True) if e.kind == kind],
                sc.r_s,
                sc.d_collision,
            )
            for c in CONFIGS
        }
        for kind in KINDS
    }
    doc["settings"] = {
        "team": n,
        "scenario": sc.name,
        "encounters": len(items),
        "seed": args.seed,
        "r_a": sc.r_a,
        "r_s": sc.r_s,
        "d_collision": sc.d_collision,
        "speed": sc.vehicles[0].speed,
        "turn_rate": turn_rate,
        "circle_radius": circle_radius(n, sc.r_a),
        "pose_noise": perturb.pose_noise,
        "latency": perturb.latency,
        "drop": perturb.drop,
        "workers": workers,
        "wall_s": round(wall, 3),
    }
    return doc


def render(doc: dict[str, Any]) -> str:
    s = doc["settings"]
    lines = [
        f"{s['encounters']} team encounters of {s['team']} UAVs (swap, converge, random in turn) "
        f"on a circle of {s['circle_radius']:.2f} m, seed {s['seed']}, V {s['speed']} m/s, "
        f"turn rate {s['turn_rate']} rad/s; {s['wall_s']:.1f} s wall on {s['workers']} worker(s)",
        "",
    ]
    hdr = (
        f"{'config':<10}{'runs':>6}{'coll':>6}{'LOS':>6}{'LOS<=95%':>10}{'min':>7}{'p1':>7}"
        f"{'p50':>7}{'extra':>8}{'emerg':>7}{'deadlock':>9}{'<=95%':>9}{'filter':>8}"
    )
    lines += [hdr, "-" * len(hdr)]
    for c in CONFIGS:
        d = doc[c]
        lines.append(
            f"{c:<10}{d['runs']:>6}{d['collisions']:>6}{d['los']:>6}"
            f"{d['los_rate_upper95']:>10.2e}{d['min_sep']:>7.3f}{d['min_sep_p1']:>7.3f}"
            f"{d['min_sep_p50']:>7.3f}{100 * d['extra_path_mean']:>7.1f}%"
            f"{d['emergency_per_run']:>7.2f}{d['deadlock_rate']:>9.3f}{d['deadlock_upper95']:>9.3f}"
            f"{100 * d['filter_share']:>7.0f}%"
        )
    lines += [
        "",
        "coll: runs with a collision; LOS: loss of separation (< r_s); LOS<=95%: the Wilson 95 % "
        "upper bound on",
        "the LOS rate; min p1 p50: the smallest, 1st and 50th percentile of each run's minimum "
        "separation [m];",
        "extra: mean extra path; emerg: emergencies per run; deadlock: share of runs with a UAV "
        "not home in time,",
        "and <=95%: its Wilson 95 % upper bound;",
        "filter: share of UAV-periods with the velocity filter acting",
    ]
    return "\n".join(lines)


def cmd_team(args: Any) -> int:
    """``patrol batch --team N``: check the options, fly, print the table or the JSON."""
    import json
    import sys

    from patrol.errors import UserError
    from patrol.harness.inprocess import Perturb
    from patrol.wire import scenario as scen

    if not 3 <= args.team <= TEAM_MAX:
        raise UserError(f"--team: {args.team} is not within [3, {TEAM_MAX}]")
    if args.encounters < 1:
        raise UserError(f"--encounters: {args.encounters} is not >= 1")
    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers: {args.workers} is not >= 1")
    if not (math.isfinite(args.turn_rate) and 0.0 <= args.turn_rate <= 100.0):
        raise UserError(f"--turn-rate: {args.turn_rate} is not within [0, 100] rad/s")
    sc = scen.load(args.scenario)
    perturb = Perturb.from_args(args)
    doc = batch(args, sc, perturb, args.workers or _cpus())
    if args.json:
        sys.stdout.write(json.dumps(_clean(doc), indent=1, allow_nan=False) + "\n")
    else:
        print(render(doc))
    return 0


def _cpus() -> int:
    """The CPUs available (patrol batch's default worker count)."""
    import os

    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _clean(x: Any) -> Any:
    """NaN and infinities (no runs, every run stuck) become null: JSON has no NaN."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    return x
