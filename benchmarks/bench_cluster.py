"""Benchmark: `patrol batch --cluster` throughput per worker, and a projection. Not a test.

Starts a local Dask cluster of ``--workers`` single-threaded worker processes
(or uses ``--cluster ADDRESS``), flies ``--encounters`` random encounters in
the four configurations through patrol.harness.batch.run_all (the path of
``patrol batch --cluster``), checks the results equal the local run's, and
then flies the same tasks once more with each worker timing its own work:

- wall: the batch as a user sees it (scheduling and transfer included);
- CPU seconds per run on the workers (time.process_time around each task):
  what one dedicated core achieves, and so the basis of the projection for
  ``--project-encounters`` x 4 configurations on ``--project-workers`` workers.

    .venv/bin/python benchmarks/bench_cluster.py [--encounters 1000] [--workers 2]
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any, NamedTuple

from patrol.harness import batch
from patrol.harness import encounters as enc
from patrol.harness.inprocess import Perturb
from patrol.wire import scenario as scen


def timed_work(task: Any) -> tuple[list[Any], float, float, int]:
    """batch.run_task with the worker's CPU and wall time [s] around it, and its pid."""
    c0, w0 = time.process_time(), time.perf_counter()
    out = batch.run_task(task)
    return out, time.process_time() - c0, time.perf_counter() - w0, os.getpid()


def _args() -> argparse.Namespace:
    ap = argparse.ArgumentParser()
    ap.add_argument("--encounters", type=int, default=1000)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--cluster", help="an existing scheduler instead of a local cluster")
    ap.add_argument("--project-encounters", type=int, default=1_000_000)
    ap.add_argument("--project-workers", type=int, default=100)
    return ap.parse_args()


def _tasks(sc: scen.Scenario, items: list[Any], perturb: Perturb) -> list[Any]:
    """The tasks run_all sends: batch.CHUNK encounters in one configuration each."""
    return [
        batch.Task(
            sc,
            c,
            [(i, items[i]) for i in range(s, min(len(items), s + batch.CHUNK))],
            perturb,
            1,
        )
        for s in range(0, len(items), batch.CHUNK)
        for c in batch.CONFIGS
    ]


class WorkerTimes(NamedTuple):
    workers: int  # on the cluster
    cpu: float  # [s] summed over tasks
    wall: float  # [s] summed over tasks
    runs: int
    processes: int  # that ran a task


def _timed_on_workers(address: str, tasks: list[Any]) -> WorkerTimes:
    """The tasks on the cluster's workers, each timing its own work."""
    from distributed import Client, as_completed

    with Client(address, set_as_default=False) as client:
        n_workers = len(client.scheduler_info()["workers"])
        cpu = wall = 0.0
        runs = 0
        pids = set()
        futures = client.map(timed_work, tasks, pure=False)
        for fut in as_completed(futures, loop=client.loop):
            out, c, w, pid = fut.result()
            cpu, wall, runs = cpu + c, wall + w, runs + len(out)
            pids.add(pid)
    return WorkerTimes(n_workers, cpu, wall, runs, len(pids))


def _print(
    args: argparse.Namespace, address: str, t_local: float, t_cluster: float, t: WorkerTimes
) -> None:
    n = 4 * args.encounters
    per_cpu = t.runs / t.cpu
    print(f"{args.encounters} encounters x 4 configurations = {n} runs, seed {args.seed}")
    print(f"local pool, {args.workers} workers: {t_local:.1f} s wall")
    print(
        f"cluster {address}, {t.workers} workers: {t_cluster:.1f} s wall "
        f"({n / t_cluster / t.workers:.0f} runs/s per worker); results equal the local run's"
    )
    print(
        f"on the workers ({t.processes} processes): {1e3 * t.cpu / t.runs:.2f} ms CPU per run "
        f"= {per_cpu:.0f} runs/s per dedicated core; {1e3 * t.wall / t.runs:.2f} ms wall per run"
    )
    total = 4 * args.project_encounters
    seconds = total / (per_cpu * args.project_workers)
    print(
        f"projection: {args.project_encounters:,} encounters x 4 = {total:,} runs on "
        f"{args.project_workers} such workers: {seconds:.0f} s of compute each "
        f"({total // batch.CHUNK:,} tasks of {batch.CHUNK} runs)"
    )


def main() -> None:
    args = _args()
    from distributed import LocalCluster

    sc = scen.load("paper")
    speeds = (sc.vehicles[0].speed, sc.vehicles[1].speed)
    items, _ = enc.generate(args.encounters, args.seed, sc.r_a, speeds)
    perturb = Perturb()
    t0 = time.perf_counter()
    local = batch.run_all(sc, items, perturb, args.seed, args.workers)
    t_local = time.perf_counter() - t0
    cluster = None
    address = args.cluster
    if address is None:
        cluster = LocalCluster(
            n_workers=args.workers,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
        )
        address = cluster.scheduler_address
    try:
        t0 = time.perf_counter()
        remote = batch.run_all(sc, items, perturb, args.seed, args.workers, cluster=address)
        t_cluster = time.perf_counter() - t0
        assert remote == local, "cluster results differ from the local run"
        times = _timed_on_workers(address, _tasks(sc, items, perturb))
    finally:
        if cluster is not None:
            cluster.close()
    _print(args, address, t_local, t_cluster, times)


if __name__ == "__main__":
    main()
