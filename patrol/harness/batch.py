"""``patrol batch``: the Monte Carlo safety harness.

Flies pairwise encounters (patrol.harness.encounters: random draws or a JSON file,
plus the deterministic edge cases) in four configurations -- ``none`` (no
avoidance), ``emergency`` (eqs 18-22 only), ``paper`` (the paper as written)
and ``default`` (this project's hardened logic) -- with the in-process
simulator (patrol.harness.inprocess.InProcess), each UAV scripted to its goal and then
hovering there. It reports, per configuration, collision and loss-of-separation
rates (with a Wilson 95 % upper bound), separation percentiles, extra path,
emergencies, stuck runs and runs with undefined paper geometry.

A run ends when both UAVs hover at their goals, or is stuck after a generous
limit: 3x the longer straight flight time plus 20 r_a / V. Without
perturbations the quiet stretches are skipped exactly
(InProcess.fast_forward); with ``--pose-noise``, ``--latency`` or ``--drop``
every tick is flown. Runs are spread over worker processes (multiprocessing,
'spawn'), or over the workers of a Dask distributed cluster (``--cluster
ADDRESS``, the ``cluster`` extra); results do not depend on the number or
kind of workers: each run's seed is derived from the batch seed and the
encounter's index, and results are put back in encounter order.

Encounters file: a JSON list of ``{"uav1": {"start": [x, y], "goal": [x, y]},
"uav2": {...}}`` [m]; ``uav1`` and ``uav2`` are the scenario's first and second
vehicle (speeds, turn rates from the scenario).
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Sequence
from pathlib import Path
from typing import NamedTuple

import msgspec

from patrol.errors import UserError
from patrol.harness import encounters as enc_mod
from patrol.harness import progress
from patrol.harness.encounters import Encounter, Leg, RunResult, Summary
from patrol.harness.inprocess import InProcess, Perturb
from patrol.harness.workers import spawn_pool
from patrol.wire import scenario as scen
from patrol.wire.scenario import Scenario

CONFIGS: tuple[str, ...] = ("none", "emergency", "paper", "default")
CHUNK = 100  # runs per task sent to a worker


# --- the encounters file ------------------------------------------------------


class _FileLeg(msgspec.Struct, forbid_unknown_fields=True):
    start: tuple[float, float]
    goal: tuple[float, float]


class _FileEncounter(msgspec.Struct, forbid_unknown_fields=True):
    uav1: _FileLeg
    uav2: _FileLeg


_FILE_DECODER = msgspec.json.Decoder(list[_FileEncounter])


def load_encounters(path: str | Path) -> list[Encounter]:
    """Read an encounters file; raises UserError with a one-line reason."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise UserError(f"--encounters-file {path}: cannot read: {exc.strerror}") from None
    try:
        items = _FILE_DECODER.decode(data)
    except msgspec.ValidationError as exc:
        raise UserError(f"--encounters-file {path}: {exc}") from None
    except msgspec.DecodeError as exc:
        raise UserError(f"--encounters-file {path}: not valid JSON: {exc}") from None
    if not items:
        raise UserError(f"--encounters-file {path}: no encounters in the list")
    out: list[Encounter] = []
    for i, it in enumerate(items):
        legs = []
        for name, leg in (("uav1", it.uav1), ("uav2", it.uav2)):
            for k, p in (("start", leg.start), ("goal", leg.goal)):
                if not all(math.isfinite(c) and abs(c) <= 1.0e5 for c in p):
                    raise UserError(
                        f"--encounters-file {path}: $[{i}].{name}.{k}: coordinates must be "
                        "finite and within +-1e5 m"
                    )
            if math.dist(leg.start, leg.goal) <= 0.0:
                raise UserError(f"--encounters-file {path}: $[{i}].{name}: start equals goal")
            legs.append(Leg(tuple(leg.start), tuple(leg.goal)))  # type: ignore[arg-type]
        if math.dist(legs[0].start, legs[1].start) <= 0.0:
            raise UserError(f"--encounters-file {path}: $[{i}]: both UAVs start at one point")
        out.append(Encounter(legs[0], legs[1], name=f"file[{i}]"))
    return out


# --- flying one encounter --------------------------------------------------------


