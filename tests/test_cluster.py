"""``patrol batch --cluster``: a Dask cluster of two local worker processes, started here,
flies the runs; the results equal the local run's for the same seed and encounters."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from distributed import LocalCluster

from tests import procs


@pytest.fixture(scope="module")
def scheduler() -> Iterator[str]:
    with LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,  # worker processes, as on a real cluster
        host="127.0.0.1",
        dashboard_address=None,
    ) as cluster:
        assert len(cluster.workers) == 2
        yield str(cluster.scheduler_address)


def _batch(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "patrol.cli", "batch", *argv],
        capture_output=True,
        text=True,
        timeout=300,
        stdin=subprocess.DEVNULL,
    )


def _results(out: str) -> dict[str, object]:
    doc = json.loads(out)
    s = doc["settings"]
    for k in ("wall_s", "workers", "cluster"):  # how it ran, not what it found
        s.pop(k)
    return doc  # type: ignore[no-any-return]


def test_cluster_results_equal_the_local_run(scheduler: str) -> None:
    args = ("--encounters", "120", "--seed", "7", "--json")  # 2 chunks x 4 configurations
    remote = _batch(*args, "--cluster", scheduler)
    assert remote.returncode == 0, remote.stderr
    assert json.loads(remote.stdout)["settings"]["cluster"] == scheduler
    local = _batch(*args, "--workers", "1")
    assert local.returncode == 0, local.stderr
    assert _results(remote.stdout) == _results(local.stdout)
    doc = _results(remote.stdout)
    assert doc["none"]["runs"] == 120  # type: ignore[index]
    assert remote.stderr == ""  # --json and no terminal: no progress bar, nothing extra


def test_cluster_with_perturbations_equals_local(scheduler: str) -> None:
    """The perturbed runs draw from per-run seeds: the same on any worker."""
    args = ("--encounters", "6", "--seed", "2", "--pose-noise", "0.02", "--drop", "0.1", "--json")
    remote = _batch(*args, "--cluster", scheduler)
    local = _batch(*args, "--workers", "2")
    assert remote.returncode == local.returncode == 0, remote.stderr + local.stderr
    assert _results(remote.stdout) == _results(local.stdout)


def test_unreachable_scheduler_is_one_line(tmp_path: Path) -> None:
    port = procs.free_port()  # nothing listens there
    r = _batch(
        "--encounters", "1", "--cluster", f"tcp://127.0.0.1:{port}", "--cluster-timeout", "2"
    )
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert lines[-1].startswith(f"patrol: error: --cluster tcp://127.0.0.1:{port}: cannot reach")
    assert "Traceback" not in r.stderr


def test_cluster_and_workers_together_is_a_mistake() -> None:
    r = _batch("--encounters", "1", "--cluster", "tcp://127.0.0.1:1", "--workers", "2")
    assert r.returncode == 2
    assert r.stderr.strip() == (
        "patrol: error: --workers and --cluster: the cluster's workers fly the runs; give one"
    )