def fly(sc: Scenario, enc: Encounter, config: str, perturb: Perturb, seed: int) -> RunResult:
    """Fly one encounter under one configuration; ``sc`` gives the vehicles' parameters."""

    v1, v2 = sc.vehicles[0], sc.vehicles[1]
    vehicles = []
    for veh, leg in ((v1, enc.uav1), (v2, enc.uav2)):
        heading = math.atan2(leg.goal[1] - leg.start[1], leg.goal[0] - leg.start[0])
        vehicles.append(msgspec.structs.replace(veh, start=leg.start, heading=heading))
    run_sc = msgspec.structs.replace(
        sc,
        vehicles=vehicles,
        scripted={v1.id: [enc.uav1.goal], v2.id: [enc.uav2.goal]},
        mode=config,
        seed=seed,
    )
    vmin = min(v1.speed, v2.speed)
    t_straight = max(enc.uav1.length / v1.speed, enc.uav2.length / v2.speed)
    limit = 3.0 * t_straight + 20.0 * sc.r_a / vmin
    run = InProcess(run_sc, config, perturb=perturb, after_script="hold", perturb_seed=seed)
    done = run.run_to_rest(limit, early_stop=not perturb.active)
    st = run.finish()
    flown = 0.0
    for veh, leg in ((v1, enc.uav1), (v2, enc.uav2)):
        s = run.sim.states[veh.id]
        flown += st.path[veh.id] + math.dist((s.x, s.y), leg.goal)
    straight = enc.uav1.length + enc.uav2.length
    return RunResult(
        min_sep=st.min_sep,
        extra_path=flown / straight - 1.0,
        emergencies=st.emergencies,
        stuck=not done,
        undefined=st.undefined_geometry,
        conflicts=st.conflicts,
        ticks=st.ticks,
    )


class Task(NamedTuple):
    """A chunk of encounters for one worker: (index, encounter) pairs in one configuration."""

    sc: Scenario
    config: str
    items: list[tuple[int, Encounter]]
    perturb: Perturb
    seed: int


def run_task(task: Task) -> list[tuple[str, int, RunResult]]:
    """Fly a task's encounters; public for a worker of another process (a pool, dask) and
    for benchmarks/bench_cluster.py."""
    sc, config, items, perturb, seed = task
    return [(config, i, fly(sc, e, config, perturb, seed * 1_000_003 + i)) for i, e in items]


def run_all(
    sc: Scenario,
    items: Sequence[Encounter],
    perturb: Perturb,
    seed: int,
    workers: int,
    configs: Sequence[str] = CONFIGS,
    progress: Callable[[int], None] | None = None,
    cluster: str | None = None,
    cluster_timeout: float = 30.0,
) -> dict[str, list[RunResult]]:
    """Fly every encounter in every configuration; results in encounter order per config.

    ``progress(n)`` is called with the number of runs each finished task flew.
    ``cluster``: the address of a Dask distributed scheduler (``tcp://HOST:8786``)
    whose workers fly the tasks instead of local processes (``workers`` is then
    unused); ``cluster_timeout`` [s] to reach it.
    """
    tasks = []
    for start in range(0, len(items), CHUNK):
        chunk = [(i, items[i]) for i in range(start, min(len(items), start + CHUNK))]
        for config in configs:
            tasks.append(Task(sc, config, chunk, perturb, seed))
    out: dict[str, dict[int, RunResult]] = {c: {} for c in configs}
    results: Iterable[list[tuple[str, int, RunResult]]]
    if cluster is not None:
        results = _on_cluster(cluster, tasks, cluster_timeout)
    elif workers <= 1 or len(tasks) <= 1:
        results = map(run_task, tasks)
    else:
        results = _on_pool(min(workers, len(tasks)), tasks)
    for batch in results:
        for config, i, r in batch:
            out[config][i] = r
        if progress is not None:
            progress(len(batch))
    return {c: [out[c][i] for i in range(len(items))] for c in configs}


def _on_pool(workers: int, tasks: list[Task]) -> Iterator[list[tuple[str, int, RunResult]]]:
    """Each task's results as it finishes, from local worker processes ('spawn')."""
    with spawn_pool(workers) as pool:
        yield from pool.imap_unordered(run_task, tasks)


def _on_cluster(
    address: str, tasks: list[Task], timeout: float
) -> Iterator[list[tuple[str, int, RunResult]]]:
    """Each task's results as it finishes, from the workers of a Dask distributed cluster.

    The workers need this package installed at the same version (they import
    patrol.harness.batch to run ``run_task``). Raises UserError (one line) when the
    extra is missing or the scheduler cannot be reached within `timeout` [s].
    """
    try:
        import dask
        from distributed import Client, as_completed
    except ImportError:
        raise UserError(
            "--cluster needs the cluster extra: pip install 'patrol[cluster]'"
        ) from None
    try:
        # the comm layer's connect timeout too, or a dead address waits its default 30 s
        with dask.config.set({"distributed.comm.timeouts.connect": f"{timeout}s"}):
            client = Client(address, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise UserError(f"--cluster {address}: cannot reach the scheduler: {exc}") from None
    with client:
        # pure=False: identical tasks (a repeated encounters file) still run
        futures = client.map(run_task, tasks, pure=False)
        for fut in as_completed(futures, loop=client.loop):
            yield fut.result()


# --- the result --------------------------------------------------------------------


class EdgeRun(msgspec.Struct, kw_only=True):
    """One deterministic edge case flown in one configuration."""

    min_sep: float  # [m]
    collision: bool
    los: bool
    stuck: bool
    emergencies: int
    undefined_geometry: int
    extra_path: float


class EdgeCase(msgspec.Struct, kw_only=True):
    note: str
    skipped: bool
    configs: dict[str, EdgeRun] | msgspec.UnsetType = msgspec.UNSET  # absent when skipped


class Settings(msgspec.Struct, kw_only=True):
    scenario: str
    source: str  # random | file
    encounters: int
    seed: int
    r_a: float
    r_s: float
    d_collision: float
    pose_noise: float
    latency: float
    drop: float
    early_stop: bool
    workers: int | None  # local worker processes; None on a cluster
    wall_s: float
    cluster: str | None = None  # the scheduler's address (--cluster)


class BatchReport(msgspec.Struct, kw_only=True):
    """``patrol batch --json``: one Summary per configuration, the edge cases, the settings."""

    none: Summary
    emergency: Summary
    paper: Summary
    default: Summary
    rejected_draws: int  # random draws that started within r_a, drawn again
    edge_cases: dict[str, EdgeCase]
    settings: Settings

    def summary(self, config: str) -> Summary:
        return getattr(self, config)


# --- the command -----------------------------------------------------------------


def _default_workers() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def _cluster_options(args: argparse.Namespace) -> tuple[str | None, float]:
    """(--cluster, --cluster-timeout [s]) after checking --encounters, --workers and those."""
    if args.encounters < 0:
        raise UserError(f"--encounters: {args.encounters} is not >= 0")
    if args.workers is not None and args.workers < 1:
        raise UserError(f"--workers: {args.workers} is not >= 1")
    cluster = getattr(args, "cluster", None)
    if cluster is not None and args.workers is not None:
        raise UserError("--workers and --cluster: the cluster's workers fly the runs; give one")
    cluster_timeout = getattr(args, "cluster_timeout", 30.0)
    if not (math.isfinite(cluster_timeout) and cluster_timeout > 0):
        raise UserError(f"--cluster-timeout: {cluster_timeout} is not > 0")
    return cluster, cluster_timeout


def _encounters(
    args: argparse.Namespace, sc: Scenario, speeds: tuple[float, float]
) -> tuple[list[Encounter], int, str]:
    """(the encounters to fly, random draws rejected, "file" or "random")."""
    if args.encounters_file:
        return load_encounters(args.encounters_file), 0, "file"
    items, rejected = enc_mod.generate(args.encounters, args.seed, sc.r_a, speeds)
    return items, rejected, "random"


def _edge_run(r: RunResult, sc: Scenario) -> EdgeRun:
    return EdgeRun(
        min_sep=r.min_sep,
        collision=r.min_sep < sc.d_collision,
        los=r.min_sep < sc.r_s,
        stuck=r.stuck,
        emergencies=r.emergencies,
        undefined_geometry=r.undefined,
        extra_path=r.extra_path,
    )


def _edge_cases(
    edges: Sequence[Encounter],
    res: dict[str, list[RunResult]],
    first: int,
    sc: Scenario,
) -> dict[str, EdgeCase]:
    """The edge cases' results; those flown are in ``res`` from index ``first`` on."""
    cases: dict[str, EdgeCase] = {}
    k = first
    for e in edges:
        case = EdgeCase(note=e.note, skipped=e.skip)
        if not e.skip:
            case.configs = {config: _edge_run(res[config][k], sc) for config in CONFIGS}
            k += 1
        cases[e.name] = case
    return cases


def batch(args: argparse.Namespace) -> BatchReport:
    """Run the harness for parsed arguments."""
    cluster, cluster_timeout = _cluster_options(args)
    sc = scen.load(args.scenario)
    if len(sc.vehicles) < 2:
        raise UserError(f"--scenario {args.scenario}: needs two vehicles for pairwise encounters")
    perturb = Perturb.from_args(args)
    speeds = (sc.vehicles[0].speed, sc.vehicles[1].speed)
    items, rejected, source = _encounters(args, sc, speeds)
    edges = enc_mod.edge_cases(sc.r_a, speeds)
    flown_edges = [e for e in edges if not e.skip]
    workers = args.workers or _default_workers()
    flown = list(items) + flown_edges
    t0 = time.perf_counter()
    # a bar (runs, time left) on a terminal, not with --json
    with progress.bar(len(flown) * len(CONFIGS), "batch", "run", progress.wanted(args.json)) as bar:
        res = run_all(
            sc,
            flown,
            perturb,
            args.seed,
            workers,
            progress=bar.update,
            cluster=cluster,
            cluster_timeout=cluster_timeout,
        )
    wall = time.perf_counter() - t0
    n = len(items)
    summaries = {c: enc_mod.summarize(res[c][:n], sc.r_s, sc.d_collision) for c in CONFIGS}
    return BatchReport(
        **summaries,
        rejected_draws=rejected,
        edge_cases=_edge_cases(edges, res, n, sc),
        settings=Settings(
            scenario=sc.name,
            source=source,
            encounters=n,
            seed=args.seed,
            r_a=sc.r_a,
            r_s=sc.r_s,
            d_collision=sc.d_collision,
            pose_noise=perturb.pose_noise,
            latency=perturb.latency,
            drop=perturb.drop,
            early_stop=not perturb.active,
            workers=workers if cluster is None else None,
            wall_s=round(wall, 3),
            cluster=cluster,
        ),
    )


def _fmt(x: float, nd: int = 3) -> str:
    return "-" if math.isnan(x) else f"{x:.{nd}f}"


def render(rep: BatchReport) -> str:
    """The human-readable tables."""
    s = rep.settings
    lines = [
        f"{s.encounters} {s.source} encounters, scenario {s.scenario!r}, seed {s.seed}"
        f" (r_a {s.r_a} m, r_s {s.r_s} m, collision {s.d_collision} m); "
        f"rejected draws {rep.rejected_draws}; {s.wall_s:.1f} s wall on "
        + (f"{s.workers} worker(s)" if s.cluster is None else f"cluster {s.cluster}"),
    ]
    if s.pose_noise or s.latency or s.drop:
        lines.append(
            f"perturbations: pose noise {s.pose_noise} m, latency {s.latency} s, drop {s.drop}"
        )
    hdr = (
        f"{'config':<10}{'runs':>7}{'coll':>7}{'LOS':>7}{'LOS<=95%':>10}{'p1':>7}{'p5':>7}"
        f"{'p50':>7}{'extra':>8}{'emerg':>7}{'stuck':>7}{'undef':>7}"
    )
    lines += ["", hdr, "-" * len(hdr)]
    for c in CONFIGS:
        d = rep.summary(c)
        lines.append(
            f"{c:<10}{d.runs:>7}{d.collisions:>7}{d.los:>7}"
            f"{d.los_rate_upper95:>10.2e}{_fmt(d.min_sep_p1, 2):>7}"
            f"{_fmt(d.min_sep_p5, 2):>7}{_fmt(d.min_sep_p50, 2):>7}"
            f"{_fmt(100 * d.extra_path_mean, 1) + '%':>8}{d.emergency_per_run:>7.2f}"
            f"{d.stuck:>7}{d.undefined_geometry:>7}"
        )
    lines += [
        "",
        "coll: runs with a collision (separation < d_collision); LOS: loss of separation "
        "(< r_s); LOS<=95%: the Wilson",
        "95 % upper bound on the LOS rate; p1 p5 p50: percentiles of each run's minimum "
        "separation [m]; extra: mean",
        "path flown beyond the straight one; emerg: emergencies per run; stuck: runs not home "
        "in time; undef: runs",
        "where a paper formula had no value (eq 27 parallel paths, eq 31 inside r_a)",
    ]
    lines += ["", "edge cases: min separation [m], flags C collision, L loss of separation, "
              "S stuck, U undefined geometry, E emergencies"]  # fmt: skip
    hdr2 = f"{'case':<24}" + "".join(f"{c:>16}" for c in CONFIGS)
    lines += [hdr2, "-" * len(hdr2)]
    for name, e in rep.edge_cases.items():
        if isinstance(e.configs, msgspec.UnsetType):
            lines.append(f"{name:<24}{e.note}")
            continue
        row = f"{name:<24}"
        for c in CONFIGS:
            r = e.configs[c]
            flags = (
                ("C" if r.collision else "")
                + ("L" if r.los else "")
                + ("S" if r.stuck else "")
                + ("U" if r.undefined_geometry else "")
                + ("E" if r.emergencies else "")
            )
            row += f"{r.min_sep:>9.3f} {flags:<6}"
        lines.append(row)
    return "\n".join(lines)


def cmd_batch(args: argparse.Namespace) -> int:
    if getattr(args, "team", None) is not None:  # N UAVs at once (patrol.harness.team)
        from patrol.harness import team

        return team.cmd_team(args)
    rep = batch(args)
    if args.json:
        # msgspec writes NaN and infinities (no runs, every run stuck) as null: JSON has none
        sys.stdout.write(msgspec.json.format(msgspec.json.encode(rep), indent=1).decode() + "\n")
    else:
        print(render(rep))
    return 0
